"""The seed's hybrid switching controller (§3.4, Fig. 3.3), and the ``pid`` controller.

Per outer-loop tick:

1. Navigation (Algorithm 2, :func:`formation.control.navigation.navigate`) gives z_i, e_d,
   e_psi and the selector s_s.
2. s_s = +1 (PIDs act):
   ``airspeed = v_r + PID_v(e_d)``, ``turn_rate = omega_r + PID_w(e_psi)``,
   ``altitude = the main point's altitude`` (handed straight through, §3.4.2; the reference
   altitude for the seed's planar formations). Each PID's bounds are
   narrowed to what the flight envelope leaves around the reference, so its anti-windup sees
   the final clip.
3. s_s = -1 (z_i = 0, collision danger) and a policy is loaded: the Dec-POMDP acts. Its action
   a = [alpha_v, alpha_w, alpha_d] in {-1, 0, 1}^3 (index 9(alpha_v+1) + 3(alpha_w+1) +
   (alpha_d+1)) is a set of accelerations (base values from the config, seed §4.2.1),
   integrated from the commands in force when it took over: once for airspeed and turn rate,
   twice for altitude (climb rate, then altitude). The policy is asked for an action once per
   ``decision_period_s`` and is fed z_i; a tree policy starts a fresh tree on every take-over.
   The selector is read at decision instants only: an action is a commitment for one decision
   period, which also stops a noisy z_i at the eps_p boundary from chattering the mode.
4. Hand-back to the PIDs is bumpless: the PIDs restart (integrators empty, derivative taken
   from the current error, so no kick), and the difference between the last Dec-POMDP command
   and the PID command fades out with ``handback_time_constant_s`` (the altitude offset also
   no faster than the climb-rate limit).

Slow reference: when the formation point moves slower than the aircraft can fly, tracking it is
impossible (the seed's step reference starts at 2 m/s, a Ranger stalls near 10 m/s). The agent
then orbits the moving point (:func:`orbit_guidance`) at radius R = v_orbit / omega_orbit with
v_orbit = airspeed_min + margin and omega_orbit = fraction * turn_rate_max, and the commands blend
linearly back to tracking while the point's speed rises through [v_orbit, v_orbit + band]. The
point's velocity is the finite difference of the resolved main point (it includes a rotating
formation's motion, which the reference speed alone would miss).

Project extensions (docs/controllers.md; each a config flag, all off = the seed):
``feed_forward`` (the point's exact velocity as speed/course reference),
``collision_lookahead_s`` (predictive z = 0, in :func:`navigate`), ``action_frame:
threat_relative`` (each used channel evades the most dangerous neighbour; vertical by id
layers), ``base_accelerations: airframe``, ``hold_until_clear`` (hold while the horizontal
closest approach is not clear; the PIDs fly v/omega once stacked; the layer is latched after
hand-back until the pair is clear).

Every command is clipped to the airframe's FlightLimits.
"""

from __future__ import annotations

import math
from typing import Union

from formation.control.config import HybridControllerConfig, PidControllerConfig
from formation.control.navigation import OBS_COLLISION, navigate_positional
from formation.control.pid import PID
from formation.control.policy_exec import AgentPolicyLike
from formation.frames import wrap_pi
from formation.interfaces import (Commands, ControllerInput, ControllerOutput, FlightLimits,
                                  PIDGains)

_atan = math.atan
_atan2 = math.atan2
_cos = math.cos
_sin = math.sin
_sqrt = math.sqrt
_hypot = math.hypot
_exp = math.exp
_HALF_PI = 0.5 * math.pi

# A formation point jumping faster than this many times the top airspeed is a formation switch,
# not motion: its finite-difference velocity is discarded for that tick.
_POINT_JUMP_FACTOR = 3.0
_TIME_EPS_S = 1e-9


def decode_hybrid_action(index: int) -> tuple[int, int, int]:
    """Action index -> (alpha_v, alpha_w, alpha_d) in {-1, 0, 1}^3 (9 av + 3 aw + ad, each +1)."""
    if not 0 <= index < 27:
        raise ValueError(f"hybrid action index {index} outside 0..26")
    return index // 9 - 1, (index // 3) % 3 - 1, index % 3 - 1


def orbit_guidance(north_m: float, east_m: float, heading_rad: float, centre_north_m: float,
                   centre_east_m: float, centre_vn_mps: float, centre_ve_mps: float,
                   airspeed_mps: float, radius_m: float, direction: int,
                   convergence_gain: float, heading_gain_per_s: float) -> tuple[float, float]:
    """Course and turn rate that put an aircraft flying at ``airspeed_mps`` on a circle of
    ``radius_m`` about a centre moving at (centre_vn, centre_ve). Returns
    (desired_heading_rad, turn_rate_rps), the turn rate not yet clipped.

    In the frame moving with the centre, the wanted relative course is the circle's tangent
    turned toward the circle by atan(k (rho - R) / R) (a Lyapunov vector field: straight at the
    centre from far away, tangent on the circle, outward inside it). ``direction`` +1 orbits
    clockwise seen from above (heading increasing, positive turn rate), -1 counter-clockwise.
    The relative speed s along that course is the one for which the ground velocity
    v_c + s u has magnitude ``airspeed_mps`` (no wind: airspeed = ground speed):
    s = -(v_c.u) + sqrt((v_c.u)^2 - |v_c|^2 + v^2). The turn rate is the feed-forward rotation
    of the relative velocity (tangential part of s over rho, = v/R on a circle about a fixed
    centre) plus ``heading_gain_per_s`` times the wrapped course error.
    """
    rn = north_m - centre_north_m
    re = east_m - centre_east_m
    rho = _hypot(rn, re)
    theta = _atan2(re, rn)  # bearing of the aircraft seen from the centre
    conv = _atan(convergence_gain * (rho - radius_m) / radius_m)
    chi = theta + direction * (_HALF_PI + conv)
    un = _cos(chi)
    ue = _sin(chi)
    vu = centre_vn_mps * un + centre_ve_mps * ue
    disc = vu * vu - (centre_vn_mps * centre_vn_mps + centre_ve_mps * centre_ve_mps) \
        + airspeed_mps * airspeed_mps
    s = -vu + _sqrt(disc) if disc > 0.0 else 0.0
    if s < 0.0:
        s = 0.0
    gn = centre_vn_mps + s * un
    ge = centre_ve_mps + s * ue
    psi_d = _atan2(ge, gn) if (gn != 0.0 or ge != 0.0) else chi
    ff = direction * s * _cos(conv) / (rho if rho > radius_m else radius_m)
    return psi_d, ff + heading_gain_per_s * wrap_pi(psi_d - heading_rad)


class HybridController:
    """Hybrid PID / Dec-POMDP outer loop of one agent (``policy=None``: the ``pid`` controller)."""

    def __init__(self, config: Union[HybridControllerConfig, PidControllerConfig], *,
                 gains_speed: PIDGains, gains_turn: PIDGains, limits: FlightLimits,
                 policy: AgentPolicyLike | None) -> None:
        self.limits = limits
        self.policy = policy
        self.pid_v = PID(gains_speed)
        self.pid_w = PID(gains_turn)
        self.heading_blend_m = config.heading_blend_m
        self.abeam_lookahead_m = config.abeam_lookahead_m
        self.reference_is_obstacle = config.reference_is_obstacle
        self.collision_lookahead_s = config.collision_lookahead_s
        self.feed_forward = config.feed_forward
        self.wind_tau_s = config.wind_estimate_time_constant_s
        self.threat_frame = False
        self.hold_until_clear = False
        self.vertical_separation_m = 0.0
        if isinstance(config, HybridControllerConfig):
            self.decision_period_s = config.decision_period_s
            if config.base_accelerations == "airframe":
                tau = config.authority_time_s
                self.alpha_v_base = 0.5 * (limits.airspeed_max_mps - limits.airspeed_min_mps) / tau
                self.alpha_w_base = limits.turn_rate_max_rps / tau
                self.alpha_d_base = limits.climb_rate_max_mps / tau
            else:
                self.alpha_v_base = config.alpha_v_base_mps2
                self.alpha_w_base = config.alpha_w_base_rps2
                self.alpha_d_base = config.alpha_d_base_mps2
            self.handback_tau_s = config.handback_time_constant_s
            self.threat_frame = config.action_frame == "threat_relative"
            self.hold_until_clear = config.hold_until_clear
            self.vertical_separation_m = config.vertical_separation_m
        else:
            self.decision_period_s = 1.0
            self.alpha_v_base = self.alpha_w_base = self.alpha_d_base = 0.0
            self.handback_tau_s = 1.0
        orbit = config.orbit
        self.orbit_enabled = orbit.enabled
        self.orbit_airspeed_mps = min(limits.airspeed_min_mps + orbit.airspeed_margin_mps,
                                      limits.airspeed_max_mps)
        self.orbit_turn_rate_rps = orbit.turn_rate_fraction * limits.turn_rate_max_rps
        self.orbit_radius_m = self.orbit_airspeed_mps / self.orbit_turn_rate_rps
        self.orbit_band_mps = orbit.blend_band_mps
        self.orbit_k_conv = orbit.convergence_gain
        self.orbit_k_heading = orbit.heading_gain_per_s
        self.orbit_direction = 1 if orbit.direction == "clockwise" else -1
        # The threat assessment feeds only the Dec-POMDP branch (its selector and actions).
        self._needs_threat = policy is not None or self.hold_until_clear or self.threat_frame
        self._state_defaults()

    def _state_defaults(self) -> None:
        self.cmd_v = self.limits.cruise_airspeed_mps
        self.cmd_w = 0.0
        self.cmd_h = self.limits.altitude_min_m
        self.cmd_h_rate = 0.0
        self.dp_active = False
        self.action = -1
        self.acc_v = self.acc_w = self.acc_d = 0.0
        self.comp = (0, 0, 0)  # the action's (alpha_v, alpha_w, alpha_d) signs
        self.next_decision_s = 0.0
        self.off_v = self.off_w = self.off_h = 0.0
        self.prev_chase = False
        self.pid_fresh = True
        self._handing_back = False
        self._split = False  # Dec-POMDP holds altitude only, the PIDs fly v and omega
        # Vertical latch (hold_until_clear + threat_relative): after an avoidance the agent keeps
        # its vertical layer (latch_off_m, fixed at the start) until the pair is clear.
        # latch_h is the offset actually added to the PIDs' altitude target (rate-limited).
        self.latch_id = None
        self.latch_off_m = 0.0
        self.latch_h = 0.0
        self.prev_point = None
        self.prev_time_s = None
        self.point_vn = self.point_ve = 0.0
        self.wind_n = self.wind_e = 0.0  # low-passed horizontal wind estimate (wind feed-forward)
        self.wind_fresh = True

    # ------------------------------------------------------------------ protocol
    def reset(self, initial: ControllerInput) -> None:
        self._state_defaults()
        self.cmd_v = initial.own.airspeed_mps
        self.cmd_w = initial.reference.turn_rate_rps
        self.cmd_h = initial.own.altitude_m
        self.prev_point = initial.targets.main_ned_m
        self.prev_time_s = initial.time_s
        psi = initial.reference.heading_rad
        self.point_vn = initial.reference.speed_mps * _cos(psi)
        self.point_ve = initial.reference.speed_mps * _sin(psi)
        self.pid_v.reset()
        self.pid_w.reset()
        self.pid_fresh = True
        if self.policy is not None:
            self.policy.reset()

    def step(self, inp: ControllerInput) -> ControllerOutput:
        dt = inp.dt_s
        t = inp.time_s
        ref = inp.reference
        nav = navigate_positional(inp.own, ref, inp.targets, inp.neighbours,
                                  self.heading_blend_m, self.abeam_lookahead_m,
                                  self.reference_is_obstacle, self.collision_lookahead_s, t,
                                  self.feed_forward, self._needs_threat)
        self._update_point_velocity(inp)
        if self.wind_tau_s > 0.0:
            self._update_wind(inp.own, dt)

        # --- selector (read at decision instants while the Dec-POMDP holds the aircraft)
        if self.policy is not None:
            want_dp = nav.observation == OBS_COLLISION
            if self.dp_active:
                if t + _TIME_EPS_S >= self.next_decision_s:
                    if not want_dp and self.hold_until_clear:
                        th = nav.threat
                        want_dp = th is not None and th.cpa_horizontal_m <= inp.targets.eps_p_m
                    if want_dp:
                        # A held aircraft is still in the model's collision state.
                        self._decide(OBS_COLLISION)
                        self._resync(t)
                    else:
                        self._hand_back()
            elif want_dp:
                self._take_over(nav.observation, t)

        if self.hold_until_clear and self.threat_frame:
            self._update_latch(nav, inp)
        if self.dp_active:
            th = nav.threat
            if self.threat_frame and th is not None:
                self._threat_accelerations(th, inp)
            v, w, h = self._integrate(dt)
            mode = 0
            orbit_weight = 0.0
            if (self.hold_until_clear and self.threat_frame and th is not None
                    and abs(th.rel_ned_m[2]) > inp.targets.eps_p_m):
                # Stacked more than eps_p apart vertically, the pair cannot collide: the PIDs
                # fly the horizontal channels again (an exchange of points completes instead of
                # the along-track action undoing it), the Dec-POMDP keeps the altitude until
                # the horizontal closest approach is clear. Entered bumplessly, like a hand-back.
                if not self._split:
                    self._split = True
                    self.pid_fresh = True
                    self._handing_back = True
                v, w, _, mode, orbit_weight = self._pid_commands(nav, inp, dt)
            elif self._split:
                self._split = False  # back to full avoidance, from the commands in force
            v, w, h = self._clip(v, w, h)
        else:
            # already inside the envelope: _pid_commands clips what it returns
            v, w, h, mode, orbit_weight = self._pid_commands(nav, inp, dt)
            self.cmd_h_rate = (h - self.cmd_h) / dt
        self.cmd_v, self.cmd_w, self.cmd_h = v, w, h

        return ControllerOutput(
            Commands(v, w, h),
            {
                "observation": float(nav.observation),
                "action": float(self.action if self.dp_active else -1),
                "selector": -1.0 if self.dp_active else 1.0,
                "e_d_m": nav.e_d_m,
                "e_psi_rad": nav.e_psi_rad,
                "formation_error_m": nav.distance_main_m,
                "decpomdp_active": 1.0 if self.dp_active else 0.0,
                "mode": float(mode),
                "orbit_weight": orbit_weight,
            },
        )

    def _clip(self, v: float, w: float, h: float) -> tuple[float, float, float]:
        lim = self.limits
        if v < lim.airspeed_min_mps:
            v = lim.airspeed_min_mps
        elif v > lim.airspeed_max_mps:
            v = lim.airspeed_max_mps
        wmax = lim.turn_rate_max_rps
        if w > wmax:
            w = wmax
        elif w < -wmax:
            w = -wmax
        if h < lim.altitude_min_m:
            h = lim.altitude_min_m
        return v, w, h

    # ------------------------------------------------------------------ Dec-POMDP branch
    def _take_over(self, observation: int, t: float) -> None:
        self.dp_active = True
        self.policy.reset()  # a fresh tree per intervention: the plan starts from b0
        self.next_decision_s = t
        self._decide(observation)
        self._resync(t)

    def _decide(self, observation: int) -> None:
        a = self.policy.act(observation)
        av, aw, ad = decode_hybrid_action(a)
        self.action = a
        self.comp = (av, aw, ad)
        self.acc_v = av * self.alpha_v_base
        self.acc_w = aw * self.alpha_w_base
        self.acc_d = ad * self.alpha_d_base
        self.next_decision_s += self.decision_period_s

    def _threat_accelerations(self, th, inp: ControllerInput) -> None:
        """Accelerations of the held action in the threat's frame (``action_frame:
        threat_relative``), re-evaluated every tick from the current geometry (the threat moves).

        The policy's component signs are not used, only which components are non-zero: the
        hybrid model's actions are defined on the abstract states 0..7 and carry no geometry, so
        the geometry picks the evasive direction of each channel the policy chose to use.
        """
        av, aw, ad = self.comp
        psi = inp.own.heading_rad
        rn, re, rd = th.rel_ned_m
        c, s = _cos(psi), _sin(psi)
        lower_id = inp.agent_id < th.sender_id
        # Along-track in the *formation's* frame (reference heading), which is antisymmetric for
        # the pair (each agent's own heading is not: two agents turning toward each other both
        # see the other "ahead" and would both slow down): threat ahead -> slow down, behind ->
        # speed up; abeam (within 1 m) the lower id speeds up, so the two never pick the same.
        psi_r = inp.reference.heading_rad
        along = rn * _cos(psi_r) + re * _sin(psi_r)
        gap_dir = -1.0 if along > 1.0 else (1.0 if along < -1.0 else (1.0 if lower_id else -1.0))
        self.acc_v = abs(av) * self.alpha_v_base * gap_dir
        if aw != 0:
            # Away from the threat's bearing. Dead ahead or behind (within ~3 deg): on opposite
            # headings both turn right (rules of the air: a head-on pair turns apart); on
            # similar headings (one overtaking the other on the same line) the lower id turns
            # right and the other left, else both would turn the same way in the world.
            cross = re * c - rn * s  # + when the threat is right of the heading
            tol = 0.05 * th.distance_m
            if cross > tol:
                turn_dir = -1.0
            elif cross < -tol:
                turn_dir = 1.0
            elif _cos(th.heading_rad - psi) < 0.0:
                turn_dir = 1.0
            else:
                turn_dir = 1.0 if lower_id else -1.0
            self.acc_w = self.alpha_w_base * turn_dir
        else:
            # Relax toward the reference turn rate instead of holding a turn into the threat.
            err = inp.reference.turn_rate_rps - self.cmd_w
            step = self.alpha_w_base * inp.dt_s
            self.acc_w = (err if abs(err) < step else math.copysign(step, err)) / inp.dt_s
        # Vertical: toward this agent's layer (``_layer_offset_m``, fixed for the whole
        # avoidance by the latch), the climb rate proportional to the remaining height (1/s)
        # and saturated at the climb limit; a zero alpha_d keeps the current rate, but never
        # past the layer.
        cmax = self.limits.climb_rate_max_mps
        layer = (self.latch_off_m if self.latch_id is not None
                 else self._layer_offset_m(inp))  # no latch without hold_until_clear
        to_go = -inp.targets.main_ned_m[2] + layer - self.cmd_h
        wanted = to_go if abs(to_go) < cmax else math.copysign(cmax, to_go)
        if ad != 0:
            target_rate = wanted
        else:
            target_rate = self.cmd_h_rate
            if target_rate * to_go <= 0.0 or abs(target_rate) > abs(wanted):
                target_rate = wanted if target_rate * to_go > 0.0 else 0.0
        err = target_rate - self.cmd_h_rate
        step = self.alpha_d_base * inp.dt_s
        self.acc_d = (err if abs(err) < step else math.copysign(step, err)) / inp.dt_s

    def _layer_offset_m(self, inp: ControllerInput) -> float:
        """This agent's height above its altitude target while it avoids: the agents it hears
        and itself, sorted by id, are stacked ``vertical_separation_m`` apart about the target,
        the lowest id on top ((n - 1)/2 - rank layers). Every pair then separates by at least
        one layer, and no agent is sent toward one neighbour's layer while avoiding another
        (a pairwise "lower id climbs" rule sends the middle agent of three up for one
        neighbour and down for the other). Two agents: +-vertical_separation_m / 2."""
        ids = sorted({inp.agent_id, *(m.sender_id for m in inp.neighbours)})
        rank = ids.index(inp.agent_id)
        return (0.5 * (len(ids) - 1) - rank) * self.vertical_separation_m

    def _update_latch(self, nav, inp: ControllerInput) -> None:
        """Keep this agent's avoidance layer (``_layer_offset_m``) above its altitude target
        while the neighbour the Dec-POMDP last avoided is not clear yet.

        Without it the PIDs' altitude target (the formation point) closes the vertical gap as
        soon as the horizontal prediction clears, typically because the evasive turn opened it,
        and the PIDs then fly the pair back into the same conflict (measured: a livelock in
        crossing_hybrid's along-track exchange). Clear = horizontally more than 2 eps_p apart,
        the horizontal range opening, and this agent back within eps_d of its point
        horizontally. The offset follows its target no faster than half the climb-rate limit.
        """
        th = nav.threat
        if self.dp_active and th is not None:
            if self.latch_id is None:
                self.latch_off_m = self._layer_offset_m(inp)
            self.latch_id = th.sender_id
        target = 0.0
        if self.latch_id is not None:
            msg = None
            for m in inp.neighbours:
                if m.sender_id == self.latch_id:
                    msg = m
                    break
            if msg is None:
                self.latch_id = None
            else:
                x = inp.own.position_ned_m
                ov = inp.own.velocity_ned_mps
                rn = msg.position_ned_m[0] - x[0]
                re = msg.position_ned_m[1] - x[1]
                vn = msg.velocity_ned_mps[0] - ov[0]
                ve = msg.velocity_ned_mps[1] - ov[1]
                tg = inp.targets
                # Horizontal distance to the point: the layer itself is a vertical error.
                to_point_m = _hypot(tg.main_ned_m[0] - x[0], tg.main_ned_m[1] - x[1])
                clear = (_hypot(rn, re) > 2.0 * tg.eps_p_m and rn * vn + re * ve > 0.0
                         and to_point_m <= tg.eps_d_m)
                if clear and not self.dp_active:
                    self.latch_id = None
                else:
                    target = self.latch_off_m
        if self.dp_active:
            self.latch_h = target  # the altitude integrator flies; the hand-back offset bridges
        else:
            max_dh = 0.5 * self.limits.climb_rate_max_mps * inp.dt_s
            d = target - self.latch_h
            self.latch_h += d if abs(d) <= max_dh else math.copysign(max_dh, d)

    def _resync(self, t: float) -> None:
        # Decisions are due every period from the take-over; if a tick is longer than the
        # period, the schedule restarts from now rather than firing a burst of decisions.
        if self.next_decision_s <= t:
            self.next_decision_s = t + self.decision_period_s

    def _integrate(self, dt: float) -> tuple[float, float, float]:
        lim = self.limits
        # Integrators stop at the envelope (anti-windup): a saturated command stays put until
        # an opposite acceleration arrives, instead of having to unwind first.
        v = self.cmd_v + self.acc_v * dt
        w = self.cmd_w + self.acc_w * dt
        rate = self.cmd_h_rate + self.acc_d * dt
        cmax = lim.climb_rate_max_mps
        if rate > cmax:
            rate = cmax
        elif rate < -cmax:
            rate = -cmax
        h = self.cmd_h + rate * dt
        if h < lim.altitude_min_m:
            h = lim.altitude_min_m
            if rate < 0.0:
                rate = 0.0
        self.cmd_h_rate = rate
        return v, w, h

    def _hand_back(self) -> None:
        self.dp_active = False
        self._split = False
        self.action = -1
        self.pid_fresh = True
        self._handing_back = True  # offsets are taken against the first PID command

    # ------------------------------------------------------------------ PID branch
    def _update_point_velocity(self, inp: ControllerInput) -> None:
        p = inp.targets.main_ned_m
        prev = self.prev_point
        if prev is not None and self.prev_time_s is not None:
            dts = inp.time_s - self.prev_time_s
            if dts > 0.0:
                vn = (p[0] - prev[0]) / dts
                ve = (p[1] - prev[1]) / dts
                if vn * vn + ve * ve <= (_POINT_JUMP_FACTOR * self.limits.airspeed_max_mps) ** 2:
                    self.point_vn, self.point_ve = vn, ve
        self.prev_point = p
        self.prev_time_s = inp.time_s

    def _update_wind(self, own, dt: float) -> None:
        """Horizontal wind = ground velocity - air velocity, the air velocity taken along the
        heading (sideslip neglected) with the vertical part of the airspeed removed; first-order
        low-pass with ``wind_estimate_time_constant_s`` (starts at the first sample)."""
        vn, ve, vd = own.velocity_ned_mps
        va2 = own.airspeed_mps * own.airspeed_mps - vd * vd
        va_h = _sqrt(va2) if va2 > 0.0 else 0.0
        wn = vn - va_h * _cos(own.heading_rad)
        we = ve - va_h * _sin(own.heading_rad)
        if self.wind_fresh:
            self.wind_n, self.wind_e = wn, we
            self.wind_fresh = False
        else:
            a = dt / (self.wind_tau_s + dt)
            self.wind_n += a * (wn - self.wind_n)
            self.wind_e += a * (we - self.wind_e)

    def _pid_commands(self, nav, inp: ControllerInput, dt: float):
        lim = self.limits
        ref = inp.reference
        # Weight of tracking versus orbiting, from the formation point's speed.
        if self.orbit_enabled:
            point_speed = _hypot(self.point_vn, self.point_ve)
            wt = (point_speed - self.orbit_airspeed_mps) / self.orbit_band_mps
            wt = 0.0 if wt < 0.0 else (1.0 if wt > 1.0 else wt)
        else:
            wt = 1.0

        v_ff = ref.speed_mps
        w_ff = ref.turn_rate_rps
        if self.feed_forward:
            pv = inp.targets.main_velocity_ned_mps
            sp = _hypot(pv[0], pv[1])
            if sp > 1.0:
                v_ff = sp
                if self.wind_tau_s > 0.0:
                    # the airspeed that makes the point's ground velocity in this wind
                    v_ff = _hypot(pv[0] - self.wind_n, pv[1] - self.wind_e)
        fresh = self.pid_fresh
        if wt > 0.0:
            if fresh:
                self.pid_v.reset(error=nav.e_d_m)
                self.pid_w.reset(error=nav.e_psi_rad)
                self.prev_chase = nav.chase_point
            u_v = self.pid_v.step(nav.e_d_m, dt, lim.airspeed_min_mps - v_ff,
                                  lim.airspeed_max_mps - v_ff)
            # The heading error jumps when its bearing term comes or goes: no derivative kick.
            u_w = self.pid_w.step(nav.e_psi_rad, dt, -lim.turn_rate_max_rps - w_ff,
                                  lim.turn_rate_max_rps - w_ff,
                                  nav.chase_point == self.prev_chase)
            self.prev_chase = nav.chase_point
            v = v_ff + u_v
            w = w_ff + u_w
        else:
            v = w = 0.0
        if wt < 1.0:
            own = inp.own
            c = inp.targets.main_ned_m
            _, w_orbit = orbit_guidance(
                own.position_ned_m[0], own.position_ned_m[1], own.heading_rad, c[0], c[1],
                self.point_vn, self.point_ve, self.orbit_airspeed_mps, self.orbit_radius_m,
                self.orbit_direction, self.orbit_k_conv, self.orbit_k_heading)
            v = wt * v + (1.0 - wt) * self.orbit_airspeed_mps
            w = wt * w + (1.0 - wt) * w_orbit
            if wt == 0.0:
                # PIDs idle while orbiting: restart them cleanly when tracking resumes.
                self.pid_fresh = True
        # Clip before the hand-back offsets: the offset must bridge the gap to what will really
        # be commanded; last command + decaying offset then stays inside the envelope.
        v, w, h = self._clip(v, w, nav.altitude_target_m + self.latch_h)

        if fresh and wt > 0.0:
            self.pid_fresh = False
        if self._handing_back:
            self.off_v = self.cmd_v - v
            self.off_w = self.cmd_w - w
            self.off_h = self.cmd_h - h
            self._handing_back = False
        if self.off_v != 0.0 or self.off_w != 0.0 or self.off_h != 0.0:
            decay = _exp(-dt / self.handback_tau_s)
            self.off_v *= decay
            self.off_w *= decay
            new_h = self.off_h * decay
            max_dh = self.limits.climb_rate_max_mps * dt
            if self.off_h - new_h > max_dh:
                new_h = self.off_h - max_dh
            elif new_h - self.off_h > max_dh:
                new_h = self.off_h + max_dh
            self.off_h = new_h
            if abs(self.off_v) < 1e-6 and abs(self.off_w) < 1e-7 and abs(self.off_h) < 1e-4:
                self.off_v = self.off_w = self.off_h = 0.0
            v, w, h = self._clip(v + self.off_v, w + self.off_w, h + self.off_h)
        return v, w, h, (0 if wt >= 1.0 else 1), 1.0 - wt
