"""Whole-stack cost against bare JSBSim stepping, side by side in one process.

For a shipped three-aircraft scenario with logging on, prints the median over repeats of

    ratio = wall time of Simulation.run()  /  wall time of stepping the same three
            airframes (same files, autopilot included) for the same number of JSBSim steps

and the real-time factor. Runs alternate (bare, full, bare, full, ...) so machine noise hits
both alike. Usage:

    python benchmarks/bench_stack.py [SCENARIO] [--repeats 5] [--duration 60] [--integration-hz N]

The full stack writes its log from a child process (the default, ``formation.logproc``); the
same run with the inline writer, with logging off, and the CPU time of both processes are
printed beside it, so what the second process buys is visible and not hidden.

The last line is the steadiest figure on a shared machine: one more full run (logging on)
whose tick observer, after every 100 ticks, steps a bare fleet for 100 ticks, so each pair
of wall times is measured within ~40 ms of each other (the observer's own call is charged
to the full stack). Whole-run medians move by +-0.1 between invocations there.
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from formation.airframe import load_airframe  # noqa: E402
from formation.commands.run import apply_overrides  # noqa: E402
from formation.fdm import Aircraft  # noqa: E402
from formation.interfaces import Commands, GeodeticOrigin, InitialState  # noqa: E402
from formation.orchestrator import Simulation  # noqa: E402
from formation.scenario import load_scenario  # noqa: E402


def _bare_fleet(loaded) -> list:
    sc = loaded.scenario
    origin = GeodeticOrigin(sc.origin.latitude_deg, sc.origin.longitude_deg,
                            sc.origin.altitude_msl_m)
    fleet = []
    for spec in sc.agents:
        ac = Aircraft(load_airframe(spec.airframe), agent_id=spec.id, origin=origin,
                      integration_rate_hz=sc.rates.integration_hz, seed=spec.id)
        i = spec.initial
        ac.initialise(InitialState(i.north_m, i.east_m, i.altitude_m,
                                   math.radians(i.heading_deg), i.airspeed_mps))
        ac.set_commands(Commands(i.airspeed_mps, 0.0, i.altitude_m))
        fleet.append(ac)
    return fleet


class _Interleave:
    """Tick observer that, every ``chunk`` ticks of the full run, steps a bare fleet for the
    same number of ticks and records both wall times: machine noise (the host's other
    tenants) then lands on adjacent windows of ~20 ms, not on whole runs seconds apart."""

    def __init__(self, loaded, chunk: int) -> None:
        self.fleet = _bare_fleet(loaded)
        sc = loaded.scenario
        self.per_tick = sc.rates.integration_hz // sc.rates.outer_loop_hz
        self.chunk = chunk
        self.pairs: list[tuple[float, float]] = []
        self._t = None

    def on_tick(self, snap) -> None:
        if self._t is None:
            self._t = time.perf_counter()
            return
        if snap.tick % self.chunk:
            return
        full_s = time.perf_counter() - self._t
        t0 = time.perf_counter()
        for _ in range(self.chunk):
            for ac in self.fleet:
                ac.step(self.per_tick)
        self.pairs.append((full_s, time.perf_counter() - t0))
        self._t = time.perf_counter()

    def on_event(self, *args) -> None:
        pass

    def close(self) -> None:
        pass


def interleaved(loaded, out: Path | None, chunk: int = 100) -> list[tuple[float, float]]:
    """(full, bare) wall times of every chunk of ticks, side by side in one run."""
    obs = _Interleave(loaded, chunk)
    Simulation(loaded, log_path=out, observers=[obs]).run()
    return obs.pairs


def bare(loaded, n_steps: int, lockstep: bool = True) -> float:
    """Step the scenario's airframes with nothing else running.

    ``lockstep``: the three instances advance ``integration_hz / outer_loop_hz`` steps each
    in turn, as the orchestrator steps them (the same cache traffic between instances);
    otherwise each runs all its steps in one go (the most flattering baseline)."""
    return bare_with_cpu(loaded, n_steps, lockstep)[0]


def bare_with_cpu(loaded, n_steps: int, lockstep: bool = True) -> tuple[float, float]:
    """:func:`bare`'s (wall s, CPU s) of the stepping alone (not building the fleet)."""
    sc = loaded.scenario
    fleet = _bare_fleet(loaded)
    per_tick = sc.rates.integration_hz // sc.rates.outer_loop_hz
    c0 = time.process_time()
    t0 = time.perf_counter()
    if lockstep:
        for _ in range(n_steps // per_tick):
            for ac in fleet:
                ac.step(per_tick)
    else:
        for ac in fleet:
            ac.step(n_steps)
    return time.perf_counter() - t0, time.process_time() - c0


def full(loaded, out: Path | None, writer: str = "process") -> tuple[float, float, float]:
    """(wall s, simulated s, CPU s of this process and its log writer) of one whole run."""
    sim = Simulation(loaded, log_path=out, log_writer=writer)  # out None: logging off
    cpu0 = _cpu_s()
    t0 = time.perf_counter()
    result = sim.run()
    wall = time.perf_counter() - t0
    cpu = _cpu_s() - cpu0
    assert result.status.value == "completed", result.status
    return wall, result.summary["sim_time_s"], cpu


def _cpu_s() -> float:
    """User + system CPU of this process and of its finished children (the log writer)."""
    s = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default=str(REPO / "scenarios" / "sine_pid.yaml"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--integration-hz", type=int, default=0, help="override the scenario's")
    args = ap.parse_args()
    loaded = apply_overrides(load_scenario(args.scenario), seed=None, duration_s=args.duration)
    if args.integration_hz:
        from formation.scenario import Scenario

        doc = loaded.scenario.model_dump()
        doc["rates"]["integration_hz"] = args.integration_hz
        loaded.scenario = Scenario.model_validate(doc)
    sc = loaded.scenario
    n_ticks = int(round(sc.duration_s * sc.rates.outer_loop_hz))
    n_steps = n_ticks * (sc.rates.integration_hz // sc.rates.outer_loop_hz)
    bare_s, solo_s, full_s, inline_s, nolog_s, rtf, cpu_s, bare_cpu_s = ([] for _ in range(8))
    pairs: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            wall, cpu = bare_with_cpu(loaded, n_steps, lockstep=True)
            bare_s.append(wall)
            bare_cpu_s.append(cpu)
            solo_s.append(bare(loaded, n_steps, lockstep=False))
            wall, sim, cpu = full(loaded, Path(tmp) / f"run{r}.mcap")
            full_s.append(wall)
            cpu_s.append(cpu)
            rtf.append(sim / wall)
            inline_s.append(full(loaded, Path(tmp) / f"inline{r}.mcap", "inline")[0])
            nolog_s.append(full(loaded, None)[0])
            pairs += interleaved(loaded, Path(tmp) / f"interleaved{r}.mcap")
    ratios = [f / b for f, b in zip(full_s, bare_s)]
    ratios_solo = [f / b for f, b in zip(full_s, solo_s)]
    ratios_inline = [f / b for f, b in zip(inline_s, bare_s)]
    ratios_nolog = [f / b for f, b in zip(nolog_s, bare_s)]
    ratios_cpu = [c / b for c, b in zip(cpu_s, bare_cpu_s)]
    print(f"scenario {sc.name}: {len(sc.agents)} aircraft, {sc.duration_s:g} s, "
          f"integration {sc.rates.integration_hz} Hz, outer loop {sc.rates.outer_loop_hz} Hz, "
          f"radio {sc.rates.radio_hz} Hz, log {sc.rates.log_hz} Hz; {n_steps} JSBSim steps "
          f"per aircraft; {args.repeats} alternating repeats")
    med = statistics.median
    print(f"bare JSBSim, lockstep         median {med(bare_s):.3f} s")
    print(f"bare JSBSim, one at a time    median {med(solo_s):.3f} s")
    print(f"full stack, logging off       median {med(nolog_s):.3f} s")
    print(f"full stack, log writer inline median {med(inline_s):.3f} s")
    print(f"full stack, logging on        median {med(full_s):.3f} s  (log writer process)")
    print(f"ratio full/bare (lockstep)    median {med(ratios):.3f} "
          f"(min {min(ratios):.3f}, max {max(ratios):.3f})")
    print(f"ratio full/bare (one at a time) median {med(ratios_solo):.3f}")
    print(f"ratio inline-log/bare         median {med(ratios_inline):.3f}")
    print(f"ratio no-log/bare (lockstep)  median {med(ratios_nolog):.3f}")
    print(f"ratio CPU full/bare           median {med(ratios_cpu):.3f}  (both processes' "
          f"CPU time against bare stepping's)")
    print(f"real-time factor       median {statistics.median(rtf):.1f}x")
    chunk_ratios = [f / b for f, b in pairs]
    q1, _, q3 = statistics.quantiles(chunk_ratios, n=4)
    print(f"interleaved, logging on: full/bare per 1 s chunk median {med(chunk_ratios):.3f} "
          f"(quartiles {q1:.3f}-{q3:.3f}, {len(pairs)} chunks); "
          f"sum/sum {sum(f for f, _ in pairs) / sum(b for _, b in pairs):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
