"""The log written by a child process: the same bytes as in-process, failures reported,
and a simulation killed outright still leaves a complete, readable log."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from conftest import REPO, SCENARIOS
from mcap_check import check_with_node, check_with_python_reader
from formation.commands.run import apply_overrides
from formation.interfaces import GeodeticOrigin
from formation.logproc import LogWriterError, ProcessFlightLog
from formation.orchestrator import Simulation
from formation.scenario import load_scenario


@pytest.mark.parametrize("name", ["sine_hybrid.yaml", "fault_radio_loss.yaml"])
def test_process_writer_gives_the_inline_bytes(name, tmp_path: Path) -> None:
    loaded = apply_overrides(load_scenario(SCENARIOS / name), seed=None, duration_s=12.0)
    paths = {}
    for writer in ("process", "inline"):
        paths[writer] = tmp_path / f"{writer}.mcap"
        result = Simulation(loaded, log_path=paths[writer], log_writer=writer).run()
        assert result.status.value == "completed"
    a, b = paths["process"].read_bytes(), paths["inline"].read_bytes()
    assert len(a) > 50_000
    assert a == b
    check_with_python_reader(paths["process"])


def test_unknown_writer_is_refused() -> None:
    loaded = load_scenario(SCENARIOS / "sine_pid.yaml")
    with pytest.raises(ValueError, match="log_writer"):
        Simulation(loaded, log_path=None, log_writer="thread")


def test_child_failure_is_reported_at_close(tmp_path: Path) -> None:
    # An option FlightLog does not take makes the child fail as it opens the file.
    log = ProcessFlightLog(tmp_path / "x.mcap", start_time_ns=0, agent_ids=[1],
                           origin=GeodeticOrigin(0.0, 0.0, 0.0), metadata={},
                           no_such_option=1)
    log.log_event(0.0, "info", "start", "hello")
    with pytest.raises(LogWriterError) as info:
        log.close(status="completed", summary={})
    text = str(info.value)
    assert "log writer failed" in text and "no_such_option" in text
    assert "\n" not in text
    assert isinstance(info.value, OSError)


def test_existing_file_is_not_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "keep.mcap"
    path.write_bytes(b"precious")
    from formation.errors import ConfigError

    with pytest.raises(ConfigError, match="exists"):
        ProcessFlightLog(path, start_time_ns=0, agent_ids=[1],
                         origin=GeodeticOrigin(0.0, 0.0, 0.0), metadata={})
    assert path.read_bytes() == b"precious"


def _run_until_logged(out: Path, duration_s: float, **popen) -> tuple[subprocess.Popen, Path]:
    """``formation run`` sine_pid into ``out`` as a subprocess, returned once its partial
    log holds 200 kB (a few flushed simulated seconds), with that partial path."""
    partial = out.with_name(out.name + ".partial")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen([sys.executable, "-m", "formation", "run",
                             str(SCENARIOS / "sine_pid.yaml"), "--out", str(out),
                             "--no-progress", "--duration", str(duration_s)],
                            cwd=out.parent, env=env, **popen)
    t0 = time.monotonic()
    while not (partial.exists() and partial.stat().st_size > 200_000):
        assert proc.poll() is None and time.monotonic() - t0 < 120, "the run never wrote its log"
        time.sleep(0.05)
    return proc, partial


def test_simulation_killed_leaves_a_complete_log(tmp_path: Path) -> None:
    """SIGKILL of the simulation: its writer finishes the file from what it was sent, with
    the summary status "incomplete" (no repair needed)."""
    out = tmp_path / "kill.mcap"
    proc, partial = _run_until_logged(out, 600, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    summary = None
    t0 = time.monotonic()
    while summary is None and time.monotonic() - t0 < 60:
        try:
            with open(partial, "rb") as f:
                s = make_reader(f).get_summary()
            if s is not None:
                summary = s
        except Exception:  # still being finished by the writer
            pass
        time.sleep(0.2)
    assert summary is not None, "the writer did not finish the file"
    assert summary.statistics.message_count > 1000
    with open(partial, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["summary"]["status"] == "incomplete"
    assert "without closing" in meta["summary"]["reason"]
    check_with_python_reader(partial)
    check_with_node(partial)


def test_writer_killed_mid_flight_keeps_the_summary_and_names_the_repair(tmp_path: Path) -> None:
    """The writer child killed while the simulation flies on (OOM killer, a stray pkill):
    the flight ends unlogged, exit 1. The summary was lost and the one line said only
    "Broken pipe"; now the summary is written and the line names the partial log and the
    command that recovers it, and that log does recover."""
    import json

    out = tmp_path / "w.mcap"
    proc, partial = _run_until_logged(out, 90, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    assert len(children) == 1, children  # the log writer
    os.kill(int(children[0]), signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 1, (stdout, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    assert "log writer failed" in lines[0] and f"formation repair {partial}" in lines[0], lines
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["status"] == "completed" and summary["sim_time_s"] == pytest.approx(90.0)
    assert summary["log"] is None and "log writer failed" in summary["log_error"]
    assert not out.exists()
    from formation.repair import repair

    fixed = tmp_path / "fixed.mcap"
    repair(partial, fixed)
    assert check_with_python_reader(fixed).message_count > 1000


def test_stuck_writer_never_hangs_the_flight(tmp_path: Path) -> None:
    """A writer that stops taking data (here: stopped with SIGSTOP) is killed once the pipe
    is full for ``stall_timeout_s``; logging goes on as a no-op and close reports it."""
    from formation.interfaces import ReferenceState

    log = ProcessFlightLog(tmp_path / "stuck.mcap", start_time_ns=0, agent_ids=[1],
                           origin=GeodeticOrigin(0.0, 0.0, 0.0), metadata={},
                           stall_timeout_s=0.5, close_timeout_s=5.0)
    os.kill(log._proc.pid, signal.SIGSTOP)
    try:
        ref = ReferenceState(0.0, (0.0, 0.0, -100.0), 0.0, 17.0, 0.0, 100.0)
        t0 = time.monotonic()
        # ~80 bytes a record, a batch per simulated second: 2.4 MB, past the 1 MB pipe
        for k in range(30_000):
            log.log_reference(k * 0.02, ref)
        assert time.monotonic() - t0 < 10.0, "a stuck writer stalled the tick loop"
    finally:
        os.kill(log._proc.pid, signal.SIGCONT)  # (already killed: harmless)
    with pytest.raises(LogWriterError, match="took no data"):
        log.close(status="completed", summary={})


def test_single_calls_give_the_inline_bytes(tmp_path: Path) -> None:
    """Every FlightLog call made one by one (as tools other than the orchestrator do) gives
    the inline writer's bytes through the writer process too."""
    import math

    from formation.log import FlightLog
    from test_log import AGENTS, ORIGIN, START_NS, track

    paths = {"inline": tmp_path / "inline.mcap", "process": tmp_path / "process.mcap"}
    common = dict(start_time_ns=START_NS, agent_ids=AGENTS, origin=ORIGIN,
                  metadata={"scenario": "single-calls"}, flush_interval_sim_s=1.0)
    logs = {"inline": FlightLog(paths["inline"], flush_interval_s=None, **common),
            "process": ProcessFlightLog(paths["process"], **common)}
    for log in logs.values():
        log.log_event(0.0, "info", "flight.start", "single calls")
        for t, ref, states, targets, estimates, commands, values in track(
                6.0, turn_after_s=2.0, turn_rate_rps=0.15):
            log.log_reference(t, ref)
            for a in AGENTS:
                log.log_agent(t, a, states[a], estimates[a], commands[a], targets[a], values[a])
            log.log_scene(t, states, targets, ref)
            d = math.dist(states[1].position_ned_m, states[2].position_ned_m)
            log.log_global(t, {"global_state": float(t > 3.0), "min_separation_m": d})
        log.close(status="completed", summary={"duration_s": 6.0})
    a, b = paths["inline"].read_bytes(), paths["process"].read_bytes()
    assert len(a) > 20_000
    assert a == b
