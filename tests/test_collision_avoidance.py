"""Collision avoidance of the hybrid controller (docs/controllers.md "Collision avoidance").

Two parts:

- the geometry on plain data: the predictive closest approach (``assess_threats``) and the
  directions of the threat-relative actions (no mocks: the real controller on real dataclasses);
- the forced crossings flown for real through the orchestrator and JSBSim:
  ``crossing_pid.yaml`` (the PIDs alone) and ``crossing_hybrid.yaml`` (the same flight with the
  hybrid controller) and the seed's time-varying swap (``time_varying_hybrid.yaml``), each a few
  seconds of wall time.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from control_support import (LIMITS, SPEED_GAINS, TURN_GAINS, controller_input,
                             hybrid_action_index, reference, targets)
from formation.control.config import HybridControllerConfig
from formation.control.hybrid import HybridController
from formation.control.navigation import OBS_COLLISION, assess_threats, navigate
from formation.interfaces import Estimate, RadioMessage
from formation.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
SAFE_SEPARATION_M = 3.0


def _own(pos, vel, heading=0.0) -> Estimate:
    return Estimate(position_ned_m=tuple(pos), heading_rad=heading, airspeed_mps=17.0,
                    altitude_m=-pos[2], velocity_ned_mps=tuple(vel))


def _msg(sender, pos, vel, t=0.0) -> RadioMessage:
    return RadioMessage(sender_id=sender, sent_time_s=t, position_ned_m=tuple(pos),
                        heading_rad=0.0, velocity_ned_mps=tuple(vel))


# ------------------------------------------------------------------ prediction

def test_closest_approach_of_two_converging_agents():
    # 30 m apart abeam, closing at 10 m/s: they meet in 3 s.
    own = _own((0.0, 0.0, -100.0), (17.0, 5.0, 0.0))
    th = assess_threats(own, [_msg(3, (0.0, 30.0, -100.0), (17.0, -5.0, 0.0))], 0.0, 4.0)
    assert th.sender_id == 3
    assert th.distance_m == pytest.approx(30.0)
    assert th.cpa_time_s == pytest.approx(3.0)
    assert th.cpa_m == pytest.approx(0.0, abs=1e-9)
    # Beyond the horizon the prediction stops at the horizon.
    th2 = assess_threats(own, [_msg(3, (0.0, 30.0, -100.0), (17.0, -5.0, 0.0))], 0.0, 2.0)
    assert th2.cpa_time_s == pytest.approx(2.0) and th2.cpa_m == pytest.approx(10.0)


def test_opening_pair_predicts_the_current_distance_and_stale_messages_are_extrapolated():
    own = _own((0.0, 0.0, -100.0), (17.0, 0.0, 0.0))
    th = assess_threats(own, [_msg(2, (0.0, 20.0, -100.0), (17.0, 3.0, 0.0))], 0.0, 4.0)
    assert th.cpa_time_s == 0.0 and th.cpa_m == pytest.approx(20.0)
    # A message sent 0.5 s ago by an agent 1 m/s faster: it is now 0.5 m further on.
    th = assess_threats(own, [_msg(2, (0.0, 20.0, -100.0), (18.0, 0.0, 0.0), t=9.5)], 10.0, 4.0)
    assert th.rel_ned_m[0] == pytest.approx(9.0)  # own position is not moved, the message is


def test_predictive_observation_fires_before_the_seed_test():
    ref = reference()
    tg = targets((0.0, 20.0, -100.0), eps_p=10.0)
    own = _own((0.0, 0.0, -100.0), (17.0, 5.0, 0.0))
    nb = [_msg(3, (0.0, 30.0, -100.0), (17.0, -5.0, 0.0))]
    seed = navigate(own, ref, tg, nb, reference_is_obstacle=False)
    assert seed.observation != OBS_COLLISION           # 30 m > eps_p now
    pred = navigate(own, ref, tg, nb, reference_is_obstacle=False, collision_lookahead_s=4.0)
    assert pred.observation == OBS_COLLISION and pred.selector == -1


# ------------------------------------------------------------------ threat-relative actions

def _hybrid(**kw) -> HybridController:
    cfg = HybridControllerConfig(type="hybrid", policy=Path("unused.json"),
                                 collision_lookahead_s=4.0, action_frame="threat_relative",
                                 base_accelerations="airframe", **kw)
    return HybridController(cfg, gains_speed=SPEED_GAINS, gains_turn=TURN_GAINS, limits=LIMITS,
                            policy=_Fixed(hybrid_action_index(-1, -1, -1)))


class _Fixed:
    """A policy that always plays one action (a real AgentPolicyLike, not a mock of one)."""

    def __init__(self, action: int) -> None:
        self.action = action

    def reset(self) -> None:
        pass

    def act(self, observation: int) -> int:
        return self.action


def _fly_two_ticks(ctl: HybridController, agent_id: int, own: Estimate, nb):
    ref = reference()
    tg = targets((-15.0, 0.0, -100.0), eps_p=10.0)
    inp0 = controller_input(0.0, own, ref, tg, nb, agent_id=agent_id)
    ctl.reset(inp0)
    ctl.step(inp0)
    return ctl.step(controller_input(0.01, own, ref, tg, nb, agent_id=agent_id))


def test_threat_relative_actions_turn_away_open_the_gap_and_split_vertically():
    # Agent 1 with agent 3 converging from its right and slightly behind. The policy plays
    # (-1, -1, -1), which in the seed's absolute frame is "slower, turn left, descend" for both.
    own = _own((0.0, 0.0, -100.0), (17.0, 5.0, 0.0))
    nb = [_msg(3, (-3.0, 25.0, -100.0), (17.0, -5.0, 0.0))]
    c1 = _hybrid()
    out = _fly_two_ticks(c1, 1, own, nb)
    assert out.internals["decpomdp_active"] == 1.0
    assert c1.acc_v > 0.0         # threat behind: speed up
    assert c1.acc_w < 0.0         # threat on the right: turn left
    assert c1.acc_d > 0.0         # lower id climbs
    # Agent 3's mirror view: threat on its left and ahead, higher id.
    own3 = _own((-3.0, 25.0, -100.0), (17.0, -5.0, 0.0))
    c3 = _hybrid()
    _fly_two_ticks(c3, 3, own3, [_msg(1, (0.0, 0.0, -100.0), (17.0, 5.0, 0.0))])
    assert c3.acc_v < 0.0 and c3.acc_w > 0.0 and c3.acc_d < 0.0


def test_absolute_frame_keeps_the_seed_semantics():
    cfg = HybridControllerConfig(type="hybrid", policy=Path("unused.json"),
                                 collision_lookahead_s=4.0)
    c = HybridController(cfg, gains_speed=SPEED_GAINS, gains_turn=TURN_GAINS, limits=LIMITS,
                         policy=_Fixed(hybrid_action_index(-1, -1, -1)))
    own = _own((0.0, 0.0, -100.0), (17.0, 5.0, 0.0))
    _fly_two_ticks(c, 1, own, [_msg(3, (-3.0, 25.0, -100.0), (17.0, -5.0, 0.0))])
    assert (c.acc_v, c.acc_w, c.acc_d) == pytest.approx((-1.0, -0.06283185307, -0.5))


# ------------------------------------------------------------------ closed loop, real JSBSim

def _fly(name: str) -> dict:
    from formation.orchestrator import Simulation

    result = Simulation(load_scenario(SCENARIOS / f"{name}.yaml"), log_path=None).run()
    assert result.summary["status"] == "completed"
    return result.summary


@pytest.fixture(scope="module")
def crossing_summaries() -> dict:
    return {name: _fly(name) for name in ("crossing_pid", "crossing_hybrid")}


def test_crossing_with_the_pids_alone_would_collide(crossing_summaries):
    pid = crossing_summaries["crossing_pid"]
    assert pid["min_separation_m"] is not None
    # Measured 0.14 m (agents 1 and 3 at 3.6 s, the X crossing; 0.32 m for agents 1 and 2 in the
    # along-track exchange at 76.9 s): the PIDs fly both conflicts straight through.
    assert pid["min_separation_m"] < SAFE_SEPARATION_M
    assert pid["decpomdp_active_fraction"] == 0.0


def test_crossing_with_the_hybrid_controller_keeps_separation(crossing_summaries):
    hyb = crossing_summaries["crossing_hybrid"]
    pid = crossing_summaries["crossing_pid"]
    assert hyb["min_separation_m"] >= SAFE_SEPARATION_M      # measured 8.9 m
    assert hyb["min_separation_m"] > pid["min_separation_m"]
    assert hyb["decpomdp_takeover_times_s"]                 # the Dec-POMDP did act
    assert hyb["steady_state_error_m"] < 1.0                # re-formed (0.05 m over 135-180 s)


def test_time_varying_swap_keeps_separation():
    s = _fly("time_varying_hybrid")
    assert s["min_separation_m"] >= SAFE_SEPARATION_M       # measured 5.8 m (seed design: 0.2 m)
    assert s["steady_state_error_m"] < 1.0
