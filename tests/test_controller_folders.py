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
