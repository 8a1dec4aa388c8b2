"""Fly a scenario through the real orchestrator and print the controllers' view of it.

    /work/venv/bin/python benchmarks/control_closed_loop.py scenarios/sine_pid.yaml [--every 5]
        [--set agents.*.controller.speed.kp=0.5 ...]

A tuning aid for the outer loop: every ``--every`` seconds one line per agent with formation
error, e_d, e_psi, observation, selector/mode and the commands, then the run summary. The
controllers are the real ones; each is wrapped by a recorder that passes calls straight through.
``--set`` is ``formation run``'s (dotted path into the scenario file, ``*`` = every list item),
so gains can be tried without editing files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from formation.commands.run import apply_overrides, apply_sets  # noqa: E402
from formation.errors import ConfigError  # noqa: E402
from formation.orchestrator import Simulation  # noqa: E402
from formation.scenario import load_scenario  # noqa: E402


class Recorder:
    def __init__(self, inner, rows, every_s):
        self.inner, self.rows, self.every_s = inner, rows, every_s
        self.type = getattr(inner, "type", None)

    def reset(self, initial):
        self.inner.reset(initial)

    def step(self, inp):
        out = self.inner.step(inp)
        k = round(inp.time_s * 100)
        if k % round(self.every_s * 100) == 0:
            self.rows.append((inp.time_s, inp.agent_id, out))
        return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario")
    ap.add_argument("--every", type=float, default=5.0)
    ap.add_argument("--duration", type=float)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    try:
        # formation run's own --set and --duration: the same flight as
        # `formation run SCENARIO --set ...`, and the same one-line errors
        loaded = apply_overrides(apply_sets(load_scenario(a.scenario), a.set),
                                 seed=None, duration_s=a.duration)
    except ConfigError as exc:
        sys.exit(f"control_closed_loop: {exc}")
    sim = Simulation(loaded, log_path=None)
    rows = []
    for agent in sim.agents.values():
        agent.controller = Recorder(agent.controller, rows, a.every)
    result = sim.run()
    if not a.quiet:
        for t, aid, out in rows:
            i, c = out.internals, out.commands
            print(f"t={t:6.1f} a{aid} err={i['formation_error_m']:7.2f} e_d={i['e_d_m']:7.2f} "
                  f"e_psi={i['e_psi_rad']:6.2f} z={int(i['observation'])} "
                  f"dp={int(i['decpomdp_active'])} act={int(i['action']):3d} mode={int(i['mode'])} "
                  f"v={c.airspeed_mps:5.2f} w={c.turn_rate_rps:6.3f} h={c.altitude_m:6.1f}")
    s = {k: v for k, v in result.summary.items() if k not in ("events", "per_agent")}
    s["per_agent_rms_error_m"] = {k: round(v["rms_error_m"], 2)
                                  for k, v in result.summary["per_agent"].items()}
    s["per_agent_final_error_m"] = {k: round(v["final_error_m"], 2)
                                    for k, v in result.summary["per_agent"].items()}
    print(json.dumps(s, default=str))


if __name__ == "__main__":
    main()
