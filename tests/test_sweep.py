"""``formation sweep``: real JSBSim runs over seeds and a --set grid, on the local process
pool and on Ray; bad input is one line and exit 2 with nothing written."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

from conftest import REPO, SCENARIOS, popen_cli_unread
from job_support import run_job_cli

SCENARIO = SCENARIOS / "sine_pid.yaml"
# 2 durations x 2 seeds of a 3-aircraft scenario shortened to a few seconds
GRID = ["--seeds", "2", "--set", "duration_s=3,4", "--workers", "2"]


def _read(out: Path) -> tuple[list[dict], dict]:
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return rows, json.loads((out / "sweep.json").read_text())


def _sweep_ok(scenario: Path, out: Path, *args: str):
    """A sweep of ``scenario`` into ``out`` that must succeed: (its process, the CSV rows,
    sweep.json)."""
    proc = run_job_cli("sweep", [str(scenario), *args, "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    rows, doc = _read(out)
    return proc, rows, doc


def _refly_alone(line: str, row: dict, tmp_path: Path) -> dict:
    """Fly the report's "re-fly a run alone" command ``line`` on its own; its figures must
    be ``row``'s. Returns its summary."""
    import shlex

    words = shlex.split(line.split(": ", 1)[1])
    assert words[:2] == ["formation", "run"]
    summary = tmp_path / "alone.json"
    alone = run_job_cli("run", [*words[2:], "--no-log", "--no-progress",
                                "--summary", str(summary)])
    assert alone.returncode == 0, alone.stderr
    figures = json.loads(summary.read_text())
    for key in ("min_separation_m", "steady_state_error_m", "sim_time_s"):
        assert figures[key] == row[key], key
    return figures


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "local"
    proc, rows, doc = _sweep_ok(SCENARIO, out, *GRID)
    assert "4/4 done" in proc.stderr          # progress goes to stderr
    assert "median" in proc.stdout and "worst" in proc.stdout
    # the grid's two sets, each on a line of its own (test_each_parameter_set_gets_its_own...)
    assert "by parameter set, median (worst): min_separation_m" in proc.stdout
    assert [ln.split(" (")[0] for ln in proc.stdout.splitlines()
            if ln.startswith("  duration_s=")] == ["  duration_s=3", "  duration_s=4"]
    return out


def test_rows_one_per_run_in_grid_then_seed_order(local_sweep) -> None:
    rows, doc = _read(local_sweep)
    # sine_pid.yaml has seed 1: seeds 1 and 2, for each duration
    assert [(r["run"], r["seed"], r["set.duration_s"]) for r in rows] == [
        ("0", "1", "3"), ("1", "2", "3"), ("2", "1", "4"), ("3", "2", "4")]
    assert all(r["status"] == "completed" for r in rows)
    assert [float(r["sim_time_s"]) for r in rows] == [3.0, 3.0, 4.0, 4.0]
    for key in ("per_agent.1.steady_state_error_m", "per_agent.3.rms_error_m",
                "min_separation_m", "radio.sent"):
        assert all(r[key] != "" for r in rows), key
    # wall-clock figures would make the table differ between identical runs
    assert "wall_time_s" not in rows[0] and "realtime_factor" not in rows[0]
    assert len(doc["rows"]) == 4 and doc["columns"] == list(rows[0])
    stats = doc["statistics"]
    errs = [float(r["per_agent.1.rms_error_m"]) for r in rows]
    assert stats["per_agent.1.rms_error_m"]["worst"] == pytest.approx(max(errs))
    seps = [float(r["min_separation_m"]) for r in rows]
    assert stats["min_separation_m"]["worst"] == pytest.approx(min(seps))
    assert stats["min_separation_m"]["worse_is"] == "lower"
    assert doc["sweep"]["seeds"] == [1, 2] and not list(local_sweep.glob("*.partial"))
    # a count set by the radio rate is tabled but has no "worst"
    assert "radio.sent" not in stats and "radio.dropped" in stats
    # the final gaps' k-th column is whichever pair follows the agent nearest north: tabled,
    # but a median of it mixed pairs of aircraft; their smallest is the aggregate
    for r in rows:
        gaps = [float(r[f"final_angular_separations_deg.{k}"]) for k in range(3)]
        assert float(r["final_min_angular_separation_deg"]) == min(gaps)
    assert not [key for key in stats if key.startswith("final_angular_separations_deg")]
    angle = stats["final_min_angular_separation_deg"]
    assert angle["worse_is"] == "lower" and angle["worst"] == pytest.approx(
        min(float(r["final_min_angular_separation_deg"]) for r in rows))


def test_ray_gives_the_same_table_as_the_local_pool(local_sweep, tmp_path) -> None:
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'formation[ray]')")
    from formation.sweep import configure, execute
    import argparse

    out = tmp_path / "ray"
    parser = argparse.ArgumentParser()
    configure(parser)
    args = parser.parse_args([str(SCENARIO), *GRID, "--out", str(out), "--backend", "ray"])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert execute(args) == 0
    finally:
        ray.shutdown()
    assert (out / "sweep.csv").read_text() == (local_sweep / "sweep.csv").read_text()
    assert json.loads((out / "sweep.json").read_text())["sweep"]["backend"] == "ray"


def test_failed_runs_are_rows_not_a_crashed_sweep(tmp_path) -> None:
    from job_support import FAILS_IN_A_WORKER, scenario_failing_in_workers

    out = tmp_path / "fail"
    # agent 1 starts 5 m up with its engine failed: it hits the ground (aircraft_lost);
    # flown by a controller that cannot be built in a worker: an exception inside the
    # worker, status error
    scenario = scenario_failing_in_workers(tmp_path, SCENARIO)
    proc = run_job_cli("sweep", [str(scenario), "--seeds", "1", "--set", "duration_s=8",
                                 "--set", "agents.0.initial.altitude_m=5",
                                 "--set", "faults=[{type: engine_failure, agent: 1, start_s: 0}]",
                                 "--set", f"agents.0.controller={{type: pid}},{FAILS_IN_A_WORKER}",
                                 "--workers", "2", "--no-progress", "--out", str(out)])
    assert proc.returncode == 1, proc.stderr
    rows, _ = _read(out)
    assert [r["status"] for r in rows] == ["aircraft_lost", "error"]
    assert "only in the sweep's own process" in rows[1]["error"]
    assert float(rows[0]["sim_time_s"]) < 8.0


def test_a_crash_the_others_fly_on_after_is_counted_not_hidden(tmp_path) -> None:
    # continue_on_aircraft_loss: the run is "completed" and its figures are the survivors'.
    # The report said "2 completed, 0 failed", the outcome plot was all green, and the set
    # whose aircraft hit the ground had the better steady-state error.
    out = tmp_path / "crash"
    proc, rows, doc = _sweep_ok(
        SCENARIO, out, "--seeds", "1", "--set", "duration_s=6",
        "--set", "agents.0.initial.altitude_m=5,100",
        "--set", "faults=[{type: engine_failure, agent: 1, start_s: 0}]",
        "--set", "termination={continue_on_aircraft_loss: true}", "--no-progress")
    assert [r["status"] for r in rows] == ["completed", "completed"]
    assert [r["aircraft_lost"] for r in rows] == ["1", "0"]
    assert rows[0]["per_agent.1.lost.cause"] == "ground_contact"
    report = proc.stdout
    assert "2 completed (1 with an aircraft lost), 0 failed" in report, report
    when = float(rows[0]["per_agent.1.lost.time_s"])
    assert f"  run 0 seed 1: completed, agent 1 lost at {when:g} s: ground_contact" in report
    assert doc["statistics"]["aircraft_lost"]["worst"] == 1
    by_set = report[report.index("by parameter set"):]
    assert by_set.splitlines()[0].endswith("aircraft_lost"), by_set
    from formation.sweepplot import CRASHED, read_sweep

    data = read_sweep(out)
    assert [s.statuses for s in data.sets] == [{CRASHED: 1}, {"completed": 1}]


def test_an_aircraft_the_scenario_removes_is_no_loss(tmp_path) -> None:
    from formation.cli import main

    summary = tmp_path / "s.json"
    assert main(["run", str(SCENARIO), "--no-log", "--no-progress", "--duration", "3",
                 "--set", "faults=[{type: agent_removed, agent: 3, start_s: 1}]",
                 "--set", "termination={continue_on_aircraft_loss: true}",
                 "--summary", str(summary)]) == 0
    s = json.loads(summary.read_text())
    assert s["per_agent"]["3"]["lost"]["cause"] == "removed by scenario"
    assert s["aircraft_lost"] == 0


@pytest.mark.parametrize("extra, expected", [
    (["--set", "agents.0.controller.gain=1"], "agents[0].controller.gain: unknown field"),
    (["--set", "duration_s=fast"], "duration_s"),
    (["--set", "agents.7.id=1"], "index 7 out of range"),
    (["--set", "rates.outer_loop_hz=3"], "does not divide"),
    # the later list was written over the earlier in every combination: 2 copies of one run
    (["--set", "duration_s=1,2", "--set", "duration_s=1.5"], "duration_s is given twice"),
    # flew the set twice, seed for seed: "3 parameter sets" in the report, 2 in its table
    # by set, one of them with 4 runs, and the pooled median counting them twice
    (["--set", "duration_s=1,2,1"], "value '1' is given twice"),
    # one key written twice through '*': agent 1's value would depend on the options' order
    (["--set", "agents.*.controller.speed.kp=0.1", "--set", "agents.1.controller.speed.kp=0.2"],
     "write the same key"),
    (["--set", "origin.*=1"], "origin is a section, not a list"),
    (["--set", "faults.*.start_s=1"], "faults is not in the scenario; '*' matches no item"),
    (["--backend", "ray", "--address", "127.0.0.1:1"], "127.0.0.1:1 is unreachable"),
    # the address `ray start` prints for job submission: was "unreachable (Name or service
    # not known)", of a cluster that is up
    (["--backend", "ray", "--address", "http://127.0.0.1:8265"], "not a dashboard URL"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, extra, expected) -> None:
    if "ray" in extra:
        pytest.importorskip("ray", reason="Ray is not installed: the missing-Ray error applies")
    out = tmp_path / "out"
    proc = run_job_cli("sweep", [str(SCENARIO), "--seeds", "2", *extra, "--out", str(out)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], proc.stderr
    assert not out.exists()


def test_keep_logs_writes_one_mcap_per_run(tmp_path) -> None:
    from mcap.reader import make_reader

    out = tmp_path / "logs_kept"
    proc, rows, doc = _sweep_ok(SCENARIO, out, "--seeds", "2", "--set", "duration_s=2",
                                "--keep-logs", "--workers", "2", "--no-progress")
    logs = [Path(r["log"]) for r in rows]
    assert [p.name for p in logs] == ["run0000-seed1.mcap", "run0001-seed2.mcap"]
    for p in logs:
        with open(p, "rb") as f:
            assert make_reader(f).get_summary().statistics.message_count > 0
    assert not list((out / "logs").glob("*.partial"))


def test_ray_not_installed_is_a_clear_error(tmp_path) -> None:
    # A Python without Ray: a `ray` module that fails to import, first on the path, stands
    # for the package being absent (pip uninstall is not ours to do in a shared venv).
    blocker = tmp_path / "no_ray"
    blocker.mkdir()
    (blocker / "ray.py").write_text("raise ImportError('No module named ray')\n")
    out = tmp_path / "out"
    proc = run_job_cli("sweep", [str(SCENARIO), "--seeds", "1", "--backend", "ray",
                                 "--out", str(out)],
                       env={"PYTHONPATH": f"{blocker}:{Path(__file__).resolve().parents[1]}"})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'formation[ray]'" in lines[0], proc.stderr
    assert not out.exists()


def _strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"{name} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_infinite_parameter_is_written_as_text_not_a_crash(tmp_path) -> None:
    out = tmp_path / "inf"
    proc, rows, doc = _sweep_ok(SCENARIO, out, "--seeds", "1", "--set", "duration_s=2",
                                "--set", "radio.range_m=.inf", "--no-progress")
    assert rows[0]["set.radio.range_m"] == "inf" and rows[0]["status"] == "completed"
    doc = _strict_json((out / "sweep.json").read_text())
    assert doc["rows"][0]["set.radio.range_m"] == "inf"
    assert doc["sweep"]["parameters"] == [{"path": "duration_s", "values": [2]},
                                          {"path": "radio.range_m", "values": ["inf"]}]
    assert not list(out.glob("*.partial"))


def test_nan_and_minus_inf_figures_read_back_from_both_files(tmp_path) -> None:
    from formation.sweep import Table, write_outputs

    # a lone aircraft's min_separation_m is NaN; -inf stands for any other non-finite figure
    rows = [{"run": 0, "seed": 1, "status": "completed", "min_separation_m": math.nan,
             "x": -math.inf}, {"run": 1, "seed": 2, "status": "completed",
                               "min_separation_m": 3.5, "x": 1.0}]
    table = Table.from_rows(rows)
    stats = table.statistics()
    write_outputs(tmp_path, table, stats, {"scenario": "t", "limits": [math.inf]})
    doc = _strict_json((tmp_path / "sweep.json").read_text())
    assert doc["rows"][0]["min_separation_m"] == "nan" and doc["rows"][0]["x"] == "-inf"
    assert doc["sweep"]["limits"] == ["inf"]
    assert doc["statistics"]["min_separation_m"]["worst"] == 3.5   # finite values only
    with open(tmp_path / "sweep.csv", newline="") as f:
        cells = next(csv.DictReader(f))
    assert (cells["min_separation_m"], cells["x"]) == ("nan", "-inf")
    assert math.isnan(float(doc["rows"][0]["min_separation_m"]))
    assert float(cells["x"]) == float(doc["rows"][0]["x"]) == -math.inf


def _processes() -> Iterator[tuple[int, list[str]]]:
    """(pid, the fields of /proc/PID/stat after the command: state, ppid, pgrp, ...) of every
    process there is (one that ended meanwhile is left out)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        yield int(entry.name), fields


def _live_in_group(pgid: int) -> list[int]:
    """Processes of the group that still run (a zombie has ended; init reaps it later)."""
    return [pid for pid, fields in _processes() if int(fields[2]) == pgid and fields[0] != "Z"]


@contextlib.contextmanager
def _sweep_process(out: Path, *args: str, keep_logs: bool = True) -> Iterator[subprocess.Popen]:
    """A sweep of SCENARIO into ``out`` (keeping its logs there unless told not to), in a
    session of its own (so a test can signal its whole group), with pipes for its output;
    whatever of its group still runs when the block ends (a failed assertion) is killed, so
    no run outlives the test."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-m", "formation", "sweep", str(SCENARIO), *args,
         *(["--keep-logs"] if keep_logs else []), "--no-progress", "--out", str(out)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None or _live_in_group(proc.pid):
            with contextlib.suppress(ProcessLookupError):  # it ended meanwhile
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _wait_for_the_second_run_in_flight(proc: subprocess.Popen, logs: Path) -> None:
    """Block until run 1's log is growing (the run is in its tick loop, where a signal ends it
    cleanly): with one worker, run 0 has then finished."""
    first = None
    deadline = time.monotonic() + 90
    while True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the second run did not start"
        partial = list(logs.glob("run0001-*.partial")) if logs.is_dir() else []
        if partial:
            size = partial[0].stat().st_size
            first = size if first is None else first
            if size > first:
                return
        time.sleep(0.05)


@pytest.mark.parametrize("sig, to_group", [(signal.SIGTERM, False), (signal.SIGINT, True),
                                           (signal.SIGTERM, "then")],
                         ids=["SIGTERM to the sweep", "Ctrl-C to its group",
                              "SIGTERM to the sweep, then its group, as timeout(1) does"])
def test_interrupt_ends_sweep_with_130_no_new_runs_no_workers_left(tmp_path, sig,
                                                                   to_group) -> None:
    # timeout(1)'s pair: the command line's SIGTERM-as-Ctrl-C handler left the worker pool's
    # burst-coalescing one out, so the group's SIGTERM was a second press and the runs' logs
    # were left .partial
    out = tmp_path / "out"
    logs = out / "logs"
    # 4 runs of 3000 s on 2 workers: runs 0 and 1 fly for a minute or more; 2 and 3 wait
    with _sweep_process(out, "--seeds", "4", "--set", "duration_s=3000",
                        "--workers", "2") as proc:
        # Signal once both runs are in their loop (their logs grow a chunk per simulated
        # second), where the orchestrator turns the signal into a clean end of the run.
        first: dict[str, int] = {}
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the runs did not start"
            sizes = {p.name: p.stat().st_size for p in logs.glob("*.partial")} \
                if logs.is_dir() else {}
            for name, size in sizes.items():
                first.setdefault(name, size)
            if len(sizes) == 2 and all(sizes[n] > first[n] for n in sizes):
                break
            time.sleep(0.05)
        (os.killpg if to_group is True else os.kill)(proc.pid, sig)
        if to_group == "then":
            time.sleep(0.005)   # both at once are one signal to Python: apart, as timeout's are
            os.killpg(proc.pid, sig)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
        assert time.monotonic() - t0 < 15
        # sine_pid is noise-free: the warning that its seeds fly one run comes first
        assert [line for line in err.strip().splitlines()
                if not line.startswith("formation sweep: warning: sine_pid has no random")
                ] == ["formation sweep: interrupted"], err
        # the resource tracker spawn starts ends when its last holder does: allow a moment
        deadline = time.monotonic() + 5
        while _live_in_group(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _live_in_group(proc.pid) == []
        # the two runs in flight ended with their logs closed; the queued ones never began
        assert sorted(p.name for p in logs.iterdir()) == ["run0000-seed1.mcap",
                                                          "run0001-seed2.mcap"]
        assert not (out / "sweep.csv").exists()


def test_interrupted_sweep_keeps_the_runs_that_finished(tmp_path) -> None:
    """A long sweep stopped halfway wrote nothing at all: the finished runs are tabled,
    marked as a partial sweep, and the command still ends as interrupted (130)."""
    out = tmp_path / "out"
    logs = out / "logs"
    # one worker: a 2 s run finishes, then a 3000 s run flies until the signal
    with _sweep_process(out, "--seeds", "1", "--set", "duration_s=2,3000",
                        "--workers", "1") as proc:
        _wait_for_the_second_run_in_flight(proc, logs)
        os.kill(proc.pid, signal.SIGTERM)
        outs, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
        assert err.strip().splitlines() == ["formation sweep: interrupted"], err
        assert "INTERRUPTED, 1 of 2 runs done" in outs, outs
        rows, doc = _read(out)
        assert [(r["run"], r["status"], r["set.duration_s"]) for r in rows] == \
            [("0", "completed", "2")]
        assert doc["sweep"]["interrupted"] is True
        assert (doc["sweep"]["runs_done"], doc["sweep"]["runs_planned"]) == (1, 2)
        assert doc["statistics"]["sim_time_s"]["median"] == 2.0
        assert not list(out.glob("*.partial"))


def test_an_interrupted_sweep_into_an_earlier_one_s_folder_says_which_logs_are_its_own(
        tmp_path) -> None:
    """--keep-logs promises a folder of this table's runs only; after an interrupt, an
    earlier sweep's log named like a run this one never reached passed for this table's
    (kept, no note), and the log of the run the interrupt cut short went unmentioned."""
    out = tmp_path / "out"
    logs = out / "logs"
    earlier = run_job_cli("sweep", [str(SCENARIO), "--seeds", "1", "--set",
                                    "duration_s=1,1.5,1.2", "--keep-logs", "--no-progress",
                                    "--out", str(out)])
    assert earlier.returncode == 0, earlier.stderr
    # one worker: run 0 finishes, run 1 flies until the signal, run 2 never starts
    with _sweep_process(out, "--seeds", "1", "--set", "duration_s=2,3000,2.5", "--workers", "1",
                        "--force") as proc:
        _wait_for_the_second_run_in_flight(proc, logs)
        os.kill(proc.pid, signal.SIGTERM)
        outs, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
    rows, _ = _read(out)
    assert [(r["run"], r["set.duration_s"]) for r in rows] == [("0", "2")]
    assert "removed 1 logs of an earlier sweep" in outs, outs
    assert "1 logs of runs the interrupt cut short, not runs of this table: " \
           "run0001-seed1.mcap" in outs, outs
    assert sorted(p.name for p in logs.iterdir()) == ["run0000-seed1.mcap",
                                                      "run0001-seed1.mcap"]


def test_a_second_interrupt_while_the_runs_end_still_tables_the_finished_ones(
        tmp_path) -> None:
    """Ctrl-C pressed twice (the second while the workers closed their logs) ended the
    cleanup with a bare KeyboardInterrupt: no table at all, the finished run lost."""
    out = tmp_path / "out"
    logs = out / "logs"
    # one worker: a 2 s run finishes, then a 3000 s run flies until the signals
    with _sweep_process(out, "--seeds", "1", "--set", "duration_s=2,3000",
                        "--workers", "1") as proc:
        _wait_for_the_second_run_in_flight(proc, logs)
        os.kill(proc.pid, signal.SIGTERM)
        time.sleep(0.01)   # the run takes longer than this to close its log
        os.kill(proc.pid, signal.SIGTERM)
        outs, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    assert "INTERRUPTED, 1 of 2 runs done" in outs, (outs, err)
    rows, doc = _read(out)
    assert [(r["run"], r["status"]) for r in rows] == [("0", "completed")]
    assert doc["sweep"]["interrupted"] is True


def test_report_of_a_figure_missing_in_every_run_names_no_run(local_sweep) -> None:
    """A figure with no value in any run: the report printed "None" as the worst run."""
    from formation.sweep import Table, format_report

    _, doc = _read(local_sweep)
    rows = [{**r, "min_separation_m": math.nan} for r in doc["rows"]]   # as if lone aircraft
    table = Table(doc["columns"], rows)
    stats = table.statistics()
    assert stats["min_separation_m"]["worst_run"] is None
    line = next(ln for ln in format_report("x", table, stats, doc["sweep"], []).splitlines()
                if ln.startswith("min_separation_m "))
    assert line.split()[1:4] == ["n/a", "n/a", "-"], line
    # 3-4 s: nobody joins that soon, which is the worst join time, not a missing one
    assert stats["join_time_s"] == {"median": None, "worst": None, "worst_run": 0,
                                    "worse_is": "higher", "missing": 0, "never": 4}


def test_a_run_that_never_joined_is_the_worst_join_time(tmp_path) -> None:
    """One run of three never joined: the report said "worst 8.95 ... missing in 1", read as
    every run joined within 8.95 s; sweep.json's worst was 8.95 too."""
    out = tmp_path / "join"
    # sine_pid joins at 8.95 s: the 3 s run ends before, the 10 and 11 s runs after
    proc, rows, doc = _sweep_ok(SCENARIO, out, "--seeds", "1", "--set", "duration_s=3,10,11",
                                "--workers", "2", "--no-progress")
    assert rows[0]["join_time_s"] == "" and rows[0]["status"] == "completed"
    assert [float(r["join_time_s"]) for r in rows[1:]] == pytest.approx([8.95, 8.95])
    assert doc["statistics"]["join_time_s"] == {
        "median": pytest.approx(8.95), "worst": None, "worst_run": 0, "worse_is": "higher",
        "missing": 0, "never": 1}
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("join_time_s "))
    assert line.split() == ["join_time_s", "8.95", "never", "0", "(higher", "is", "worse,",
                            "never", "in", "1)"], line


def test_never_is_the_worst_only_of_an_event_that_could_have_happened() -> None:
    """A failed run has no join time because it has no figures (missing, not never); a
    fault without an end has no recovery to time in any run, nor one that ends after the
    run's last tick (no error after its end: missing, not never; a 40-70 s fault flown 45 s
    was scored never, the worst, in every run)."""
    from formation.sweep import Table, format_report

    def row(run, status, join, end_s, recovery, after=3.0):
        r = {"run": run, "seed": 1, "status": status, "error": None}
        if status != "error":
            r.update({"join_time_s": join, "faults.0.end_s": end_s,
                      "faults.0.agents.1.mean_error_after_m": after if end_s else None,
                      "faults.0.agents.1.recovery_time_s": recovery})
        return r

    stats = Table.from_rows([row(0, "completed", 5.0, 30.0, 2.0),
                             row(1, "error", None, None, None),
                             row(2, "aircraft_lost", None, 30.0, None),
                             row(3, "completed", 6.0, None, None),
                             row(4, "completed", 6.0, 30.0, None, after=None)]).statistics()
    assert stats["join_time_s"] == {"median": 6.0, "worst": None, "worst_run": 2,
                                    "worse_is": "higher", "missing": 1, "never": 1}
    assert stats["faults.0.agents.1.recovery_time_s"] == {
        "median": None, "worst": None, "worst_run": 2, "worse_is": "higher", "missing": 3,
        "never": 1}   # median of 2.0 and never: never
    lines = format_report("x", Table.from_rows([row(0, "completed", 5.0, 30.0, 2.0),
                                                row(1, "completed", None, 30.0, None)]),
                          stats, {"seeds": [1], "backend": "local", "workers": 1,
                                  "wall_time_s": 1.0}, []).splitlines()
    line = next(ln for ln in lines if ln.startswith("faults.0.agents.1.recovery_time_s"))
    assert line.split()[1:] == ["never", "never", "2", "(higher", "is", "worse,", "never",
                                "in", "1,", "missing", "in", "3)"], line


def test_a_figure_that_is_nan_in_every_run_is_a_missing_measure_not_text() -> None:
    """min_separation_m of lone aircraft is NaN in every run: it was dropped from the
    statistics as if it were text."""
    from formation.sweep import Table

    table = Table.from_rows([{"run": 0, "status": "completed", "min_separation_m": math.nan,
                              "cause": "x"},
                             {"run": 1, "status": "completed", "min_separation_m": math.nan,
                              "cause": "y"}])
    stats = table.statistics()
    assert stats["min_separation_m"] == {"median": None, "worst": None, "worst_run": None,
                                         "worse_is": "lower", "missing": 2}
    assert "cause" not in stats


@pytest.mark.parametrize("args", [["--seeds", "1000000000"],
                                  ["--seeds", "400", "--set", "duration_s=" + ",".join(
                                      str(i) for i in range(1, 301))]],
                         ids=["seeds", "grid x seeds"])
def test_a_sweep_too_large_to_hold_is_refused_at_once(tmp_path, args) -> None:
    """--seeds 1000000000 built a billion jobs before the first run (memory growing, no
    output): more runs than a sweep may have is bad input, before anything is built."""
    t0 = time.monotonic()
    proc = run_job_cli("sweep", [str(SCENARIO), *args, "--out", str(tmp_path / "out")])
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "100000 runs a sweep may have" in err[0], err
    assert time.monotonic() - t0 < 60 and not (tmp_path / "out").exists()


def _payloads(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message but the start event, which names the seed."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        out = [(channel.topic, message.log_time, message.data)
               for _, channel, message in make_reader(f).iter_messages()]
    start = next(i for i, (topic, _, data) in enumerate(out)
                 if topic == "/events" and b"seed" in data)
    return out[:start] + out[start + 1:]


def _two_seeds(tmp_path: Path, name: str, change,
               seeds: tuple[int, int] = (1, 2)) -> tuple[list[str], bool]:
    """scenario.random_sources of crossing_hybrid (noise-free) with ``change`` applied to its
    document, and whether ``seeds`` log the same messages, byte for byte (the metadata and
    the start event, which name the seed, aside)."""
    from formation.orchestrator import Simulation
    from formation.scenario import Scenario, load_scenario, random_sources

    loaded = load_scenario(SCENARIOS / "crossing_hybrid.yaml")
    doc = loaded.scenario.model_dump()
    doc["duration_s"] = 3.0
    change(doc)
    logs = []
    for seed in seeds:
        loaded.scenario = Scenario.model_validate({**doc, "seed": seed})
        logs.append(tmp_path / f"{name}-{seed}.mcap")
        Simulation(loaded, log_path=logs[-1], log_writer="inline").run()
    return random_sources(loaded.scenario), _payloads(logs[0]) == _payloads(logs[1])


def _set(path: str, value):
    def change(doc):
        *head, last = path.split(".")
        for key in head:
            doc = doc[key]
        doc[last] = value
    return change


def _fault(fault: dict):
    return lambda doc: doc["faults"].append(fault)


@pytest.mark.parametrize("name, change, expected", [
    ("noise_free", lambda doc: None, []),
    ("every_packet_lost", _set("radio.loss_probability", 1.0), []),
    ("gps_noise", _set("sensors.gps.sigma_m", 1.0), ["sensors.gps.sigma_m"]),
    ("velocity_noise", _set("sensors.gps.velocity_sigma_mps", 0.5),
     ["sensors.gps.velocity_sigma_mps"]),
    ("radio_loss", _set("radio.loss_probability", 0.3), ["radio.loss_probability"]),
    ("turbulence", _set("environment.turbulence.severity", 3),
     ["environment.turbulence.severity"]),
    ("gps_degraded", _fault({"type": "gps_degraded", "agent": 2, "start_s": 1.0, "end_s": 2.0,
                             "sigma_m": 2.0}), ["faults[0] (gps_degraded)"]),
    # on aircraft 3, the one whose flight these 3 s depend on what it hears (a lost packet
    # need not change what a controller does: its observation of the others is discrete)
    ("radio_lossy", _fault({"type": "radio_lossy", "agent": 3, "start_s": 1.0, "end_s": 2.0,
                            "loss_probability": 0.5}), ["faults[0] (radio_lossy)"]),
    # the dead reckoning's error points where the seed says
    ("gps_dropout", _fault({"type": "gps_dropout", "agent": 2, "start_s": 1.0, "end_s": 2.0}),
     ["faults[0] (gps_dropout)"]),
    ("exact_dead_reckoning", _fault({"type": "gps_dropout", "agent": 2, "start_s": 1.0,
                                     "end_s": 2.0, "dead_reckoning_error_mps": 0.0}), []),
])
def test_random_sources_are_exactly_what_makes_seeds_differ(tmp_path, name, change,
                                                            expected) -> None:
    sources, same = _two_seeds(tmp_path, name, change)
    assert sources == expected
    assert same == (not expected), "the seed changed the log" if same is False else \
        "the seed changed nothing"


def test_every_seed_and_aircraft_has_its_own_turbulence(tmp_path) -> None:
    """An aircraft's gust seed was (seed * 1009 + id * 7919) mod (2^31 - 1): seeds 0 and
    2^31 - 1, both valid, flew the same turbulence, and agent 1 at seed 5 + 1168452458 flew
    agent 2's of seed 5 (in a sweep, two samples sharing one gust stream)."""
    from formation.orchestrator import Simulation
    from formation.scenario import Scenario, load_scenario

    _, same = _two_seeds(tmp_path, "turbulence_far", _set("environment.turbulence.severity", 3),
                         seeds=(0, 2**31 - 1))
    assert not same, "seeds 0 and 2^31 - 1 flew the same turbulence"

    def gusts(seed: int, agent_id: int) -> list[tuple[float, float, float]]:
        loaded = load_scenario(SCENARIOS / "crossing_hybrid.yaml")
        doc = loaded.scenario.model_dump()
        doc["environment"]["turbulence"]["severity"] = 3
        loaded.scenario = Scenario.model_validate({**doc, "seed": seed})
        gen = Simulation(loaded, log_path=None).agents[agent_id].aircraft._gusts
        return [gen.step(0.02, 60.0, 300.0) for _ in range(50)]

    assert gusts(5, 2) != gusts(5 + 1168452458, 1)


def test_a_sweep_of_seeds_that_cannot_differ_says_so(tmp_path) -> None:
    # 40 seeds of the noise-free crossing_hybrid flew 40 copies of one run without a word
    out = tmp_path / "same"
    proc, rows, doc = _sweep_ok(SCENARIOS / "crossing_hybrid.yaml", out, "--seeds", "2",
                                "--set", "duration_s=2", "--set", "sensors.gps.sigma_m=0,1")
    assert ("warning: 1 of 2 parameter sets (duration_s=2, sensors.gps.sigma_m=0) has no "
            "random source in effect") in proc.stderr
    assert "note: 1 of 2 parameter sets" in proc.stdout
    rows, doc = _read(out)
    assert doc["sweep"]["random_sources"] == [[], ["sensors.gps.sigma_m"]]
    by_set = {}
    for r in rows:
        by_set.setdefault(r["set.sensors.gps.sigma_m"], set()).add(r["steady_state_error_m"])
    assert len(by_set["0"]) == 1 and len(by_set["1"]) == 2  # as the note said


def test_a_run_does_not_depend_on_the_working_directory_of_its_worker(tmp_path,
                                                                       monkeypatch) -> None:
    """A Ray cluster's workers run in the cluster's directory, not the user's: every run of
    `--address` sweep of a scenario named relatively failed ("cannot read policy"), and with
    --keep-logs the logs went to a folder of that name under the cluster's directory."""
    from formation.scenario import load_scenario
    from formation.sweep import build_grid, make_jobs, parse_override, run_one

    # not at the same depth, or a relative path would still reach the same files
    user, worker = tmp_path / "user", tmp_path / "cluster" / "session" / "worker"
    user.mkdir()
    worker.mkdir(parents=True)
    monkeypatch.chdir(user)
    # relative path; its hybrid policy is a path relative to the scenario's folder
    loaded = load_scenario(os.path.relpath(SCENARIOS / "fault_gps_degraded.yaml"))
    grid = build_grid(loaded, [parse_override("duration_s=1")])
    (user / "out" / "logs").mkdir(parents=True)
    jobs = make_jobs(loaded, grid, [1], Path("out") / "logs")
    monkeypatch.chdir(worker)
    summary = run_one(jobs[0])
    assert summary["status"] == "completed" and summary["sim_time_s"] == 1.0
    assert (user / "out" / "logs" / "run0000-seed1.mcap").stat().st_size > 0
    assert not any(worker.iterdir())


def test_a_sweep_into_the_folder_of_an_earlier_one_leaves_no_mix_of_logs(tmp_path) -> None:
    """--keep-logs into a folder that held an earlier sweep left that sweep's run logs
    beside the new ones (the new table naming only its own), without a word."""
    out = tmp_path / "again"
    base = [str(SCENARIO), "--set", "duration_s=1", "--no-progress", "--out", str(out)]
    first = run_job_cli("sweep", [*base, "--seeds", "2", "--keep-logs"])
    assert first.returncode == 0, first.stderr
    # no logs kept this time: the earlier ones are not deleted unasked, but named
    second = run_job_cli("sweep", [*base, "--seeds", "1", "--seed-start", "5", "--force"])
    assert second.returncode == 0, second.stderr
    assert "2 logs of an earlier sweep, not runs of this table" in second.stdout
    assert len(list((out / "logs").iterdir())) == 2
    third = run_job_cli("sweep", [*base, "--seeds", "1", "--seed-start", "5", "--keep-logs",
                                  "--force"])
    assert third.returncode == 0, third.stderr
    assert "removed 2 logs of an earlier sweep" in third.stdout
    rows, _ = _read(out)
    assert [Path(r["log"]).name for r in rows] == ["run0000-seed5.mcap"]
    assert sorted(p.name for p in (out / "logs").iterdir()) == ["run0000-seed5.mcap"]


def _tree(folder: Path) -> dict[str, tuple[int, bytes]]:
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.read_bytes())
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("keep, held", [
    ("table", "(sweep.csv, sweep.json)"),
    ("logs", "(1 run logs in logs/)"),   # a sweep killed before its table, or tables moved away
], ids=["its table", "its logs only"])
def test_a_sweep_into_the_folder_of_an_earlier_one_is_refused_without_force(
        tmp_path, keep, held) -> None:
    """A sweep into an earlier sweep's folder replaced its table when it ended: stopped
    after 2 runs, it put a partial table in the place of a complete one of 500 (and its runs
    in flight replaced same-named logs). Without --force it is bad input, nothing touched."""
    out = tmp_path / "earlier"
    base = [str(SCENARIO), "--seeds", "1", "--set", "duration_s=1", "--no-progress",
            "--out", str(out)]
    first = run_job_cli("sweep", [*base, *(["--keep-logs"] if keep == "logs" else [])])
    assert first.returncode == 0, first.stderr
    if keep == "logs":
        (out / "sweep.csv").unlink()
        (out / "sweep.json").unlink()
    before = _tree(out)
    proc = run_job_cli("sweep", [*base, "--keep-logs"])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    resume = "" if keep == "logs" else "--resume to finish it (same inputs and options), "
    assert lines == [f"formation sweep: {out}: --out: holds an earlier sweep {held}: give "
                     f"another --out, {resume}or --force to replace it"], proc.stderr
    assert proc.stdout == "" and _tree(out) == before


# two seeds of sine_pid (no random source) make the sweep say so on stderr, after the checks
# of --out: a sweep that printed it is past them, and holds its folder
TWO_SEEDS = ["--seeds", "2", "--set", "duration_s=2"]
SAME_RUN = "formation sweep: warning: sine_pid has no random source"


def _wait_for_the_warning(proc: subprocess.Popen) -> None:
    """Block until ``proc`` has printed SAME_RUN: it has then checked and claimed its --out."""
    import select

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if select.select([proc.stderr], [], [], 0.5)[0]:
            line = proc.stderr.readline()
            assert line, proc.communicate()          # it ended without the warning
            if line.startswith(SAME_RUN):
                return
    raise AssertionError("the sweep did not get past its checks of --out")


@pytest.mark.parametrize("force", [[], ["--force"]], ids=["", "the second with --force"])
def test_two_sweeps_started_together_into_one_folder_the_second_is_refused(tmp_path,
                                                                             force) -> None:
    """Two sweeps started together into one empty folder both passed the earlier-sweep check
    (neither had a table yet), then both flew and wrote their tables into it, the second over
    the first. The first is stopped (SIGSTOP) once past its checks, so the second meets it in
    the folder every time, not only when the timing happens to overlap."""
    out = tmp_path / "together"
    with _sweep_process(out, *TWO_SEEDS, keep_logs=False) as first:
        _wait_for_the_warning(first)
        second, before, after = _second_sweep_while_stopped(first, out, *force)
        outs, err = first.communicate(timeout=120)
    assert (first.returncode, second.returncode) == (0, 2), (err, second.stderr)
    # --force or not: replacing a table is one thing, writing beside a sweep in flight another
    assert second.stderr.splitlines() == _in_use(out, first.pid), second.stderr
    assert second.stdout == "" and after == before
    rows, doc = _read(out)
    assert [(r["run"], r["seed"]) for r in rows] == [("0", "1"), ("1", "2")]
    assert doc["sweep"]["runs_done"] == 2 and not list(out.glob("*.partial"))
    assert f"table: {out / 'sweep.csv'}" in outs


@pytest.mark.parametrize("second", [[], ["--resume"]], ids=["new", "resume"])
def test_a_sweep_meeting_one_in_flight_says_so_not_that_an_earlier_one_is_there(
        tmp_path, second) -> None:
    """A sweep in flight has written its journal (and logs) by the time a second one looks
    at the folder: that was refused as "holds an earlier sweep: --resume to finish it, or
    --force to replace it" (the tests on a loaded machine), of a sweep still being written.
    The first is stopped once its journal is there; the second must be told it is in flight."""
    from formation.sweep import JOURNAL
    from test_user_controller_close import _wait_for

    out = tmp_path / "busy"
    with _sweep_process(out, *TWO_SEEDS, "--workers", "1") as first:
        _wait_for(out / JOURNAL, first, timeout_s=90)
        other, before, after = _second_sweep_while_stopped(first, out, "--keep-logs", *second)
        _, err = first.communicate(timeout=120)
    assert (first.returncode, other.returncode) == (0, 2), (err, other.stderr)
    assert other.stderr.splitlines() == _in_use(out, first.pid), other.stderr
    assert other.stdout == "" and after == before


def _second_sweep_while_stopped(first: subprocess.Popen, out: Path, *args: str):
    """A second sweep of TWO_SEEDS into ``out`` (with ``args``) while ``first`` is stopped
    (SIGSTOP, resumed after): (its process, ``out``'s tree before it and after it)."""
    os.killpg(first.pid, signal.SIGSTOP)
    try:
        before = _tree(out) if out.is_dir() else None
        second = run_job_cli("sweep", [str(SCENARIO), *TWO_SEEDS, "--no-progress",
                                       "--out", str(out), *args], timeout=120)
        after = _tree(out) if out.is_dir() else None
    finally:
        os.killpg(first.pid, signal.SIGCONT)
    return second, before, after


def _in_use(out: Path, pid: int) -> list[str]:
    """What a sweep refused an --out that sweep ``pid`` is writing prints."""
    return [f"formation sweep: {out}: --out: another sweep (pid {pid}) is writing it: wait "
            f"for it to end, or give another --out"]


def test_a_sweep_s_claim_on_its_folder_ends_with_the_sweep_in_process(tmp_path) -> None:
    """In one process, as an open claim would be refused by the next (flock is per open
    file): the claim ends with a sweep that ended, and with one that a Ctrl-C or bad input
    cut short."""
    import argparse

    from formation.errors import ConfigError
    from formation.sweep import claim_out, configure, execute

    out = tmp_path / "again"
    parser = argparse.ArgumentParser()
    configure(parser)
    for extra in ([], ["--force"]):
        args = parser.parse_args([str(SCENARIO), *TWO_SEEDS, "--no-progress", "--workers", "1",
                                  "--out", str(out), *extra])
        assert execute(args) == 0
    for cut_short in (KeyboardInterrupt, ConfigError):
        with pytest.raises(cut_short):
            with claim_out(out):
                with pytest.raises(ConfigError, match="another sweep .* is writing it"):
                    with claim_out(out):
                        pass
                raise cut_short("stop")
    with claim_out(out):
        pass


@pytest.mark.parametrize("sig, to_group", [(signal.SIGINT, True), (signal.SIGKILL, False)],
                         ids=["Ctrl-C to its group", "SIGKILL to the sweep alone"])
def test_the_next_sweep_is_not_refused_after_one_was_stopped(tmp_path, sig, to_group) -> None:
    """A sweep stopped by a Ctrl-C, or killed where nothing of it can clean up, leaves no
    claim behind: the next sweep into the folder, with --force, runs."""
    out = tmp_path / "stopped"
    with _sweep_process(out, *TWO_SEEDS, keep_logs=False) as first:
        _wait_for_the_warning(first)
        (os.killpg if to_group else os.kill)(first.pid, sig)
        first.communicate(timeout=60)
        assert first.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL)
        # its workers may outlive a SIGKILL for a moment: they hold no claim
        proc, rows, _ = _sweep_ok(SCENARIO, out, *TWO_SEEDS, "--no-progress", "--force")
    assert [(r["run"], r["status"]) for r in rows] == [("0", "completed"), ("1", "completed")]


def test_a_ray_address_where_something_else_answers_is_refused_at_once(tmp_path) -> None:
    """--address at a port where a web server (the dashboard, say) listens: Ray's connect
    retried for minutes, printing warnings, instead of failing."""
    import socket
    import threading

    pytest.importorskip("ray", reason="Ray is not installed: the missing-Ray error applies")
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def answer() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            with conn:
                conn.recv(1024)
                conn.sendall(b"HTTP/1.0 400 Bad Request\r\n\r\n")

    threading.Thread(target=answer, daemon=True).start()
    out = tmp_path / "out"
    try:
        proc = run_job_cli("sweep", [str(SCENARIO), "--seeds", "1", "--backend", "ray",
                                     "--address", f"127.0.0.1:{port}", "--out", str(out)],
                           timeout=60)
    finally:
        server.close()
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "answers, but not as a Ray cluster" in lines[0], proc.stderr
    assert not out.exists()


def test_a_fault_s_description_is_not_a_figure_with_a_worst_value(tmp_path) -> None:
    """A fault's index, agent, start and end are in every summary: the report gave them a
    median and a "worst" (a grid over faults.0.start_s: the latest start, "higher is worse")."""
    from formation.scenario import load_scenario
    from formation.sweep import Table, build_grid, make_jobs, parse_override, result_row, run_one

    loaded = load_scenario(SCENARIOS / "fault_gps_degraded.yaml")
    grid = build_grid(loaded, [parse_override("duration_s=1"),
                               parse_override("faults.0.start_s=0.5,0.6")])
    jobs = make_jobs(loaded, grid, [1], None)
    table = Table.from_rows([result_row(job, run_one(job)) for job in jobs])
    assert [r["faults.0.start_s"] for r in table.rows] == [0.5, 0.6]   # still tabled
    stats = table.statistics()
    for key in ("faults.0.index", "faults.0.agent", "faults.0.start_s", "faults.0.end_s"):
        assert key not in stats, key
    assert stats["faults.0.agents.1.mean_error_during_m"]["missing"] == 0   # a result


def test_a_noisy_fault_after_the_end_of_a_shortened_flight_is_no_random_source() -> None:
    """fault_gps_degraded without its base noise, shortened to 2 s: its only random source,
    the fault at 40 s, never starts, so every seed flew the same run, without the warning."""
    from formation.scenario import load_scenario
    from formation.sweep import (_same_run_note, build_grid, make_jobs, parse_override,
                                 run_one)

    loaded = load_scenario(SCENARIOS / "fault_gps_degraded.yaml")
    grid = build_grid(loaded, [parse_override("sensors.gps.sigma_m=0"),
                               parse_override("duration_s=2,41")])
    assert [p.random_sources for p in grid] == [(), ("faults[0] (gps_degraded)",)]
    note = _same_run_note("fault_gps_degraded", grid, 2)
    assert note and "1 of 2 parameter sets (sensors.gps.sigma_m=0, duration_s=2)" in note
    # what the warning says: the short flight's seeds do fly alike
    summaries = [run_one(job) for job in make_jobs(loaded, grid[:1], [1, 2], None)]
    for s in summaries:
        s.pop("seed"), s.pop("wall_time_s"), s.pop("realtime_factor"), s.pop("events")
    assert summaries[0] == summaries[1]


def test_an_out_folder_that_cannot_be_made_is_bad_input_before_any_run(tmp_path) -> None:
    """--out under a file: every run flew, then a NotADirectoryError traceback, and the
    table was lost."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    proc = run_job_cli("sweep", [str(SCENARIO), "--seeds", "1", "--set", "duration_s=1",
                                 "--out", str(blocker / "out")])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--out: cannot write: Not a directory" in lines[0], proc.stderr
    assert "1/1 done" not in proc.stderr and proc.stdout == ""   # nothing flown


def test_numbers_in_exponent_form_are_numbers_in_the_table() -> None:
    """--set kp=1e-3,1e-2: PyYAML reads both as text, which the schema flew as numbers but
    sweep.json recorded as strings (a grid sorted as text, "1e-2" before "1e-3")."""
    from formation.sweep import parse_override

    values = parse_override("agents.0.controller.speed.kp=1e-3,2.5E+2,-1e2,0.5,1e-3x").values
    assert values == (0.001, 250.0, -100.0, 0.5, "1e-3x")
    assert all(isinstance(v, float) for v in values[:4])


def test_a_sweep_on_a_ray_cluster_does_not_report_this_machine_s_worker_count(
        tmp_path, capsys) -> None:
    """On a cluster at --address the report said "on ray with 1 workers" (--workers, or
    this machine's cores), whatever the cluster ran at once, and sweep.json recorded it."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'formation[ray]')")
    import argparse

    from formation.sweep import configure, execute

    out = tmp_path / "cluster"
    parser = argparse.ArgumentParser()
    configure(parser)
    args = parser.parse_args([str(SCENARIO), "--seeds", "1", "--set", "duration_s=1",
                              "--backend", "ray", "--address", "auto", "--workers", "1",
                              "--no-progress", "--out", str(out)])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)   # the "cluster"
    try:
        assert execute(args) == 0
    finally:
        ray.shutdown()
    header = capsys.readouterr().out.splitlines()[0]
    assert "on ray (the running cluster) in" in header and "workers" not in header, header
    meta = json.loads((out / "sweep.json").read_text())["sweep"]
    assert meta["workers"] is None and meta["address"] == "auto"


def test_a_sweep_shorter_than_its_faults_names_them_once(tmp_path) -> None:
    # a grid over duration_s of a fault scenario flew its short runs without the fault, and
    # without a word
    proc, rows, doc = _sweep_ok(SCENARIOS / "fault_engine_failure.yaml", tmp_path / "o",
                                "--seeds", "2", "--set", "duration_s=1,2,60")
    late = [line for line in proc.stderr.splitlines() if "never happens" in line]
    assert [line.split("the run's last tick ")[1] for line in late] == \
        ["(0.99 s of 1 s): it never happens", "(1.99 s of 2 s): it never happens"], proc.stderr
    assert all(line.startswith("formation sweep: ") and "faults[0].start_s: warning: "
               "engine_failure at 50 s" in line for line in late)


def test_a_set_value_reads_as_the_file_does() -> None:
    """--set went through YAML 1.1's safe_load: heading_deg=045 was octal 37 and 1:30 base-60
    90, where the same text in the scenario file is 45 and refused text."""
    from formation.sweep import parse_override

    assert parse_override("reference.initial.heading_deg=045,090,0x10").values == (45, 90, 16)
    assert parse_override("duration_s=1:30").values == ("1:30",)


def test_the_report_gives_the_run_command_that_re_flies_a_row_alone(tmp_path) -> None:
    # a row of a --set grid could only be re-flown by editing the YAML by hand ("run" had no
    # --set, and the shipped files share one controller block among agents); the report's
    # "worst run" is a run index, not a seed
    out = tmp_path / "out"
    proc, rows, doc = _sweep_ok(SCENARIO, out, "--seeds", "2", "--seed-start", "5",
                                "--set", "duration_s=3", "--set", "sensors.gps.sigma_m=1.5,3",
                                "--set", "agents.1.controller.speed.kp=0.05", "--no-progress")
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("re-fly a run alone"))
    run = doc["statistics"]["min_separation_m"]["worst_run"]
    row = next(r for r in doc["rows"] if r["run"] == run)
    assert f"the worst min_separation_m, run {run}: formation run {SCENARIO} --seed " \
        f"{row['seed']} --set duration_s=3 --set sensors.gps.sigma_m=" \
        f"{row['set.sensors.gps.sigma_m']!r} --set agents.1.controller.speed.kp=0.05" in line
    figures = _refly_alone(line, row, tmp_path)
    assert figures["per_agent"]["2"]["steady_state_error_m"] == \
        row["per_agent.2.steady_state_error_m"]


def test_the_re_fly_command_gives_each_set_value_as_it_reads_back() -> None:
    """The command wrote a value as the table's cell: radio.range_m=inf (text to YAML, so run
    refused it), description=a: b (a mapping), true (a bool) where the row had text."""
    import shlex

    from formation.sweep import parse_override, refly_command

    values = ["a: b", "true", "123", "null", "#x", "[x]", " lead", "a,b", "it's", "x #y",
              'q"u\\o', "\ttab", "é", math.inf, -math.inf, 1e-05, 0.1, 7, True, None,
              [1.0, 2.0, 3.0], [[1, 2, 3], [4, 5, 6]], ["a,b", "]", math.inf], {"k": "b: c"}]
    for value in values:
        words = shlex.split(refly_command("s.yaml", {"run": 0, "seed": 1,
                                                     "set.description": value}))
        back = parse_override(words[words.index("--set") + 1]).values
        assert len(back) == 1 and back[0] == value and type(back[0]) is type(value), value
    nan_words = shlex.split(refly_command("s.yaml", {"run": 0, "seed": 1, "set.x": math.nan}))
    assert math.isnan(parse_override(nan_words[-1]).values[0])


def test_a_set_value_holds_a_comma_in_quotes() -> None:
    # 'a,b' was split into 'a and b', neither YAML: no text with a comma could be set
    from formation.sweep import parse_override

    assert parse_override("""description='a,b',"c,\\"d",it's,e""").values == \
        ("a,b", 'c,"d', "it's", "e")
    assert parse_override("x=[1, 2],{a: 'x,]'},'it''s, so'").values == \
        ([1, 2], {"a": "x,]"}, "it's, so")


def test_the_re_fly_command_flies_a_row_of_non_finite_and_quoted_values(tmp_path) -> None:
    # --set radio.range_m=.inf flew; its re-fly command said radio.range_m=inf, refused as
    # text where a number belongs, and description="a: b" came back as a mapping
    out = tmp_path / "out"
    proc, rows, doc = _sweep_ok(SCENARIO, out, "--seeds", "1", "--set", "duration_s=2",
                                "--set", "radio.range_m=.inf,500",
                                "--set", "description='a: b $HOME'", "--no-progress")
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("re-fly a run alone"))
    row = next(r for r in doc["rows"]
               if r["run"] == doc["statistics"]["min_separation_m"]["worst_run"])
    assert row["set.radio.range_m"] == "inf"       # sweep.json's text for the number
    _refly_alone(line, row, tmp_path)


@pytest.mark.parametrize("option, expected", [
    ("radio.loss_probability=3", f"--set radio.loss_probability=3: {SCENARIO}:"),
    ("radio.lossprob=0.1", "radio.lossprob: unknown field"),
    ("radio.loss_probability=0.1,0.2", "run takes one value (a sweep takes a list)"),
    ("seed=3", "give the seed with --seed"),
    # the trim is checked as the flight is built: its error named the file's line (17 m/s
    # there), not the --set that put the start below the stall
    ("agents.0.initial.airspeed_mps=3",
     f"with --set agents.0.initial.airspeed_mps=3: {SCENARIO}:32: agents[0].initial: agent 1 "
     f"cannot start here"),
])
def test_a_bad_run_set_is_one_line_exit_2_nothing_written(tmp_path, option, expected) -> None:
    out = tmp_path / "run.mcap"
    proc = run_job_cli("run", [str(SCENARIO), "--set", option, "--out", str(out),
                               "--no-progress"])
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.startswith("formation run: ") and expected in proc.stderr, proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_long_bad_run_set_value_is_cut_short_in_the_error(tmp_path) -> None:
    # the prefix repeated the whole --set text: a 100 kB value, a 100 kB error line (the
    # schema's own message already cut the value short)
    out = tmp_path / "run.mcap"
    out.write_bytes(b"an earlier log")
    proc = run_job_cli("run", [str(SCENARIO), "--set", "name=" + "a" * 100_000,
                               "--out", str(out), "--no-progress"])
    assert proc.returncode == 2, proc.stderr[:500]
    assert proc.stderr.count("\n") == 1 and len(proc.stderr) < 1000, proc.stderr[:500]
    assert "(100005 characters): " in proc.stderr and "name: String should have at most" \
        in proc.stderr
    assert out.read_bytes() == b"an earlier log" and len(list(tmp_path.iterdir())) == 1


@pytest.mark.parametrize("tail, expected", [
    ("", "name: String should have at most 100 characters"),
    (",:", "value ':': expected <block end>"),
])
def test_a_long_bad_sweep_set_value_is_cut_short_in_the_error(tmp_path, tail, expected):
    # the grid's and parse_override's prefixes repeated the whole --set text: a 100 kB error
    out = tmp_path / "o"
    proc = run_job_cli("sweep", [str(SCENARIO), "--seeds", "1", "--set",
                                 "name=" + "a" * 100_000 + tail, "--out", str(out)])
    assert proc.returncode == 2, proc.stderr[:500]
    assert proc.stderr.count("\n") == 1 and len(proc.stderr) < 1000, proc.stderr[:500]
    assert "characters)" in proc.stderr and expected in proc.stderr, proc.stderr[:500]
    assert not out.exists()


def _laughs(levels: int) -> str:
    text, prev = "&a [1, 1, 1, 1, 1, 1, 1, 1, 1]", "a"
    for name in "bcdefghij"[:levels]:
        text += f", &{name} [{', '.join(['*' + prev] * 9)}]"
        prev = name
    return f"[{text}]"


@pytest.mark.parametrize("value, expected", [
    ("&a [*a]", "holds itself (an alias inside its own anchor)"),
    (_laughs(8), "more than 100000 values (aliases expanding without end?)"),
    ("[" * 5000 + "]" * 5000, "nested too deeply"),
    ("[" * 70 + "]" * 70, "nested more than 64 levels deep"),
])
def test_a_set_value_without_bounds_is_refused_as_the_file_would_be(tmp_path, value, expected):
    # the file's reading refuses these; --set took them: the sweep's error line then failed
    # (Circular reference detected), ran for minutes (nine levels of nine aliases) or raised
    # RecursionError in PyYAML's parser, a traceback from run and sweep alike
    out = tmp_path / "o"
    proc = run_job_cli("sweep", [str(SCENARIO), "--seeds", "1", "--set",
                                 f"description={value}", "--out", str(out)], timeout=60)
    assert proc.returncode == 2, proc.stderr[-500:]
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr[-500:]
    assert proc.stderr.startswith("formation sweep: --set ") and expected in proc.stderr
    assert not out.exists()


def test_the_table_records_the_scenario_file_and_versions_it_was_made_from(local_sweep):
    # sweep.json named the scenario only as typed: a table read after the file was edited
    # gave no sign that its rows could no longer be re-flown
    import hashlib

    import jsbsim

    from formation import __version__

    _, doc = _read(local_sweep)
    meta = doc["sweep"]
    assert meta["source_sha256"] == hashlib.sha256(SCENARIO.read_bytes()).hexdigest()
    assert (meta["formation_version"], meta["jsbsim_version"]) == (__version__,
                                                                   jsbsim.__version__)


def test_an_interrupted_run_s_figures_are_missing_not_the_worst(tmp_path) -> None:
    """A worker whose run alone got SIGINT or SIGTERM (a cluster draining a node, a kill
    of one worker) returns the summary of a flight cut short, status interrupted: its join
    time (none yet) made the report's worst join time "never" and its 1 s of packets the
    worst packets received, of a formation that joined in every run that flew."""
    from formation.orchestrator import Simulation
    from formation.scenario import LoadedScenario, Scenario, load_scenario
    from formation.sweep import Table, build_grid, make_jobs, parse_override, result_row, run_one
    from formation.yamlsrc import SourcedDocument

    loaded = load_scenario(SCENARIO)
    jobs = make_jobs(loaded, build_grid(loaded, [parse_override("duration_s=10")]), [1, 2],
                     None)
    completed = run_one(jobs[0])
    assert completed["status"] == "completed" and completed["join_time_s"] is not None

    def stop_after_1_s(t_s: float, _duration_s: float) -> None:
        if t_s >= 1.0:
            signal.raise_signal(signal.SIGINT)   # the run's own handler takes it as its stop

    job = jobs[1]
    cut = LoadedScenario(Scenario.model_validate(job["data"]),
                         SourcedDocument(data=job["data"], lines=job["lines"],
                                         source=job["source"]), Path(job["path"]))
    interrupted = Simulation(cut, log_path=None, log_writer="inline",
                             progress=stop_after_1_s).run().summary
    assert interrupted["status"] == "interrupted" and interrupted["join_time_s"] is None
    stats = Table.from_rows([result_row(jobs[0], completed),
                             result_row(job, interrupted)]).statistics()
    assert stats["join_time_s"] == {"median": pytest.approx(completed["join_time_s"]),
                                    "worst": pytest.approx(completed["join_time_s"]),
                                    "worst_run": 0, "worse_is": "higher", "missing": 1,
                                    "never": 0}
    assert stats["sim_time_s"]["worst"] == pytest.approx(10.0)
    assert stats["sim_time_s"]["missing"] == 1


def test_each_parameter_set_gets_its_own_statistics(local_sweep, tmp_path) -> None:
    # a grid's median and worst pooled every set's runs: comparing two settings (the point of
    # a robustness study) meant grouping sweep.csv by hand
    import statistics as st

    rows, doc = _read(local_sweep)
    by_set = doc["statistics_by_set"]
    assert [(e["parameters"], e["runs"]) for e in by_set] == [({"duration_s": 3}, 2),
                                                              ({"duration_s": 4}, 2)]
    for entry in by_set:
        mine = [float(r["min_separation_m"]) for r in rows
                if r["set.duration_s"] == str(entry["parameters"]["duration_s"])]
        s = entry["statistics"]["min_separation_m"]
        assert (s["median"], s["worst"]) == (st.median(mine), min(mine))
        assert entry["statistics"]["sim_time_s"]["median"] == entry["parameters"]["duration_s"]
    # one set: the pooled statistics are its own, nothing repeated
    out = tmp_path / "one"
    proc, rows, doc = _sweep_ok(SCENARIO, out, "--seeds", "2", "--set", "duration_s=2",
                                "--no-progress")
    assert "statistics_by_set" not in _read(out)[1]
    assert "by parameter set" not in proc.stdout


def test_parameter_sets_that_fly_the_same_runs_are_named(tmp_path) -> None:
    # a gain sweep whose values all flew the same flights (the command held at a limit) read
    # as three results; here a radio range beyond every distance, and one that cuts the link
    out = tmp_path / "out"
    proc, rows, doc = _sweep_ok(SCENARIO, out, "--seeds", "1", "--set", "duration_s=2",
                                "--set", "radio.range_m=1000,2000,3", "--no-progress")
    notes = [ln for ln in proc.stdout.splitlines() if ln.startswith("note: parameter sets")]
    assert notes == ["note: parameter sets flew the same runs, every figure equal for every "
                     "seed: radio.range_m=1000 = radio.range_m=2000 (the values changed "
                     "nothing here, e.g. a command held at a limit)"], proc.stdout
    rows, _ = _read(out)
    heard = [r["per_agent.1.radio_packets_received"] for r in rows]
    assert heard[0] == heard[1] != heard[2] == "0", heard  # 3 m: not named, it differs


def test_validate_checks_the_run_that_set_options_make(tmp_path) -> None:
    # validate took no --set, --seed or --duration: a set could only be checked by starting
    # the run, and a start it made untrimmable by a failed run
    ok = run_job_cli("validate", [str(SCENARIO), "--set", "duration_s=2", "--seed", "4"])
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.strip() == f"{SCENARIO}: ok (sine_pid: 3 agents, 2 s)"
    stall = run_job_cli("validate", [str(SCENARIO), "--set", "agents.0.initial.airspeed_mps=3"])
    assert stall.returncode == 2 and stall.stderr.count("\n") == 1, stall.stderr
    assert stall.stderr.startswith("formation validate: with --set "
                                   "agents.0.initial.airspeed_mps=3: ") and \
        "cannot trim level flight at 3.00 m/s" in stall.stderr, stall.stderr
    late = run_job_cli("validate", [str(SCENARIOS / "fault_radio_loss.yaml"), "--duration", "5"])
    assert late.returncode == 0 and "radio_silent at 40 s comes after the run's last tick " \
        "(4.99 s of 5 s)" in late.stderr, late.stderr
    bad = run_job_cli("validate", [str(SCENARIO), "--seed", "-1"])
    assert bad.returncode == 2 and "--seed" in bad.stderr, bad.stderr


def test_a_grid_loads_each_airframe_once_and_hashes_its_inputs_as_before() -> None:
    # every grid point loaded (parsed) each agent's airframe again to hash its inputs: 200
    # points of a 3-aircraft scenario spent 11.6 s there
    import hashlib

    from formation.airframe import load_airframe
    from formation.provenance import policy_paths, run_provenance
    from formation.scenario import load_scenario
    from formation.sweep import build_grid, parse_override, validate_document

    loaded = load_scenario(SCENARIO)
    airframes: dict = {}
    grid = build_grid(loaded, [parse_override("agents.0.airframe=ranger_ex,aerosonde"),
                               parse_override("duration_s=1,2")], airframes)
    assert len(grid) == 4 and sorted(airframes) == ["aerosonde", "ranger_ex"]
    for point in grid:
        # the hash as each point computed it before the cache: its airframes loaded afresh
        new = validate_document(loaded, point.data)
        fresh = {spec.airframe: load_airframe(spec.airframe) for spec in new.scenario.agents}
        meta, _ = run_provenance(new, fresh, policy_paths(new.scenario))
        assert point.inputs_sha256 == hashlib.sha256(
            json.dumps(meta, sort_keys=True).encode()).hexdigest(), point.params
    by_airframe = {dict(p.params)["agents.0.airframe"]: p.inputs_sha256 for p in grid}
    assert by_airframe["aerosonde"] != by_airframe["ranger_ex"]


def test_building_a_grid_loads_each_airframe_once(monkeypatch) -> None:
    # the check of every grid point, as formation run checks a scenario, loaded each agent's
    # airframe again (12 ms each, its gains.yaml parsed): half of a point's check, 200 points
    # of a 3-aircraft grid 7 s before the first run
    import formation.airframe
    from formation.scenario import load_scenario
    from formation.sweep import build_grid, parse_override

    real = formation.airframe.load_airframe
    loads: list[str] = []

    def counted(name, **kw):
        loads.append(name)
        return real(name, **kw)

    monkeypatch.setattr(formation.airframe, "load_airframe", counted)
    grid = build_grid(load_scenario(SCENARIO),
                      [parse_override("agents.0.airframe=ranger_ex,aerosonde"),
                       parse_override("radio.range_m=400,800,1600")])
    assert len(grid) == 6
    assert sorted(loads) == ["aerosonde", "ranger_ex"], loads


def test_the_table_records_the_identity_that_resume_compares(tmp_path) -> None:
    # sweep.json's seeds, --set values, inputs and --keep-logs are what --resume from it
    # compares with the new sweep's identity: the two were built by separate code, and a
    # spelling of one (1e-1, .inf) that the other did not share would refuse the same sweep
    from formation.scenario import load_scenario
    from formation.sweep import build_grid, parse_override, sweep_identity

    sets = ["duration_s=1", "radio.latency_s=1e-1", "radio.range_m=1e3,.inf"]
    _, rows, doc = _sweep_ok(SCENARIO, tmp_path / "out", "--seeds", "2", "--seed-start", "5",
                             "--workers", "2", "--no-progress",
                             *[w for s in sets for w in ("--set", s)])
    assert len(rows) == 4
    overrides = [parse_override(s) for s in sets]
    identity = sweep_identity(build_grid(load_scenario(SCENARIO), overrides), overrides,
                              [5, 6], keep_logs=False)
    assert {k: doc["sweep"][k] for k in identity} == identity
    assert identity["parameters"] == [
        {"path": "duration_s", "values": [1]},
        {"path": "radio.latency_s", "values": [0.1]},
        {"path": "radio.range_m", "values": [1000.0, "inf"]}]


@pytest.mark.parametrize("how", ["in_the_file", "in_a_set_value"])
def test_a_start_no_aircraft_can_fly_is_bad_input_before_any_run(how, tmp_path) -> None:
    """validate and run refuse a start below the stall speed (exit 2): the sweep flew every
    run of it to fail alone, each row an error, its table written, exit 1."""
    scenario = SCENARIO
    args = ["--seeds", "2"]
    if how == "in_the_file":
        scenario = tmp_path / "stall.yaml"
        scenario.write_text(SCENARIO.read_text().replace("airspeed_mps: 17.0",
                                                         "airspeed_mps: 3.0"))
    else:
        args += ["--set", "agents.0.initial.airspeed_mps=17,3"]
    out = tmp_path / "out"
    proc = run_job_cli("sweep", [str(scenario), *args, "--no-progress", "--out", str(out)],
                       cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, lines
    assert "agents[0].initial: agent 1 cannot start here" in lines[0], lines[0]
    assert "below the stall speed" in lines[0], lines[0]
    assert how == "in_the_file" or "--set agents.0.initial.airspeed_mps=3: " in lines[0]
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == (
        ["stall.yaml"] if how == "in_the_file" else [])


def test_the_trims_found_checking_the_starts_are_the_workers_own() -> None:
    """The sweep trims every start to check it; its workers then skip the search (~0.3 s an
    aircraft, most of a short run's start) and fly what they flew without it."""
    from formation.fdm import process_trim_cache
    from formation.scenario import load_scenario
    from formation.sweep import build_grid, make_jobs, parse_override, run_one

    loaded = load_scenario(SCENARIO)
    job = make_jobs(loaded, build_grid(loaded, [parse_override("duration_s=1")]), [1], None)[0]
    assert len(job["trims"]) == 3 and all(solution for _, solution in job["trims"])
    summaries = []
    for trims in (job["trims"], ()):
        process_trim_cache.cache_clear()   # a fresh worker's
        summaries.append(run_one({**job, "trims": trims}))
        cache = process_trim_cache()
        assert (cache.hits, cache.misses) == ((3, 0) if trims else (0, 3))
    process_trim_cache.cache_clear()
    timing = ("wall_time_s", "realtime_factor")
    with_trims, searched = ({k: v for k, v in s.items() if k not in timing} for s in summaries)
    assert with_trims == searched


@pytest.mark.parametrize("command", ["sweep", "plot"])
def test_an_empty_out_folder_is_refused_not_the_working_folder(tmp_path, command) -> None:
    """`--out ""` (a script's unset "$OUT") is Path("") == ".": the sweep wrote its table, and
    plot its figures, into the folder the command ran in. One line, exit 2, nothing there."""
    here = tmp_path / "cwd"
    here.mkdir()
    first = str(SCENARIO) if command == "sweep" else str(tmp_path / "none.mcap")
    args = [first, "--out", ""] + (["--seeds", "2"] if command == "sweep" else [])
    proc = run_job_cli(command, args, cwd=here)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--out: an empty path" in lines[0], proc.stderr
    assert list(here.iterdir()) == []


def test_a_star_sets_every_agent_and_is_one_axis_of_the_grid(tmp_path) -> None:
    """``agents.*.controller.speed.kp=0.05,0.4``: two parameter sets (one gain for the whole
    fleet each), not the 2^3 of three per-agent keys; each run flies as the three per-agent
    --set options would, and its re-fly command (quoted '*') flies it again."""
    out = tmp_path / "out"
    proc, rows, doc = _sweep_ok(SCENARIO, out, "--seeds", "1", "--set", "duration_s=3",
                                "--set", "agents.*.controller.speed.kp=0.05,0.4",
                                "--workers", "2", "--no-progress")
    assert [r["set.agents.*.controller.speed.kp"] for r in rows] == ["0.05", "0.4"]
    assert rows[0]["steady_state_error_m"] != rows[1]["steady_state_error_m"]
    for row in doc["rows"]:
        summary = tmp_path / f"each{row['run']}.json"
        kp = row["set.agents.*.controller.speed.kp"]
        each = run_job_cli("run", [str(SCENARIO), "--seed", str(row["seed"]), "--no-log",
                                   "--no-progress", "--summary", str(summary),
                                   "--set", "duration_s=3",
                                   *[a for i in range(3)
                                     for a in ("--set", f"agents.{i}.controller.speed.kp={kp}")]])
        assert each.returncode == 0, each.stderr
        figures = json.loads(summary.read_text())
        for key in ("min_separation_m", "steady_state_error_m"):
            assert figures[key] == row[key], key
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("re-fly a run alone"))
    assert "--set 'agents.*.controller.speed.kp=" in line
    run = doc["statistics"]["min_separation_m"]["worst_run"]
    _refly_alone(line, next(r for r in doc["rows"] if r["run"] == run), tmp_path)


def _unread_sweep(scenario: Path, out: Path, seeds: int, duration_s: float):
    """A sweep on 2 workers whose stdout and stderr readers left before its first line; it
    must still succeed, every run completed: (the CSV rows, sweep.json)."""
    proc = popen_cli_unread(["sweep", str(scenario), "--seeds", str(seeds), "--set",
                             f"duration_s={duration_s}", "--workers", "2", "--out", str(out)])
    assert proc.wait(timeout=300) == 0
    rows, doc = _read(out)
    assert [r["status"] for r in rows] == ["completed"] * seeds
    return rows, doc


def test_a_sweep_whose_messages_nobody_reads_still_writes_its_table(tmp_path) -> None:
    """``formation sweep ... 2>&1 | head -1``: the reader left, the next line (its warning, a
    progress line) raised BrokenPipeError, and the sweep abandoned its runs, wrote no table
    and exited 0. The table is the sweep's output; its lines only tell of it."""
    out = tmp_path / "out"
    _, doc = _unread_sweep(SCENARIO, out, 3, 2)
    assert doc["sweep"]["runs_done"] == 3 and not (out / "sweep.journal.jsonl").exists()


def test_a_controller_that_prints_in_a_sweep_nobody_reads_still_flies(tmp_path) -> None:
    """A lab's controller printing as it flies, in a sweep's workers, with the reader gone:
    the print raised BrokenPipeError in the worker and every run ended controller_failed."""
    import shutil
    (tmp_path / "controllers").mkdir()
    shutil.copy(SCENARIOS / "controllers" / "pursuit.py", tmp_path / "controllers")
    (tmp_path / "controllers" / "chatty.py").write_text(
        "import importlib.util, pathlib\n"
        "spec = importlib.util.spec_from_file_location(\n"
        "    'pursuit', pathlib.Path(__file__).with_name('pursuit.py'))\n"
        "pursuit = importlib.util.module_from_spec(spec)\n"
        "spec.loader.exec_module(pursuit)\n\n\n"
        "class Chatty(pursuit.PursuitController):\n"
        "    def step(self, inp):\n"
        "        out = super().step(inp)\n"
        "        print(f'{inp.time_s:.2f} {out.commands.airspeed_mps:.2f}', flush=True)\n"
        "        return out\n")
    scenario = tmp_path / "chatty.yaml"
    scenario.write_text((SCENARIOS / "sine_python.yaml").read_text().replace(
        "controllers/pursuit.py:PursuitController", "controllers/chatty.py:Chatty"))
    _unread_sweep(scenario, tmp_path / "out", 2, 1)
