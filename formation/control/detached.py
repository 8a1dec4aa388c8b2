"""The detached Dec-POMDP controller (seed §3.3, eqs 3.2-3.3).

Every ``decision_period_s`` the agent observes z_i by Algorithm 1 (0..3) and its policy picks
a_i: 0 steer to the nearest formation point, 1 steer away from the nearest agent. Between
decisions the action is held, but its meaning is re-evaluated every tick from the current
geometry (the signs g change as the aircraft moves):

    v     = v0 + g_v(a_i) v_b      g_v = +1 if the target is ahead (a=0) / the agent behind (a=1)
    omega = g_w(a_i) omega_b       g_w = +1 turns toward the point (a=0) / away from the agent

altitude = the reference altitude (the detached problem is planar). With no neighbour heard,
action 1 has nothing to avoid and behaves as action 0.

Scaling: the seed's v0 = 42 m/s and v_b = 10 m/s (§4.1.2) exceed a small UAV's envelope (a
Ranger flies ~10-20 m/s), so v0 defaults to the airframe's cruise speed and v_b to the seed's
ratio 10/42 of v0. omega_b defaults to the seed's 0.05 rad/s; at a small UAV's speed that is a
340 m turning circle (17 m/s) around a 15-30 m formation, so the agents overshoot their points
by hundreds of metres. ``omega_b_rps: airframe`` scales it to omega_b_fraction * turn_rate_max
(0.25 rad/s on the Ranger EX: a 68 m radius). Commands are clipped to the flight limits. The
slow-reference orbit of the hybrid controller does not apply: this controller never flies the
reference speed (v0 is fixed), as in the seed.
"""

from __future__ import annotations

import math

from formation.control.config import DecPomdpControllerConfig
from formation.control.navigation import navigate, navigate_detached
from formation.control.policy_exec import AgentPolicyLike
from formation.frames import wrap_pi
from formation.interfaces import Commands, ControllerInput, ControllerOutput, FlightLimits

_TIME_EPS_S = 1e-9
V_B_SEED_RATIO = 10.0 / 42.0  # seed §4.1.2: v_b = 10 m/s at v0 = 42 m/s


class DetachedController:
    def __init__(self, config: DecPomdpControllerConfig, *, policy: AgentPolicyLike,
                 limits: FlightLimits) -> None:
        self.policy = policy
        self.limits = limits
        self.decision_period_s = config.decision_period_s
        v0 = config.v0_mps if config.v0_mps is not None else limits.cruise_airspeed_mps
        self.v0_mps = min(max(v0, limits.airspeed_min_mps), limits.airspeed_max_mps)
        v_b = config.v_b_mps if config.v_b_mps is not None else V_B_SEED_RATIO * self.v0_mps
        self.v_b_mps = v_b
        omega_b = (config.omega_b_fraction * limits.turn_rate_max_rps
                   if config.omega_b_rps == "airframe" else config.omega_b_rps)
        self.omega_b_rps = min(omega_b, limits.turn_rate_max_rps)
        self.own_point_only = config.formation_points == "own"
        self.smooth = config.steering == "smooth"
        self.k_steer = config.steering_gain_per_s
        self.collision_lookahead_s = config.collision_lookahead_s
        self.action = 0
        self.next_decision_s = 0.0

    def reset(self, initial: ControllerInput) -> None:
        self.policy.reset()
        self.action = 0
        self.next_decision_s = initial.time_s  # decide on the first tick

    def step(self, inp: ControllerInput) -> ControllerOutput:
        lim = self.limits
        dnav = navigate_detached(inp.own, inp.targets, inp.neighbours,
                                 own_point_only=self.own_point_only,
                                 collision_lookahead_s=self.collision_lookahead_s,
                                 time_s=inp.time_s)
        if inp.time_s + _TIME_EPS_S >= self.next_decision_s:
            a = self.policy.act(dnav.observation)
            if a not in (0, 1):
                raise ValueError(f"detached policy returned action {a}, expected 0 or 1")
            self.action = a
            self.next_decision_s += self.decision_period_s
            if self.next_decision_s <= inp.time_s:  # started late or dt > period: resync
                self.next_decision_s = inp.time_s + self.decision_period_s
        if self.action == 0:
            g_v, g_w = dnav.g_v_point, dnav.g_w_point
        else:
            g_v, g_w = dnav.g_v_agent, dnav.g_w_agent
        v = self.v0_mps + g_v * self.v_b_mps
        if v < lim.airspeed_min_mps:
            v = lim.airspeed_min_mps
        elif v > lim.airspeed_max_mps:
            v = lim.airspeed_max_mps
        # Algorithm 2's errors against the own point, for logs comparable with the hybrid runs.
        nav = navigate(inp.own, inp.reference, inp.targets, inp.neighbours, assess=False)
        if self.smooth:
            w = self._smooth_turn(inp, dnav)
        else:
            w = g_w * self.omega_b_rps
        h = inp.reference.altitude_m
        if h < lim.altitude_min_m:
            h = lim.altitude_min_m
        return ControllerOutput(
            commands=Commands(airspeed_mps=v, turn_rate_rps=w, altitude_m=h),
            internals={
                "observation": float(dnav.observation),
                "action": float(self.action),
                "selector": -1.0,
                "e_d_m": nav.e_d_m,
                "e_psi_rad": nav.e_psi_rad,
                "formation_error_m": nav.distance_main_m,
                "decpomdp_active": 1.0,
                "mode": 0.0,
            },
        )

    def _smooth_turn(self, inp: ControllerInput, dnav) -> float:
        """``steering: smooth``: saturated proportional turn toward the action's target.

        Action 0: toward the formation point Algorithm 1 chose while it is ahead, the reference
        heading once it is behind; action 1: away from the nearest agent's bearing. Either way
        at most omega_b on top of omega_r, so omega_b keeps its meaning of turn authority.
        """
        own = inp.own
        psi = own.heading_rad
        x = own.position_ned_m
        ref = inp.reference
        if self.action == 0 or dnav.agent_position is None:
            p = dnav.point_position
            dn, de = p[0] - x[0], p[1] - x[1]
            along = dn * math.cos(psi) + de * math.sin(psi)
            if along > 0.0:
                err = wrap_pi(math.atan2(de, dn) - psi) * min(1.0, math.hypot(dn, de) / 10.0) \
                    + wrap_pi(ref.heading_rad - psi)
            else:
                err = wrap_pi(ref.heading_rad - psi)
        else:
            a = dnav.agent_position
            err = wrap_pi(math.atan2(a[1] - x[1], a[0] - x[0]) + math.pi - psi)
        u = self.k_steer * err
        wb = self.omega_b_rps
        u = wb if u > wb else (-wb if u < -wb else u)
        return ref.turn_rate_rps + u
