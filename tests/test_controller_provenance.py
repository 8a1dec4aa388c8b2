"""A lab's controller in several files: every file beside it that it imports travels with the
log and is hashed in its metadata, found from the files' import statements (so a sweep
worker's earlier runs do not change a run's log); files it does not import stay out."""

from __future__ import annotations

import hashlib
from pathlib import Path

from conftest import SCENARIOS, run_cli
from formation.provenance import controller_modules

CONTROLLER = '''
import json                                   # the standard library's, whatever is beside it
import lab_gains
import late_mod
from tools.filters import lowpass
from formation.interfaces import Commands, ControllerOutput

class Ctl:
    def __init__(self, context):
        self.speed_mps = lowpass(lab_gains.SPEED_MPS)

    def reset(self, initial):
        pass

    def step(self, inp):
        return ControllerOutput(Commands(self.speed_mps + late_mod.TRIM_MPS, 0.0, 100.0), {})
'''
FILES = {
    "lab_gains.py": "SPEED_MPS = 16.5\n",
    "tools/__init__.py": "",
    # imported when the function first runs (at the factory's call, after the file's import)
    "tools/filters.py": "def lowpass(x):\n    from .util import identity\n    return identity(x)\n",
    "tools/util.py": "def identity(x):\n    return x\n",
    "late_mod.py": "TRIM_MPS = 0.25\n",
    "unused.py": "raise RuntimeError('never imported')\n",
    "json.py": "raise RuntimeError('shadowed: never imported')\n",
}
IMPORTED = ["late_mod.py", "lab_gains.py", "tools/__init__.py", "tools/filters.py",
            "tools/util.py"]


def _lab(root: Path) -> Path:
    lab = root / "lab"
    (lab / "tools").mkdir(parents=True)
    (lab / "ctl.py").write_text(CONTROLLER)
    for name, text in FILES.items():
        (lab / name).write_text(text)
    text = (SCENARIOS / "sine_pid.yaml").read_text().replace("duration_s: 100", "duration_s: 1")
    text = text.replace("controller: {type: pid}",
                        "controller: {type: python, factory: 'ctl.py:Ctl'}")
    (lab / "lab.yaml").write_text(text)
    return lab


def _attachments_and_meta(log: Path) -> tuple[dict[str, bytes], dict[str, str]]:
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        reader = make_reader(f)
        attached = {a.name: a.data for a in reader.iter_attachments()}
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return attached, meta["run"]


def test_every_file_the_controller_imports_travels_with_the_log(tmp_path: Path) -> None:
    lab = _lab(tmp_path)
    logs = []
    (tmp_path / "elsewhere").mkdir()
    # the same bytes whatever folder the run starts in (not the lab's: `python -m` puts the
    # working folder first on the path, and its json.py would shadow the standard library's)
    for cwd in (tmp_path, tmp_path / "elsewhere"):
        log = tmp_path / f"run-{len(logs)}.mcap"
        proc = run_cli(["run", str(lab / "lab.yaml"), "--no-progress", "--out", str(log)],
                       cwd=cwd)
        assert proc.returncode == 0, proc.stderr
        logs.append(_attachments_and_meta(log))
    (attached, meta), again = logs
    assert again == (attached, meta)
    controllers = sorted(n for n in attached if n.startswith("controllers/"))
    assert controllers == sorted(["controllers/ctl.py", *(f"controllers/{n}" for n in IMPORTED)])
    for name in IMPORTED:
        assert attached[f"controllers/{name}"] == (lab / name).read_bytes(), name
    assert meta["controller_agent1_modules"] == ", ".join(
        f"{n} sha256:{hashlib.sha256((lab / n).read_bytes()).hexdigest()}"
        for n in sorted(IMPORTED, key=lambda n: str(lab / n)))
    # one entry per agent, the files attached once
    assert meta["controller_agent3_modules"] == meta["controller_agent1_modules"]


def test_a_controller_that_imports_nothing_beside_it_lists_nothing(tmp_path: Path) -> None:
    assert controller_modules(SCENARIOS / "controllers" / "pursuit.py") == []
    lab = _lab(tmp_path)
    (lab / "lone.py").write_text("import math\nimport numpy\nfrom formation import interfaces\n")
    assert controller_modules(lab / "lone.py") == []
    # the files it imports, for the one that imports them
    assert [p.relative_to(lab).as_posix() for p in controller_modules(lab / "ctl.py")] == \
        sorted(IMPORTED, key=lambda n: str(lab / n))
