"""What stepping one aircraft's JSBSim in a worker process would buy: a design measured, not used.

    python benchmarks/bench_fdm_worker.py [SCENARIO] [--repeats 5] [--duration 30]

The stack steps its JSBSim instances in the tick loop's own process. A worker process could step
one of them while this process steps the others, and hand the state back before the next tick
needs it; on two cores that would hide a third of the JSBSim time. What it costs is the hand-off
per tick, which depends on how fast a sleeping process wakes on the machine at hand. This
benchmark flies the scenario with agent 1's aircraft in a worker (the real ``Aircraft``, built as
the orchestrator builds it, behind a small proxy) and prints, side by side in one process with
alternating repeats, the median ratio to bare lockstep stepping for:

* ``local``: the shipped stack;
* ``worker, blocking``: the worker sleeps in ``read`` between ticks;
* ``worker, spinning``: the worker polls its pipe without sleeping (it takes a whole core);

each with logging off and with the log writer process on, and how long the tick loop waited for
the worker's reply per tick. Times run from the first to the last tick, so the worker's start-up
is left out (it would not be in a real design either: it can start while the local aircraft
trim). The flights are the same (the summaries are compared).

Measured on the 2-core development machine, 2026-12-12 (30 s; 5 and 7 repeats): a blocking
worker loses (1.73-1.74 against 1.46-1.56 local, logging off: a write that wakes the sleeping
vCPU costs ~10-25 us, and the reply often comes later than the ~90 us the tick loop has to
spare); a spinning worker wins with logging off (1.32-1.38) but loses with the log writer on
(1.80-2.07 against 1.70-1.76), which then shares the second core with the spinner. Hosting the
aircraft in the log writer process itself, spinning between its records, was also tried (a
prototype, not kept): 1.53 against 1.62, the writer's ~100 us records delaying the step, and a
core spent spinning. Not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_stack import bare  # noqa: E402

from formation.commands.run import apply_overrides  # noqa: E402
from formation.interfaces import Commands  # noqa: E402
from formation.logproc import _flat_state, _state  # noqa: E402
from formation.orchestrator import Simulation  # noqa: E402
from formation.scenario import load_scenario  # noqa: E402

_CMD = struct.Struct("<4d")     # steps, airspeed_mps, turn_rate_rps, altitude_m
_REPLY = struct.Struct("<18d")  # the state, flat, then the health code
_HEALTH_CODE = {None: 0.0, "nan": 1.0, "ground_contact": 2.0, "stall": 3.0, "diverged": 4.0}
_HEALTH = {v: k for k, v in _HEALTH_CODE.items()}
_REMOTE_AGENT = 1


def _worker(scenario: str, duration_s: float, spin: bool) -> int:
    """Serve one aircraft: commands in on stdin, state and health out on stdout."""
    loaded = apply_overrides(load_scenario(scenario), seed=None, duration_s=duration_s)
    ac = Simulation(loaded, log_path=None).agents[_REMOTE_AGENT].aircraft
    rfd, wfd = 0, 1
    os.write(wfd, _REPLY.pack(*_flat_state(ac.state()), 0.0))
    if spin:
        os.set_blocking(rfd, False)
    while True:
        while True:
            try:
                data = os.read(rfd, _CMD.size)
                break
            except BlockingIOError:
                continue
        if not data:
            return 0
        n, v, w, h = _CMD.unpack(data)
        ac.set_commands(Commands(v, w, h))
        ac.step(int(n))
        os.write(wfd, _REPLY.pack(*_flat_state(ac.state()), _HEALTH_CODE[ac.health()]))


class _RemoteAircraft:
    """The calls the orchestrator makes on an aircraft, served by the worker."""

    def __init__(self, scenario: str, duration_s: float, spin: bool) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, __file__, "--worker", scenario, "--duration", str(duration_s)]
            + (["--spin"] if spin else []),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0)
        self._w = self._proc.stdin.fileno()
        self._r = self._proc.stdout.fileno()
        self.waited_s = 0.0
        self.replies = 0
        self._commands = None
        self._receive()  # the worker's start-up: not a hand-off
        self.waited_s = 0.0
        self.replies = 0

    def _receive(self) -> None:
        t0 = time.perf_counter()
        r = _REPLY.unpack(os.read(self._r, _REPLY.size))
        self.waited_s += time.perf_counter() - t0
        self.replies += 1
        self._state = _state(r, 0)
        self._health = _HEALTH[r[17]]
        self._pending = False

    def state(self):
        if self._pending:
            self._receive()
        return self._state

    def health(self):
        if self._pending:
            self._receive()
        return self._health

    def set_commands(self, commands) -> None:
        self._commands = commands

    def step(self, n_steps: int) -> None:
        c = self._commands
        os.write(self._w, _CMD.pack(n_steps, c.airspeed_mps, c.turn_rate_rps, c.altitude_m))
        self._pending = True

    def close(self) -> None:
        self._proc.stdin.close()
        self._proc.wait()


def _steady_run(loaded, scenario: str, log: Path | None, worker: str | None):
    """(wall s scaled to the whole run from tick 1 to the last, summary, waited s per tick)."""
    sim = Simulation(loaded, log_path=log)
    remote = None
    if worker is not None:
        remote = _RemoteAircraft(scenario, loaded.scenario.duration_s, worker == "spinning")
        # agent 1 comes first in the stepping order, so the worker starts before the others
        sim.agents[_REMOTE_AGENT].aircraft = remote
    marks = {}
    tick = sim._tick
    last = sim.n_ticks - 1

    def timed_tick(k: int) -> bool:
        if k == 1:
            marks["first"] = time.perf_counter()
        ok = tick(k)
        if k == last:
            marks["last"] = time.perf_counter()
        return ok

    sim._tick = timed_tick
    result = sim.run()
    if remote is not None:
        remote.close()
    wall = (marks["last"] - marks["first"]) * sim.n_ticks / (sim.n_ticks - 2)
    waited = remote.waited_s / remote.replies if remote is not None else 0.0
    return wall, result.summary, waited


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default=str(REPO / "scenarios" / "sine_pid.yaml"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--spin", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _worker(args.scenario, args.duration, args.spin)
    loaded = apply_overrides(load_scenario(args.scenario), seed=None, duration_s=args.duration)
    sc = loaded.scenario
    n_ticks = int(round(sc.duration_s * sc.rates.outer_loop_hz))
    n_steps = n_ticks * (sc.rates.integration_hz // sc.rates.outer_loop_hz)
    variants = [(w, logged) for logged in (False, True)
                for w in (None, "blocking", "spinning")]
    ratios = {v: [] for v in variants}
    waits = {v: [] for v in variants}
    summaries = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            base = bare(loaded, n_steps)
            for v in variants:
                worker, logged = v
                log = Path(tmp) / f"{worker}{r}.mcap" if logged else None
                wall, summary, waited = _steady_run(loaded, args.scenario, log, worker)
                ratios[v].append(wall / base)
                waits[v].append(waited)
                summaries[v] = {k: x for k, x in summary.items()
                                if k not in ("wall_time_s", "realtime_factor")}
    same = all(s == summaries[(None, False)] for s in summaries.values())
    print(f"scenario {sc.name}: {len(sc.agents)} aircraft, {sc.duration_s:g} s, agent "
          f"{_REMOTE_AGENT} in the worker; {args.repeats} alternating repeats; "
          f"same flights: {same}")
    med = statistics.median
    for v in variants:
        worker, logged = v
        name = f"{'local' if worker is None else 'worker, ' + worker}, " \
               f"{'log writer on' if logged else 'logging off'}"
        wait = f"  (waited {med(waits[v]) * 1e6:.1f} us a tick)" if worker else ""
        print(f"{name:34s} ratio to bare median {med(ratios[v]):.3f}{wait}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
