"""``formation run SCENARIO``: fly it, write the MCAP log and a summary.

The log is written to ``OUT.partial`` and renamed over ``OUT`` only when the run ends, so
a bad scenario or a killed run never replaces a good log. After a SIGKILL of the run, its log
writer process finishes the partial file (status ``incomplete``); if the writer was killed
too, the partial file holds everything flushed so far (``formation repair`` turns it into an
indexed file).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import tempfile
from pathlib import Path

from formation.errors import (EXIT_FLIGHT_FAILED, EXIT_INTERRUPTED, EXIT_OK, ConfigError,
                              ControllerOutputError)
from formation.outputs import airframe_inputs, check_output_file, same_file


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario YAML file")
    parser.add_argument("--out", type=Path, help="MCAP log path (default logs/<name>-seed<seed>.mcap)")
    parser.add_argument("--summary", type=Path, help="summary JSON path (default: beside the log)")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        dest="overrides",
                        help="override one scenario key, as sweep's --set does with one value "
                             "(repeatable), e.g. agents.0.controller.speed.kp=0.05 ('*' for every "
                             "list item: agents.*.controller.speed.kp=0.05): a sweep's "
                             "row is re-flown with its seed and its set.* values")
    parser.add_argument("--no-log", action="store_true", help="fly without writing an MCAP log")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--log-writer", choices=("process", "inline"), default=None,
                        help="encode the MCAP in a child process (default: off the tick "
                             "loop's path, same bytes) or inline in the simulation process")
    parser.add_argument("--mavlink", action="append", metavar="ENDPOINT",
                        help="live MAVLink telemetry to a ground station, e.g. "
                             "udpout:127.0.0.1:14550 (repeatable; see docs/mavlink.md)")
    parser.add_argument("--vehicles", action="append", metavar="ENDPOINT",
                        help="split mode: expose the aircraft as GUIDED MAVLink vehicles on "
                             "ENDPOINT (e.g. udpin:127.0.0.1:14560) for `formation fly`; "
                             "once for the fleet, or once per agent in scenario order")
    parser.add_argument("--vehicles-wait", type=float, metavar="S",
                        help="split mode: wait up to S wall seconds at t=0 for guided targets "
                             "(default 30)")
    parser.add_argument("--realtime", type=float, nargs="?", const=1.0, metavar="FACTOR",
                        help="pace simulated time to wall time (x FACTOR, default 1)")
    parser.add_argument("--live", metavar="[HOST:]PORT",
                        help="serve the log to Foxglove as it is written (Open connection, "
                             "Foxglove WebSocket, ws://HOST:PORT; HOST defaults to "
                             "127.0.0.1, PORT 0 picks a free one); paces the flight to real "
                             "time unless --realtime says otherwise")


def apply_sets(loaded, texts: list[str]):
    """``--set PATH=VALUE`` options over the scenario, checked as the file is (the line a
    problem is on, the field path); one value each, so the run is one of a sweep's rows."""
    from formation.sweep import refuse_repeated_keys, parse_override, set_path, \
        validate_document

    if not texts:
        return loaded
    for t in texts:
        if t.partition("=")[0].strip() == "seed":
            raise ConfigError(f"--set {t!r}: give the seed with --seed")
    overrides = [parse_override(t) for t in texts]
    for o in overrides:
        if len(o.values) != 1:
            raise ConfigError(f"--set {o.text!r}: run takes one value (a sweep takes a list)")
    refuse_repeated_keys(overrides)
    data = copy.deepcopy(loaded.doc.data)
    for o in overrides:
        set_path(data, o, o.values[0])
    try:
        return validate_document(loaded, data)
    except ConfigError as exc:  # the file's line and field, of a value the file does not hold
        raise ConfigError(f"--set {_sets_text(texts)}: {exc}") from None


def build_simulation(loaded, sets: list[str], **kwargs):
    """``Simulation(loaded, **kwargs)``, whose bad input (each agent's trim at its start) is
    told with the ``--set`` options in effect: a --set airspeed below the stall was told at
    the file's line, which holds the file's airspeed, not the one that failed."""
    from formation.orchestrator import Simulation

    try:
        return Simulation(loaded, **kwargs)
    except ConfigError as exc:
        if sets and exc.source and same_file(Path(exc.source), Path(loaded.path)):
            raise ConfigError(f"with --set {_sets_text(sets)}: {exc}") from None
        raise


def _sets_text(texts: list[str], limit: int = 80) -> str:
    """The --set options for an error's prefix, each cut to ``limit`` characters: a 100 kB
    value made a 100 kB error line, whose own message already cuts the value short."""
    return ", ".join(t if len(t) <= limit else f"{t[:limit]}... ({len(t)} characters)"
                     for t in texts)


def apply_overrides(loaded, *, seed: int | None, duration_s: float | None):
    """``--seed`` and ``--duration`` over the scenario's, held to the checks of the file's."""
    from formation.scenario import Scenario, check_duration

    sc = loaded.scenario
    update = {}
    if seed is not None:
        if not 0 <= seed < 2**31:
            raise ConfigError(f"must be in [0, 2^31), got {seed}", field="--seed")
        update["seed"] = seed
    if duration_s is not None:
        # inf and 1e308 used to pass "positive" and crash counting the ticks; 0.001 s flew
        # no tick at all and wrote an empty log with exit 0.
        problem = check_duration(duration_s, sc.rates)
        if problem:
            raise ConfigError(problem, field="--duration")
        update["duration_s"] = duration_s
    if update:
        loaded.scenario = Scenario.model_validate({**sc.model_dump(), **update})
    return loaded


class _Progress:
    def __init__(self) -> None:
        self.width = 30

    def __call__(self, sim_s: float, total_s: float) -> None:
        frac = min(1.0, sim_s / total_s) if total_s > 0 else 1.0
        done = int(frac * self.width)
        sys.stderr.write(f"\r[{'#' * done}{'.' * (self.width - done)}] {sim_s:7.1f}/{total_s:.0f} s")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")


def _wall_text(wall_s: float) -> str:
    """Three significant digits below 100 s: a short run said "in 0.0 s (27.2x real time)"."""
    return f"{wall_s:.3g}" if wall_s < 100.0 else f"{wall_s:.0f}"


def _say(text: str, stream, end: str = "\n") -> None:
    """One message of the run's. A reader that left (``formation run ... 2>&1 | head -1``)
    must not end the flight before it starts, nor turn a failed flight's exit code into 0:
    the log and the summary are the run's output, these lines only tell of them. The stream
    then points at /dev/null, so what it still buffers cannot fail again at exit."""
    from formation.streams import point_at_devnull

    try:
        print(text, file=stream, end=end, flush=True)
    except BrokenPipeError:
        point_at_devnull(stream)


def execute(args: argparse.Namespace) -> int:
    from formation.logproc import LogWriterError
    from formation.orchestrator import RunStatus, controller_close_failures, controller_failure
    from formation.signals import held_signals
    from formation.scenario import load_scenario

    from formation.live import check_listen, layout_hint, live_address, live_url

    live = live_address(args.live) if args.live is not None else None
    if live is not None:
        if args.no_log:
            raise ConfigError("streams the log as it is written: leave out --no-log",
                              field="--live")
        live = check_listen(live)
        if args.realtime is None:   # unpaced, a minute of flight is over in three seconds
            args.realtime = 1.0
        if args.log_writer == "process":   # switched silently, a lab's choice was lost
            raise ConfigError("writes the log inline, as it streams it: leave out "
                              "--log-writer process", field="--live")
        args.log_writer = "inline"  # each message goes out as it is logged, not once a second
    elif args.log_writer is None:
        args.log_writer = "process"
    loaded = apply_overrides(apply_sets(load_scenario(args.scenario), args.overrides),
                             seed=args.seed, duration_s=args.duration)
    sc = loaded.scenario
    if args.out is not None and (str(args.out) == "" or args.out.name in ("", ".", "..")):
        # before the summary's default name is made from it (a ValueError traceback)
        raise ConfigError("is a directory, not a file", source=str(args.out), field="--out")
    if args.no_log and args.out is not None:   # it was dropped without a word
        raise ConfigError("names a log, and --no-log writes none: leave one of them out",
                          source=str(args.out), field="--out")
    log_path = None if args.no_log else (
        args.out or Path("logs") / f"{sc.name}-seed{sc.seed}.mcap")
    summary_path = args.summary or (log_path.with_suffix(".json") if log_path else None)
    # a summary path the user did not type is named by the option it came from
    summary_option = "--summary" if args.summary else "the summary beside --out"
    check_outputs(loaded, log_path, summary_path, summary_option=summary_option)
    partial = log_path.with_name(log_path.name + ".partial") if log_path else None
    show = not args.no_progress and sys.stderr.isatty()
    progress = _Progress() if show else None
    observers, factory = [], None
    if (args.mavlink or args.vehicles or args.realtime is not None
            or args.vehicles_wait is not None):
        from formation.mavlink.telemetry import build_live  # only then: pymavlink's big dialect

        observers, factory = build_live(loaded, mavlink_endpoints=args.mavlink,
                                        vehicles_endpoint=args.vehicles,
                                        realtime_factor=args.realtime,
                                        vehicles_wait_s=args.vehicles_wait)
    from formation.mavlink.pacing import RealtimePacer

    pacer = next((o for o in observers if isinstance(o, RealtimePacer)), None)
    sim = build_simulation(loaded, args.overrides, log_path=partial, progress=progress,
                           observers=observers, controller_factory=factory,
                           log_writer=args.log_writer, live=live)
    try:
        _prepare_outputs(log_path, summary_path, summary_option=summary_option)
        from formation.orchestrator import slow_flight_warnings
        from formation.scenario import late_event_warnings

        for line in late_event_warnings(loaded) + slow_flight_warnings(loaded, sim.airframes()):
            _say(line, sys.stderr)
        if live is not None:
            _say(f"formation run: live on {live_url(live)} (in Foxglove: Open "
                 f"connection, Foxglove WebSocket; "
                 f"{layout_hint(a.id for a in loaded.scenario.agents)})", sys.stderr)
    except BaseException:
        # never flown (bad input after the build, a Ctrl-C): the controllers release what
        # they hold, as run() would have had them do
        lines = sim.close_controllers()
        try:
            for line in lines:
                print(f"formation run: {line}", file=sys.stderr)
        except OSError:
            pass  # the stderr that failed above: the first error is the one to raise
        raise
    # A second Ctrl-C (or a SIGTERM) right after the run ended hit no handler of the run's:
    # the log was left as .partial and the summary unwritten. Held, it acts once both are.
    with held_signals():
        try:
            result = sim.run()
        except ControllerOutputError:
            # bad input found at the first tick: nothing of this run is kept, as for any other
            if progress is not None:
                progress.close()
            if partial is not None:
                partial.unlink(missing_ok=True)
            for line in controller_close_failures({"events": sim.events}):
                _say(f"formation run: {line}", sys.stderr)
            raise
        except LogWriterError as exc:
            if progress is not None:
                progress.close()
            if exc.result is None:
                raise
            # The writer died (or stuck) mid-flight and the flight flew on unlogged: keep its
            # figures, and say where the log written until then is and how to recover it.
            summary = _with_pacing(dict(exc.result.summary), pacer)
            summary["log"] = None
            summary["log_error"] = str(exc)
            where = f", the summary {summary_path}" if summary_path else ""
            try:
                _write_summary(summary_path, summary)
            except OSError as summary_exc:  # the same full disk, say
                where = (f"; the summary {summary_path} could not be written either "
                         f"({summary_exc.strerror}): {_result_line(sc.name, summary)}")
            raise LogWriterError(
                f"{exc}; the flight went on unlogged to status {summary['status']}: the log "
                f"up to the failure is {partial} (formation repair {partial}){where}") from None
        if progress is not None:
            progress.close()
        placed = None
        if partial is not None:
            try:
                os.replace(partial, log_path)
            except OSError as exc:  # its folder removed or renamed during the flight, say
                placed = f"{log_path}: cannot put the log in place: {exc.strerror} ({partial})"
        summary = _with_pacing(dict(result.summary), pacer)
        summary["log"] = str(log_path) if log_path and placed is None else None
        if placed is not None:
            summary["log_error"] = placed
        unwritten = None
        try:
            _write_summary(summary_path, summary)
        except OSError as exc:
            unwritten = exc
        if placed is not None or unwritten is not None:
            # the flight's figures are printed before the error, or they were lost with it
            _say(_result_line(sc.name, summary), sys.stdout)
            if placed is None:
                raise unwritten
            raise LogWriterError(
                placed + (f"; nor the summary ({unwritten.filename}: {unwritten.strerror})"
                          if unwritten is not None else
                          f"; the flight's figures are in the summary {summary_path}"
                          if summary_path else ""))
    s = summary
    _say(_result_line(sc.name, s), sys.stdout)
    lost = lost_aircraft_line(s)
    if lost is not None:
        _say(lost, sys.stdout)
    behind = _fell_behind_line(s, pacer)
    if behind is not None:
        _say(behind, sys.stderr)
    if log_path:
        _say(f"log: {log_path}", sys.stdout)
    if summary_path:
        _say(f"summary: {summary_path}", sys.stdout)
    failure = controller_failure(s)
    if failure is not None:
        # why, where the user's traceback went: the status line alone named no agent or line
        line, traceback = failure
        kept = [f"/events of {log_path}"] if log_path else []
        kept += [f"events of {summary_path}"] if summary_path else []
        _say(f"formation run: {line}"
             + (f" (traceback in the {' and the '.join(kept)})" if traceback and kept
                else ""), sys.stderr)
        if traceback and not kept:  # nothing else keeps it
            _say(traceback, sys.stderr, end="")
    # After the flight, so the run's status and exit code stand: one line each, the
    # traceback where the controller_failed one goes
    kept = [f"/events of {log_path}"] if log_path else []
    kept += [f"events of {summary_path}"] if summary_path else []
    for line in controller_close_failures(s):
        _say(f"formation run: {line}" + (f" (traceback in the {' and the '.join(kept)})"
                                          if kept else ""), sys.stderr)
    if result.status == RunStatus.COMPLETED:
        return EXIT_OK
    if result.status == RunStatus.INTERRUPTED:
        return EXIT_INTERRUPTED
    return EXIT_FLIGHT_FAILED


def _with_pacing(summary: dict, pacer) -> dict:
    """``realtime_behind_s`` with ``--realtime``: the wall time the paced run fell behind
    and did not catch up (0 when it kept pace)."""
    if pacer is not None:
        summary["realtime_behind_s"] = round(pacer.behind_s, 3)
    return summary


def _fell_behind_line(summary: dict, pacer) -> str | None:
    """The warning of a paced run that re-anchored, or None. A host stall is invisible in
    the figures, yet a companion on its own clock flew against a reference that far ahead
    of these aircraft. It quotes the summary's figure, not the pacer's unrounded one, so
    the two never disagree in the last digit."""
    if pacer is None or not pacer.reanchors:
        return None
    return (f"formation run: fell behind real time {pacer.reanchors} time(s), "
            f"{summary['realtime_behind_s']:.2f} s in all (a stalled host?), and was paced "
            f"on from there: the vehicles' clock is that far behind the wall clock (a "
            f"companion on its own clock, fly --clock local, flew that far ahead of the "
            f"aircraft)")


def _write_summary(summary_path: Path | None, summary: dict) -> None:
    """The summary JSON, whole or not at all. An OSError names the file (a write's own
    names none: "cannot write: No space left on device" said not which output failed)."""
    if summary_path is not None:
        summary_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = summary_path.with_name(summary_path.name + ".partial")
        try:
            tmp.write_text(json.dumps(summary, indent=2, allow_nan=False, default=str) + "\n")
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise OSError(exc.errno, exc.strerror, str(summary_path)) from None
        os.replace(tmp, summary_path)


def _inputs(loaded) -> list[tuple[Path, str]]:
    """The files a run reads: never to be overwritten by one of its outputs."""
    from formation.control.config import resolve_policy_path

    files = [(Path(loaded.path), "the scenario file")]
    for i, agent in enumerate(loaded.scenario.agents):
        policy = getattr(agent.controller, "policy", None)
        if policy is not None:
            files.append((resolve_policy_path(Path(policy), loaded.base_dir),
                          f"agents[{i}]'s policy file"))
        if agent.controller.type == "python":
            from formation.control.plugin import factory_file

            path = factory_file(agent.controller.factory, loaded.base_dir)
            if path is not None:
                files.append((path, f"agents[{i}]'s controller file"))
    from formation.airframe import load_airframe

    # a log over gains.yaml flew this run and failed the next one's load
    names = dict.fromkeys(agent.airframe for agent in loaded.scenario.agents)
    return files + airframe_inputs(load_airframe(name) for name in names)


def check_outputs(loaded, log_path: Path | None, summary_path: Path | None, *,
                  log_option: str = "--out", summary_option: str = "--summary") -> None:
    """Before flying: every output can be written where asked and replaces no input.
    ``log_option``: the log's option as the messages name it (fly's is ``--log``).

    ``--out`` naming the scenario file used to overwrite it with the MCAP log, ``--summary``
    naming the log (or ``--out x.json``, whose default summary is x.json too) replaced the log
    by the summary, and a summary under a path whose parent is a file raised a traceback
    after the whole flight."""
    outputs = [(p, opt) for p, opt in ((log_path, log_option), (summary_path, summary_option))
               if p is not None]
    inputs = _inputs(loaded) if outputs else []
    for path, option in outputs:
        check_output_file(path, option, inputs)
    if len(outputs) == 2 and same_file(outputs[0][0], outputs[1][0]):
        raise ConfigError("the summary and the log would be the same file (give --summary "
                          "another path)",
                          source=str(summary_path), field=summary_option)


def _prepare_outputs(log_path: Path | None, summary_path: Path | None, *,
                     log_option: str = "--out", log_opened_later: bool = False,
                     summary_option: str = "--summary") -> None:
    """Create the output folders and make sure the summary can be written, before flying,
    so an unwritable summary path is bad input now, not a traceback after the flight.

    ``log_opened_later``: the log is opened, and its folder made, only once the flight
    starts (fly's, when the aircraft answer). Its path is checked now, so a bad one is not
    found with the aircraft waiting, and nothing is made, so a flight that never starts
    leaves no empty folder behind."""
    outputs = ((log_path, log_option, log_opened_later, False),
               (summary_path, summary_option, False, True))
    for path, option, later, summary in outputs:
        if path is None:
            continue
        try:
            if later:
                _check_writable_later(path, option)
                continue
            path.parent.mkdir(parents=True, exist_ok=True)
            if summary:
                probe = path.with_name(path.name + ".partial")
                with open(probe, "w"):
                    pass
                probe.unlink()
            else:
                # the log's folder too: a log that could not be written was blamed on the
                # summary beside it, probed first ("/proc/x.json: --summary")
                with tempfile.TemporaryFile(dir=path.parent):
                    pass
        except OSError as exc:
            raise ConfigError(f"cannot write: {exc.strerror or exc}", source=str(path),
                              field=option) from None


def _check_writable_later(path: Path, option: str) -> None:
    """That ``path`` (written as ``path.partial``, then renamed) can be written later.
    check_outputs found the nearest existing folder above it to be a folder; the ones below
    it would be this process's own, so what decides is whether a file can be added there."""
    partial = path.with_name(path.name + ".partial")
    if partial.exists() and not partial.is_file():  # a regular one is a leftover, replaced
        raise ConfigError(f"{partial}, which the log is written as, is not a regular file",
                          source=str(path), field=option)
    folder = next((p for p in path.parents if p.exists()), Path("."))
    with tempfile.TemporaryFile(dir=folder):  # O_TMPFILE where it can: not even a name
        pass


def _result_line(name: str, s: dict) -> str:
    return (f"{name}: {s['status']} after {s['sim_time_s']:.1f} s simulated in "
            f"{_wall_text(s['wall_time_s'])} s ({s['realtime_factor'] or 0:.1f}x real time); "
            f"min separation {_fmt(s['min_separation_m'], 'm')}, "
            f"join {_fmt(s['join_time_s'], 's')}, "
            f"steady-state error {_fmt(s['steady_state_error_m'], 'm')}")


def lost_aircraft_line(summary: dict) -> str | None:
    """The aircraft a run lost, by agent, cause and time; None if it lost none. With
    ``continue_on_aircraft_loss`` the status stays ``completed`` and the figures are the
    survivors': the result line alone hid a crash. Aircraft the scenario removed are not
    lost."""
    from formation.orchestrator import REMOVED_CAUSE

    lost = [(aid, pa["lost"]) for aid, pa in summary.get("per_agent", {}).items()
            if pa.get("lost") and pa["lost"]["cause"] != REMOVED_CAUSE]
    if not lost:
        return None
    return ("aircraft lost: " + ", ".join(f"agent {aid} ({info['cause']} at "
                                           f"{info['time_s']:.2f} s)" for aid, info in lost))


def _fmt(v, unit: str) -> str:
    return "n/a" if v is None else f"{v:.2f} {unit}"
