"""What the trim cache saves a sweep's run: building and flying one run with the cache holding
its aircraft's trims, against the same run searching them, side by side in one process.

    python benchmarks/bench_trim_cache.py [SCENARIO] [--repeats 7] [--duration 3]

Runs alternate (search, cached, search, cached, ...) so machine noise hits both alike;
medians are quoted. Each run is built (``Simulation``: airframes, JSBSim loading, the trims)
and flown with the inline log writer, as a sweep's worker does; the logs of both are compared
message by message (the cache must not change a flight) and the benchmark stops if they
differ. The 3 s default is a short robustness sweep's flight, where the trim weighs most.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mcap.reader import make_reader  # noqa: E402

from formation.commands.run import apply_overrides  # noqa: E402
from formation.fdm import TrimCache  # noqa: E402
from formation.orchestrator import Simulation  # noqa: E402
from formation.scenario import load_scenario  # noqa: E402


def _one(loaded, log: Path, cache: TrimCache | None) -> tuple[float, float]:
    """(build s, build + flight s)."""
    t0 = time.perf_counter()
    sim = Simulation(loaded, log_path=log, log_writer="inline", trim_cache=cache)
    built = time.perf_counter() - t0
    sim.run()
    return built, time.perf_counter() - t0


def _messages(path: Path) -> list:
    with path.open("rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default=str(REPO / "scenarios" / "sine_pid.yaml"))
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--duration", type=float, default=3.0)
    args = ap.parse_args()
    loaded = apply_overrides(load_scenario(args.scenario), seed=None, duration_s=args.duration)
    cache = TrimCache()
    times: dict[str, list[tuple[float, float]]] = {"search": [], "cached": []}
    with tempfile.TemporaryDirectory() as tmp:
        _one(loaded, Path(tmp) / "warm.mcap", cache)  # fills the cache; imports warmed
        for r in range(args.repeats):
            for label in times:
                log = Path(tmp) / f"{label}{r}.mcap"
                times[label].append(_one(loaded, log, cache if label == "cached" else None))
            if _messages(Path(tmp) / f"search{r}.mcap") != _messages(Path(tmp) / f"cached{r}.mcap"):
                print("the cached run's log differs from the searching run's", file=sys.stderr)
                return 1
    med = statistics.median
    sc = loaded.scenario
    print(f"scenario {sc.name}: {len(sc.agents)} aircraft, {sc.duration_s:g} s of flight, "
          f"{args.repeats} alternating repeats; logs identical")
    for label, rows in times.items():
        print(f"{label:7s} build median {med(b for b, _ in rows):.3f} s, "
              f"build + flight median {med(w for _, w in rows):.3f} s")
    whole = [s[1] / c[1] for s, c in zip(times["search"], times["cached"])]
    build = [s[0] / c[0] for s, c in zip(times["search"], times["cached"])]
    print(f"speed-up of a run  median {med(whole):.2f}x (build alone {med(build):.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
