"""The main job, end to end: real JSBSim, real MAVLink bytes, a real MCAP read back by
independent readers (@mcap/core in Node, pymcap-cli, the mcap Python reader)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from conftest import REPO, SCENARIOS, run_cli
from mcap_check import check_with_node, check_with_pymcap_cli, check_with_python_reader

SCENARIO = SCENARIOS / "sine_pid.yaml"


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("run") / "sine.mcap"
    proc = run_cli(["run", str(SCENARIO), "--out", str(out), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out.with_suffix(".json").read_text())
    return out, summary


def test_flies_into_formation(flown) -> None:
    _, s = flown
    assert s["status"] == "completed"
    assert s["sim_time_s"] == pytest.approx(100.0)
    assert s["min_separation_m"] > 3.0
    assert s["join_time_s"] is not None and s["join_time_s"] < 60.0
    assert s["steady_state_error_m"] < 5.0
    for key in ("wall_time_s", "realtime_factor", "per_agent", "decpomdp_active_fraction"):
        assert key in s
    assert set(s["per_agent"]) == {"1", "2", "3"}


def test_log_is_accepted_by_independent_readers(flown) -> None:
    path, _ = flown
    node = check_with_node(path)
    doctor = check_with_pymcap_cli(path)
    py = check_with_python_reader(path)
    assert node is not None and doctor is not None and py is not None
    topics = set()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        topics = {c.topic for c in summary.channels.values()}
    for aid in (1, 2, 3):
        assert {f"/uav{aid}/tf", f"/uav{aid}/fix", f"/uav{aid}/state"} <= topics
    assert {"/scene", "/events", "/reference/tf"} <= topics


def _payloads(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.data)
                for _, ch, m in make_reader(f).iter_messages(log_time_order=True)]


def test_same_seed_same_payloads(flown, tmp_path: Path) -> None:
    path, _ = flown
    again = tmp_path / "again.mcap"
    proc = run_cli(["run", str(SCENARIO), "--out", str(again), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    a, b = _payloads(path), _payloads(again)
    assert len(a) > 1000
    assert a == b
    assert path.read_bytes() == again.read_bytes()  # chunking follows sim time: same bytes
    other = tmp_path / "other.mcap"
    proc = run_cli(["run", str(SCENARIO), "--out", str(other), "--no-progress", "--seed", "2",
                    "--duration", "5"])
    assert proc.returncode == 0, proc.stderr


def _start_run(out: Path, tmp_path: Path) -> subprocess.Popen:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-m", "formation", "run", str(SCENARIO), "--out",
                             str(out), "--no-progress", "--duration", "600"], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, min_bytes: int, timeout_s: float = 120.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if path.exists() and path.stat().st_size >= min_bytes:
            return
        time.sleep(0.2)
    raise AssertionError(f"{path} never reached {min_bytes} bytes")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_ends_run_with_complete_indexed_log(sig, tmp_path: Path) -> None:
    out = tmp_path / "sig.mcap"
    proc = _start_run(out, tmp_path)
    _wait_for(out.with_name(out.name + ".partial"), 50_000)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["status"] == "interrupted"
    assert 0 < summary["sim_time_s"] < 600
    check_with_python_reader(out)
    check_with_pymcap_cli(out)
    with open(out, "rb") as f:
        s = make_reader(f).get_summary()
        assert s is not None and s.statistics.message_count > 100  # indexed, with a summary


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_a_second_signal_while_the_run_closes_its_log_is_absorbed(writer, tmp_path: Path) -> None:
    """A sweep's Ctrl-C ends its workers' runs, and its parent then SIGTERMs them: a SIGTERM
    landing while a run closed its log killed the process (the handlers were already back to
    the defaults), leaving a .partial log (a sweep test flaked on it under load). Here the
    second signal comes from an observer closed at the end of the run, just before the log."""
    out = tmp_path / "late.mcap"
    code = f"""
import os, signal, sys
from pathlib import Path
from formation.commands.run import apply_overrides
from formation.orchestrator import Simulation
from formation.scenario import load_scenario

class LateSignal:
    def on_tick(self, snap): pass
    def on_event(self, *a): pass
    def close(self): os.kill(os.getpid(), signal.SIGTERM)

loaded = apply_overrides(load_scenario({str(SCENARIO)!r}), seed=None, duration_s=2.0)
r = Simulation(loaded, log_path=Path({str(out)!r}), observers=[LateSignal()],
               log_writer={writer!r}).run()
print(r.status.value)
"""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=env)
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    assert proc.stdout.strip() == "completed"
    with open(out, "rb") as f:
        s = make_reader(f).get_summary()
        assert s is not None and s.statistics.message_count > 100  # closed and indexed


_LATE_SIGNAL = """
import os, signal, sys
real_replace = os.replace

def replace(src, dst):  # the signal lands after the run, just before the log's rename
    if str(src).endswith(".mcap.partial"):
        os.kill(os.getpid(), signal.SIGTERM)
    real_replace(src, dst)

os.replace = replace
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_the_run_is_built_ends_it_as_interrupted(signum, tmp_path: Path) -> None:
    """A SIGTERM while the aircraft were loaded and trimmed (~0.3-1.2 s of a start), before
    the run's own handlers, killed `formation run` silently with 143. Now it ends as a
    Ctrl-C there does: one line, exit 130, nothing written."""
    out = tmp_path / "early.mcap"
    code = f"""
import os, signal
import formation.commands.run as run
real_build = run.build_simulation

def build(*args, **kwargs):
    os.kill(os.getpid(), {int(signum)})
    return real_build(*args, **kwargs)

run.build_simulation = build
from formation.cli import main
raise SystemExit(main(["run", {str(SCENARIO)!r}, "--duration", "2", "--out", {str(out)!r},
                       "--no-progress"]))
"""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=env)
    assert proc.returncode == 130, (proc.returncode, proc.stdout, proc.stderr)
    assert proc.stderr == "formation run: interrupted\n", proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_log_folder_removed_during_the_flight_is_one_line(tmp_path: Path) -> None:
    """The log's folder removed while the aircraft flew (a cleanup script, say): the rename of
    the finished .partial ended in a FileNotFoundError traceback, and the summary, kept
    elsewhere, was never written. Now one line says the log could not be put in place, exit
    1, and the summary keeps the figures with its log_error."""
    folder, summary = tmp_path / "logs", tmp_path / "s.json"
    code = f"""
import shutil
import formation.orchestrator as orchestrator
real_run = orchestrator.Simulation.run

def run(self):
    result = real_run(self)
    shutil.rmtree({str(folder)!r})
    return result

orchestrator.Simulation.run = run
from formation.cli import main
raise SystemExit(main(["run", {str(SCENARIO)!r}, "--duration", "2", "--out",
                       {str(folder / "x.mcap")!r}, "--summary", {str(summary)!r},
                       "--no-progress"]))
"""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=env)
    assert proc.returncode == 1, (proc.returncode, proc.stdout, proc.stderr)
    line = (f"formation run: {folder / 'x.mcap'}: cannot put the log in place: No such file "
            f"or directory ({folder / 'x.mcap.partial'}); the flight's figures are in the "
            f"summary {summary}")
    assert proc.stderr.splitlines() == [line], proc.stderr
    assert proc.stdout.startswith("sine_pid: completed after 2.0 s")
    s = json.loads(summary.read_text())
    assert s["status"] == "completed" and s["log"] is None
    assert s["log_error"] == line.removeprefix("formation run: ").split("; the flight")[0]


@pytest.mark.parametrize("where", ["formation run", "a sweep's run"])
def test_a_signal_between_the_run_and_the_rename_of_its_log_waits_for_it(
        where, tmp_path: Path) -> None:
    """The run's handlers were gone by then: a SIGTERM (a sweep's parent sends one to each
    worker right after a Ctrl-C) killed the process with its log still .partial (the sweep
    Ctrl-C test failed on it under load) and, for formation run, no summary."""
    out = tmp_path / "late.mcap"
    if where == "formation run":
        code = _LATE_SIGNAL + f"""
from formation.cli import main
code = main(["run", {str(SCENARIO)!r}, "--duration", "2", "--out", {str(out)!r}, "--no-progress"])
print(f"main returned {{code}}")
"""
    else:
        code = _LATE_SIGNAL + f"""
from formation.scenario import load_scenario
from formation.sweep import build_grid, make_jobs, run_one
from pathlib import Path
loaded = load_scenario({str(SCENARIO)!r})
loaded.doc.data["duration_s"] = 2.0
job = make_jobs(loaded, build_grid(loaded, []), [1], Path({str(tmp_path)!r}))[0]
job["log_path"] = {str(out)!r}
run_one(job)
print("not reached")
"""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=env)
    if where == "formation run":
        # the command line's SIGTERM is a Ctrl-C: the command ends as interrupted, once its
        # outputs are in place (the flight itself completed)
        assert proc.returncode == 0 and "main returned 130" in proc.stdout, \
            (proc.returncode, proc.stdout, proc.stderr)
        assert proc.stderr.strip().splitlines()[-1] == "formation run: interrupted"
    else:
        assert proc.returncode == -signal.SIGTERM, (proc.returncode, proc.stdout, proc.stderr)
        assert "not reached" not in proc.stdout
    assert not out.with_name(out.name + ".partial").exists()
    with open(out, "rb") as f:
        s = make_reader(f).get_summary()
        assert s is not None and s.statistics.message_count > 100  # closed and indexed
    if where == "formation run":
        assert json.loads(out.with_suffix(".json").read_text())["status"] == "completed"


def test_a_signal_held_before_the_run_began_stops_it_at_once() -> None:
    from formation.commands.run import apply_overrides
    from formation.orchestrator import RunStatus, Simulation
    from formation.signals import held_signals
    from formation.scenario import load_scenario

    sim = Simulation(apply_overrides(load_scenario(SCENARIO), seed=None, duration_s=30.0),
                     log_path=None)
    with held_signals():
        os.kill(os.getpid(), signal.SIGINT)   # a Ctrl-C between the build and the run
        result = sim.run()
    assert result.status == RunStatus.INTERRUPTED and result.summary["sim_time_s"] == 0.0


def test_sigkill_leaves_a_recoverable_log(tmp_path: Path) -> None:
    out = tmp_path / "kill.mcap"
    partial = out.with_name(out.name + ".partial")
    proc = _start_run(out, tmp_path)
    _wait_for(partial, 200_000)
    time.sleep(1.5)  # let at least one more periodic flush land
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert not out.exists()
    fixed = tmp_path / "fixed.mcap"
    rep = run_cli(["repair", str(partial), "--out", str(fixed)])
    assert rep.returncode == 0, rep.stderr
    check_with_python_reader(fixed)
    check_with_node(fixed)
    with open(fixed, "rb") as f:
        count = sum(1 for _ in make_reader(f).iter_messages())
    assert count > 1000


def _sine_pid() -> dict:
    import yaml

    return yaml.safe_load(SCENARIO.read_text())


def _fly(doc: dict, stem: Path, *, duration_s: float) -> Path:
    """Write ``doc`` as STEM.yaml, run it for ``duration_s``; the log STEM.mcap."""
    import yaml

    scenario = stem.with_suffix(".yaml")
    scenario.write_text(yaml.safe_dump(doc))
    out = stem.with_suffix(".mcap")
    proc = run_cli(["run", str(scenario), "--out", str(out), "--duration", str(duration_s),
                    "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    return out


def test_a_lone_aircraft_logs_no_separation(tmp_path) -> None:
    """With fewer than two aircraft there is no separation: the fleet channel says NaN (a gap
    in Foxglove's plot), not a number that plots as a distance."""
    import math

    d = _sine_pid()
    d["agents"] = d["agents"][:1]
    d["formation"]["offsets"] = d["formation"]["offsets"][:1]
    out = _fly(d, tmp_path / "lone", duration_s=2)
    fleet = [m for _, m in check_with_python_reader(out).messages["/fleet/state"]]
    assert len(fleet) == 20
    assert all(math.isnan(m["min_separation_m"]) and m["agents_alive"] == 1.0 for m in fleet)


def test_the_logged_reference_is_the_profile_written(tmp_path) -> None:
    """/reference/state read back from the MCAP holds, at each logged time, the values the
    scenario's profiles give then: a steps profile's step at 3.0 s is logged at 3.0 s (it
    was logged 20 ms later), a piecewise_linear ramp at each time's value."""
    d = _sine_pid()
    d["reference"]["speed_mps"] = {"type": "piecewise_linear",
                                   "points": [[0.0, 16.0], [1.0, 16.0], [3.0, 18.0]]}
    d["reference"]["altitude_m"] = {"type": "steps", "initial": 100.0, "steps": [[3.0, 104.0]]}
    out = _fly(d, tmp_path / "profiles", duration_s=4)
    ref = [m for _, m in check_with_python_reader(out).messages["/reference/state"]]
    assert len(ref) == 200
    for m in ref:
        t = m["time_s"]
        speed = 16.0 + min(max(t - 1.0, 0.0), 2.0)
        assert m["speed_mps"] == pytest.approx(speed, abs=1e-9), t
        assert m["altitude_m"] == (104.0 if t >= 3.0 else 100.0), t


def test_a_jump_at_a_profiles_first_point_is_flown_at_its_time(tmp_path) -> None:
    """Two piecewise_linear points at one time jump there, as a steps profile's step does:
    at the first point's time the value before was flown for one more tick (a jump at 1 s
    between other points was taken at 1 s)."""
    d = _sine_pid()
    d["reference"]["speed_mps"] = {"type": "piecewise_linear",
                                   "points": [[1.0, 16.0], [1.0, 18.0]]}
    d["reference"]["altitude_m"] = {"type": "piecewise_linear",
                                    "points": [[0.0, 100.0], [0.0, 102.0], [2.0, 102.0]]}
    out = _fly(d, tmp_path / "jump", duration_s=2)
    ref = [m for _, m in check_with_python_reader(out).messages["/reference/state"]]
    for m in ref:
        t = m["time_s"]
        assert m["speed_mps"] == (18.0 if t >= 1.0 else 16.0), t
        assert m["altitude_m"] == 102.0, t


def test_a_profile_point_before_0_s_is_not_taken_for_a_value_flown(tmp_path) -> None:
    """A ramp through 0 s from a point before it starts at its value then: [-10 s, 0 m] to
    [10 s, 100 m] flies 50 m at 0 s, and was refused as a reference reaching the ground."""
    d = _sine_pid()
    d["reference"]["altitude_m"] = {"type": "piecewise_linear",
                                    "points": [[-10.0, 0.0], [10.0, 100.0]]}
    out = _fly(d, tmp_path / "ramp", duration_s=1)
    ref = [m for _, m in check_with_python_reader(out).messages["/reference/state"]]
    assert ref[0]["time_s"] == 0.0 and ref[0]["altitude_m"] == 50.0
    assert all(m["altitude_m"] == pytest.approx(50.0 + 5.0 * m["time_s"]) for m in ref)


def test_the_log_says_what_it_was_made_from(tmp_path) -> None:
    """A log carried the scenario's name and seed only: after a re-solved policy, a
    `tune --write` or a --duration override nothing told which inputs made its figures. The
    run's metadata now holds the versions and a SHA-256 of each input file, and the scenario
    that flew (overrides applied) and its policy are attached; the same inputs copied to
    another folder give the same log bytes."""
    import hashlib
    import shutil

    from formation.scenario import load_scenario

    scenario = SCENARIOS / "sine_hybrid.yaml"
    policy = SCENARIOS / "policies" / "hybrid_jesp_h2.json"
    copy = tmp_path / "elsewhere"
    shutil.copytree(SCENARIOS, copy)
    logs = []
    for where in (SCENARIOS, copy):
        out = tmp_path / f"{len(logs)}.mcap"
        proc = run_cli(["run", str(where / scenario.name), "--out", str(out), "--no-progress",
                        "--duration", "2", "--seed", "7"])
        assert proc.returncode == 0, proc.stderr
        logs.append(out)
    assert logs[0].read_bytes() == logs[1].read_bytes()
    check_with_node(logs[0])
    check_with_pymcap_cli(logs[0])
    with open(logs[0], "rb") as f:
        reader = make_reader(f)
        run = next(m.metadata for m in reader.iter_metadata() if m.name == "run")
        attached = {a.name: a.data for a in reader.iter_attachments()}
    assert run["scenario_file"] == "sine_hybrid.yaml"
    assert run["scenario_file_sha256"] == hashlib.sha256(scenario.read_bytes()).hexdigest()
    digest = hashlib.sha256(policy.read_bytes()).hexdigest()
    assert [run[f"policy_agent{a}"] for a in (1, 2, 3)] == \
        [f"policies/hybrid_jesp_h2.json sha256:{digest}"] * 3
    assert len(run["airframe_ranger_ex_sha256"]) == 64 and run["jsbsim_version"]
    assert sorted(attached) == ["policies/hybrid_jesp_h2.json", "scenario.json"]
    assert attached["policies/hybrid_jesp_h2.json"] == policy.read_bytes()
    flew = json.loads(attached["scenario.json"])
    assert flew["seed"] == 7 and flew["duration_s"] == 2.0
    expected = load_scenario(scenario).scenario.model_dump(mode="json")
    expected.update(seed=7, duration_s=2.0)
    assert flew == expected


def test_a_failed_flight_whose_output_nobody_reads_still_exits_1(tmp_path: Path) -> None:
    """``formation run ... | head -0``: the flight ended in a loss, then printing its status
    line raised BrokenPipeError, and the command exited 0 as for a good run."""
    scenario = tmp_path / "removed.yaml"
    scenario.write_text(SCENARIO.read_text().replace("duration_s: 100", "duration_s: 3")
                        + "faults:\n  - {type: agent_removed, agent: 3, start_s: 1.0}\n")
    out = tmp_path / "removed.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "formation", "run", str(scenario),
                             "--no-progress", "--out", str(out)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    proc.stderr.close()
    assert proc.wait(timeout=120) == 1
    assert json.loads(out.with_suffix(".json").read_text())["status"] != "completed"
