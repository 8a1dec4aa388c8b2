"""The omniscient observer: the true global Dec-POMDP state, for logs and metrics.

It sees true positions, every agent's formation points and who hears whom, and returns the
state the models of §3.4.1 (hybrid, 0..7) and §3.3 (detached, 0..3) describe. The controllers
never use it: it is the ground truth against which the agents' observations are judged.

The seed's definitions overlap (a fleet can be in collision danger and in formation, lose
contact while close, ...). Ties are broken in the priority order of the seed's own Algorithms
1 and 2, so that a perfect observation by every agent agrees with the global state as far as
the definitions allow:

hybrid (:func:`hybrid_state`)
  7 some agent hears no other agent
  0 some pair of agents within eps_p (3-D)
  3 every agent within eps_d of its main point          (3 before 4 if both hold)
  4 every agent within eps_d of its alternative point
  5/6 some agent farther than eps_r from the reference (an agent beyond eps_c of the
      reference but still heard also counts here: nothing else fits it)
  1/2 otherwise (every agent within eps_r of the reference)
  Main versus alternative (1/5 versus 2/6): the fleet is "nearer the main formation" when the
  sum over agents of the distance to the main point is <= the sum for the alternative one (a tie
  goes to main, like Algorithm 2's <=). Unlike Algorithm 2 an agent within eps_p of the
  reference does not make the state 0: the state definition of 0 is about pairs of agents only.

detached (:func:`detached_state`)
  3 some agent hears no other agent
  0 some pair within eps_p
  1 every agent within eps_d of its nearest formation point (Algorithm 1's test; two agents may
    share a point only if they are still more than eps_p apart, otherwise 0 wins)
  2 otherwise

Hearing: ``hears[i]`` is the collection of fleet positions (0-based indices into
``positions_ned_m``) agent i decoded recently. Without it, agents hear each other within eps_c
(the seed's model of communication).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Collection, Mapping, Optional, Sequence

from formation.interfaces import Vec3

_dist = math.dist


@dataclass(frozen=True, slots=True)
class GlobalState:
    state: int
    min_separation_m: float      # inf with fewer than two agents
    max_main_error_m: float      # worst agent's distance to its main point
    max_alt_error_m: float
    max_nearest_point_m: float   # worst agent's distance to the nearest point it may use
    isolated_agents: int         # agents that hear nobody


def _hearing(positions: Sequence[Vec3], eps_c_m: float,
             hears: Optional[Sequence[Collection[int]]]) -> list[bool]:
    n = len(positions)
    if hears is not None:
        if len(hears) != n:
            raise ValueError(f"hears has {len(hears)} entries for {n} agents")
        return [any(j != i for j in hears[i]) for i in range(n)]
    return [any(j != i and _dist(positions[i], positions[j]) <= eps_c_m for j in range(n))
            for i in range(n)]


def _min_separation(positions: Sequence[Vec3]) -> float:
    best = math.inf
    n = len(positions)
    for i in range(n):
        for j in range(i + 1, n):
            d = _dist(positions[i], positions[j])
            if d < best:
                best = d
    return best


def hybrid_state(positions_ned_m: Sequence[Vec3], main_ned_m: Sequence[Vec3],
                 alt_ned_m: Sequence[Vec3], reference_ned_m: Vec3, *, eps_d_m: float,
                 eps_p_m: float, eps_r_m: float, eps_c_m: float,
                 hears: Optional[Sequence[Collection[int]]] = None,
                 heard: Optional[Sequence[bool]] = None) -> GlobalState:
    """Global state 0..7 of the hybrid model (§3.4.1); see the module docstring for ties.

    ``heard[i]``, if given, says whether agent i hears at least one other agent (all that
    ``hears`` is used for); it takes the place of ``hears``."""
    n = len(positions_ned_m)
    if not (len(main_ned_m) == len(alt_ned_m) == n):
        raise ValueError("one main and one alternative point per agent are needed")
    if heard is None:
        heard = _hearing(positions_ned_m, eps_c_m, hears)
    elif len(heard) != n:
        raise ValueError(f"heard has {len(heard)} entries for {n} agents")
    sep = _min_separation(positions_ned_m)
    # One plain loop over the agents (the log asks for this state at the scene rate; the
    # generator expressions it replaced cost as much as the geometry).
    isolated = 0
    max_main = max_alt = nearest = 0.0
    sum_main = sum_alt = 0.0
    outside = False
    for i in range(n):
        p = positions_ned_m[i]
        dm = _dist(p, main_ned_m[i])
        da = _dist(p, alt_ned_m[i])
        if not heard[i]:
            isolated += 1
        near = da if da < dm else dm  # min(dm, da), and max() below, as the builtins pick
        if i == 0:
            max_main, max_alt, nearest = dm, da, near
        else:
            if dm > max_main:
                max_main = dm
            if da > max_alt:
                max_alt = da
            if near > nearest:
                nearest = near
        sum_main += dm
        sum_alt += da
        if not outside and _dist(p, reference_ned_m) > eps_r_m:
            outside = True

    if n >= 2 and isolated:
        s = 7
    elif sep <= eps_p_m:
        s = 0
    elif max_main <= eps_d_m:
        s = 3
    elif max_alt <= eps_d_m:
        s = 4
    elif outside:
        s = 5 if sum_main <= sum_alt else 6
    else:
        s = 1 if sum_main <= sum_alt else 2
    return GlobalState(state=s, min_separation_m=sep, max_main_error_m=max_main,
                       max_alt_error_m=max_alt, max_nearest_point_m=nearest,
                       isolated_agents=isolated)


def detached_state(positions_ned_m: Sequence[Vec3], formation_points_ned_m: Sequence[Vec3], *,
                   eps_d_m: float, eps_p_m: float, eps_c_m: float,
                   hears: Optional[Sequence[Collection[int]]] = None) -> GlobalState:
    """Global state 0..3 of the detached model (§3.3); see the module docstring for ties.

    ``formation_points_ned_m`` is the set F, one main point per agent in fleet order
    (``max_main_error_m`` pairs agent i with point i; there is no alternative formation, so
    ``max_alt_error_m`` is nan).
    """
    n = len(positions_ned_m)
    heard = _hearing(positions_ned_m, eps_c_m, hears)
    sep = _min_separation(positions_ned_m)
    nearest = [min((_dist(p, q) for q in formation_points_ned_m), default=math.inf)
               for p in positions_ned_m]
    isolated = sum(1 for h in heard if not h)
    worst_nearest = max(nearest, default=0.0)
    if n >= 2 and isolated:
        s = 3
    elif sep <= eps_p_m:
        s = 0
    elif worst_nearest <= eps_d_m:
        s = 1
    else:
        s = 2
    max_main = max((_dist(p, q) for p, q in zip(positions_ned_m, formation_points_ned_m)),
                   default=0.0)
    return GlobalState(state=s, min_separation_m=sep, max_main_error_m=max_main,
                       max_alt_error_m=math.nan, max_nearest_point_m=worst_nearest,
                       isolated_agents=isolated)


def global_state(*, true_positions: Mapping[int, Vec3], main_points: Mapping[int, Vec3],
                 alt_points: Mapping[int, Vec3], reference_ned_m: Vec3, margins,
                 hears: Optional[Mapping[int, Collection[int]]] = None,
                 heard: Optional[Mapping[int, bool]] = None) -> int:
    """The entry point on per-agent-id mappings (the flight log's): :func:`hybrid_state`.

    ``margins`` has ``eps_d_m``, ``eps_p_m``, ``eps_r_m``, ``eps_c_m``; ``hears[id]`` holds the
    ids agent ``id`` decoded recently (ids absent from ``true_positions``, e.g. lost aircraft,
    are ignored); or ``heard[id]``: whether it decoded any of them. Returns the state 0..7.
    """
    ids = sorted(true_positions)
    pos = [true_positions[i] for i in ids]
    hears_idx = heard_list = None
    if heard is not None:
        heard_list = [bool(heard[aid]) for aid in ids]
    elif hears is not None:
        index = {aid: k for k, aid in enumerate(ids)}
        hears_idx = [[index[j] for j in hears.get(aid, ()) if j in index] for aid in ids]
    return hybrid_state(pos, [main_points[i] for i in ids], [alt_points[i] for i in ids],
                        reference_ned_m, eps_d_m=margins.eps_d_m, eps_p_m=margins.eps_p_m,
                        eps_r_m=margins.eps_r_m, eps_c_m=margins.eps_c_m,
                        hears=hears_idx, heard=heard_list).state
