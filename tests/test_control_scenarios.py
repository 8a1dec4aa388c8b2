"""The chapter-4 scenarios load, build their controllers, and (one of them) flies as tuned.

The closed-loop test flies sine_hybrid.yaml through the real orchestrator and JSBSim (~5 s).
Its thresholds are what the tuning gave (docs/controllers.md) with margin; a change of the
airframe or inner loop that breaks them means the outer-loop gains need another look.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from formation.airframe import load_airframe
from formation.control.config import make_controller
from formation.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
MINE = ["sine_hybrid", "time_varying_hybrid", "time_varying_hybrid_vertical", "time_varying_detached",
        "crossing_hybrid", "crossing_pid", "sine_hybrid_aerosonde", "step_zhang_liu_hybrid_aerosonde",
        "step_zhang_liu_hybrid", "step_zhang_liu_noise_hybrid", "sine_detached"]


@pytest.mark.parametrize("name", MINE)
def test_scenario_builds_every_controller(name):
    loaded = load_scenario(SCENARIOS / f"{name}.yaml")
    sc = loaded.scenario
    ids = [a.id for a in sc.agents]
    for spec in sc.agents:
        gains = load_airframe(spec.airframe).gains
        c = make_controller(spec.controller, agent_id=spec.id, agent_ids=ids,
                            gains_speed=gains.speed, gains_turn=gains.turn, limits=gains.limits,
                            base_dir=loaded.base_dir, seed=sc.seed,
                            outer_dt_s=1.0 / sc.rates.outer_loop_hz)
        assert hasattr(c, "step") and hasattr(c, "reset")


def test_sine_hybrid_closed_loop_holds_the_formation():
    from formation.orchestrator import Simulation

    result = Simulation(load_scenario(SCENARIOS / "sine_hybrid.yaml"), log_path=None).run()
    s = result.summary
    assert s["status"] == "completed"
    assert s["min_separation_m"] > 10.0          # eps_p: no collision danger once joined
    assert s["steady_state_error_m"] < 1.0       # issue #5 target; measured 0.18 m (feed-forward)
    assert s["join_time_s"] is not None and s["join_time_s"] <= 30.0   # measured 8.95 s
