"""Where a tick's time goes: wall time per block of one run, measured by wrapping each
block's entry point with a timer (the wrappers add ~0.3 us per call; read shares, not
absolute figures). For work on the stack's cost against bare JSBSim (bench_stack.py).

    python benchmarks/bench_phases.py [SCENARIO] [--duration 30]
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import formation.log as flightlog  # noqa: E402
from formation.commands.run import apply_overrides  # noqa: E402
from formation.orchestrator import Simulation  # noqa: E402
from formation.scenario import load_scenario  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default=str(REPO / "scenarios" / "sine_pid.yaml"))
    ap.add_argument("--duration", type=float, default=30.0)
    args = ap.parse_args()
    spent: collections.Counter = collections.Counter()
    calls: collections.Counter = collections.Counter()
    clock = time.perf_counter

    def wrap(obj, name: str, label: str) -> None:
        inner = getattr(obj, name)

        def timed(*a, **k):
            t0 = clock()
            try:
                return inner(*a, **k)
            finally:
                spent[label] += clock() - t0
                calls[label] += 1
        setattr(obj, name, timed)

    loaded = apply_overrides(load_scenario(args.scenario), seed=None, duration_s=args.duration)
    with tempfile.TemporaryDirectory() as tmp:
        # The inline writer, so the log's encoding is timed here too (the default writer
        # process would hide it in another process).
        sim = Simulation(loaded, log_path=Path(tmp) / "phases.mcap", log_writer="inline")
        for a in sim.agents.values():
            for obj, name, label in ((a.aircraft, "step", "jsbsim steps"),
                                     (a.aircraft, "state", "state read"),
                                     (a.aircraft, "set_commands", "set commands"),
                                     (a.aircraft, "health", "health"),
                                     (a.controller, "step", "controller"),
                                     (a.sensor, "estimate", "gps"),
                                     (a.radio, "encode", "radio encode"),
                                     (a.radio, "receive", "radio decode"),
                                     (a.radio, "neighbours", "neighbours")):
                wrap(obj, name, label)
        wrap(sim.metrics, "update", "metrics")
        wrap(sim.leader, "state", "reference")
        wrap(sim.geometry, "resolve", "formation points")
        wrap(sim.link, "broadcast", "radio link")
        wrap(sim, "_heard", "hearing")
        wrap(flightlog, "_fleet_state", "observer")
        for name in ("log_agent", "log_reference", "log_scene", "log_global", "log_event"):
            wrap(flightlog.FlightLog, name, "logging")
        t0 = clock()
        sim.run()
        total = clock() - t0
    ticks = sim.n_ticks
    print(f"{loaded.scenario.name}: {total:.3f} s for {ticks} ticks "
          f"({total / ticks * 1e6:.0f} us per tick)")
    accounted = 0.0
    for label, s in spent.most_common():
        accounted += s
        print(f"  {label:18s} {s / ticks * 1e6:7.1f} us/tick  {s / total * 100:5.1f} %  "
              f"({calls[label]} calls)")
    print(f"  {'tick glue (rest)':18s} {(total - accounted) / ticks * 1e6:7.1f} us/tick  "
          f"{(total - accounted) / total * 100:5.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
