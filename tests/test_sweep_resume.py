"""``formation sweep --resume``: a sweep killed (SIGKILL: no table written) or interrupted
(a table of the runs done) is finished by flying only the runs it lacks, and its table is then
the table of the same sweep flown straight through, byte for byte; a resume against other
inputs is refused."""

from __future__ import annotations

import csv
import json
import os
import signal
import time
from pathlib import Path

import pytest

from conftest import SCENARIOS
from job_support import run_job_cli
from test_sweep import _live_in_group, _processes, _sweep_process

SCENARIO = SCENARIOS / "sine_pid.yaml"
JOURNAL = "sweep.journal.jsonl"
# 6 runs of 2 s that differ by seed (GPS noise), one at a time so that a kill lands mid-sweep
SWEEP = ["--seeds", "3", "--set", "duration_s=2", "--set", "sensors.gps.sigma_m=0.5,1.5",
         "--workers", "1"]


def _sweep(out: Path, *extra: str):
    return run_job_cli("sweep", [str(SCENARIO), *SWEEP, *extra, "--no-progress",
                                 "--out", str(out)])


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("resume") / "straight"
    proc = _sweep(out)
    assert proc.returncode == 0, proc.stderr
    assert not (out / JOURNAL).exists()          # the table holds every row: no journal left
    return out


def _journal_rows(out: Path) -> int:
    try:
        return max(0, len((out / JOURNAL).read_text().splitlines()) - 1)  # the header
    except FileNotFoundError:
        return 0


def _killed_after(out: Path, rows: int, *, keep_logs: bool = False) -> None:
    """Start the sweep and SIGKILL its whole group once ``rows`` runs are in its journal."""
    with _sweep_process(out, *SWEEP, keep_logs=keep_logs) as proc:
        deadline = time.monotonic() + 120
        while _journal_rows(out) < rows:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the runs did not finish"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        # a killed worker is not gone the instant its parent is reaped: on a loaded host
        # one was seen still exiting (freeing its JSBSim instances) a moment later
        deadline = time.monotonic() + 10
        while _live_in_group(proc.pid):
            assert time.monotonic() < deadline, _live_in_group(proc.pid)
            time.sleep(0.02)
    assert not (out / "sweep.csv").exists() and 2 <= _journal_rows(out) < 6


def test_a_killed_sweep_resumed_is_the_straight_sweep(straight, tmp_path) -> None:
    out = tmp_path / "killed"
    _killed_after(out, 2)
    done = _journal_rows(out)
    # without --resume the journal is an earlier sweep, like a table
    refused = _sweep(out)
    assert refused.returncode == 2 and "--resume" in refused.stderr, refused.stderr
    proc = _sweep(out, "--resume")
    assert proc.returncode == 0, proc.stderr
    assert f"resumed: {done} of 6 runs from the earlier sweep, {6 - done} flown now" \
        in proc.stdout
    assert (out / "sweep.csv").read_bytes() == (straight / "sweep.csv").read_bytes()
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["rows"] == json.loads((straight / "sweep.json").read_text())["rows"]
    assert doc["sweep"]["runs_reused"] == done and doc["sweep"]["runs_done"] == 6
    assert not (out / JOURNAL).exists()
    # resumed again, nothing is left to fly: the same table
    again = _sweep(out, "--resume")
    assert again.returncode == 0 and "resumed: 6 of 6 runs" in again.stdout, again.stderr
    assert (out / "sweep.csv").read_bytes() == (straight / "sweep.csv").read_bytes()


def test_an_interrupted_sweeps_table_is_resumed_too(straight, tmp_path) -> None:
    out = tmp_path / "interrupted"
    with _sweep_process(out, *SWEEP, keep_logs=False) as proc:
        deadline = time.monotonic() + 120
        while _journal_rows(out) < 2:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)
        proc.communicate(timeout=120)
    assert proc.returncode == 130
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["sweep"]["interrupted"] and not (out / JOURNAL).exists()
    proc = _sweep(out, "--resume")
    assert proc.returncode == 0, proc.stderr
    assert (out / "sweep.csv").read_bytes() == (straight / "sweep.csv").read_bytes()
    assert not json.loads((out / "sweep.json").read_text())["sweep"]["interrupted"]


def test_kept_logs_are_kept_and_the_killed_runs_flown_again(straight, tmp_path) -> None:
    out = tmp_path / "logs_kept"
    _killed_after(out, 2, keep_logs=True)
    # the runs in the journal: one whose log was renamed just before the kill, with its row
    # not yet journalled, is flown again, as a run in flight is
    journalled = [json.loads(line)["log"] for line in
                  (out / JOURNAL).read_text().splitlines()[1:] if line.endswith("}")]
    before = {Path(p).name: Path(p).stat().st_ino for p in journalled}
    assert len(before) >= 2
    refused = _sweep(out, "--resume")    # the earlier sweep kept its logs, this one would not
    assert refused.returncode == 2 and "--keep-logs" in refused.stderr, refused.stderr
    proc = _sweep(out, "--resume", "--keep-logs")
    assert proc.returncode == 0, proc.stderr
    logs = sorted(p.name for p in (out / "logs").iterdir())
    assert logs == [f"run{i:04d}-seed{1 + i % 3}.mcap" for i in range(6)], logs
    # the finished runs' logs are the ones they wrote, not flown again
    assert all((out / "logs" / n).stat().st_ino == ino for n, ino in before.items())
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    straight_rows = json.loads((straight / "sweep.json").read_text())["rows"]
    assert [{k: v for k, v in r.items() if k != "log"} for r in rows] == \
        [{k: v for k, v in r.items() if k != "log"} for r in straight_rows]


@pytest.mark.parametrize("change, expected", [
    (["--seeds", "4"], "seeds"),
    (["--set", "sensors.gps.sigma_m=0.5,2.5"], "sensors.gps.sigma_m"),
    (["--force"], "--resume and --force"),
])
def test_a_resume_with_other_inputs_is_refused(tmp_path, change, expected) -> None:
    out = tmp_path / "other"
    _killed_after(out, 2)
    journal = (out / JOURNAL).read_bytes()
    args = [str(SCENARIO), *SWEEP, *change, "--resume", "--no-progress", "--out", str(out)]
    # a later --seeds or --set replaces the earlier one of SWEEP (argparse: last wins for
    # --seeds; --set of a key given twice is refused, so rebuild the list)
    if change[0] == "--set":
        args = [str(SCENARIO), "--seeds", "3", "--set", "duration_s=2", *change,
                "--workers", "1", "--resume", "--no-progress", "--out", str(out)]
    proc = run_job_cli("sweep", args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in proc.stderr, lines
    assert (out / JOURNAL).read_bytes() == journal and not (out / "sweep.csv").exists()


def test_an_edited_scenario_is_not_resumed(tmp_path) -> None:
    scenario = tmp_path / "mine.yaml"
    scenario.write_text(SCENARIO.read_text())
    out = tmp_path / "edited"
    args = [str(scenario), "--seeds", "2", "--set", "duration_s=1", "--no-progress",
            "--out", str(out)]
    # a finished table, then the file changes under it
    assert run_job_cli("sweep", args).returncode == 0
    scenario.write_text(SCENARIO.read_text().replace("sigma_m: 0.0", "sigma_m: 0.5"))
    proc = run_job_cli("sweep", [*args, "--resume"])
    assert proc.returncode == 2 and "inputs" in proc.stderr, proc.stderr


def test_resume_into_an_empty_folder_flies_the_whole_sweep(straight, tmp_path) -> None:
    proc = _sweep(tmp_path / "fresh", "--resume")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "fresh" / "sweep.csv").read_bytes() == \
        (straight / "sweep.csv").read_bytes()



def _damaged(doc: dict) -> list[tuple[str, dict]]:
    """Hand-edited or torn copies of a finished sweep.json, each with its rows spoiled."""
    cases = []
    for what, edit in [("a row not a mapping", lambda rows: rows.__setitem__(0, 5)),
                       ("a row without its status", lambda rows: rows[0].pop("status")),
                       ("a run past the sweep's", lambda rows: rows[0].__setitem__("run", 99)),
                       ("a run as text", lambda rows: rows[0].__setitem__("run", "0")),
                       ("another run's seed", lambda rows: rows[1].__setitem__("seed", 7)),
                       ("a run twice", lambda rows: rows.__setitem__(1, dict(rows[0])))]:
        copy = json.loads(json.dumps(doc))
        edit(copy["rows"])
        cases.append((what, copy))
    return cases


def test_a_damaged_earlier_table_or_journal_is_one_line(straight, tmp_path) -> None:
    doc = json.loads((straight / "sweep.json").read_text())
    header = {"journal": 1, **{k: doc["sweep"][k] for k in
                               ("inputs_sha256", "seeds", "parameters", "keep_logs")}}
    for what, copy in _damaged(doc):
        for kind in ("sweep.json", JOURNAL):
            out = tmp_path / f"{len(list(tmp_path.iterdir()))}"
            out.mkdir()
            if kind == JOURNAL:
                text = "".join(json.dumps(x) + "\n" for x in [header, *copy["rows"]])
            else:
                text = json.dumps(copy)
            (out / kind).write_text(text)
            proc = _sweep(out, "--resume")
            assert proc.returncode == 2, (what, kind, proc.stderr)
            lines = proc.stderr.strip().splitlines()
            assert len(lines) == 1 and "damaged row" in lines[0] and kind in lines[0], \
                (what, kind, lines)
            assert sorted(p.name for p in out.iterdir()) == [kind], (what, kind)
            assert (out / kind).read_text() == text
    # a journal whose first line is JSON but no header
    out = tmp_path / "no_header"
    out.mkdir()
    for first in ("5", "null", "[1]"):
        (out / JOURNAL).write_text(first + "\n")
        proc = _sweep(out, "--resume")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert f"{JOURNAL}:1:" in proc.stderr and len(proc.stderr.splitlines()) == 1


def test_a_resumed_inf_set_value_reflies_as_inf(tmp_path) -> None:
    # the journal and table hold .inf as "inf": a reused row's re-fly command said
    # radio.range_m=inf, which formation run reads as text and refuses
    args = [str(SCENARIO), "--seeds", "1", "--set", "duration_s=1",
            "--set", "radio.range_m=.inf,500", "--no-progress", "--out", str(tmp_path / "s")]
    first = run_job_cli("sweep", args)
    assert first.returncode == 0, first.stderr
    again = run_job_cli("sweep", [*args, "--resume"])
    assert again.returncode == 0 and "resumed: 2 of 2" in again.stdout, again.stderr

    def refly(out: str) -> str:
        return next(line for line in out.splitlines() if line.startswith("re-fly"))

    assert "radio.range_m=.inf" in refly(first.stdout)
    assert refly(again.stdout) == refly(first.stdout)


def test_a_resume_from_another_folder_tables_its_own_log_paths(tmp_path) -> None:
    # the reused rows kept the earlier sweep's log paths, spelt as its --out was and relative
    # to its working folder: resumed from elsewhere they named no file
    first_cwd, other_cwd = tmp_path / "a", tmp_path / "b"
    first_cwd.mkdir()
    other_cwd.mkdir()
    args = [str(SCENARIO), "--seeds", "2", "--set", "duration_s=1", "--keep-logs",
            "--no-progress"]
    proc = run_job_cli("sweep", [*args, "--out", "s"], cwd=first_cwd)
    assert proc.returncode == 0, proc.stderr
    out = os.path.relpath(first_cwd / "s", other_cwd)
    proc = run_job_cli("sweep", [*args, "--out", out, "--resume"], cwd=other_cwd)
    assert proc.returncode == 0 and "resumed: 2 of 2" in proc.stdout, proc.stderr
    rows = json.loads((first_cwd / "s" / "sweep.json").read_text())["rows"]
    assert [r["log"] for r in rows] == [f"{out}/logs/run0000-seed1.mcap",
                                        f"{out}/logs/run0001-seed2.mcap"]
    assert all((other_cwd / r["log"]).is_file() for r in rows)


def test_resume_over_run_logs_without_a_table_is_refused(tmp_path) -> None:
    # nothing says whose the logs are: a sweep without --resume refuses them, and --resume
    # flew the whole sweep over them, replacing run0000 and deleting the other
    out = tmp_path / "logs_only"
    (out / "logs").mkdir(parents=True)
    for name in ("run0000-seed1.mcap", "run0007-seed9.mcap"):
        (out / "logs" / name).write_text("not this sweep's")
    proc = _sweep(out, "--resume", "--keep-logs")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "2 run logs in logs/" in lines[0] and "--force" in lines[0], lines
    assert sorted(p.name for p in out.iterdir()) == ["logs"]
    assert all(p.read_text() == "not this sweep's" for p in (out / "logs").iterdir())


def test_a_table_that_did_not_record_its_inputs_is_not_resumed(straight, tmp_path) -> None:
    """A sweep.json of a formation sweep from before the inputs were recorded: the same
    options cannot help, so the message says what can."""
    import shutil

    out = tmp_path / "old"
    shutil.copytree(straight, out)
    doc = json.loads((out / "sweep.json").read_text())
    del doc["sweep"]["inputs_sha256"]
    (out / "sweep.json").write_text(json.dumps(doc))
    proc = _sweep(out, "--resume")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().endswith(
        "did not record its inputs, so it cannot be resumed: give another --out, or --force "
        "to replace it"), proc.stderr


def test_a_kept_run_whose_log_was_deleted_is_flown_again(tmp_path) -> None:
    # --resume kept every finished row, so a run whose log had been deleted since (space made
    # by hand, a log moved away to open it elsewhere) stayed in the table, naming a log that
    # was not there, and nothing said so.
    out = tmp_path / "deleted"
    proc = _sweep(out, "--keep-logs")
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    gone = Path(rows[1]["log"])
    gone = gone if gone.is_absolute() else Path.cwd() / gone
    assert gone.is_file(), gone
    kept = {p.name: p.stat().st_ino for p in (out / "logs").iterdir() if p != gone}
    gone.unlink()
    proc = _sweep(out, "--resume", "--keep-logs")
    assert proc.returncode == 0, proc.stderr
    assert "resumed: 5 of 6 runs from the earlier sweep, 1 flown now" in proc.stdout, proc.stdout
    assert f"{gone.name} is not there" in proc.stderr, proc.stderr
    assert gone.is_file()
    # the others are the logs they were, not flown again; the table is the same
    assert all((out / "logs" / n).stat().st_ino == ino for n, ino in kept.items())
    again = json.loads((out / "sweep.json").read_text())["rows"]
    assert [{k: v for k, v in r.items()} for r in again] == rows


def _workers_of(pid: int) -> list[int]:
    """The local backend's worker processes of sweep ``pid`` (spawned: spawn_main)."""
    found = []
    for child, fields in _processes():
        if int(fields[1]) != pid:
            continue
        try:
            if b"spawn_main" in (Path("/proc") / str(child) / "cmdline").read_bytes():
                found.append(child)
        except OSError:
            continue
    return found


def _running(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def test_a_sweep_killed_alone_takes_its_workers_with_it(tmp_path) -> None:
    """SIGKILL of the sweep's process alone (an out-of-memory kill, ``kill -9 PID``), not of
    its group: its workers flew their runs on, orphans writing those runs' logs, while a
    ``--resume`` (the claim dropped with the parent) flew the same runs into the same names:
    its row came out ``error`` (FileNotFoundError renaming the log). The workers now die
    with the parent, and the resume flies the sweep."""
    out = tmp_path / "alone"
    args = ["--seeds", "2", "--set", "duration_s=300", "--set", "sensors.gps.sigma_m=1.5",
            "--workers", "2"]
    with _sweep_process(out, *args) as proc:
        deadline = time.monotonic() + 120
        while len(list(out.rglob("*.mcap.partial"))) < 2:   # both workers flying
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the runs did not start"
            time.sleep(0.05)
        workers = _workers_of(proc.pid)
        assert len(workers) == 2, workers
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 3.0   # a run of 300 s flies for several seconds more
        while any(_running(w) for w in workers):
            assert time.monotonic() < deadline, "the workers outlived their sweep"
            time.sleep(0.02)
    with _sweep_process(out, *args, "--resume") as proc:
        stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["status"] for r in rows] == ["completed", "completed"], rows
