"""A python controller's close() when the run's log cannot be opened (its live server's port
taken after ``run``'s check, in the seconds the aircraft trim): the flight never starts, and
the controllers built for it are closed once each, as for any other bad input after the
build. They were not: the log was opened outside the block that closes them."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from formation.errors import ConfigError
from formation.orchestrator import Simulation
from formation.scenario import load_scenario
from test_user_controller_close import _closed, _lab


def test_controllers_are_closed_when_the_log_cannot_be_opened(tmp_path: Path) -> None:
    loaded = load_scenario(_lab(tmp_path, duration_s=1.0))
    out = tmp_path / "x.mcap.partial"
    sim = Simulation(loaded, log_path=out, log_writer="inline", live=("127.0.0.1", 0))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        sim.live = taken.getsockname()   # the port a lab's other program took meanwhile
        with pytest.raises(ConfigError, match="cannot serve Foxglove on 127.0.0.1"):
            sim.run()
    closed = _closed(tmp_path)
    assert sorted(a for _, a in closed) == [1, 2, 3] and set(closed.values()) == {1}, closed
    assert not out.exists()


def test_controllers_are_closed_when_the_summary_cannot_be_written(tmp_path: Path) -> None:
    """An unwritable --summary is found after the build (the output folders are made only
    once the scenario is known good): it is bad input, and the controllers built are closed."""
    from conftest import run_cli

    scenario = _lab(tmp_path, duration_s=1.0)
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(tmp_path / "x.mcap"),
                    "--summary", "/proc/no-such-folder/x.json"])
    assert proc.returncode == 2, proc.stderr
    assert "--summary: cannot write" in proc.stderr and "Traceback" not in proc.stderr
    closed = _closed(tmp_path)
    assert sorted(a for _, a in closed) == [1, 2, 3] and set(closed.values()) == {1}, closed
