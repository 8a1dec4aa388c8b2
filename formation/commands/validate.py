"""``formation validate SCENARIO``: every check a run makes before it flies."""

from __future__ import annotations

import argparse
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario YAML file")


def execute(args: argparse.Namespace) -> int:
    from formation.orchestrator import Simulation
    from formation.scenario import load_scenario

    loaded = load_scenario(args.scenario)
    # Build the run as `formation run` does, without a log and without flying: airframes,
    # controllers and policy files, and each aircraft's trim at its initial state (an agent
    # that cannot start where the file puts it passed validate and failed run before).
    Simulation(loaded, log_path=None)
    sc = loaded.scenario
    from formation.scenario import late_event_warnings

    for line in late_event_warnings(loaded):
        print(line, file=sys.stderr)
    print(f"{args.scenario}: ok ({sc.name}: {len(sc.agents)} agents, {sc.duration_s:g} s)")
    return 0
