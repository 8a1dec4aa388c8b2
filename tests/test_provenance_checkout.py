"""A python controller at the root of a formation checkout (the scenario folder is the
repository's): the formation package beside it is the project's, named by the log's
formation_version, not the lab's code to attach; the lab's own files beside it still are."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from conftest import REPO

CONTROLLER = '''
import lab_gains
from formation.interfaces import Commands, ControllerOutput
import formation.frames
'''


def test_a_controller_at_a_checkouts_root_attaches_no_formation_module(tmp_path: Path) -> None:
    checkout = tmp_path / "checkout"
    shutil.copytree(REPO / "formation", checkout / "formation",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (checkout / "ctl.py").write_text(CONTROLLER)
    (checkout / "lab_gains.py").write_text("SPEED_MPS = 16.5\n")
    # the checkout's formation is the one imported, as when a lab runs from its root
    code = ("import json, sys; import formation, formation.interfaces, formation.frames; "
            "from pathlib import Path; from formation.provenance import controller_modules; "
            "print(json.dumps([str(p) for p in controller_modules(Path('ctl.py'))]))")
    env = dict(os.environ, PYTHONPATH=str(checkout))
    proc = subprocess.run([sys.executable, "-c", code], cwd=checkout, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    found = [Path(p).relative_to(checkout.resolve()).as_posix()
             for p in json.loads(proc.stdout)]
    assert found == ["lab_gains.py"], found


def test_files_beside_it_that_link_elsewhere_are_the_labs_and_travel(tmp_path: Path) -> None:
    """A helpers.py, or a package folder, beside the controller that is a symlink to a shared
    copy is what Python imports by that name: it is hashed and attached like a plain file
    (they were left out, as files outside the controller's folder, once resolved)."""
    from formation.provenance import controller_modules

    shared, lab = tmp_path / "shared", tmp_path / "lab"
    (shared / "pkg").mkdir(parents=True)
    (shared / "helpers.py").write_text("GAIN = 1.0\n")
    (shared / "pkg" / "__init__.py").write_text("")
    (shared / "pkg" / "filters.py").write_text("from . import consts\n")
    (shared / "pkg" / "consts.py").write_text("K = 2\n")
    lab.mkdir()
    (lab / "helpers.py").symlink_to(shared / "helpers.py")
    (lab / "pkg").symlink_to(shared / "pkg", target_is_directory=True)
    (lab / "ctl.py").write_text("import helpers\nfrom pkg.filters import lowpass\n")
    found = [p.relative_to(lab.resolve()).as_posix() for p in controller_modules(lab / "ctl.py")]
    assert found == ["helpers.py", "pkg/__init__.py", "pkg/consts.py", "pkg/filters.py"], found


def test_a_module_imported_first_through_a_link_to_the_folder_is_still_beside_it(
        tmp_path: Path, monkeypatch) -> None:
    """The process imported helpers through a symlink to the controller's folder (a shell in
    that link, its folder on sys.path): it is the file beside the controller all the same."""
    import importlib

    from formation.provenance import controller_modules

    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "lab_link_helpers.py").write_text("GAIN = 1.0\n")
    (lab / "ctl.py").write_text("import lab_link_helpers\n")
    (tmp_path / "link").symlink_to(lab, target_is_directory=True)
    monkeypatch.syspath_prepend(str(tmp_path / "link"))
    monkeypatch.delitem(sys.modules, "lab_link_helpers", raising=False)
    importlib.import_module("lab_link_helpers")
    try:
        found = [p.name for p in controller_modules(lab / "ctl.py")]
    finally:
        del sys.modules["lab_link_helpers"]
    assert found == ["lab_link_helpers.py"], found
