"""Dec-POMDP planning benchmarks.

    python benchmarks/bench_decpomdp.py hybrid            # builder -> solved policy, N=3, h=2
    python benchmarks/bench_decpomdp.py scaling           # hybrid model, N = 2..5 agents
    python benchmarks/bench_decpomdp.py problems [--problems DIR]   # MADP's problems
    python benchmarks/bench_decpomdp.py seed              # the seed's two models, h = 2, 3

Every measurement runs in a fresh subprocess so that wall time includes imports and model
building, and the peak resident memory (``ru_maxrss`` of that process) is the whole cost --
the same quantities MADP's 7.9 s / 660 MB (DP-JESP on the hybrid model, h = 2) measure.
Keep runs short: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

MADP_HYBRID = {"wall_s": 7.9, "peak_mb": 660.0, "value": 35.5953, "solver": "dp-jesp"}

PROBLEMS = [  # (file, discount override, horizons, published optima)
    ("dectiger", None, (2, 3, 4, 5), (-4.0, 5.19081, 4.80276, 7.02645)),
    ("dectiger", 0.9, (2, 3), (-3.8, 3.64456)),
    ("broadcastChannel", None, (2, 3, 4), (2.0, 2.99, 3.89)),
    ("recycling", 1.0, (2, 3, 4), (7.0, 10.6601, 13.38)),
    ("recycling", None, (2, 3), (6.8, 9.7647)),
    ("GridSmall", 1.0, (2, 3), (0.91, 1.55044)),
    ("fireFighting_2_3_3", None, (2, 3), (-4.3835, -5.73697)),
    ("boxPushingUAI07", None, (2, 3), (17.6, 66.081)),
]


def _child(spec: dict) -> dict:
    """One measurement, inside the subprocess."""
    import resource
    t0 = time.perf_counter()
    import numpy as np  # noqa: F401  (import cost is part of the wall time)
    from formation.decpomdp.cli import load_model_spec, solve
    t_import = time.perf_counter()
    base_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    model = load_model_spec(spec["model"], spec.get("agents"))
    t_build = time.perf_counter()
    out = {"model": model.name, "n_agents": model.n_agents, "states": model.n_states,
           "actions_per_agent": list(model.action_sizes), "joint_actions": model.n_joint_actions,
           "joint_observations": model.n_joint_observations,
           "model_mb": (model.transition.nbytes + model.observation.nbytes + model.reward.nbytes) / 2**20}
    try:
        res = solve(model, spec["solver"], spec["horizon"], spec.get("discount"),
                    spec.get("restarts", 10), spec.get("seed", 0), spec.get("time_limit"))
        out.update(value=res.value, value_undiscounted=res.value_undiscounted, solver=res.solver,
                   extras={k: v for k, v in res.extras.items() if k != "restart_values"})
        if spec.get("out"):
            from formation.decpomdp.policy import save_result
            save_result(spec["out"], model, res)
    except Exception as exc:  # reported, not hidden: the table says why a row is missing
        out.update(error=f"{type(exc).__name__}: {exc}")
    t_end = time.perf_counter()
    out.update(import_s=t_import - t0, build_s=t_build - t_import, solve_s=t_end - t_build,
               wall_s=t_end - t0, peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
               baseline_mb=base_kb / 1024)
    return out


def measure(spec: dict, timeout: float = 300.0) -> dict:
    """Run ``spec`` in a subprocess; wall time measured around the whole process as well."""
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OMP_NUM_THREADS", "1")   # shared machine: one core per measurement
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], env=env,
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {**spec, "error": f"timeout after {timeout:.0f} s"}
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {**spec, "error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = wall
    return out


def _fmt(x, nd=4):
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def bench_hybrid(args) -> list[dict]:
    rows = []
    for solver in ("dp-jesp", "exact"):
        r = measure({"model": "hybrid", "agents": 3, "solver": solver, "horizon": 2,
                     "discount": args.discount, "restarts": args.restarts, "seed": 0,
                     "out": args.out if solver == "exact" else None})
        rows.append(r)
    print(f"hybrid model, N=3, h=2 (builder -> solved policy, fresh process); MADP DP-JESP: "
          f"{MADP_HYBRID['wall_s']} s wall, {MADP_HYBRID['peak_mb']:.0f} MB, value "
          f"{MADP_HYBRID['value']} (plain sum)")
    print("| solver | value (γ) | value (plain sum) | build s | solve s | process wall s | peak MB |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r.get('solver')} | error: {r['error']} |||||")
            continue
        print(f"| {r['solver']} | {_fmt(r['value'])} | {_fmt(r['value_undiscounted'])} | "
              f"{_fmt(r['build_s'], 3)} | {_fmt(r['solve_s'], 3)} | {_fmt(r['process_wall_s'], 2)} | "
              f"{_fmt(r['peak_mb'], 0)} |")
    return rows


def bench_scaling(args) -> list[dict]:
    rows = []
    for n in range(2, args.max_agents + 1):
        for solver in ("dp-jesp", "exact"):
            r = measure({"model": "hybrid", "agents": n, "solver": solver, "horizon": 2,
                         "discount": args.discount, "restarts": args.restarts, "seed": 0},
                        timeout=args.timeout)
            r.setdefault("n_agents", n)
            r.setdefault("solver", solver)
            rows.append(r)
    print("| N | joint actions | joint obs | model MB | solver | value (γ) | build s | solve s | wall s | peak MB |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r and "joint_actions" not in r:
            print(f"| {r['n_agents']} | | | | {r['solver']} | {r['error']} | | | | |")
            continue
        val = r.get("error") or _fmt(r.get("value"))
        print(f"| {r['n_agents']} | {r['joint_actions']:,} | {r['joint_observations']:,} | "
              f"{_fmt(r['model_mb'], 1)} | {r['solver']} | {val} | {_fmt(r['build_s'], 2)} | "
              f"{_fmt(r['solve_s'], 2)} | {_fmt(r.get('process_wall_s'), 2)} | {_fmt(r['peak_mb'], 0)} |")
    return rows


def bench_problems(args) -> list[dict]:
    rows = []
    root = args.problems
    if not os.path.isdir(root):
        print(f"bench_decpomdp: no folder of MADP problems at {root} (give --problems DIR, "
              "or set FORMATION_SHARED to the folder holding dpomdp/)", file=sys.stderr)
        raise SystemExit(2)
    print("| problem | γ | h | published | exact | exact s | nodes | DP-JESP (best of restarts) | DP-JESP s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, g, hs, opts in PROBLEMS:
        for h, opt in zip(hs, opts):
            spec = {"model": f"{root}/{name}.dpomdp", "solver": "exact", "horizon": h, "discount": g,
                    "restarts": args.restarts}
            ex = measure(spec)
            dj = measure({**spec, "solver": "dp-jesp"})
            rows += [ex, dj]
            gam = "file" if g is None else g
            print(f"| {name} | {gam} | {h} | {opt} | {_fmt(ex.get('value'), 5) if 'error' not in ex else ex['error']} | "
                  f"{_fmt(ex.get('solve_s'), 3)} | {ex.get('extras', {}).get('nodes', '-')} | "
                  f"{_fmt(dj.get('value'), 5)} | {_fmt(dj.get('solve_s'), 3)} |", flush=True)
    return rows


def bench_seed(args) -> list[dict]:
    rows = []
    print("| model | h | γ | solver | value (γ) | plain sum | solve s | note |")
    print("|---|---|---|---|---|---|---|---|")
    for model in ("detached", "hybrid"):
        for h in (2, 3):
            for g in (0.9, 1.0):
                for solver in ("exact", "dp-jesp"):
                    r = measure({"model": model, "agents": 3, "solver": solver, "horizon": h,
                                 "discount": g, "restarts": args.restarts, "seed": 0},
                                timeout=args.timeout)
                    rows.append(r)
                    note = r.get("error", "")
                    print(f"| {model} | {h} | {g} | {solver} | {_fmt(r.get('value'))} | "
                          f"{_fmt(r.get('value_undiscounted'))} | {_fmt(r.get('solve_s'), 2)} | {note} |",
                          flush=True)
    return rows


def _problems_dir() -> str:
    """Where MADP's benchmark problems are, as the tests look for them (tests/conftest.py)."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for candidate in (os.environ.get("FORMATION_SHARED"), os.path.join(repo, "..", "shared"),
                      "/work/shared"):
        if candidate and os.path.isdir(os.path.join(candidate, "dpomdp")):
            return os.path.join(candidate, "dpomdp")
    return os.path.join(repo, "..", "shared", "dpomdp")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", nargs="?", default="hybrid", choices=("hybrid", "scaling", "problems", "seed"))
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    p.add_argument("--discount", type=float, default=None)
    p.add_argument("--restarts", type=int, default=10)
    p.add_argument("--max-agents", type=int, default=5)
    p.add_argument("--timeout", type=float, default=300.0)
    p.add_argument("--out", default=None, help="hybrid: write the exact policy here")
    p.add_argument("--json", default=None, help="also write all rows to this JSON file")
    p.add_argument("--problems", default=_problems_dir(),
                   help="problems: the folder of MADP's .dpomdp files (default "
                        "$FORMATION_SHARED/dpomdp, else ../shared/dpomdp beside the repository)")
    args = p.parse_args(argv)
    if args.child is not None:
        print(json.dumps(_child(json.loads(args.child)), default=str))
        return 0
    rows = {"hybrid": bench_hybrid, "scaling": bench_scaling, "problems": bench_problems,
            "seed": bench_seed}[args.what](args)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
