"""A python controller's optional ``close()``: called once per agent when the flight ends,
whatever the ending, in ``run``, ``sweep`` and ``fly``; one that raises is a warning in the
log, not a failed flight; and threads a controller leaves running do not keep the command
from ending. Real JSBSim flights, the controller files written into tmp_path."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

import mcap_check
from conftest import REPO, run_cli
from test_user_controller import _line_of, _scenario

# Each close() appends "PID AGENT" to closed.txt (one line per call, so a second call shows);
# the options make it fail its step, raise in close(), block in close(), or start a thread.
LAB = '''
import os
import threading
import time
from formation.interfaces import Commands, ControllerOutput


class Lab:
    def __init__(self, context, *, fail_at_s=None, close_raises=None, block_close=False,
                 thread=None):
        self.agent_id = context.agent_id
        self.folder = context.scenario_dir
        self.fail_at_s = fail_at_s
        self.close_raises = close_raises
        self.block_close = block_close
        self.stop = threading.Event()
        self.thread = None
        if thread is not None:  # "left": close() does not stop it; "stopped": it does
            self.thread = threading.Thread(target=self._loop, name=f"lab-{self.agent_id}")
            self.thread.start()
        self.stops_thread = thread == "stopped"

    def _loop(self):
        while not self.stop.wait(0.05):
            pass

    def reset(self, initial):
        pass

    def step(self, inp):
        if inp.time_s >= 0.5 and self.agent_id == 1:
            (self.folder / "flying.txt").touch()
        if self.fail_at_s is not None and inp.time_s >= self.fail_at_s and self.agent_id == 2:
            1 / 0
        return ControllerOutput(Commands(17.0, 0.0, 100.0), {})

    def close(self):
        with open(self.folder / "closed.txt", "a") as f:
            f.write(f"{os.getpid()} {self.agent_id}\\n")
        if self.stops_thread:
            self.stop.set()
        if self.block_close and self.agent_id == 1:
            (self.folder / "closing.txt").touch()
            threading.Event().wait()
        if self.close_raises == self.agent_id:
            raise ValueError("port busy")
'''


def _lab(tmp_path: Path, options: str = "{}", duration_s: float = 2.0) -> Path:
    (tmp_path / "lab.py").write_text(LAB)
    return _scenario(tmp_path, "lab.py:Lab", options, duration_s=duration_s)


def _closed(tmp_path: Path) -> Counter:
    """(pid, agent) -> how many times that process closed that agent's controller."""
    path = tmp_path / "closed.txt"
    lines = path.read_text().split() if path.exists() else []
    return Counter(zip(lines[::2], map(int, lines[1::2])))


def _popen(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-m", "formation", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"no {path.name} within {timeout_s} s"
        time.sleep(0.05)


@pytest.mark.parametrize("ending", ["completed", "controller_failed", "interrupted"])
def test_close_is_called_once_per_agent_whatever_the_ending(tmp_path: Path,
                                                            ending: str) -> None:
    """Without close() a lab's controller could not release its serial port or socket; it is
    called once per agent, also for the agents whose controller did not fail, and after a
    Ctrl-C (a real SIGINT, mid-flight)."""
    options = "{fail_at_s: 1.0}" if ending == "controller_failed" else "{}"
    scenario = _lab(tmp_path, options, duration_s=600.0 if ending == "interrupted" else 2.0)
    out, summary = tmp_path / "c.mcap", tmp_path / "c.json"
    args = ["run", str(scenario), "--no-progress", "--out", str(out), "--summary", str(summary)]
    if ending == "interrupted":
        proc = _popen(args)
        _wait_for(tmp_path / "flying.txt", proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        code = proc.returncode
    else:
        done = run_cli(args, timeout=120)
        code, err = done.returncode, done.stderr
    assert code == {"completed": 0, "controller_failed": 1, "interrupted": 130}[ending], err
    assert json.loads(summary.read_text())["status"] == ending
    closed = _closed(tmp_path)
    assert sorted(a for _, a in closed) == [1, 2, 3] and set(closed.values()) == {1}, closed
    assert len({pid for pid, _ in closed}) == 1
    # no event for a close() that went well: the log reads as before
    names = [m["name"] for _, m in mcap_check.check_with_python_reader(out).messages["/events"]]
    assert not [n for n in names if n.startswith("controller_close")], names


def test_a_close_that_raises_is_a_warning_not_a_failed_flight(tmp_path: Path) -> None:
    """The flight has happened: the status and exit code stand, the log's /events and the
    summary's events say which agent's close() raised what where, and so does one line on
    stderr; the other agents' controllers are closed all the same."""
    scenario = _lab(tmp_path, "{close_raises: 2}")
    out, summary = tmp_path / "r.mcap", tmp_path / "r.json"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out),
                    "--summary", str(summary)], timeout=120)
    assert proc.returncode == 0, proc.stderr
    says = (f"agent 2's python controller's close() raised ValueError: port busy at "
            f"lab.py:{_line_of(LAB, 'raise ValueError')} in close")
    lines = [t for t in proc.stderr.splitlines() if "close()" in t]
    assert lines == [f"formation run: {says} (traceback in the /events of {out} and the "
                     f"events of {summary})"], proc.stderr
    log = mcap_check.check_with_python_reader(out)
    events = [(m["level"], m["name"], m["message"]) for _, m in log.messages["/events"]]
    assert (3, "controller_close_failed", says) in events, events  # 3: foxglove's WARNING
    tb = next(msg for _, name, msg in events if name == "controller_close_traceback")
    assert tb.startswith("Traceback") and 'File "lab.py", line' in tb
    # before the run's end event: the record is complete
    assert [n for _, n, _ in events][-2:] == ["end", "log.close"], events
    assert log.metadata["summary"]["status"] == "completed"
    s = json.loads(summary.read_text())
    assert s["status"] == "completed"
    assert {"time_s": 2.0, "level": "warning", "name": "controller_close_failed",
            "message": says, "agent": 2} in s["events"]
    assert sorted(a for _, a in _closed(tmp_path)) == [1, 2, 3]


def test_a_ground_station_hears_a_close_that_raised_in_one_line_not_its_traceback(
        tmp_path: Path) -> None:
    # The close() traceback went to every aircraft in 50-character STATUSTEXT chunks (only the
    # step's traceback was held back); now only agent 2's own line reaches it, from agent 2.
    from mavlink_support import ground_station_hears

    scenario = _lab(tmp_path, "{close_raises: 2}")
    rc, stderr, msgs = ground_station_hears([str(scenario), "--realtime", "4", "--no-log",
                                             "--no-progress"])
    assert rc == 0, stderr
    texts = [(m.get_srcSystem(), m.text) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert [sid for sid, t in texts if "controller's close() raised" in t] == [2], texts
    assert not any("Traceback" in t or "lab.py\"" in t for _, t in texts), texts


def test_a_ctrl_c_at_a_close_that_blocks_ends_it_and_keeps_the_log(tmp_path: Path) -> None:
    """close() joining a thread that never ends: the tick loop's stop flag is polled by no one
    by then, so a Ctrl-C interrupts the close() itself; the other agents are still closed and
    the log is written whole, the flight's status unchanged."""
    scenario = _lab(tmp_path, "{block_close: true}")
    out = tmp_path / "b.mcap"
    proc = _popen(["run", str(scenario), "--no-progress", "--out", str(out)])
    _wait_for(tmp_path / "closing.txt", proc)
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "agent 1's python controller's close() raised KeyboardInterrupt" in err, err
    assert not (tmp_path / "b.mcap.partial").exists()
    log = mcap_check.check_with_python_reader(out)
    assert log.metadata["summary"]["status"] == "completed"
    names = [m["name"] for _, m in log.messages["/events"]]
    assert "controller_close_failed" in names and names[-2:] == ["end", "log.close"], names
    assert sorted(a for _, a in _closed(tmp_path)) == [1, 2, 3]


def test_a_thread_left_running_does_not_keep_run_from_ending(tmp_path: Path) -> None:
    """A controller whose non-daemon thread outlived its close() made `formation run` hang
    forever after the flight (Python's exit joins such threads); now it waits briefly, names
    the thread, and ends with the run's own exit code."""
    scenario = _lab(tmp_path, "{thread: left}")
    out = tmp_path / "t.mcap"
    t0 = time.monotonic()
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out)], timeout=40)
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - t0 < 40
    line = [t for t in proc.stderr.splitlines() if "not waiting for" in t]
    assert len(line) == 1 and "'lab-1' at lab.py:" in line[0] and "'lab-3'" in line[0], line
    assert mcap_check.check_with_python_reader(out).metadata["summary"]["status"] == "completed"


def test_a_thread_its_close_stops_ends_with_the_command_and_no_word(tmp_path: Path) -> None:
    scenario = _lab(tmp_path, "{thread: stopped}")
    proc = run_cli(["run", str(scenario), "--no-progress", "--no-log"], timeout=40)
    assert proc.returncode == 0, proc.stderr
    assert "not waiting for" not in proc.stderr, proc.stderr


def _lab_sweep(tmp_path: Path, options: str, *, workers: int, timeout_s: float):
    """A 2-seed sweep of the lab controller with ``options`` that must succeed: (its process,
    its table's rows)."""
    out = tmp_path / "sweep"
    proc = run_cli(["sweep", str(_lab(tmp_path, options)), "--seeds", "2", "--workers",
                    str(workers), "--no-progress", "--out", str(out)], timeout=timeout_s)
    assert proc.returncode == 0, proc.stderr
    return proc, json.loads((out / "sweep.json").read_text())["rows"]


def test_a_sweep_whose_controllers_leave_threads_ends_with_its_whole_table(
        tmp_path: Path) -> None:
    """The sweep's parent (which builds each grid point's controllers to check them) and its
    workers (multiprocessing's exit joins threads too) hung, or a worker was killed a stop
    grace later; the table has every run."""
    proc, rows = _lab_sweep(tmp_path, "{thread: left}", workers=2, timeout_s=60)
    assert [r["status"] for r in rows] == ["completed", "completed"]
    assert "not waiting for thread(s) 'lab-1'" in proc.stderr, proc.stderr
    # the runs' controllers and those built to check the grid: each closed once
    closed = _closed(tmp_path)
    per_agent = Counter()
    for (_, agent), n in closed.items():
        per_agent[agent] += n
    assert per_agent == {1: 3, 2: 3, 3: 3}, closed


def test_a_sweep_tells_a_close_that_raised_and_keeps_the_rows_status(tmp_path: Path) -> None:
    proc, rows = _lab_sweep(tmp_path, "{close_raises: 3}", workers=1, timeout_s=120)
    assert [(r["status"], r["error"]) for r in rows] == [("completed", None)] * 2
    lines = [t for t in proc.stderr.splitlines() if "close()" in t]
    raised = (f"agent 3's python controller's close() raised ValueError: port busy at "
              f"lab.py:{_line_of(LAB, 'raise ValueError')} in close")
    # the grid's check builds (and closes) the controllers once before the runs: said too
    assert lines == [f"formation: warning: {raised} (a controller built to check the "
                     f"scenario)"] + [f"formation sweep: run {i}: {raised}" for i in (0, 1)], \
        proc.stderr


def test_fly_closes_its_controllers_and_tells_a_close_that_raised(tmp_path: Path) -> None:
    """fly builds the controllers the simulator does and closes them when its flight ends; the
    simulator in split mode closes the scenario's own, which it built only to check them."""
    from test_mavlink_split import _fly_against_simulator

    scenario = _lab(tmp_path, "{close_raises: 2}")
    (rc_fly, _, err_fly), (rc_sim, _, err_sim) = _fly_against_simulator(scenario, "2",
                                                                        tmp_path)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    assert ("formation fly: agent 2's python controller's close() raised ValueError: port "
            "busy at lab.py:") in err_fly, err_fly
    closed = _closed(tmp_path)
    assert set(closed.values()) == {1} and len({pid for pid, _ in closed}) == 2, closed
    assert sorted(a for _, a in closed) == [1, 1, 2, 2, 3, 3]


def test_a_resumed_sweep_tells_a_close_that_raised_by_the_run_it_flew(tmp_path: Path) -> None:
    """A resumed sweep flies only the runs the earlier one did not finish: its close() lines
    named the runs by their place among those, run 0 for the re-flown run 1."""
    _lab_sweep(tmp_path, "{close_raises: 3}", workers=1, timeout_s=120)
    out = tmp_path / "sweep"
    table = json.loads((out / "sweep.json").read_text())
    table["rows"][1]["status"] = "error"   # a run the earlier sweep did not finish: flown again
    (out / "sweep.json").write_text(json.dumps(table))
    scenario = _lab(tmp_path, "{close_raises: 3}")   # the same files again: the same sweep
    proc = run_cli(["sweep", str(scenario), "--seeds", "2", "--workers", "1", "--no-progress",
                    "--out", str(out), "--resume"], timeout=120)
    assert proc.returncode == 0, proc.stderr
    raised = (f"agent 3's python controller's close() raised ValueError: port busy at "
              f"lab.py:{_line_of(LAB, 'raise ValueError')} in close")
    runs = [t for t in proc.stderr.splitlines() if t.startswith("formation sweep: run ")]
    assert runs == [f"formation sweep: run 1: {raised}"], proc.stderr
