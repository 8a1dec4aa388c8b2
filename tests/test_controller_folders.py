"""Two controller folders in one scenario, each with its own ``helpers.py`` and ``lab``
package: every agent flies its own folder's modules (imported at the file's top, inside
``step`` and through a package's relative import), and each agent's log entry names its own
folder's files. Python keeps one module per name, so the second folder used to fly the first
one's ``helpers`` silently."""

from __future__ import annotations

import hashlib
from pathlib import Path

from conftest import SCENARIOS, run_cli

CONTROLLER = '''
import helpers
from lab import speeds
from formation.interfaces import Commands, ControllerOutput

class Ctl:
    def __init__(self, context):
        self.speed_mps = helpers.SPEED_MPS

    def reset(self, initial):
        pass

    def step(self, inp):
        import helpers as again            # an import inside step: the same folder's module
        return ControllerOutput(Commands(self.speed_mps, 0.0, 100.0),
                                {"late_mps": again.SPEED_MPS, "package_mps": speeds.trim()})
'''


def _folder(root: Path, name: str, speed_mps: float) -> None:
    folder = root / name
    (folder / "lab").mkdir(parents=True)
    (folder / "ctl.py").write_text(CONTROLLER)
    (folder / "helpers.py").write_text(f"SPEED_MPS = {speed_mps}\n")
    (folder / "lab" / "__init__.py").write_text("")
    # a relative import run when the function first runs, after the file's import
    (folder / "lab" / "speeds.py").write_text(
        "def trim():\n    from .base import BASE_MPS\n    return BASE_MPS\n")
    (folder / "lab" / "base.py").write_text(f"BASE_MPS = {speed_mps + 0.5}\n")


def test_each_controller_folder_flies_and_logs_its_own_modules(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from formation.plot import read_flight

    _folder(tmp_path, "a", 15.0)
    _folder(tmp_path, "b", 17.0)
    text = (SCENARIOS / "sine_pid.yaml").read_text().replace("duration_s: 100", "duration_s: 1")
    for folder in ("a", "a", "b"):
        text = text.replace("controller: {type: pid}",
                            f"controller: {{type: python, factory: '{folder}/ctl.py:Ctl'}}", 1)
    (tmp_path / "two.yaml").write_text(text)
    log = tmp_path / "two.mcap"
    proc = run_cli(["run", str(tmp_path / "two.yaml"), "--no-progress", "--out", str(log)],
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    flight = read_flight(log)
    for aid, speed in ((1, 15.0), (2, 15.0), (3, 17.0)):
        a = flight.agents[aid]
        assert set(a.get("cmd_airspeed_mps")) == {speed}, aid
        assert set(a.get("late_mps")) == {speed}, aid
        assert set(a.get("package_mps")) == {speed + 0.5}, aid
    with open(log, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["run"]

    def listed(folder: str) -> str:
        names = ["helpers.py", "lab/__init__.py", "lab/base.py", "lab/speeds.py"]
        return ", ".join(
            f"{n} sha256:{hashlib.sha256((tmp_path / folder / n).read_bytes()).hexdigest()}"
            for n in sorted(names, key=lambda n: str(tmp_path / folder / n)))

    assert meta["controller_agent1_modules"] == listed("a")
    assert meta["controller_agent3_modules"] == listed("b")




def _ctl(head: str, speed_expr: str, *init: str) -> str:
    """A controller file: ``head`` (its imports and checks), then a class whose ``__init__``
    runs the ``init`` lines and which flies ``speed_expr`` m/s."""
    body = "\n        ".join(init or ("pass",))
    return f"""{head}from formation.interfaces import Commands, ControllerOutput

class Ctl:
    def __init__(self, context):
        {body}

    def reset(self, initial):
        pass

    def step(self, inp):
        return ControllerOutput(Commands({speed_expr}, 0.0, 100.0), {{}})
"""


PLAIN = _ctl('''
import importlib
plain = importlib.import_module('helpers')   # at the file's top: the folder on the path
import helpers
''', "helpers.SPEED_MPS", "assert plain is helpers, (plain, helpers)")


def _scenario(root: Path, folders: tuple[str, ...]) -> Path:
    text = (SCENARIOS / "sine_pid.yaml").read_text().replace("duration_s: 100", "duration_s: 1")
    for folder in folders:
        text = text.replace("controller: {type: pid}",
                            f"controller: {{type: python, factory: '{folder}/ctl.py:Ctl'}}", 1)
    (root / "s.yaml").write_text(text)
    return root / "s.yaml"


def _run_meta(root: Path, scenario: Path) -> tuple[object, dict[str, str]]:
    from mcap.reader import make_reader

    from formation.plot import read_flight

    log = root / "s.mcap"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(log)], cwd=root)
    assert proc.returncode == 0, proc.stderr
    with open(log, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["run"]
    return read_flight(log), meta


def test_importlib_at_the_top_keeps_a_second_folders_helpers_its_own(tmp_path: Path) -> None:
    # importlib.import_module('helpers') found a.py's folder on the path and left a plain
    # `helpers` in sys.modules: b's `import helpers` took it as the process's, flew a's
    # 15 m/s and logged no module for agent 2
    for folder, speed_mps, code in (("a", 15.0, PLAIN), ("b", 17.0, CONTROLLER)):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "ctl.py").write_text(code)
        (tmp_path / folder / "helpers.py").write_text(f"SPEED_MPS = {speed_mps}\n")
    (tmp_path / "b" / "lab").mkdir()
    (tmp_path / "b" / "lab" / "__init__.py").write_text("")
    (tmp_path / "b" / "lab" / "speeds.py").write_text("def trim():\n    return 0.0\n")
    flight, meta = _run_meta(tmp_path, _scenario(tmp_path, ("a", "b")))
    assert set(flight.agents[1].get("cmd_airspeed_mps")) == {15.0}
    assert set(flight.agents[2].get("cmd_airspeed_mps")) == {17.0}
    digest = hashlib.sha256((tmp_path / "b" / "helpers.py").read_bytes()).hexdigest()
    assert f"helpers.py sha256:{digest}" in meta["controller_agent2_modules"]


RELOAD = _ctl('''
import importlib
import helpers
import lab.filters
helpers.SPEED_MPS = 0.0
assert importlib.reload(helpers) is helpers and helpers.SPEED_MPS == 16.0
assert importlib.reload(lab.filters) is lab.filters
assert importlib.reload(lab) is lab
''', "helpers.SPEED_MPS")


def test_importlib_reload_of_a_module_beside_the_controller(tmp_path: Path) -> None:
    # reload looks the module's name up again; no finder knew the folder's names, so it
    # raised "spec not found for the module 'formation_user_modules_..._helpers'", exit 2
    (tmp_path / "c" / "lab").mkdir(parents=True)
    (tmp_path / "c" / "ctl.py").write_text(RELOAD)
    (tmp_path / "c" / "helpers.py").write_text("SPEED_MPS = 16.0\n")
    (tmp_path / "c" / "lab" / "__init__.py").write_text("")
    (tmp_path / "c" / "lab" / "filters.py").write_text("import helpers\n")
    flight, _ = _run_meta(tmp_path, _scenario(tmp_path, ("c",)))
    assert set(flight.agents[1].get("cmd_airspeed_mps")) == {16.0}


STDLIB_NAMED = _ctl('''
import builtins
import sys
assert "wave" not in sys.modules, "pick a standard module the run has not imported"
import wave                                  # the lab's wave.py beside this file
''', "wave.SPEED_MPS",
              "# a library importing the standard wave, with Python's own import",
              'exec("import wave", {"__builtins__": builtins})',
              'assert sys.modules["wave"] is not wave')


def test_a_module_named_like_the_standard_librarys_is_logged_once_both_are_imported(
        tmp_path: Path) -> None:
    # provenance took the process's `wave` (the standard one, imported by a library after
    # the controller's) for what the controller flew, and logged no wave.py
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "ctl.py").write_text(STDLIB_NAMED)
    (tmp_path / "c" / "wave.py").write_text("SPEED_MPS = 16.0\n")
    flight, meta = _run_meta(tmp_path, _scenario(tmp_path, ("c",)))
    assert set(flight.agents[1].get("cmd_airspeed_mps")) == {16.0}
    digest = hashlib.sha256((tmp_path / "c" / "wave.py").read_bytes()).hexdigest()
    assert meta.get("controller_agent1_modules") == f"wave.py sha256:{digest}"


STAR = _ctl('''
from lab import *                            # __all__ names a submodule __init__ leaves
''', "speeds.SPEED_MPS")


def test_a_star_import_of_a_package_beside_imports_the_submodules_of_its_all(
        tmp_path: Path) -> None:
    # the folder's __import__ skipped `*` in the from-list, where Python imports each
    # submodule __all__ names: AttributeError "...lab has no attribute 'speeds'", exit 2
    (tmp_path / "c" / "lab").mkdir(parents=True)
    (tmp_path / "c" / "ctl.py").write_text(STAR)
    (tmp_path / "c" / "lab" / "__init__.py").write_text("__all__ = ['speeds']\n")
    (tmp_path / "c" / "lab" / "speeds.py").write_text("SPEED_MPS = 16.0\n")
    flight, meta = _run_meta(tmp_path, _scenario(tmp_path, ("c",)))
    assert set(flight.agents[1].get("cmd_airspeed_mps")) == {16.0}
    # and the log names the submodule that flew (it named lab/__init__.py alone)
    assert meta["controller_agent1_modules"] == ", ".join(
        f"{n} sha256:{hashlib.sha256((tmp_path / 'c' / n).read_bytes()).hexdigest()}"
        for n in ("lab/__init__.py", "lab/speeds.py"))


def _load(path: Path):
    """The module of the controller file ``path``, as the simulator loads it, in this process."""
    import sys

    from formation.control.plugin import load_factory

    return sys.modules[load_factory(f"{path.name}:Ctl", path.parent, field="factory").__module__]


PRECEDENCE = _ctl('''
import prec_pkg                              # prec_pkg/__init__.py, not prec_pkg.py
import prec_mod                              # prec_mod.py, not the folder prec_mod/
import prec_ns.deep                          # a folder without __init__.py
''', "prec_pkg.SPEED_MPS + prec_mod.SPEED_MPS + prec_ns.deep.SPEED_MPS")


def test_the_import_and_the_log_resolve_a_name_beside_as_python_does(tmp_path: Path) -> None:
    # Python's order in a folder on the path: a package beats a module of the same name,
    # which beats a namespace folder. The log's list of files and the import resolve a name
    # with one helper (folderimport.locate): a log naming another file than the one that
    # flew would fail here as the import's choice would.
    import importlib.machinery

    from formation.provenance import controller_modules

    c = tmp_path / "c"
    files = {"ctl.py": PRECEDENCE,
             "prec_pkg/__init__.py": "SPEED_MPS = 10.0\n",
             "prec_pkg.py": "raise RuntimeError('the package prec_pkg/ comes first')\n",
             "prec_mod.py": "SPEED_MPS = 5.0\n",
             "prec_mod/deep.py": "raise RuntimeError('the module prec_mod.py comes first')\n",
             "prec_ns/deep.py": "SPEED_MPS = 1.0\n"}
    for name, text in files.items():
        (c / name).parent.mkdir(parents=True, exist_ok=True)
        (c / name).write_text(text)
    module = _load(c / "ctl.py")
    assert (module.prec_pkg.SPEED_MPS, module.prec_mod.SPEED_MPS,
            module.prec_ns.deep.SPEED_MPS) == (10.0, 5.0, 1.0)
    flew = ["prec_mod.py", "prec_ns/deep.py", "prec_pkg/__init__.py"]
    assert [p.relative_to(c).as_posix() for p in controller_modules(c / "ctl.py")] == flew
    # and Python's own finder, for the folder on the path, picks the same files
    found = [importlib.machinery.PathFinder.find_spec(n, [str(c)]) for n in ("prec_pkg",
                                                                             "prec_mod")]
    assert [Path(s.origin).relative_to(c).as_posix() for s in found] == \
        ["prec_pkg/__init__.py", "prec_mod.py"]
    assert importlib.machinery.PathFinder.find_spec("prec_ns", [str(c)]).origin is None



BUILTIN_NAMED = _ctl('''
import time                                  # Python's built-in time, not the lab's time.py
LAB_TIME = hasattr(time, "SPEED_MPS")
''', "16.0")


def test_a_file_named_like_a_builtin_module_is_not_logged(tmp_path: Path) -> None:
    # the process has `time` (built in, no __file__): the import gives Python's, which the
    # log took for a module of no file, not from elsewhere, and listed the lab's time.py
    from formation.provenance import controller_modules

    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "ctl.py").write_text(BUILTIN_NAMED)
    (tmp_path / "c" / "time.py").write_text("SPEED_MPS = 16.0\n")
    assert _load(tmp_path / "c" / "ctl.py").LAB_TIME is False
    assert controller_modules(tmp_path / "c" / "ctl.py") == []


ON_THE_PATH = _ctl('''
import importlib
import os
import sys
FOLDER = os.path.dirname(os.path.abspath(__file__))
by_importlib = importlib.import_module('helpers')
import helpers
ON_PATH = FOLDER in sys.path
''', "helpers.SPEED_MPS", "assert by_importlib is helpers, (by_importlib, helpers)")


def test_a_module_beside_imports_at_the_files_top_from_any_working_folder(
        tmp_path: Path, monkeypatch) -> None:
    # importlib.import_module and `import` of a helpers.py beside the controller need no
    # folder on the path (folderimport answers both), and the folder does not stay on it
    import sys

    assert "helpers" not in sys.modules, "a plain helpers would be Python's, not the folder's"
    (tmp_path / "c").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "c" / "ctl.py").write_text(ON_THE_PATH)
    (tmp_path / "c" / "helpers.py").write_text("SPEED_MPS = 16.0\n")
    monkeypatch.chdir(tmp_path / "elsewhere")
    module = _load(Path("../c/ctl.py"))
    assert module.helpers.SPEED_MPS == 16.0
    assert module.helpers.__file__ == str((tmp_path / "c" / "helpers.py").resolve())
    assert "helpers" not in sys.modules
    assert module.FOLDER not in sys.path


SOURCELESS = _ctl('''
import compiled_helpers                      # compiled_helpers.pyc, no .py beside it
''', "compiled_helpers.SPEED_MPS")


def test_a_module_beside_without_a_py_file_imports_at_the_files_top(tmp_path: Path,
                                                                      monkeypatch) -> None:
    # a module beside the controller that is not a .py file (a sourceless .pyc, as an
    # extension module built in place, which cannot be imported under a second name) is
    # Python's to find: the folder on the path while the file runs finds it
    import py_compile
    import sys

    c = tmp_path / "c"
    c.mkdir()
    (tmp_path / "elsewhere").mkdir()
    (c / "ctl.py").write_text(SOURCELESS)
    (tmp_path / "compiled_helpers.py").write_text("SPEED_MPS = 16.0\n")
    py_compile.compile(str(tmp_path / "compiled_helpers.py"),
                       cfile=str(c / "compiled_helpers.pyc"), doraise=True)
    monkeypatch.chdir(tmp_path / "elsewhere")
    try:
        assert _load(c / "ctl.py").compiled_helpers.SPEED_MPS == 16.0
    finally:
        sys.modules.pop("compiled_helpers", None)
    assert str(c.resolve()) not in sys.path
