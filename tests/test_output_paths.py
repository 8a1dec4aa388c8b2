"""What every command refuses to write over, before it starts work: a device or a pipe (as
root, ``run --out /dev/null`` replaced the system's /dev/null with a regular file), a folder
given as ``""`` or ``.`` (a ValueError traceback), and its own inputs (``run --out
aircraft/ranger_ex/gains.yaml`` turned the airframe's gains into an MCAP log). A pipe stands
for the device here: making one needs no privilege, and a command that writes a file over it
replaces it just the same."""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path

import pytest

from conftest import DPOMDP_DIR, REPO, SCENARIOS, run_cli

SCENARIO = str(SCENARIOS / "sine_pid.yaml")
TIGER = DPOMDP_DIR / "dectiger.dpomdp"


def _one_line_exit_2(proc, *needles: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("log") / "one.mcap"
    proc = run_cli(["run", SCENARIO, "--duration", "1", "--no-progress", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    return out


def _commands(log: Path, fifo: Path) -> dict[str, list[str]]:
    return {
        "run --out": ["run", SCENARIO, "--duration", "1", "--no-progress", "--out", str(fifo)],
        "run --summary": ["run", SCENARIO, "--duration", "1", "--no-progress",
                          "--out", str(fifo.parent / "x.mcap"), "--summary", str(fifo)],
        "solve --out": ["solve", "hybrid", "--horizon", "1", "--solver", "dp-jesp",
                        "--out", str(fifo)],
        "repair --out": ["repair", str(log), "--out", str(fifo), "--force"],
        "tune --png": ["tune", "ranger_ex", "--no-outer", "--no-progress", "--png", str(fifo)],
    }


@pytest.mark.parametrize("command", ["run --out", "run --summary", "solve --out",
                                     "repair --out", "tune --png"])
def test_an_output_onto_a_pipe_or_a_device_is_refused(command, log, tmp_path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    proc = run_cli(_commands(log, fifo)[command], cwd=tmp_path, timeout=600)
    _one_line_exit_2(proc, str(fifo), "is not a regular file")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)   # still the pipe, not a file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]   # nothing written


@pytest.mark.parametrize("args", [["run", SCENARIO, "--out", ""], ["run", SCENARIO, "--out", "."],
                                  ["run", SCENARIO, "--out", "/"], ["repair", ""],
                                  ["repair", "."]])
def test_a_folder_as_empty_or_dot_is_one_line_not_a_traceback(args, tmp_path) -> None:
    proc = run_cli(args, cwd=tmp_path)
    _one_line_exit_2(proc, "is a directory")
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def aircraft(tmp_path) -> Path:
    """A copy of the shipped airframes, so a failing test overwrites nothing of the repo."""
    tree = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft", tree)
    return tree


@pytest.mark.parametrize("command", ["run --out", "run --summary", "tune --png"])
def test_a_file_of_the_airframe_flown_is_not_overwritten(command, aircraft, tmp_path) -> None:
    gains, model = aircraft / "ranger_ex" / "gains.yaml", aircraft / "ranger_ex" / "ranger_ex.xml"
    before = {p: p.read_bytes() for p in (gains, model)}
    args = {"run --out": ["run", SCENARIO, "--duration", "1", "--no-progress",
                          "--out", str(gains)],
            "run --summary": ["run", SCENARIO, "--duration", "1", "--no-progress",
                              "--out", str(tmp_path / "x.mcap"), "--summary", str(model)],
            "tune --png": ["tune", "ranger_ex", "--no-outer", "--no-progress",
                           "--png", str(gains)]}[command]
    proc = run_cli(args, cwd=tmp_path, env={"FORMATION_AIRCRAFT_PATH": str(aircraft)})
    _one_line_exit_2(proc, "a file of the ranger_ex airframe: refusing to overwrite it")
    assert {p: p.read_bytes() for p in before} == before
    assert not (tmp_path / "x.mcap").exists()


def test_the_model_solved_is_not_overwritten_by_its_policy(tmp_path) -> None:
    model = tmp_path / "m.dpomdp"
    shutil.copyfile(TIGER, model)
    text = model.read_bytes()
    proc = run_cli(["solve", str(model), "--horizon", "1", "--solver", "brute-force",
                    "--out", str(model)], cwd=tmp_path)
    _one_line_exit_2(proc, "is the model solved: refusing to overwrite it")
    assert model.read_bytes() == text


@pytest.mark.parametrize("command", ["repair", "plot"])
def test_a_log_this_user_may_not_read_is_one_line(command, log, tmp_path) -> None:
    """A PermissionError traceback. Root reads any file: its capabilities are dropped."""
    locked = tmp_path / "locked.mcap"
    shutil.copyfile(log, locked)
    locked.chmod(0)
    prefix = []
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("root, and no setpriv to drop the capability that reads any file")
        prefix = ["setpriv", "--bounding-set=-all", "--inh-caps=-all"]
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    args = [str(locked)] + (["--out", str(tmp_path / "r.mcap")] if command == "repair" else [])
    proc = subprocess.run([*prefix, sys.executable, "-m", "formation", command, *args],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    _one_line_exit_2(proc, str(locked), "cannot read: Permission denied")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["locked.mcap"]


@pytest.mark.parametrize("command", ["repair", "plot"])
def test_a_pipe_given_as_the_log_is_named_as_such(command, tmp_path) -> None:
    """It was reported as "no such file"."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    proc = run_cli([command, str(fifo)], cwd=tmp_path)
    _one_line_exit_2(proc, str(fifo), "is not a regular file")


@pytest.mark.parametrize("command", ["validate", "run", "sweep"])
def test_an_empty_scenario_path_is_named(command, tmp_path) -> None:
    """``validate ""`` said "is a directory, not a file", naming nothing."""
    proc = run_cli([command, ""] + (["--seeds", "1"] if command == "sweep" else []),
                   cwd=tmp_path)
    _one_line_exit_2(proc, "'': an empty path, not a file")
    assert list(tmp_path.iterdir()) == []


def test_no_log_with_a_log_path_is_refused_not_ignored(tmp_path) -> None:
    """``run --no-log --out x.mcap`` flew and wrote no log, the --out dropped without a
    word (as --live with --no-log is refused)."""
    proc = run_cli(["run", SCENARIO, "--duration", "1", "--no-log", "--out", "x.mcap"],
                   cwd=tmp_path)
    _one_line_exit_2(proc, "x.mcap: --out: names a log, and --no-log writes none")
    assert list(tmp_path.iterdir()) == []
