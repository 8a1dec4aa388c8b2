"""``formation validate SCENARIO``: every check a run makes before it flies."""

from __future__ import annotations

import argparse
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario YAML file")
    # the options of `run` that change the scenario, so a run's exact input can be checked
    # before a long flight
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        dest="overrides",
                        help="override one scenario key, as run's --set does (repeatable)")


def execute(args: argparse.Namespace) -> int:
    from formation.commands.run import apply_overrides, apply_sets, build_simulation
    from formation.scenario import load_scenario

    loaded = apply_overrides(apply_sets(load_scenario(args.scenario), args.overrides),
                             seed=args.seed, duration_s=args.duration)
    # Build the run as `formation run` does, without a log and without flying: airframes,
    # controllers and policy files, and each aircraft's trim at its initial state (an agent
    # that cannot start where the file puts it passed validate and failed run before).
    sim = build_simulation(loaded, args.overrides, log_path=None)
    # not flown: a python controller's close() releases what its factory opened
    for line in sim.close_controllers():
        print(f"formation validate: {line}", file=sys.stderr)
    sc = loaded.scenario
    from formation.orchestrator import slow_flight_warnings
    from formation.scenario import late_event_warnings

    for line in late_event_warnings(loaded) + slow_flight_warnings(loaded, sim.airframes()):
        print(line, file=sys.stderr)
    print(f"{args.scenario}: ok ({sc.name}: {len(sc.agents)} agents, {sc.duration_s:g} s)")
    return 0
