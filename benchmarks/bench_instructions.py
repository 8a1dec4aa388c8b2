"""The stack's cost against bare JSBSim stepping, counted in instructions instead of seconds.

bench_stack.py's wall-time ratio moves by 0.1 and more with the host's other tenants; a count of
executed instructions does not (the same code and inputs give the same count to within ~0.1 %,
whatever else the machine runs). This runs the same comparison, in one process, under
valgrind's callgrind, and prints

    ratio = instructions of Simulation.run()  /  instructions of stepping the same three
            airframes in lockstep for the same number of JSBSim steps

for the run with logging off, with the log writer process (this process's share, and both
processes' together) and with the writer inline. Instructions are not seconds: JSBSim's C++ and
the interpreter run at different instructions per cycle, so this ratio is a steady reading of
how much Python the stack adds (for comparing two versions of the code), not the goal's figure.

    python benchmarks/bench_instructions.py [SCENARIO] [--duration 4]

Needs valgrind on PATH. Takes about two minutes (the set-up, imports and trims, runs ~50x
slower under valgrind too).
"""

from __future__ import annotations

import argparse
import glob
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_CHILD_FLAG = "--measured-child"
# The phase boundary: callgrind dumps its counters each time this C function is entered, and
# nothing else in the measured process calls os.getppid.
_MARKER = "os_getppid"
_PHASES = ("bare", "logging off", "log writer process", "log writer inline")


def _child(scenario: str, duration_s: float, out_dir: Path) -> None:
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "benchmarks"))
    from bench_stack import _bare_fleet

    from formation.commands.run import apply_overrides
    from formation.orchestrator import Simulation
    from formation.scenario import load_scenario

    loaded = apply_overrides(load_scenario(scenario), seed=None, duration_s=duration_s)
    sc = loaded.scenario
    per_tick = sc.rates.integration_hz // sc.rates.outer_loop_hz
    n_ticks = int(round(sc.duration_s * sc.rates.outer_loop_hz))
    fleet = _bare_fleet(loaded)
    # built before the first boundary: each Simulation trims its aircraft on construction
    sims = [Simulation(loaded, log_path=None),
            Simulation(loaded, log_path=out_dir / "process.mcap", log_writer="process"),
            Simulation(loaded, log_path=out_dir / "inline.mcap", log_writer="inline")]
    os.getppid()
    for _ in range(n_ticks):
        for ac in fleet:
            ac.step(per_tick)
    for sim in sims:
        os.getppid()
        result = sim.run()
        assert result.status.value == "completed", result.status
    os.getppid()


def _totals(path: str) -> int:
    with open(path) as f:
        for line in f:
            if line.startswith("totals:"):
                return int(line.split()[1])
    raise ValueError(f"{path}: no totals line")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default=str(REPO / "scenarios" / "sine_pid.yaml"))
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument(_CHILD_FLAG, dest="child_dir", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_dir:
        _child(args.scenario, args.duration, Path(args.child_dir))
        return 0
    if shutil.which("valgrind") is None:
        print("bench_instructions: needs valgrind on PATH", file=sys.stderr)
        return 2
    env = dict(os.environ, PYTHONHASHSEED="0", OPENBLAS_NUM_THREADS="1",
               OMP_NUM_THREADS="1")  # idle BLAS threads would spin into the counts
    with tempfile.TemporaryDirectory() as tmp:
        cmd = ["valgrind", "--tool=callgrind", "--trace-children=yes",
               f"--dump-before={_MARKER}", f"--callgrind-out-file={tmp}/cg.%p",
               sys.executable, __file__, args.scenario, "--duration", str(args.duration),
               _CHILD_FLAG, tmp]
        done = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True)
        if done.returncode != 0:
            print(done.stderr[-2000:], file=sys.stderr)
            return 1
        parts: dict[str, list[str]] = {}
        for path in glob.glob(f"{tmp}/cg.*"):
            pid = Path(path).name.split(".")[1]
            parts.setdefault(pid, []).append(path)
        # the measured process is the one with a part per boundary; the others are writers
        main_pid = max(parts, key=lambda p: len(parts[p]))
        counts = {int(p.rsplit(".", 1)[1]): _totals(p)
                  for p in parts[main_pid] if p.rsplit(".", 1)[1].isdigit()}
        # parts 1.. are the stretches before each boundary: 1 set-up, 2 bare, 3.. the runs
        phase = {name: counts[k + 2] for k, name in enumerate(_PHASES)}
        writers = [sum(_totals(p) for p in paths) for pid, paths in parts.items()
                   if pid != main_pid]
    bare = phase["bare"]
    print(f"scenario {Path(args.scenario).stem}, {args.duration:g} s, instructions "
          f"(callgrind), one process:")
    for name in _PHASES:
        print(f"  {name:20s} {phase[name] / 1e6:9.1f} M  ratio {phase[name] / bare:.3f}")
    if len(writers) == 1:
        both = phase["log writer process"] + writers[0]
        print(f"  log writer process, both processes {both / 1e6:.1f} M  ratio "
              f"{both / bare:.3f} (the writer runs on the other core)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
