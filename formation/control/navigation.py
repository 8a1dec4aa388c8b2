"""Navigation system: what an agent knows -> observation, errors and selector.

Two pure functions on plain data, one per controller family:

- :func:`navigate` is the seed's Algorithm 2 (§3.4.3) generalised to N agents. It returns the
  hybrid model's observation z_i in 0..7, the speed error e_d, the heading error e_psi, the
  altitude target and the selector s_s (-1: the Dec-POMDP acts, +1: the PIDs act).
- :func:`navigate_detached` is the seed's Algorithm 1 (§3.3): the detached model's observation
  z_i in 0..3 and the signs g_v, g_omega of eqs 3.2-3.3 for both actions.

Sign of e_d (the seed is ambiguous). Algorithm 2 writes f_d = x_i - (x_r + f_i), the vector
from the formation point to the agent. Taken literally, e_d = |f_d| cos(psi_e - psi_i) is then
*negative* when the point is ahead of the agent, so a PID adding e_d to the reference speed would
slow down an agent that is behind its point, and the heading term (psi_e - psi_i) would steer it
away from the point. Both only make sense for the opposite vector, so this module uses

    d = (x_r + f_i) - x_i          (agent -> its point)
    psi_e = atan2(d_east, d_north) (bearing of the point seen from the agent)
    e_d = |d|_horizontal * cos(psi_e - psi_i)

i.e. e_d is the along-track distance to the point: positive when the point is ahead (the agent
is behind it and must speed up), negative when the point is behind. The branch of Algorithm 2
(e_d <= 0 -> e_psi = psi_r - psi_i, else (psi_e - psi_i) + (psi_r - psi_i)) then reads as the
seed describes it: chase the point only while it is ahead, otherwise just fly the reference
heading and let the speed loop drop back.

Angles: every difference of headings is wrapped to (-pi, pi] before it is used. The sum of the
two heading terms is deliberately *not* wrapped: it is a sum of two error signals, not an angle,
and wrapping it could reverse the turn direction (|psi_e - psi_i| < pi/2 on that branch, so the
sum lies in (-3pi/2, 3pi/2)).

Distances: separation and distances to formation points and to the reference are 3-D (the
seed's norms are on R^3, and the Dec-POMDP altitude action can separate agents vertically);
e_d, psi_e and e_psi are horizontal (the speed and turn loops act in the horizontal plane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from formation.frames import wrap_pi
from formation.interfaces import Estimate, FormationTargets, RadioMessage, ReferenceState, Vec3

# Hybrid model observations (§3.4.1, Algorithm 2).
OBS_COLLISION = 0
OBS_BETWEEN_MAIN = 1
OBS_BETWEEN_ALT = 2
OBS_MAIN_ACHIEVED = 3
OBS_ALT_ACHIEVED = 4
OBS_APPROACH_MAIN = 5
OBS_APPROACH_ALT = 6
OBS_NO_DATA = 7

# Detached model observations (§3.3, Algorithm 1).
DOBS_COLLISION = 0
DOBS_FORMATION = 1
DOBS_APPROXIMATION = 2
DOBS_NO_DATA = 3

SELECTOR_DECPOMDP = -1
SELECTOR_PID = 1

_dist = math.dist
_hypot = math.hypot
_atan2 = math.atan2
_atan = math.atan
_cos = math.cos
_sin = math.sin
_inf = math.inf


# Built once per agent per tick: slotted but not frozen (a frozen dataclass costs ~3x to
# construct, see formation.interfaces). Treat as immutable.
@dataclass(slots=True)
class Navigation:
    """Output of Algorithm 2 for one agent at one instant."""

    observation: int            # z_i in 0..7
    selector: int               # s_s: -1 Dec-POMDP acts, +1 PIDs act
    e_d_m: float                # along-track distance to the main point, + when it is ahead
    e_psi_rad: float            # heading error fed to the turn PID (not wrapped as a sum)
    altitude_target_m: float    # e_z: the main point's altitude (= the reference's, seed)
    bearing_to_point_rad: float  # psi_e, bearing of the main point from the agent
    chase_point: bool           # True on the e_d > 0 branch (psi_e term included)
    distance_main_m: float      # |f_d|, 3-D: the formation error
    distance_alt_m: float       # |f'_d|, 3-D
    distance_reference_m: float  # r_d, 3-D
    nearest_agent_m: float      # to the nearest decoded neighbour; inf without data
    # The most dangerous neighbour (smallest predicted closest approach within the lookahead;
    # the nearest one when the prediction is off), for collision avoidance in the threat frame.
    threat: "Threat | None" = None


@dataclass(slots=True)
class Threat:
    """One neighbour's predicted closest approach, own position and velocity as the origin.

    ``rel_*`` are the neighbour's position/velocity minus the agent's (NED), the neighbour's
    radio position extrapolated to now with its radio velocity. The closest approach is over
    t in [0, lookahead]: t = 0 (the current distance) when the pair is already opening.
    """

    sender_id: int
    rel_ned_m: Vec3
    rel_velocity_ned_mps: Vec3
    distance_m: float            # now, 3-D
    cpa_m: float                 # predicted closest approach, 3-D
    cpa_time_s: float            # when, in [0, lookahead]
    cpa_horizontal_m: float      # the same prediction in the horizontal plane only
    heading_rad: float = 0.0     # the neighbour's heading, as sent


@dataclass(slots=True)
class DetachedNavigation:
    """Output of Algorithm 1 for one agent, with the signs of eqs 3.2-3.3 for both actions.

    ``g_*_point`` steer toward the nearest formation point (action 0); ``g_*_agent`` steer away
    from the nearest agent (action 1). Without neighbours the agent signs equal the point signs
    (there is nothing to avoid, so action 1 degrades to action 0).
    """

    observation: int            # z_i in 0..3
    nearest_point_m: float      # 3-D distance to the nearest formation point used
    nearest_agent_m: float      # inf without data
    g_v_point: int
    g_w_point: int
    g_v_agent: int
    g_w_agent: int
    point_position: Vec3 | None = None   # the formation point Algorithm 1 chose
    agent_position: Vec3 | None = None   # the nearest decoded neighbour; None without any


def nearest_neighbour_m(own_ned_m: Vec3, neighbours: Sequence[RadioMessage]) -> tuple[float, Vec3 | None]:
    """Distance to, and position of, the nearest decoded neighbour (inf, None without any)."""
    best = _inf
    best_pos = None
    for msg in neighbours:
        d = _dist(own_ned_m, msg.position_ned_m)
        if d < best:
            best = d
            best_pos = msg.position_ned_m
    return best, best_pos


def _closest_approach(rn: float, re: float, rd: float, vn: float, ve: float, vd: float,
                      horizon_s: float) -> tuple[float, float]:
    """(distance, time) of the closest approach of r + v t over t in [0, horizon_s]."""
    vv = vn * vn + ve * ve + vd * vd
    t = 0.0
    if vv > 1e-12 and horizon_s > 0.0:
        t = -(rn * vn + re * ve + rd * vd) / vv
        t = 0.0 if t < 0.0 else (horizon_s if t > horizon_s else t)
    return math.sqrt((rn + vn * t) ** 2 + (re + ve * t) ** 2 + (rd + vd * t) ** 2), t


def assess_threats(own: Estimate, neighbours: Sequence[RadioMessage], time_s: float,
                   lookahead_s: float) -> Threat | None:
    """The neighbour with the smallest predicted closest approach within ``lookahead_s``
    (ties: the nearer now); None without neighbours.

    Straight-line prediction on both velocities (own inertial velocity, the neighbour's as sent
    over the radio). The neighbour's position is extrapolated from its send time to ``time_s``
    (radio period and latency: up to 0.1 s + latency old, ~2 m at 17 m/s). ``lookahead_s`` 0:
    the current distances only (no prediction, no extrapolation: the seed's test).
    """
    x = own.position_ned_m
    ov = own.velocity_ned_mps
    best = None
    best_key = (_inf, _inf)
    for msg in neighbours:
        p = msg.position_ned_m
        nv = msg.velocity_ned_mps
        if lookahead_s > 0.0:
            age = time_s - msg.sent_time_s
            if age < 0.0:
                age = 0.0
            p = (p[0] + nv[0] * age, p[1] + nv[1] * age, p[2] + nv[2] * age)
        rn, re, rd = p[0] - x[0], p[1] - x[1], p[2] - x[2]
        vn, ve, vd = nv[0] - ov[0], nv[1] - ov[1], nv[2] - ov[2]
        now_m = math.sqrt(rn * rn + re * re + rd * rd)
        if lookahead_s > 0.0:
            cpa, t_cpa = _closest_approach(rn, re, rd, vn, ve, vd, lookahead_s)
            cpa_h, _ = _closest_approach(rn, re, 0.0, vn, ve, 0.0, lookahead_s)
        else:
            cpa, t_cpa, cpa_h = now_m, 0.0, _hypot(rn, re)
        key = (cpa, now_m)
        if key < best_key:
            best_key = key
            best = Threat(msg.sender_id, (rn, re, rd), (vn, ve, vd), now_m, cpa, t_cpa, cpa_h,
                          msg.heading_rad)
    return best


def navigate(own: Estimate, reference: ReferenceState, targets: FormationTargets,
             neighbours: Sequence[RadioMessage], *, heading_blend_m: float = 0.0,
             abeam_lookahead_m: float = 0.0, reference_is_obstacle: bool = True,
             collision_lookahead_s: float = 0.0, time_s: float = 0.0,
             feed_forward: bool = False, assess: bool = True) -> Navigation:
    """Algorithm 2 (seed §3.4.3) for N agents.

    Observation priority, as in the seed: 7 no data -> 0 nearest agent <= eps_p -> 3 within
    eps_d of the main point -> 4 within eps_d of the alternative point -> 5/6 farther than
    eps_r from the reference (5 when the main point is not farther than the alternative one)
    -> 1/2 farther than eps_p from the reference (same tie rule) -> 0 (an agent within eps_p of
    the reference, i.e. in the middle of the formation, is treated as in collision danger).

    ``heading_blend_m`` > 0 scales the bearing term (psi_e - psi_i) by min(1, |d| / blend), so
    that near the point, where psi_e is dominated by GPS noise, it fades out instead of flipping
    by up to +-pi/2 between samples (the agent would weave about its point). 0 gives the seed's
    formula exactly; the controller config's default is 10 m.

    ``abeam_lookahead_m`` > 0 adds atan(c / lookahead) to e_psi on the e_d <= 0 branch, c the
    point's cross-track offset (+ right of the agent's heading). The seed's branch flies only the
    reference heading there, so an agent whose point is abeam or slightly behind (e.g. right
    after a formation change) never corrects sideways until the speed loop has let the point
    creep ahead; the term is at most pi/2, so the agent still does not turn back ("spin").
    0 gives the seed's formula exactly; the controller config's default is 20 m.

    ``reference_is_obstacle`` False drops Algorithm 2's catch-all "within eps_p of the reference
    -> 0": the reference is a virtual leader, not an aircraft, and the model's state 0 is about
    pairs of agents; the agent then observes 1/2 there. True (the default) is the seed.
    """
    return navigate_positional(own, reference, targets, neighbours, heading_blend_m,
                               abeam_lookahead_m, reference_is_obstacle, collision_lookahead_s,
                               time_s, feed_forward, assess)


def navigate_positional(own: Estimate, reference: ReferenceState, targets: FormationTargets,
                        neighbours: Sequence[RadioMessage], heading_blend_m: float,
                        abeam_lookahead_m: float, reference_is_obstacle: bool,
                        collision_lookahead_s: float, time_s: float, feed_forward: bool,
                        assess: bool) -> Navigation:
    """:func:`navigate` with every option positional, for controllers that call it every
    tick (keyword passing costs ~0.3 us a call)."""
    x = own.position_ned_m
    main = targets.main_ned_m
    fd_m = _dist(x, main)
    fdp_m = _dist(x, targets.alt_ned_m)
    rd_m = _dist(x, reference.position_ned_m)
    nearest_m = _inf
    for msg in neighbours:
        d = _dist(x, msg.position_ned_m)
        if d < nearest_m:
            nearest_m = d
    # ``assess`` False: the caller never looks at the threat (a PID-only controller without
    # the predictive collision test); it is left None, which saves a third of the call.
    threat = (assess_threats(own, neighbours, time_s, collision_lookahead_s)
              if neighbours and (assess or collision_lookahead_s > 0.0) else None)

    if not neighbours:
        z = OBS_NO_DATA
    elif nearest_m <= targets.eps_p_m or (collision_lookahead_s > 0.0
                                         and threat.cpa_m <= targets.eps_p_m):
        z = OBS_COLLISION
    elif fd_m <= targets.eps_d_m:
        z = OBS_MAIN_ACHIEVED
    elif fdp_m <= targets.eps_d_m:
        z = OBS_ALT_ACHIEVED
    elif rd_m > targets.eps_r_m:
        z = OBS_APPROACH_MAIN if fd_m <= fdp_m else OBS_APPROACH_ALT
    elif rd_m > targets.eps_p_m or not reference_is_obstacle:
        z = OBS_BETWEEN_MAIN if fd_m <= fdp_m else OBS_BETWEEN_ALT
    else:
        z = OBS_COLLISION

    dn = main[0] - x[0]
    de = main[1] - x[1]
    horiz_m = _hypot(dn, de)
    psi_i = own.heading_rad
    psi_e = _atan2(de, dn)
    e_d = horiz_m * _cos(psi_e - psi_i)
    psi_r = reference.heading_rad
    if feed_forward:
        pv = targets.main_velocity_ned_mps
        if pv[0] * pv[0] + pv[1] * pv[1] > 1.0:  # a course is defined (> 1 m/s)
            psi_r = _atan2(pv[1], pv[0])
    ref_term = wrap_pi(psi_r - psi_i)
    chase = e_d > 0.0
    if chase:
        bearing_term = wrap_pi(psi_e - psi_i)
        if heading_blend_m > 0.0 and horiz_m < heading_blend_m:
            bearing_term *= horiz_m / heading_blend_m
        e_psi = bearing_term + ref_term
    else:
        e_psi = ref_term
        if abeam_lookahead_m > 0.0:
            cross = de * _cos(psi_i) - dn * _sin(psi_i)
            e_psi += _atan(cross / abeam_lookahead_m)

    # positional, in field order (keywords cost a third more, once per agent per tick)
    return Navigation(z, SELECTOR_DECPOMDP if z == OBS_COLLISION else SELECTOR_PID, e_d, e_psi,
                      # The seed's e_z is the reference altitude; the main point's altitude is
                      # the same for the seed's planar formations and also honours an offset
                      # with a vertical component (e.g. to cross agents at different heights
                      # during a formation change).
                      -main[2], psi_e, chase, fd_m, fdp_m, rd_m, nearest_m, threat)


def _signs_toward(x: Vec3, heading_rad: float, target: Vec3) -> tuple[int, int]:
    """(g_v, g_omega) that steer toward ``target``: +1 speed when it is ahead (along-track >= 0),
    +1 turn (clockwise, heading increasing) when its bearing is to the right (or dead ahead)."""
    dn = target[0] - x[0]
    de = target[1] - x[1]
    along = dn * _cos(heading_rad) + de * _sin(heading_rad)
    g_v = 1 if along >= 0.0 else -1
    g_w = 1 if wrap_pi(_atan2(de, dn) - heading_rad) >= 0.0 else -1
    return g_v, g_w


def navigate_detached(own: Estimate, targets: FormationTargets,
                      neighbours: Sequence[RadioMessage], *, own_point_only: bool = False,
                      collision_lookahead_s: float = 0.0, time_s: float = 0.0
                      ) -> DetachedNavigation:
    """Algorithm 1 (seed §3.3): 3 no data -> 0 nearest agent <= eps_p -> 1 nearest formation
    point <= eps_d -> 2.

    The nearest formation point is taken over every agent's main point (the seed's set F);
    ``own_point_only`` restricts it to this agent's main point (the seed's time-varying run, in
    which agents 1 and 3 "received only" their own point).
    """
    x = own.position_ned_m
    if own_point_only:
        point = targets.main_ned_m
        point_m = _dist(x, point)
    else:
        point = targets.main_ned_m
        point_m = _inf
        for p in targets.all_main_ned_m:
            d = _dist(x, p)
            if d < point_m:
                point_m = d
                point = p
        if point_m == _inf:  # no fleet list given: fall back to the own point
            point_m = _dist(x, point)
    agent_m, agent_pos = nearest_neighbour_m(x, neighbours)

    if not neighbours:
        z = DOBS_NO_DATA
    elif agent_m <= targets.eps_p_m or (
            collision_lookahead_s > 0.0
            and assess_threats(own, neighbours, time_s, collision_lookahead_s).cpa_m
            <= targets.eps_p_m):
        # (predictive test as in navigate(); 0 = the seed's current distance only)
        z = DOBS_COLLISION
    elif point_m <= targets.eps_d_m:
        z = DOBS_FORMATION
    else:
        z = DOBS_APPROXIMATION

    gvp, gwp = _signs_toward(x, own.heading_rad, point)
    if agent_pos is None:
        gva, gwa = gvp, gwp
    else:
        gv, gw = _signs_toward(x, own.heading_rad, agent_pos)
        gva, gwa = -gv, -gw
    return DetachedNavigation(observation=z, nearest_point_m=point_m, nearest_agent_m=agent_m,
                              g_v_point=gvp, g_w_point=gwp, g_v_agent=gva, g_w_agent=gwa,
                              point_position=point, agent_position=agent_pos)
