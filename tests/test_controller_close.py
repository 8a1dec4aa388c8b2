"""A python controller's close() on the paths that end before (or without) a flight: bad input
found while building a later agent, a run never flown (``formation validate``), ``formation
fly`` refusing its input after building the controllers, and a split-mode outer loop that
cannot be set up. Each controller built is closed exactly once. Real JSBSim and airframe
files; the controller files written into tmp_path (close() appends "PID AGENT" to closed.txt)."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from conftest import run_cli
from formation.orchestrator import Simulation
from formation.scenario import load_scenario
from test_user_controller_close import _closed, _lab


def _last_agent(scenario: Path, old: str, new: str) -> Path:
    """``scenario`` with the last agent's ``old`` (its controller's options, its initial
    state) replaced by ``new``."""
    text = scenario.read_text()
    head, sep, tail = text.rpartition(old)
    assert sep, old
    scenario.write_text(head + new + tail)
    return scenario


def _once_each(tmp_path: Path, agents: list[int]) -> None:
    closed = _closed(tmp_path)
    assert sorted(a for _, a in closed) == agents and set(closed.values()) <= {1}, closed


def test_validate_closes_each_controller_it_built_once(tmp_path: Path) -> None:
    """validate builds the run without flying it: what the factories opened is released."""
    proc = run_cli(["validate", str(_lab(tmp_path))])
    assert proc.returncode == 0, proc.stderr
    _once_each(tmp_path, [1, 2, 3])


@pytest.mark.parametrize("command", ["validate", "run"])
def test_a_later_agents_controller_that_cannot_be_built_closes_the_earlier_ones(
        tmp_path: Path, command: str) -> None:
    scenario = _last_agent(_lab(tmp_path), "options: {}", "options: {bogus: 1}")
    args = [command, str(scenario)] + (["--no-progress", "--no-log"] if command == "run" else [])
    proc = run_cli(args)
    assert proc.returncode == 2, proc.stderr
    assert "agents[2].controller.options" in proc.stderr and "Traceback" not in proc.stderr
    _once_each(tmp_path, [1, 2])


def test_a_later_agent_that_cannot_start_closes_every_controller_built(tmp_path: Path) -> None:
    """Agent 3's controller is built before its aircraft is trimmed, which fails: all three."""
    scenario = _last_agent(_lab(tmp_path), "airspeed_mps: 17.0}", "airspeed_mps: 2.0}")
    proc = run_cli(["run", str(scenario), "--no-progress", "--no-log"])
    assert proc.returncode == 2, proc.stderr
    assert "agent 3 cannot start here" in proc.stderr, proc.stderr
    _once_each(tmp_path, [1, 2, 3])


def test_fly_closes_the_earlier_controllers_when_a_later_one_cannot_be_built(
        tmp_path: Path) -> None:
    """fly built agents 1 and 2's controllers, then refused agent 3's options: the two were
    never closed (fly's close came only around the flight), a lab's serial port held."""
    from mavlink_support import LOOPBACK, free_udp_port

    scenario = _last_agent(_lab(tmp_path), "options: {}", "options: {bogus: 1}")
    proc = run_cli(["fly", str(scenario), "--mavlink", f"udpout:{LOOPBACK}:{free_udp_port()}"])
    assert proc.returncode == 2, proc.stderr
    assert "agents[2].controller.options" in proc.stderr and "Traceback" not in proc.stderr
    _once_each(tmp_path, [1, 2])


def test_fly_closes_its_controllers_when_its_mavlink_port_is_taken(tmp_path: Path) -> None:
    """The endpoints are opened after the controllers are built; a port in use is bad input
    that left every controller unclosed."""
    from mavlink_support import LOOPBACK

    scenario = _lab(tmp_path)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind((LOOPBACK, 0))
        port = taken.getsockname()[1]
        proc = run_cli(["fly", str(scenario), "--mavlink", f"udpin:{LOOPBACK}:{port}"])
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    _once_each(tmp_path, [1, 2, 3])


class _NoOuterLoop(RuntimeError):
    pass


def test_a_split_mode_factory_that_raises_closes_the_scenarios_controller_it_was_given(
        tmp_path: Path) -> None:
    """Split mode replaces each agent's controller with another process's outer loop; when
    that could not be set up for agent 2 (a Ctrl-C while waiting for its vehicle), agent 2's
    own controller, built to check it and handed to the factory, was closed by no one: it was
    neither one of the simulation's agents yet nor closed by the build."""
    loaded = load_scenario(_lab(tmp_path, duration_s=1.0))

    def factory(agent_id: int, controller):
        if agent_id == 2:
            raise _NoOuterLoop("vehicle 2 not heard")
        return controller

    with pytest.raises(_NoOuterLoop):
        Simulation(loaded, log_path=None, controller_factory=factory)
    _once_each(tmp_path, [1, 2])


# Agent 2's first output is no ControllerOutput: bad input found at the first tick.
BAD_FIRST = '''
import os
from formation.interfaces import Commands, ControllerOutput


class BadFirst:
    def __init__(self, context):
        self.agent_id, self.folder = context.agent_id, context.scenario_dir

    def reset(self, initial):
        pass

    def step(self, inp):
        return None if self.agent_id == 2 else ControllerOutput(Commands(17.0, 0.0, 100.0), {})

    def close(self):
        with open(self.folder / "closed.txt", "a") as f:
            f.write(f"{os.getpid()} {self.agent_id}\\n")
'''


def test_a_first_output_that_breaks_the_protocol_closes_every_controller_once(
        tmp_path: Path) -> None:
    """The run has started (its log open) when the first tick finds the bad output: it ends as
    bad input, nothing kept, and each controller is still closed once."""
    from test_user_controller import _scenario

    (tmp_path / "bad_first.py").write_text(BAD_FIRST)
    scenario = _scenario(tmp_path, "bad_first.py:BadFirst", duration_s=1.0)
    out = tmp_path / "x.mcap"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out)])
    assert proc.returncode == 2, proc.stderr
    assert "agent 2's controller returned a NoneType" in proc.stderr, proc.stderr
    assert not out.exists() and not (tmp_path / "x.mcap.partial").exists()
    _once_each(tmp_path, [1, 2, 3])


def test_a_run_that_ends_before_its_flight_starts_closes_every_controller_once(
        tmp_path: Path) -> None:
    """Between the build and the flight, ``formation run`` finds a summary path it cannot
    write: bad input, nothing flown, and the three controllers built were closed (they were
    not; a Ctrl-C there the same)."""
    scenario = _lab(tmp_path)
    out = tmp_path / "x.mcap"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out),
                    "--summary", "/proc/no-such-folder/x.json"])
    assert proc.returncode == 2, proc.stderr
    assert "--summary: cannot write" in proc.stderr, proc.stderr
    assert not out.exists() and not (tmp_path / "x.mcap.partial").exists()
    _once_each(tmp_path, [1, 2, 3])


def test_a_run_whose_messages_nobody_reads_still_flies(tmp_path: Path) -> None:
    """``formation run ... 2>&1 | head -1``: the reader leaves after the first of the
    late-event warnings printed before the flight. The next line raised BrokenPipeError and
    the run exited 0 without flying, no log written; the log is the run's output, its
    messages only tell of it, so it flies and exits with its flight's status."""
    from test_user_controller_close import _popen

    scenario = _lab(tmp_path)
    with open(scenario, "a") as f:  # faults after the run's end: two warning lines
        f.write("faults:\n  - {type: radio_silent, agent: 1, start_s: 50.0, end_s: 60.0}\n"
                "  - {type: radio_silent, agent: 2, start_s: 50.0, end_s: 60.0}\n")
    out = tmp_path / "x.mcap"
    proc = _popen(["run", str(scenario), "--no-progress", "--out", str(out)])
    proc.stdout.close()
    proc.stderr.close()  # before the child writes its first line to either
    assert proc.wait(timeout=120) == 0
    assert out.exists() and not (tmp_path / "x.mcap.partial").exists()
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["status"] == "completed" and summary["log"] == str(out), summary
    _once_each(tmp_path, [1, 2, 3])
