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
