"""``formation sweep SCENARIO --seeds N [--set path.to.key=v1,v2,...]``: many runs, one table.

The scenario is flown for every combination of the ``--set`` values (their cartesian
product) and every seed. ``path.to.key`` addresses the scenario *document* as written, list
items by number (``agents.0.controller.speed.kp``) or all at once with ``*``
(``agents.*.controller.speed.kp``: one grid axis, the whole fleet's gain); values are YAML scalars (``0.1``,
``true``, ``[0, 5, 0]``), separated by commas outside brackets. Every overridden document is
validated with the real schema, airframes and controllers before the first run starts, so a
typo is one line and exit 2 with nothing run or written.

Each run's summary becomes one row of ``DIR/sweep.csv`` and ``DIR/sweep.json``: the run
number, seed, parameters, status, and every scalar figure of the summary flattened to a
dotted name (``per_agent.1.steady_state_error_m``; list items by number). Rows are in grid
order then seed order, whatever order the runs finished in, and wall-clock figures are kept
out of the rows, so the same sweep gives the same table on every backend. A run that fails
(``aircraft_lost``; ``controller_failed``, its ``error`` the line ``formation run`` prints; or
an exception in its worker or the death of that worker: status ``error``) is a row with its
status; the sweep goes on and exits 1 at the end. A run whose others flew on after an aircraft
was lost (``continue_on_aircraft_loss``) is ``completed`` with ``aircraft_lost`` above 0: the
report counts and lists such runs and adds the figure to its lines by parameter set, and
``formation plot`` draws them as "completed, aircraft lost".

For every numeric figure the median and the worst value over the runs are printed and stored
in sweep.json. "Worst" is the lowest value for figures where more is better (separations,
packets received, simulated time, agents alive) and the highest for everything else (errors,
times to join, drop counts); a figure that is missing in a run (a failed run's, the NaN
``min_separation_m`` of a lone aircraft, every figure of a run ``interrupted`` on its own or
``controller_failed``) is counted as ``missing``. The time of an event that may never happen (``join_time_s``; a fault's ``recovery_time_s``, where the fault ended
within the run) has no value in a run where it never did: the worst outcome, not a gap. Its statistics count
such runs as ``never``; if any, the worst is ``never`` (``null`` in sweep.json, with
``worst_run`` the first such run), and the median counts them as later than any time (``never``
or ``null`` when it falls on one). Its cell in the table stays empty (``null``), as in the
run's own summary; the run's status tells a run that never joined (``completed``) from one
that failed (``error``).

An ``--out`` folder that holds an earlier sweep (``sweep.csv``, ``sweep.json`` or run logs
``logs/runNNNN-seedS.mcap``) is bad input, refused before anything runs or is written, unless
``--force`` is given (as ``formation repair --force`` overwrites its ``--out``). With
``--force`` the sweep replaces the earlier one when it ends (interrupted too, once a run has
finished): the table is replaced; with ``--keep-logs`` the earlier sweep's run logs are
removed, so the folder holds this table's runs only; without, they are left and the report
says they are not this table's. After an interrupt, the earlier sweep's logs that carry the names of runs this one never
finished are not this table's (told apart by inode, not by name), and the logs of the runs the
interrupt cut short (closed and indexed, as ``formation run`` leaves them; each replaced the
earlier log of its name) are kept and named as such in the report. Outputs are written to
``*.partial`` files and renamed at the end, so a failed start (unreachable Ray) leaves an
earlier sweep's files untouched. A sweep holds its ``--out`` from before its first run to its
end (an flock on ``DIR/.sweep.lock``, which the kernel drops when the process ends, killed
too): another sweep into that folder meanwhile is refused, ``--force`` or not, as bad input.

A sweep has at most ``MAX_RUNS`` (100 000) runs; more is bad input, refused before anything is
built. Ctrl-C or SIGTERM stops the sweep (exit 130): nothing more starts and the runs in flight are
ended and left out. If any run had finished, the table holds those runs and sweep.json's
``sweep`` block says ``"interrupted": true`` with ``runs_done`` of ``runs_planned``.

Each finished run's row is also appended to ``DIR/sweep.journal.jsonl`` (a header naming the
sweep, then a JSON row a line, flushed), which is removed once the table is written: a sweep
killed outright writes no table, and its journal is what is left of its runs. ``--resume``
finishes a killed or interrupted sweep (or re-tables a complete one): the rows of its journal,
else of its sweep.json, are kept (an ``interrupted`` or ``error`` run is flown again), the
other runs are flown, and the table is the one the sweep flown straight through makes. Only a
sweep of the same inputs (``sweep_identity``: every file its runs read and the versions, as
each run's log provenance lists them, the ``--set`` values, the seeds and ``--keep-logs``) is
resumed; any other is bad input, nothing touched. With nothing earlier in ``--out``,
``--resume`` flies the whole sweep.

Non-finite numbers (a ``--set radio.range_m=.inf``, the NaN ``min_separation_m`` of a lone
aircraft) are the strings ``"inf"``, ``"-inf"`` and ``"nan"`` in sweep.json, which has no
such numbers (strict JSON parsers reject ``Infinity``), and the same text in sweep.csv:
``float()`` reads either back. Median and worst are taken over the finite values only.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import csv
import fcntl
import hashlib
import io
import itertools
import json
import math
import os
import re
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from formation.backends import (BatchInterrupted, JobFailure, StderrProgress, add_arguments,
                                check_backend, default_workers, run_jobs, spec_from_args)
from formation.errors import EXIT_FLIGHT_FAILED, EXIT_OK, ConfigError
from formation.outputs import folder_path

# Summary keys that are not figures of the flight: wall-clock figures differ between runs of
# the same seed (they would make the table backend-dependent); events are a log, not numbers.
EXCLUDED_KEYS = ("wall_time_s", "realtime_factor", "events", "scenario", "seed", "status")
# Figures where a lower value is the worse one (substring match on the dotted name).
LOWER_IS_WORSE = ("separation_m", "angular_separation_deg", "packets_received", "sim_time_s",
                  "agents_alive")
# Larger sweeps are split by the caller: the job list, the table and sweep.json are held in
# memory (100 000 runs of a 3-aircraft scenario make a sweep.json of some hundreds of MB)
MAX_RUNS = 100_000
# Figures that identify rather than measure, or that no value makes worse (packets sent
# follow from the radio rate and the time flown): no median or worst. The final gaps'
# k-th column is a different pair of aircraft from run to run (bearing order), so its
# median mixed them; final_min_angular_separation_deg is their aggregate.
NOT_MEASURES = ("min_separation_pair", "min_separation_time_s", ".lost", "radio.sent",
                "final_angular_separations_deg.")
# A fault's own description in the summary (which fault, on whom, when): the scenario's
# input, not a result; a grid over faults.0.start_s reported the latest start as "worst".
FAULT_FIELDS = re.compile(r"faults\.\d+\.(index|agent|start_s|end_s)")
# Times of an event that may never happen: no value in a run that flew means it never did,
# the worst outcome, not a gap (the report said "worst 7.1 s" of join times while a run never
# joined). A fault's recovery only where the fault has an end to recover from (group 1).
NEVER_IS_WORST = re.compile(r"join_time_s|faults\.(\d+)\.agents\.(\d+)\.recovery_time_s")
# Statuses of a run whose figures are of a flight cut short, not an outcome: a worker stopped
# on its own (SIGTERM of a draining node) returned 1 s of a 10 s flight, whose join time (none
# yet) was the sweep's worst "never" and its packets the worst packets received. A user
# controller's failure (its code's bug, at whatever time) is no outcome of the flight either.
CUT_SHORT = ("interrupted", "controller_failed")


@dataclass(frozen=True)
class Override:
    text: str                  # as typed, for error messages
    path: tuple[str, ...]      # dotted parts
    values: tuple[Any, ...]    # parsed YAML scalars, in the order given


# ----------------------------------------------------------------------------- command

def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario YAML file")
    parser.add_argument("--seeds", type=int, required=True, metavar="N",
                        help="runs per parameter set, seeds S, S+1, ..., S+N-1")
    parser.add_argument("--seed-start", type=int, metavar="S",
                        help="first seed (default: the scenario's seed)")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=V1,V2,...",
                        dest="overrides",
                        help="scenario key to vary (repeatable; the grid is the cartesian "
                             "product), e.g. agents.0.controller.speed.kp=0.02,0.05")
    add_arguments(parser)
    parser.add_argument("--out", type=folder_path, metavar="DIR",
                        help="output folder (default logs/sweep-<scenario name>); one that "
                             "holds an earlier sweep's table or run logs is refused "
                             "unless --force is given; one another sweep is writing is "
                             "refused, --force or not")
    parser.add_argument("--force", action="store_true",
                        help="replace an earlier sweep's table in --out when this one ends "
                             "(interrupted too, once a run has finished); with --keep-logs "
                             "its run logs are removed, without they are named in the report "
                             "as not this table's")
    parser.add_argument("--resume", action="store_true",
                        help="finish an earlier sweep of the same inputs and options into "
                             "--out that was killed or interrupted: its finished runs (and "
                             "their logs) are kept and only the others are flown; the table "
                             "is then the one the sweep flown straight through makes. With "
                             "nothing earlier in --out, the whole sweep is flown")
    parser.add_argument("--keep-logs", action="store_true",
                        help="keep each run's MCAP log in DIR/logs (about 55 kB per "
                             "simulated second of a three-aircraft run: 200 runs of 800 s "
                             "are ~9 GB)")
    parser.add_argument("--no-progress", action="store_true", help="no progress on stderr")


def execute(args: argparse.Namespace) -> int:
    from formation.scenario import load_scenario

    backend = spec_from_args(args)
    if args.resume and args.force:
        raise ConfigError("--resume and --force: one keeps the earlier sweep's runs, the "
                          "other replaces them", field="--resume")
    if args.seeds < 1:
        raise ConfigError("--seeds must be at least 1", field="seeds")
    loaded = load_scenario(args.scenario)
    overrides = [parse_override(text) for text in args.overrides]
    refuse_repeated_keys(overrides)
    n_sets = math.prod(len(o.values) for o in overrides)
    if n_sets * args.seeds > MAX_RUNS:   # before the seeds, the grid or a job is made
        raise ConfigError(f"{n_sets} parameter sets x {args.seeds} seeds is more than the "
                          f"{MAX_RUNS} runs a sweep may have", field="seeds")
    start = args.seed_start if args.seed_start is not None else loaded.scenario.seed
    seeds = list(range(start, start + args.seeds))
    if not (0 <= seeds[0] and seeds[-1] < 2**31):
        raise ConfigError("seeds must lie in [0, 2^31)", field="seed-start")
    grid = build_grid(loaded, overrides)          # validates every combination: may raise
    check_backend(backend)                        # Ray missing or unreachable: raises here
    name = loaded.scenario.name
    out_dir = args.out or Path("logs") / f"sweep-{name}"
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("--out exists and is not a folder", source=str(out_dir))
    identity = sweep_identity(grid, overrides, seeds, keep_logs=args.keep_logs)
    # before the claim, so that a refused sweep writes nothing at all
    try:
        _earlier_sweep(args, out_dir, identity)
    except ConfigError:
        # what a sweep in flight has written so far (its journal, its logs) is not an
        # earlier sweep to --resume or --force: it is still being written
        _refuse_claimed(out_dir)
        raise
    with claim_out(out_dir):
        # again: an earlier sweep may have ended (or been killed) between the check and claim
        reused = _earlier_sweep(args, out_dir, identity)
        return _sweep(args, backend, loaded, grid, seeds, out_dir, identity, reused)


def _earlier_sweep(args: argparse.Namespace, out_dir: Path, identity: dict) -> dict[int, dict]:
    """The rows that --resume keeps of the earlier sweep in ``out_dir`` (none without it);
    bad input if it cannot be resumed, or (without --resume or --force) if there is one."""
    if args.resume:
        reused = earlier_runs(out_dir, identity)
        _refuse_unresumable(out_dir)
        return reused
    if not args.force:
        _refuse_earlier_sweep(out_dir)
    return {}


def _sweep(args: argparse.Namespace, backend, loaded, grid: list[GridPoint],
           seeds: list[int], out_dir: Path, identity: dict, reused: dict[int, dict]) -> int:
    """The runs and the table of a sweep whose input is checked and whose --out is held;
    ``reused``: the rows of an earlier sweep of the same inputs (``--resume``), by run."""
    name = loaded.scenario.name
    for line in dict.fromkeys(w for point in grid for w in point.late_events):
        print(f"formation sweep: {line}", file=sys.stderr, flush=True)
    note = _same_run_note(name, grid, len(seeds))
    if note:  # before the runs: a long sweep of identical runs can still be stopped
        print(f"formation sweep: warning: {note}", file=sys.stderr, flush=True)
    jobs = make_jobs(loaded, grid, seeds, out_dir / "logs" if args.keep_logs else None)
    # a --set value as the grid has it: the journal and table hold .inf as the text "inf"
    # (strict JSON), and a reused row's re-fly command said radio.range_m=inf, a string
    reused = {r: _with_params(row, jobs[r]) for r, row in reused.items()}
    for r in [r for r in sorted(reused) if jobs[r]["log_path"] and
              not Path(jobs[r]["cwd"], jobs[r]["log_path"]).is_file()]:
        # deleted since (space made by hand, moved away to open elsewhere): its row would
        # name a log that is not there
        print(f"formation sweep: run {r}'s log {Path(jobs[r]['log_path']).name} is not "
              "there: it flies again", file=sys.stderr, flush=True)
        del reused[r]
    todo = [job for job in jobs if job["run"] not in reused]
    # A cluster at --address runs as many at once as it has CPUs, not this machine's count
    # or --workers (which only sizes a Ray instance started here): not known here, so None.
    workers = None if backend.address else \
        min(backend.workers or default_workers(), max(1, len(todo)))
    progress = StderrProgress(f"sweep {name}", enabled=not args.no_progress)
    _prepare_out(out_dir, args.keep_logs)
    before = _log_files(out_dir / "logs")
    rows_by_run = dict(reused)
    journal = Journal(out_dir / JOURNAL, identity, [reused[r] for r in sorted(reused)])

    def journalled(i: int, result: Any) -> None:
        row = result_row(todo[i], result)
        rows_by_run[row["run"]] = row
        journal.add(row)

    t0 = time.perf_counter()
    interrupted = None
    try:
        results = run_jobs(run_one, todo, backend, progress=progress,
                           on_result=journalled) if todo else []
    except BatchInterrupted as exc:
        # Hours of a long sweep are not thrown away for a Ctrl-C: the runs that finished
        # are tabled (marked as a partial sweep), then the command ends as interrupted.
        interrupted = exc
        results = exc.results
    wall_s = time.perf_counter() - t0
    # in run order, as a sweep flown straight through has them: the table's columns are in
    # the order the rows first name them
    rows = [rows_by_run[r] for r in sorted(rows_by_run)]
    if interrupted is not None and not rows:
        journal.remove()
        raise interrupted
    # The table is replaced, so the logs of an earlier sweep into this folder would sit beside
    # this one's with nothing to tell them apart: removed when this sweep keeps its own logs
    # (a folder of mixed runs), named otherwise (not deleted unasked: they may be all that
    # is left of a long sweep). A resumed sweep's earlier runs are this table's.
    finished = [jobs[r] for r in sorted(reused)] + \
        [job for job, res in zip(todo, results) if res is not None]
    earlier, cut_short = _stale_logs(out_dir / "logs", finished, before)
    if args.keep_logs:
        for path in earlier:
            path.unlink(missing_ok=True)
    table = Table.from_rows(rows)
    stats = table.statistics()
    import jsbsim

    from formation import __version__
    from formation.provenance import file_sha256

    # what the table was made from, for a table read after the file was edited (each run's
    # log, with --keep-logs, records its airframes and policies too). The seeds, --set values,
    # inputs and --keep-logs are the identity's own: --resume from this table compares them
    # with a new sweep's identity, so a second spelling of them could refuse the same sweep.
    meta = {"scenario": name, "source": str(loaded.path),
            "source_sha256": file_sha256(loaded.path), "formation_version": __version__,
            "jsbsim_version": jsbsim.__version__, "seeds": identity["seeds"],
            "parameters": identity["parameters"],
            "backend": backend.name, "address": backend.address, "workers": workers,
            "wall_time_s": wall_s,
            "runs_planned": len(jobs), "runs_done": len(rows), "runs_reused": len(reused),
            "interrupted": interrupted is not None,
            "random_sources": [list(point.random_sources) for point in grid],
            # per parameter set, in grid order (run // seeds): a plot's eps_p line, a reader's
            # count of runs closer than eps_p, without the scenario file
            "margins_m": [dict(point.margins_m) for point in grid],
            "inputs_sha256": identity["inputs_sha256"], "keep_logs": identity["keep_logs"]}
    sets = table.by_set()
    by_set = [{"parameters": params, "runs": len(part.rows), "statistics": part.statistics()}
              for params, part in sets] if len(sets) > 1 else []
    write_outputs(out_dir, table, stats, meta, by_set)
    journal.remove()   # the table holds every row it had
    failed = [r for r in rows if r["status"] != "completed"]
    if args.resume:
        print(f"resumed: {len(reused)} of {len(jobs)} runs from the earlier sweep, "
              f"{len(todo)} flown now")
    print(format_report(name, table, stats, meta, failed, by_set))
    if note:
        print(f"note: {note}")
    same = _same_flights_note(sets)
    if same:
        print(f"note: {same}")
    if earlier:
        print(f"note: {out_dir / 'logs'}: " + (
            f"removed {len(earlier)} logs of an earlier sweep into this folder" if args.keep_logs
            else f"{len(earlier)} logs of an earlier sweep, not runs of this table"))
    if cut_short:
        print(f"note: {out_dir / 'logs'}: {len(cut_short)} logs of runs the interrupt cut "
              f"short, not runs of this table: {', '.join(p.name for p in cut_short)}")
    print(f"table: {out_dir / 'sweep.csv'}  (and sweep.json)")
    from formation.orchestrator import controller_close_failures

    # the flights happened: a close() that raised changes no row, but is told, as run tells it
    for job, res in zip(todo, results):   # results are those of the runs flown now
        if isinstance(res, dict):
            for line in controller_close_failures(res):
                print(f"formation sweep: run {job['run']}: {line}", file=sys.stderr)
    if interrupted is not None:
        raise interrupted
    return EXIT_FLIGHT_FAILED if failed else EXIT_OK


def _refuse_earlier_sweep(out_dir: Path) -> None:
    """An earlier sweep's table or run logs in ``out_dir``: bad input without --force. The
    table was replaced when the new sweep ended, so 2 runs of an interrupted sweep took the
    place of a complete table of 500, and runs in flight replaced same-named logs."""
    held = [name for name in ("sweep.csv", "sweep.json") if (out_dir / name).is_file()]
    if (out_dir / JOURNAL).is_file():
        held.append(f"{JOURNAL}, the rows of a sweep killed before its table")
    try:
        logs = _log_files(out_dir / "logs")
    except OSError as exc:   # a logs/ that cannot be listed cannot be checked either
        raise ConfigError(f"cannot read: {exc.strerror or exc}", source=str(out_dir / "logs"),
                          field="--out") from None
    resumable = bool(held)   # a table or journal says which runs were done; logs do not
    if logs:
        held.append(f"{len(logs)} run logs in logs/")
    if held:
        resume = "--resume to finish it (same inputs and options), " if resumable else ""
        raise ConfigError(f"holds an earlier sweep ({', '.join(held)}): give another --out, "
                          f"{resume}or --force to replace it", source=str(out_dir),
                          field="--out")


def _refuse_unresumable(out_dir: Path) -> None:
    """Run logs with neither a journal nor a table to say whose they are: bad input for
    --resume as for a new sweep. --resume flew the whole sweep over them, replacing the
    same-named and, with --keep-logs, deleting the others, where a sweep without it refused."""
    if not ((out_dir / JOURNAL).is_file() or (out_dir / "sweep.json").is_file()):
        _refuse_earlier_sweep(out_dir)


# The claim of an --out folder by the sweep writing it, beside its table. Locked with flock,
# not created with O_EXCL: the kernel drops the lock when its holder ends, SIGKILL too, so a
# killed sweep leaves no folder held for good. The file stays when the sweep ends: had it been
# removed, a sweep that opened it just before would hold a lock on a file no other one sees.
# Not a table or a run log to any reader (_refuse_earlier_sweep, _log_files).
CLAIM_FILE = ".sweep.lock"


@contextlib.contextmanager
def claim_out(out_dir: Path) -> Iterator[None]:
    """Hold ``out_dir`` for this sweep, or refuse it (bad input) while another sweep holds it.
    Two sweeps started together into one empty folder both passed the earlier-sweep check,
    then both flew and wrote their tables and logs into it, the second over the first."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(out_dir / CLAIM_FILE, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise ConfigError(f"cannot write: {exc.strerror or exc}", source=str(out_dir),
                          field="--out") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise _claimed_error(fd, out_dir) from None
        except OSError as exc:   # a file system without locks: no way to hold the folder
            raise ConfigError(f"cannot lock {CLAIM_FILE}: {exc.strerror or exc}",
                              source=str(out_dir), field="--out") from None
        # whose claim it is, for the message of a sweep refused meanwhile
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


def _claimed_error(fd: int, out_dir: Path) -> ConfigError:
    holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    who = f" (pid {holder})" if holder.isdigit() else ""
    return ConfigError(f"another sweep{who} is writing it: wait for it to end, or give "
                       f"another --out", source=str(out_dir), field="--out")


def _refuse_claimed(out_dir: Path) -> None:
    """Bad input if another sweep holds ``out_dir`` (see :func:`claim_out`); creates nothing.
    Probed only on the way to refusing the folder anyway: the probe's moment of lock could
    make a sweep claiming it just then take it for held."""
    try:
        fd = os.open(out_dir / CLAIM_FILE, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return   # never claimed (or unreadable: the refusal under way says enough)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            raise _claimed_error(fd, out_dir) from None
        except OSError:
            return
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def _prepare_out(out_dir: Path, keep_logs: bool) -> None:
    """Create the output folder and check the table can be written there, before the runs:
    an --out under a file or in a read-only place was a traceback after every run had
    flown, and the runs lost."""
    try:
        (out_dir / "logs" if keep_logs else out_dir).mkdir(parents=True, exist_ok=True)
        # the claim's file may be an earlier sweep's, writable in a folder that no longer is
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=out_dir)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"cannot write: {exc.strerror or exc}", source=str(out_dir),
                          field="--out") from None


# ----------------------------------------------------------------------------- resume

# The rows of a sweep as its runs finish, one JSON object a line after a header naming the
# sweep's identity: a sweep killed outright (SIGKILL, a lost node, a power cut) writes no
# table, and a week of runs was lost with it. Removed once the table is written.
JOURNAL = "sweep.journal.jsonl"
# Runs without an outcome, flown again by --resume: cut short by the interrupt, or failed
# to run (a worker that died under them, a trim that could not be found: the latter fails
# again, in a second)
RERUN_STATUSES = ("interrupted", "error")


def sweep_identity(grid: list[GridPoint], overrides: list[Override], seeds: list[int], *,
                   keep_logs: bool) -> dict:
    """What makes two sweeps the same for ``--resume``: the inputs of every parameter set's
    runs (files and versions), the --set values, the seeds, and whether logs are kept."""
    inputs = hashlib.sha256("\n".join(p.inputs_sha256 for p in grid).encode()).hexdigest()
    identity = {"inputs_sha256": inputs, "seeds": seeds,
                "parameters": [{"path": ".".join(o.path), "values": list(o.values)}
                               for o in overrides],
                "keep_logs": keep_logs}
    # as a table or journal reads back (tuples as lists, inf as "inf"), to compare with one
    return json.loads(json.dumps(_finite_json(identity), default=str, allow_nan=False))


class Journal:
    """``DIR/sweep.journal.jsonl``, rewritten whole (header and ``rows``) when the sweep
    starts, then a line per finished run, flushed: a kill loses only the runs in flight."""

    def __init__(self, path: Path, identity: dict, rows: list[dict]) -> None:
        self.path = path
        partial = path.with_name(path.name + ".partial")
        with open(partial, "w", encoding="utf-8") as f:
            f.write(json.dumps({"journal": 1, **identity}, allow_nan=False) + "\n")
            for row in rows:
                f.write(_journal_line(row))
        # whole or not at all: a resumed sweep killed while this was written kept nothing
        os.replace(partial, path)
        self._file = open(path, "a", encoding="utf-8")

    def add(self, row: dict) -> None:
        self._file.write(_journal_line(row))
        self._file.flush()

    def remove(self) -> None:
        self._file.close()
        self.path.unlink(missing_ok=True)


def _journal_line(row: dict) -> str:
    return json.dumps(_finite_json(row), default=str, allow_nan=False) + "\n"


def earlier_runs(out_dir: Path, identity: dict) -> dict[int, dict]:
    """The rows of the earlier sweep in ``out_dir`` that ``--resume`` keeps, by run: from its
    journal (killed) or else its sweep.json (interrupted, or complete); none if neither is
    there. An earlier sweep of other inputs or options is bad input."""
    journal, table = out_dir / JOURNAL, out_dir / "sweep.json"
    if journal.is_file():
        source = journal
        try:
            lines = journal.read_text(encoding="utf-8").splitlines()
            theirs = json.loads(lines[0]) if lines else {}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"cannot read the journal: {exc}", source=str(journal),
                              line=1, field="--resume") from None
        if not isinstance(theirs, dict):
            raise ConfigError("not a sweep's journal (its first line is no header)",
                              source=str(journal), line=1, field="--resume")
        rows = []
        for number, line in enumerate(lines[1:], start=2):
            try:
                rows.append((json.loads(line), {"line": number}))
            except json.JSONDecodeError:
                if number == len(lines):   # torn by the kill mid-line: that run flies again
                    break
                raise ConfigError("a damaged line", source=str(journal), line=number,
                                  field="--resume") from None
    elif table.is_file():
        source = table
        try:
            doc = json.loads(table.read_text(encoding="utf-8"))
            theirs = dict(doc["sweep"])
            rows = [(row, {"field": f"rows.{i}"}) for i, row in enumerate(list(doc["rows"]))]
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"cannot read the earlier sweep's table: {exc}",
                              source=str(table), field="--resume") from None
    else:
        return {}
    _same_sweep(theirs, identity, source)
    kept: dict[int, dict] = {}
    seeds = identity["seeds"]
    n_runs = math.prod(len(p["values"]) for p in identity["parameters"]) * len(seeds)
    for row, where in rows:
        # a row is trusted into the table: one without its run, seed or status (a hand
        # edit, a torn copy) was a traceback, some after the new table had been written
        run = row.get("run") if isinstance(row, dict) else None
        if not (isinstance(run, int) and not isinstance(run, bool) and 0 <= run < n_runs
                and row.get("seed") == seeds[run % len(seeds)]
                and isinstance(row.get("status"), str)) or run in kept:
            raise ConfigError("a damaged row (not a run of this sweep with its run, seed and "
                              "status, or a run given twice)", source=str(source),
                              line=where.get("line"),
                              field=where.get("field", "--resume"))
        if row["status"] not in RERUN_STATUSES:
            kept[run] = _decoded(row)
    return kept


def _same_sweep(theirs: dict, ours: dict, source: Path) -> None:
    def refuse(what: str) -> None:
        raise ConfigError(f"the earlier sweep here {what}: give the same options, "
                          f"another --out, or --force to replace it", source=str(source),
                          field="--resume")

    if "inputs_sha256" not in theirs:
        raise ConfigError("the earlier sweep here was written by a formation sweep that did "
                          "not record its inputs, so it cannot be resumed: give another "
                          "--out, or --force to replace it", source=str(source),
                          field="--resume")
    if theirs.get("keep_logs") != ours["keep_logs"]:
        refuse("kept its runs' logs (--keep-logs): give --keep-logs again"
               if theirs.get("keep_logs") else "kept no logs: leave out --keep-logs")
    if theirs.get("seeds") != ours["seeds"]:
        refuse(f"flew seeds {_seed_text(theirs.get('seeds'))}, this one "
               f"{_seed_text(ours['seeds'])} (--seeds, --seed-start)")
    if theirs.get("parameters") != ours["parameters"]:
        refuse(f"flew other --set values ({_sets_text(theirs.get('parameters'))}; this one "
               f"{_sets_text(ours['parameters'])})")
    if theirs.get("inputs_sha256") != ours["inputs_sha256"]:
        refuse("flew other inputs (the scenario file, an airframe, a policy or a controller "
               "file has changed since, or the formation or JSBSim version)")


def _seed_text(seeds: Any) -> str:
    if isinstance(seeds, list) and seeds and all(isinstance(s, int) for s in seeds):
        return f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) \
            else _short(seeds)
    return _short(seeds)


def _sets_text(parameters: Any) -> str:
    try:
        return " ".join(f"{p['path']}={','.join(_cell(v) for v in p['values'])}"
                        for p in parameters) or "none"
    except (TypeError, KeyError):
        return _short(parameters)


def _with_params(row: dict, job: dict) -> dict:
    """``row`` with its ``set.*`` values and log path those of ``job``, in result_row's
    order: the earlier sweep's log path was as its --out was spelt, relative to its working
    folder (a resume from elsewhere, or into a link to the folder, tabled paths naming no
    file)."""
    head = {"run": row["run"], "seed": row["seed"]}
    head.update((f"set.{key}", value) for key, value in job["params"])
    out = {**head, **{k: v for k, v in row.items() if k not in head and
                      not k.startswith("set.")}}
    if "log" in out:
        out["log"] = job["log_path"]
    return out


_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _decoded(row: dict) -> dict:
    """A row as the run made it: sweep.json and the journal write inf and nan as strings
    (strict JSON has no such numbers); a --set value or a message is text as given."""
    return {k: _NON_FINITE[v] if isinstance(v, str) and v in _NON_FINITE and
            not k.startswith("set.") and k not in ("status", "error", "log") else v
            for k, v in row.items()}


# ----------------------------------------------------------------------------- overrides

def parse_override(text: str) -> Override:
    import yaml

    from formation.yamlsrc import read_value

    key, sep, rhs = text.partition("=")
    key = key.strip()
    if not sep or not key or not rhs.strip():
        raise ConfigError(f"--set {_quoted(text)}: expected path.to.key=value[,value...]")
    parts = tuple(key.split("."))
    if any(not p for p in parts):
        raise ConfigError(f"--set {_quoted(text)}: empty part in the key path")
    if parts == ("seed",):
        raise ConfigError(f"--set {_quoted(text)}: vary seeds with --seeds/--seed-start")
    values = []
    for item in _split_values(rhs):
        try:
            # the file's reading: YAML 1.1's safe_load took --set ...heading_deg=045 for 37
            value = read_value(item)
        except (yaml.YAMLError, ValueError) as exc:   # ValueError: !!int abc
            problem = getattr(exc, "problem", None) or "not a YAML value"
        except RecursionError:  # PyYAML's parser recurses once per level of nesting
            problem = "nested too deeply"
        else:
            problem = _unbounded(value)
        if problem:
            raise ConfigError(f"--set {_quoted(text)}: value {_quoted(item)}: {problem}")
        # PyYAML (YAML 1.1) reads 1e-3 and 1.5e3 as text; the schema flies them as numbers,
        # and sweep.json then held the text ("1e-3" sorts after "1e-2")
        if isinstance(value, str) and _EXPONENT_FLOAT.fullmatch(value):
            value = float(value)
        values.append(value)
    return Override(text, parts, tuple(values))


def _unbounded(value: Any) -> str | None:
    """What makes a --set value one no scenario can hold, as the file's reading refuses it:
    an alias inside its own anchor (a list holding itself: a sweep's error message then
    failed with a traceback, 'Circular reference detected') or aliases expanding without end
    (nine levels of nine: the message was being written for minutes)."""
    from formation.yamlsrc import MAX_DEPTH, MAX_VALUES

    count, open_ids = 0, set()

    def walk(v: Any, depth: int) -> str | None:
        nonlocal count
        count += 1
        if count > MAX_VALUES:
            return f"more than {MAX_VALUES} values (aliases expanding without end?)"
        if not isinstance(v, (list, dict)):
            return None
        if id(v) in open_ids:
            return "holds itself (an alias inside its own anchor)"
        if depth >= MAX_DEPTH:
            return f"nested more than {MAX_DEPTH} levels deep"
        open_ids.add(id(v))
        for child in (v.values() if isinstance(v, dict) else v):
            problem = walk(child, depth + 1)
            if problem:
                return problem
        open_ids.discard(id(v))
        return None

    return walk(value, 0)


def refuse_repeated_keys(overrides: list[Override]) -> None:
    """The same key in two --set options: the later one's values were written over the
    earlier's in every combination, so the grid flew copies of one set under a product of
    both lists, and the table showed only the later values."""
    seen: dict[tuple[str, ...], Override] = {}
    for o in overrides:
        if o.path in seen:
            raise ConfigError(f"--set {'.'.join(o.path)} is given twice ({seen[o.path].text!r} "
                              f"and {o.text!r}): give all its values in one --set")
        # agents.*.x and agents.0.x write one key: which value agent 0 flew would depend on
        # the order of the options, and the table would credit it with both
        for path, other in seen.items():
            if len(path) == len(o.path) and all(a == b or "*" in (a, b)
                                                for a, b in zip(path, o.path)):
                raise ConfigError(f"--set {'.'.join(o.path)} and --set {'.'.join(path)} "
                                  f"write the same key ({other.text!r} and {o.text!r}): "
                                  "give one of them")
        seen[o.path] = o
        # A value given twice flew its set twice, seed for seed, under one table key: the
        # report's "3 parameter sets" listed 2, one of them with twice the runs, and the
        # pooled median and worst counted its runs twice. By the table's text of the value,
        # as by_set groups the rows (2 and 2.0 are two sets there, and the same-flights note
        # names them).
        texts = [_cell(v) for v in o.values]
        twice = next((t for i, t in enumerate(texts) if t in texts[:i]), None)
        if twice is not None:
            raise ConfigError(f"--set {_quoted(o.text)}: value {_quoted(twice)} is given "
                              f"twice: each set of values is flown once for every seed")


_EXPONENT_FLOAT = re.compile(r"[-+]?([0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+")


def _split_values(text: str) -> list[str]:
    """Split on commas that are not inside [...] or {...} (so a vector is one value) nor in a
    quoted scalar: ``'a,b'`` was split into ``'a`` and ``b'``, neither of them YAML, so no
    text holding a comma could be set (and the re-fly command quotes such text)."""
    out, depth, cur = [], 0, []
    quote, reopen, escaped = None, False, False
    for ch in text:
        if quote is not None:
            cur.append(ch)
            if escaped:
                escaped = False
            elif quote == '"' and ch == "\\":
                escaped = True
            elif ch == quote:
                quote, reopen = None, quote == "'"   # '' is a quote inside '...'
            continue
        if ch in "\"'":
            before = "".join(cur).rstrip()
            # a quote opens a scalar only where one starts, as YAML reads it: it's is text
            if (reopen and ch == "'") or not before or before[-1] in "[{,:":
                quote = ch
        reopen = False
        if quote is None and ch in "[{":
            depth += 1
        elif quote is None and ch in "]}":
            depth -= 1
        if ch == "," and depth == 0 and quote is None:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    if any(not v for v in out):
        raise ConfigError(f"--set value list {_quoted(text)} has an empty value")
    return out


def set_path(data: Any, override: Override, value: Any) -> list[tuple]:
    """Write ``value`` at the override's path in ``data`` (in place); returns the document
    paths written (list indices as ints). Missing mappings on the way are created, so an
    optional section that the file leaves out can be set; the schema decides whether the key
    may exist. ``*`` in place of a list index is every item of the list
    (``agents.*.controller.speed.kp``): one gain for the whole fleet, one grid axis in a
    sweep, where three per-agent keys would fly their product."""
    parts = override.path
    written: list[tuple] = []

    def where(depth: int) -> str:
        return ".".join(parts[:depth]) or "the document"

    def walk(node: Any, depth: int, doc_path: tuple) -> None:
        part = parts[depth]
        last = depth == len(parts) - 1
        if isinstance(node, list):
            if part == "*":
                if not node:
                    raise ConfigError(f"--set {override.text}: {where(depth)} is an empty "
                                      "list; '*' matches no item")
                keys: list[Any] = list(range(len(node)))
            elif not part.lstrip("-").isdigit():
                raise ConfigError(f"--set {override.text}: {where(depth)} is a list; "
                                  f"{part!r} is not an index (or '*', every item)")
            else:
                index = int(part)
                if not 0 <= index < len(node):
                    raise ConfigError(f"--set {override.text}: index {index} out of range "
                                      f"({where(depth)} has {len(node)} items)")
                keys = [index]
        elif isinstance(node, dict):
            if part == "*":
                raise ConfigError(f"--set {override.text}: {where(depth)} is a section, not "
                                  "a list; '*' stands for every item of a list")
            # YAML keys may be ints (e.g. a mapping keyed by agent id)
            keys = [int(part) if part not in node and part.isdigit() and int(part) in node
                    else part]
        else:
            raise ConfigError(f"--set {override.text}: {where(depth)} is a value "
                              f"({node!r}), not a section")
        for key in keys:
            if last:
                node[key] = copy.deepcopy(value)
                written.append(doc_path + (key,))
                continue
            if isinstance(node, dict) and key not in node:
                if parts[depth + 1] == "*":
                    raise ConfigError(f"--set {override.text}: {where(depth + 1)} is not in "
                                      "the scenario; '*' matches no item")
                if parts[depth + 1].lstrip("-").isdigit():
                    # a mapping made here, keyed "0", was refused by the schema as "not a
                    # valid list" at the document's first line
                    raise ConfigError(f"--set {override.text}: {where(depth + 1)} is not in "
                                      f"the scenario, so it has no item {parts[depth + 1]} "
                                      f"(set the whole list: --set '{where(depth + 1)}=[...]')")
                node[key] = {}
            walk(node[key], depth + 1, doc_path + (key,))

    walk(data, 0, ())
    return written


@dataclass(frozen=True)
class GridPoint:
    params: tuple[tuple[str, Any], ...]   # (dotted key, value) in --set order
    data: dict                            # the overridden document
    random_sources: tuple[str, ...] = ()  # what makes its seed matter (scenario.random_sources)
    late_events: tuple[str, ...] = ()     # warnings: events after the flight's end, idle
                                          # faults, a speed floor below the stall
    inputs_sha256: str = ""               # of what its runs read (see sweep_identity)
    margins_m: tuple[tuple[str, float], ...] = ()  # eps_d_m ... eps_c_m, as the set flies them
    # the level trims of its aircraft's starts, (TrimCache key, solution) each, found while
    # checking them: handed to the workers, whose runs then skip the search
    trims: tuple = ()


def build_grid(loaded, overrides: list[Override],
               airframes: dict[str, Any] | None = None, *,
               check_starts: bool = True) -> list[GridPoint]:
    """Every combination of override values, each document validated like ``formation run``,
    its aircraft's starts trimmed too (unless ``check_starts`` is False).

    ``airframes``: the sweep's loaded airframes by name, filled here (a new one if None)."""
    from formation.fdm import TrimCache
    from formation.orchestrator import slow_flight_warnings
    from formation.scenario import late_event_warnings, random_sources

    # One load per airframe for the whole grid: loading one (its gains.yaml parsed) was
    # 96 % of a point's inputs hash, once per agent of every point (200 points: 11.6 s).
    airframes = {} if airframes is None else airframes
    trims, tried, slowest_tried = TrimCache(), {}, {}
    points = []
    for combo in itertools.product(*(o.values for o in overrides)):
        data = copy.deepcopy(loaded.doc.data)
        for o, value in zip(overrides, combo):
            set_path(data, o, value)
        params = tuple((".".join(o.path), v) for o, v in zip(overrides, combo))
        try:
            new = validate_document(loaded, data, airframes)
            found = _check_starts(new, airframes, trims, tried) if check_starts else ()
        except ConfigError as exc:
            if not params:
                raise
            which = ", ".join(f"{k}={_short(v)}" for k, v in params)
            raise ConfigError(f"--set {which}: {exc}") from None
        points.append(GridPoint(params, data, tuple(random_sources(new.scenario)),
                                tuple(late_event_warnings(new) + (
                                    slow_flight_warnings(new, airframes, slowest_tried)
                                    if check_starts else [])),
                                _inputs_sha256(new, airframes),
                                tuple(new.scenario.formation.margins.model_dump().items()),
                                found))
    return points


def _check_starts(new, airframes: dict[str, Any], trims, tried: dict) -> tuple:
    """Trim each aircraft's start of ``new`` as its run will: one that cannot (below the
    stall speed, say) is bad input now, as ``formation run`` and ``validate`` have it. It was
    found by every run of the set alone, each row an error, the sweep's exit 1, its table
    written. Each distinct start is trimmed once (``tried``: by what the trim depends on,
    to the TrimCache key found); the (key, solution) pairs of ``new``'s starts are returned."""
    from formation.errors import TrimError
    from formation.fdm import Aircraft
    from formation.interfaces import GeodeticOrigin, InitialState
    from formation.orchestrator import aircraft_seed

    sc = new.scenario
    o = sc.origin
    origin = GeodeticOrigin(o.latitude_deg, o.longitude_deg, o.altitude_msl_m)
    found = []
    for index, spec in enumerate(sc.agents):
        i = spec.initial
        start = InitialState(north_m=i.north_m, east_m=i.east_m, altitude_m=i.altitude_m,
                             heading_rad=math.radians(i.heading_deg),
                             airspeed_mps=i.airspeed_mps)
        seed = aircraft_seed(sc.seed, spec.id)
        what = (spec.airframe, start, sc.rates.integration_hz, origin, seed)
        if what not in tried:
            aircraft = Aircraft(airframes[spec.airframe], agent_id=spec.id, origin=origin,
                                integration_rate_hz=sc.rates.integration_hz, seed=seed)
            key = aircraft.trim_key(start)
            try:
                aircraft.initialise(start, trim_cache=trims)
            except TrimError as exc:
                raise new.doc.error(f"agent {spec.id} cannot start here: {exc}",
                                    ("agents", index, "initial")) from None
            tried[what] = key
        key = tried[what]
        solution = trims.get(key)
        found.append((key, solution))
    return tuple(found)


def _inputs_sha256(loaded, airframes: dict[str, Any]) -> str:
    """One SHA-256 of what a run of ``loaded`` reads, as its log's provenance lists it: the
    scenario file, each airframe's files, policies, a python controller's files, and the
    formation and JSBSim versions. ``airframes``: loaded airframes by name, added to here.

    Keyed by name: a sweep's airframes are found under one aircraft root (the environment
    it started in). The cache holds what was parsed, not hashes: run_provenance reads and
    hashes the files for each point, as each run's log does."""
    from formation.airframe import load_airframe
    from formation.provenance import policy_paths, run_provenance

    sc = loaded.scenario
    for spec in sc.agents:
        if spec.airframe not in airframes:
            airframes[spec.airframe] = load_airframe(spec.airframe)
    flown = {spec.airframe: airframes[spec.airframe] for spec in sc.agents}
    meta, _ = run_provenance(loaded, flown, policy_paths(sc))
    return hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()


def _same_run_note(name: str, grid: list[GridPoint], n_seeds: int) -> str | None:
    """What to tell a user whose seeds cannot differ (no random source in effect)."""
    fixed = [point for point in grid if not point.random_sources]
    if n_seeds < 2 or not fixed:
        return None
    what = "no random source in effect (GPS noise, radio loss, turbulence, noisy faults)"
    if len(fixed) == len(grid):
        return f"{name} has {what}: its {n_seeds} seeds fly the same run"
    sets = "; ".join(", ".join(f"{k}={_short(v)}" for k, v in point.params) for point in fixed)
    verb = "has" if len(fixed) == 1 else "have"
    return (f"{len(fixed)} of {len(grid)} parameter sets ({sets}) {verb} {what}: "
            f"their seeds fly the same run")


def _same_flights_note(sets: list[tuple[dict[str, Any], "Table"]]) -> str | None:
    """Parameter sets whose runs came out the same, figure for figure, seed for seed: the
    values made no difference (a gain on a command held at its limit, a radio range beyond
    every distance). The table showed them as separate results without a word."""
    if len(sets) < 2:
        return None
    groups: dict[tuple, list[dict]] = {}
    for params, part in sets:
        if any(r.get("status") != "completed" for r in part.rows):
            continue
        flights = tuple(tuple((k, _cell(v)) for k, v in r.items()
                              if k not in ("run", "log") and not k.startswith("set."))
                        for r in part.rows)
        groups.setdefault(flights, []).append(params)
    same = [g for g in groups.values() if len(g) > 1]
    if not same:
        return None
    varied = [k for k in sets[0][0] if len({_cell(p[k]) for p, _ in sets}) > 1]
    text = "; ".join(" = ".join(", ".join(f"{k}={_cell(p[k])}" for k in varied) for p in g)
                     for g in same)
    return (f"parameter sets flew the same runs, every figure equal for every seed: {text} "
            f"(the values changed nothing here, e.g. a command held at a limit)")


def _short(v: Any, limit: int = 80) -> str:
    """A value for a message, cut to ``limit`` characters: a 100 kB --set value was repeated
    whole in its one-line error."""
    text = json.dumps(v, default=str) if not isinstance(v, str) else v
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _quoted(text: str) -> str:
    return repr(text) if len(text) <= 80 else f"{_short(text)!r}"


def validate_document(loaded, data: dict, airframes: dict[str, Any] | None = None):
    """The checks ``formation run`` makes before flying: schema, semantics, airframes and
    controllers (policy files). Returns the LoadedScenario of ``data``. ``airframes``: the
    sweep's loaded airframes by name, added to here."""
    from formation.control.plugin import close_controllers
    from formation.orchestrator import build_agent_controller
    from formation.scenario import validate_document as validate_scenario
    from formation.yamlsrc import SourcedDocument

    doc = SourcedDocument(data=data, lines=loaded.doc.lines, source=loaded.doc.source)
    new = validate_scenario(doc, loaded.path)
    for index, spec in enumerate(new.scenario.agents):
        # built to check them, not to fly: a python controller's close() releases what its
        # factory opened (a thread it started kept the sweep from ever exiting)
        _, controller = build_agent_controller(new, index, airframes=airframes)
        close_controllers({spec.id: controller}, _close_failed_in_check)
    return new


def _close_failed_in_check(failure) -> None:
    # said, not dropped: the same close() will run at the flight's end, and fail there too
    print(f"formation: warning: {failure.message} (a controller built to check the "
          f"scenario)", file=sys.stderr)


# ----------------------------------------------------------------------------- runs

def make_jobs(loaded, grid: list[GridPoint], seeds: list[int],
              log_dir: Path | None) -> list[dict]:
    jobs = []
    # A worker need not share this process's working directory (a Ray cluster's workers run
    # in the cluster's): relative paths (the scenario, hence its policy files, and the logs)
    # are resolved here, or they would name other files there, or none.
    cwd = os.getcwd()
    for g_index, point in enumerate(grid):
        for seed in seeds:
            run = len(jobs)
            data = copy.deepcopy(point.data)
            data["seed"] = seed
            jobs.append({
                "run": run, "grid_index": g_index, "seed": seed, "params": point.params,
                "data": data, "lines": loaded.doc.lines, "source": loaded.doc.source,
                "path": os.path.join(cwd, loaded.path),
                "log_path": str(log_dir / f"run{run:04d}-seed{seed}.mcap") if log_dir else None,
                "cwd": cwd, "trims": point.trims,
            })
    return jobs


_RUN_LOG = re.compile(r"run\d{4,}-seed\d+\.mcap(\.partial)?")


def _log_files(log_dir: Path) -> dict[str, int]:
    """Run logs in ``log_dir`` by name, with their inode (a run's final rename makes a new one)."""
    if not log_dir.is_dir():
        return {}
    return {p.name: p.stat().st_ino for p in log_dir.iterdir()
            if _RUN_LOG.fullmatch(p.name) and p.is_file()}


def _stale_logs(log_dir: Path, finished: list[dict],
                before: dict[str, int]) -> tuple[list[Path], list[Path]]:
    """Run logs in ``log_dir`` that are not of a run in this table: (those of an earlier
    sweep, those of this sweep's runs an interrupt ended). By name alone, an earlier sweep's
    log named like a run this one never finished passed for this table's; what this sweep
    wrote is told apart by being new, or a new inode, since ``before``."""
    ours = {Path(j["log_path"]).name for j in finished if j["log_path"]}
    ours |= {name + ".partial" for name in ours}
    earlier, cut_short = [], []
    for name, inode in sorted(_log_files(log_dir).items()):
        if name in ours:
            continue
        (earlier if before.get(name) == inode else cut_short).append(log_dir / name)
    return earlier, cut_short


def run_one(job: dict) -> dict:
    """One run, in a worker: rebuild the scenario from the document, fly it, return its
    summary. JSBSim instances are created here, inside the worker."""
    from formation.errors import ControllerOutputError
    from formation.fdm import process_trim_cache
    from formation.orchestrator import Simulation
    from formation.signals import held_signals
    from formation.scenario import LoadedScenario, Scenario
    from formation.yamlsrc import SourcedDocument

    doc = SourcedDocument(data=job["data"], lines=job["lines"], source=job["source"])
    loaded = LoadedScenario(Scenario.model_validate(job["data"]), doc, Path(job["path"]))
    log_path = Path(job["cwd"], job["log_path"]) if job["log_path"] else None
    partial = log_path.with_name(log_path.name + ".partial") if log_path else None
    # Inline writer: a sweep already keeps every core busy with runs, and a writer process
    # per run would only add its packing and unpacking to the total.
    # The worker's trims: its runs start their aircraft alike, and a cached trim flies the
    # same bytes (formation.fdm.TrimCache); on 3 s flights the trim search was 3/4 of a run.
    trim_cache = process_trim_cache()
    for key, solution in job.get("trims", ()):   # found by the sweep checking the starts
        trim_cache.put(key, *solution)
    sim = Simulation(loaded, log_path=partial, log_writer="inline", trim_cache=trim_cache)
    with held_signals():  # the parent's SIGTERM after a Ctrl-C must not cut off the rename
        try:
            result = sim.run()
        except ControllerOutputError:
            # bad input found at the first tick (a user controller's first output): as
            # `formation run`, nothing of the run is kept; --keep-logs left its .partial
            if partial is not None:
                partial.unlink(missing_ok=True)
            raise
        if partial is not None:
            os.replace(partial, log_path)
    return result.summary


def result_row(job: dict, result: Any) -> dict:
    row: dict[str, Any] = {"run": job["run"], "seed": job["seed"]}
    for key, value in job["params"]:
        row[f"set.{key}"] = value
    if isinstance(result, JobFailure):
        row["status"] = "error"
        row["error"] = result.message
        return row
    row["status"] = result["status"]
    from formation.orchestrator import controller_failure

    # a user controller's failure says what failed where, as `formation run` prints it
    failure = controller_failure(result)
    row["error"] = failure[0] if failure else None
    row["log"] = job["log_path"]
    row.update(flatten(result))
    return row


def flatten(summary: dict) -> dict[str, Any]:
    """Scalar figures of a summary as dotted names; lists by item number. Lists of event
    times (``*_times_s``, ragged between runs) are reduced to their length."""
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, (list, tuple)):
            if prefix.endswith("_times_s"):
                out[prefix + ".count"] = len(value)
            else:
                for i, v in enumerate(value):
                    walk(f"{prefix}.{i}", v)
        else:
            out[prefix] = value

    for key, value in summary.items():
        if key not in EXCLUDED_KEYS:
            walk(key, value)
    return out


# ----------------------------------------------------------------------------- table

@dataclass
class Table:
    columns: list[str]
    rows: list[dict]

    @classmethod
    def from_rows(cls, rows: list[dict]) -> "Table":
        columns: list[str] = []
        seen = set()
        for row in rows:
            for key in row:
                if key not in seen:
                    seen.add(key)
                    columns.append(key)
        ordered = sorted(rows, key=lambda r: r["run"])
        return cls(columns, ordered)

    def statistics(self) -> dict[str, dict]:
        stats = {}
        for col in self.columns:
            if col in ("run", "seed", "log", "error", "status") or col.startswith("set.") or \
                    any(n in col for n in NOT_MEASURES) or FAULT_FIELDS.fullmatch(col):
                continue
            values = [None if r.get("status") in CUT_SHORT else r.get(col) for r in self.rows]
            numbers = [v for v in values if finite_number(v) is not None]
            if not numbers and any(v is not None and not isinstance(v, float)
                                   for v in values):
                continue      # text (a cause, a kind): not a measure; NaN and inf are numbers
            lower_worse = any(n in col for n in LOWER_IS_WORSE)
            never_runs = [r["run"] for r in self.rows if never_happened(col, r)]
            entry = {"median": None, "worst": None, "worst_run": None,
                     "worse_is": "lower" if lower_worse else "higher",
                     "missing": len(values) - len(numbers) - len(never_runs)}
            if NEVER_IS_WORST.fullmatch(col):
                entry["never"] = len(never_runs)
            if never_runs:
                # never is later than any time: the worst, and in the median as +inf
                median = statistics.median(numbers + [math.inf] * len(never_runs))
                entry.update(median=None if math.isinf(median) else median,
                             worst_run=never_runs[0])
            elif numbers:
                worst = min(numbers) if lower_worse else max(numbers)
                entry.update(median=statistics.median(numbers), worst=worst,
                             worst_run=next(r["run"] for r, v in zip(self.rows, values)
                                         if v == worst))
            stats[col] = entry
        return stats

    def by_set(self) -> list[tuple[dict[str, Any], "Table"]]:
        """The rows of each parameter set (its ``set.*`` values), in the table's order: a
        robustness study compares the sets, which the pooled statistics mix."""
        keys = [c for c in self.columns if c.startswith("set.")]
        groups: dict[tuple, tuple[dict, list]] = {}
        for row in self.rows:
            params = {k[len("set."):]: row.get(k) for k in keys}
            tag = tuple(_cell(v) for v in params.values())  # a list value is not hashable
            groups.setdefault(tag, (params, []))[1].append(row)
        return [(params, Table(self.columns, rows)) for params, rows in groups.values()]

    def csv_text(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.columns)
        for row in self.rows:
            writer.writerow([_cell(row.get(c)) for c in self.columns])
        return buf.getvalue()


def never_happened(col: str, row: dict) -> bool:
    """Whether the event whose time (s) column ``col`` is (a NEVER_IS_WORST column, e.g. a
    join time) never happened in ``row``'s run: its value is None though the run flew to the
    end (and, for a fault's recovery, the agent flew on after the fault ended: its
    ``mean_error_after_m`` is a figure). A run that failed has no figures at all, one cut
    short (CUT_SHORT) those of a flight not flown out, and a fault that ends after the run's
    last tick (or an agent lost before its end) no recovery to measure: missing, not never."""
    match = NEVER_IS_WORST.fullmatch(col)
    if match is None or col not in row or row[col] is not None or \
            row.get("status") in CUT_SHORT:
        return False
    if match.group(1) is None:
        return True
    fault, agent = match.group(1), match.group(2)
    return (row.get(f"faults.{fault}.end_s") is not None
            and row.get(f"faults.{fault}.agents.{agent}.mean_error_after_m") is not None)


def lost_aircraft(row: dict) -> bool:
    """Whether ``row``'s run lost an aircraft (its ``aircraft_lost`` figure above 0)."""
    return (finite_number(row.get("aircraft_lost")) or 0) > 0


def finite_number(value: Any) -> float | None:
    """``value`` as a float if it is a finite number (in the unit of its column), else None:
    a bool, text, None, NaN or an infinity is no figure (sweep.json writes inf and nan as
    strings, strict JSON having no such numbers; an infinite separation, one aircraft left,
    has no place in a median or on an axis)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)   # shortest exact round-trip: equal tables compare equal as text
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


def write_outputs(out_dir: Path, table: Table, stats: dict, meta: dict,
                  by_set: list[dict] = ()) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out_dir / "sweep.csv", out_dir / "sweep.json"
    doc = {"sweep": meta, "columns": table.columns, "rows": table.rows, "statistics": stats}
    if by_set:
        doc["statistics_by_set"] = list(by_set)
    tmp_csv = csv_path.with_name(csv_path.name + ".partial")
    tmp_json = json_path.with_name(json_path.name + ".partial")
    tmp_csv.write_text(table.csv_text())
    tmp_json.write_text(json.dumps(_finite_json(doc), indent=1, default=str, allow_nan=False)
                        + "\n")
    os.replace(tmp_csv, csv_path)
    os.replace(tmp_json, json_path)


def _finite_json(value: Any) -> Any:
    """``value`` with every non-finite float as the text the CSV cell holds (see the module
    docstring); allow_nan=False stays on, so anything else non-finite still fails loudly."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(float(value))          # "inf", "-inf", "nan", as _cell writes them
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    return value


def format_report(name: str, table: Table, stats: dict, meta: dict, failed: list[dict],
                  by_set: list[dict] = ()) -> str:
    n = len(table.rows)
    planned = meta.get("runs_planned", n)
    sets = planned // max(1, len(meta['seeds']))
    runs = f"INTERRUPTED, {n} of {planned} runs done" if meta.get("interrupted") else f"{n} runs"
    failed_runs = {r["run"] for r in failed}
    # completed, the others flying on (continue_on_aircraft_loss) after a crash
    crashed = [r for r in table.rows if r["run"] not in failed_runs and lost_aircraft(r)]
    lines = [f"sweep {name}: {runs} ({sets} parameter sets x "
             f"{len(meta['seeds'])} seeds) on {meta['backend']} "
             f"{_where(meta)} in {meta['wall_time_s']:.1f} s; {n - len(failed)} completed"
             + (f" ({len(crashed)} with an aircraft lost)" if crashed else "")
             + f", {len(failed)} failed"]
    for r in failed:
        lines.append(f"  run {r['run']} seed {r['seed']}: {r['status']}"
                     f"{': ' + r['error'] if r.get('error') else ''}")
    for r in crashed:
        lines.append(f"  run {r['run']} seed {r['seed']}: completed, {_losses(r)}")
    width = max([len(k) for k in stats] + [6])
    lines.append(f"{'figure':{width}s} {'median':>12s} {'worst':>12s}  worst run")
    for key, s in stats.items():
        never = s.get("never", 0)
        miss = (f", never in {never}" if never else "") + \
            (f", missing in {s['missing']}" if s["missing"] else "")
        median, worst = _median_worst(s)
        lines.append(f"{key:{width}s} {median:>12s} {worst:>12s}  "
                     f"{'-' if s['worst_run'] is None else s['worst_run']} "
                     f"({s['worse_is']} is worse{miss})")
    shown = [k for k in _EXAMPLE_FIGURES if k in stats]
    if (stats.get("aircraft_lost") or {}).get("worst"):
        shown.append("aircraft_lost")
    if by_set and shown:
        lines.append(f"by parameter set, median (worst): {', '.join(shown)}")
        for entry in by_set:
            which = " ".join(f"{k}={_cell(v)}" for k, v in entry["parameters"].items())
            cells = ["n/a" if key not in entry["statistics"] else
                     "{} ({})".format(*_median_worst(entry["statistics"][key])) for key in shown]
            lines.append(f"  {which} ({entry['runs']} runs): {'  '.join(cells)}")
    # the example: a figure a formation is judged by, before the table's first (sim_time_s)
    example = next(((key, stats[key]["worst_run"]) for key in (*_EXAMPLE_FIGURES, *stats)
                    if key in stats and stats[key]["worst_run"] is not None), None)
    if example is not None and meta.get("source"):
        key, run = example
        row = next(r for r in table.rows if r["run"] == run)
        lines.append(f"re-fly a run alone with its seed and set.* values; the worst {key}, "
                     f"run {run}: {refly_command(meta['source'], row)}")
    return "\n".join(lines)


_EXAMPLE_FIGURES = ("min_separation_m", "steady_state_error_m", "join_time_s")
_LOST = re.compile(r"per_agent\.(\w+)\.lost\.cause")


def _losses(row: dict) -> str:
    """The aircraft a run lost, from its per-agent columns: "agent 3 lost at 7.81 s:
    ground_contact"."""
    from formation.orchestrator import REMOVED_CAUSE

    found = []
    for col, cause in row.items():
        m = _LOST.fullmatch(col)
        if m is None or cause is None or cause == REMOVED_CAUSE:
            continue
        when = finite_number(row.get(f"per_agent.{m.group(1)}.lost.time_s"))
        found.append(f"agent {m.group(1)} lost" + (f" at {when:g} s" if when is not None else "")
                     + f": {cause}")
    return "; ".join(found) or "an aircraft lost"


def _median_worst(s: dict) -> tuple[str, str]:
    """A figure's median and worst as the report prints them: ``never`` for an event that
    never happened in some run (the worst; the median too if it falls there)."""
    never = s.get("never", 0)
    median = "never" if never and s["median"] is None else _num(s["median"])
    return median, "never" if never else _num(s["worst"])


def refly_command(source: str, row: dict) -> str:
    """The ``formation run`` command that flies ``row``'s run on its own: its seed and its
    ``set.*`` values (each as the table writes it, which reads back as the same value)."""
    import shlex

    words = ["formation", "run", source, "--seed", str(row["seed"])]
    for col, value in row.items():
        if col.startswith("set."):
            words += ["--set", f"{col[len('set.'):]}={_value_text(value)}"]
    return shlex.join(words)


def _value_text(value: Any, top: bool = True) -> str:
    """The ``--set`` text that reads back as ``value``. The table's text did not always:
    ``inf`` is text to YAML (``.inf`` the number, refused then as "expected a number"), and
    text such as ``a: b``, ``true`` or ``a,b`` read back as a mapping, a bool or two values."""
    if isinstance(value, float) and not math.isfinite(value):
        return ".nan" if math.isnan(value) else ".inf" if value > 0 else "-.inf"
    if isinstance(value, list):
        return "[" + ", ".join(_value_text(v, False) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_value_text(k, False)}: {_value_text(v, False)}"
                               for k, v in value.items()) + "}"
    if isinstance(value, str):
        # as typed where it reads back so (description=my run); else a double-quoted YAML
        # scalar, which JSON's string is
        return value if top and _reads_back(value) else json.dumps(value)
    return "null" if value is None else _cell(value)


def _reads_back(text: str) -> bool:
    try:
        return parse_override(f"x={text}").values == (text,)
    except ConfigError:
        return False


def _where(meta: dict) -> str:
    address = meta.get("address")
    if meta.get("workers") is None and address:
        return "(the running cluster)" if address == "auto" else f"(the cluster at {address})"
    return f"with {meta.get('workers')} workers"


def _num(v: float | None) -> str:
    if v is None:
        return "n/a"
    return f"{v:.4g}" if isinstance(v, float) else str(v)
