"""Figures of merit of one run, from true positions (never the noisy estimates).

Series are kept at the outer-loop rate in compact arrays so the summary can be computed
over whatever part of the run actually happened (an interrupted run still gets figures).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import Sequence

from formation.interfaces import Vec3


@dataclass
class _AgentSeries:
    times_s: array = field(default_factory=lambda: array("d"))
    error_m: array = field(default_factory=lambda: array("d"))
    decpomdp_ticks: int = 0
    takeovers_s: list[float] = field(default_factory=list)
    was_active: bool = False


def closest_pair(positions: Sequence[Vec3]) -> tuple[float, int, int]:
    """The smallest distance (m) between two of ``positions`` and their indices; inf (and
    0, 0) with fewer than two."""
    dist = math.dist
    best = math.inf
    bi = bj = 0
    n = len(positions)
    for i in range(n - 1):
        pa = positions[i]
        for j in range(i + 1, n):
            d = dist(pa, positions[j])
            if d < best:
                best = d
                bi, bj = i, j
    return best, bi, bj


class RunMetrics:
    def __init__(self, agent_ids: list[int], eps_d_m: float) -> None:
        self.eps_d_m = eps_d_m
        self.agents = {aid: _AgentSeries() for aid in agent_ids}
        self.min_separation_m = math.inf
        self.min_separation_time_s: float | None = None
        self.min_separation_pair: tuple[int, int] | None = None
        self.join_time_s: float | None = None
        self.last_time_s = 0.0
        self._last_positions: dict[int, Vec3] = {}
        self._last_reference: Vec3 = (0.0, 0.0, 0.0)

    def update(self, time_s: float, true_pos: dict[int, Vec3], main_points: dict[int, Vec3],
               decpomdp_active: dict[int, bool], reference_ned_m: Vec3) -> float:
        """Record one tick; return this tick's minimum pairwise separation (inf if < 2)."""
        self.last_time_s = time_s
        dist = math.dist
        pos = list(true_pos.values())
        n = len(pos)
        tick_min, bi, bj = closest_pair(pos)
        if tick_min < self.min_separation_m:
            ids = list(true_pos)
            self.min_separation_m = tick_min
            self.min_separation_time_s = round(time_s, 6)
            self.min_separation_pair = (ids[bi], ids[bj])
        # Joined: every agent of the fleet within eps_d. An agent already lost can never be,
        # so its loss must not complete a join the others alone would meet.
        joined = n == len(self.agents)
        eps_d = self.eps_d_m
        agents = self.agents
        for a, pa in true_pos.items():
            err = dist(pa, main_points[a])
            s = agents[a]
            s.times_s.append(time_s)
            s.error_m.append(err)
            if decpomdp_active[a]:
                s.decpomdp_ticks += 1
                if not s.was_active:
                    s.takeovers_s.append(round(time_s, 6))
                s.was_active = True
            else:
                s.was_active = False
            if err > eps_d:
                joined = False
        if joined and self.join_time_s is None:
            # rounded like every other time of the summary: k * dt carries float noise
            # (8.950000000000001), the log stamps the tick at 8.95 s
            self.join_time_s = round(time_s, 6)
        self._last_positions = true_pos
        self._last_reference = reference_ned_m
        return tick_min

    def final_bearings_rad(self) -> dict[int, float]:
        """Bearing of each agent from the reference at the last tick (North = 0)."""
        rn, re, _ = self._last_reference
        return {a: math.atan2(p[1] - re, p[0] - rn) for a, p in self._last_positions.items()}

    def summary(self, lost: set[int] = frozenset()) -> dict:
        """Figures of the run. Agents in ``lost`` keep their own figures but are left out of
        the fleet's steady-state error and final angular separations: a crashed aircraft's
        distance to its point says nothing about how the others hold the formation."""
        per_agent = {}
        steady = []
        # The run's last quarter for every agent: a lost agent's own last quarter would be
        # another window under the same name (one lost before it has no steady state: None).
        cutoff = 0.75 * self.last_time_s
        for aid, s in self.agents.items():
            n = len(s.error_m)
            if n == 0:
                # lost at its first tick (removed at 0 s): the same keys as every agent's, so
                # a script reading per_agent[id]["rms_error_m"] gets null, not a KeyError
                per_agent[str(aid)] = {
                    "steady_state_error_m": None, "max_error_last_quarter_m": None,
                    "final_error_m": None, "rms_error_m": None,
                    "decpomdp_active_fraction": None, "decpomdp_takeover_times_s": []}
                continue
            tail = [e for t, e in zip(s.times_s, s.error_m) if t >= cutoff]
            mean_tail = sum(tail) / len(tail) if tail else None
            if aid not in lost:
                steady.append(mean_tail)
            per_agent[str(aid)] = {
                "steady_state_error_m": mean_tail,
                "max_error_last_quarter_m": max(tail) if tail else None,
                "final_error_m": s.error_m[-1],
                "rms_error_m": math.sqrt(sum(e * e for e in s.error_m) / n),
                "decpomdp_active_fraction": s.decpomdp_ticks / n,
                "decpomdp_takeover_times_s": s.takeovers_s,
            }
        ticks = sum(len(s.error_m) for s in self.agents.values())
        gaps = angular_separations_deg(
            {a: b for a, b in self.final_bearings_rad().items() if a not in lost})
        active = sum(s.decpomdp_ticks for s in self.agents.values())
        return {
            "min_separation_m": None if math.isinf(self.min_separation_m) else self.min_separation_m,
            "min_separation_time_s": self.min_separation_time_s,
            "min_separation_pair": list(self.min_separation_pair) if self.min_separation_pair else None,
            "join_time_s": self.join_time_s,
            "steady_state_error_m": max(steady) if steady else None,
            "decpomdp_active_fraction": active / ticks if ticks else 0.0,
            "decpomdp_takeover_times_s": sorted({t for s in self.agents.values()
                                                 for t in s.takeovers_s}),
            # of the agents still flying, like the steady-state error: a run that ends with a
            # loss has the lost aircraft's last position in its final tick
            "final_angular_separations_deg": gaps,
            # the one angle figure a sweep can aggregate: the list's k-th gap is whichever
            # pair follows the agent nearest north, a different pair from run to run
            "final_min_angular_separation_deg": min(gaps) if gaps else None,
            "per_agent": per_agent,
        }


def angular_separations_deg(bearings_rad: dict[int, float]) -> list[float]:
    """Gaps between consecutive agents around the reference, sorted by bearing (sum 360)."""
    if len(bearings_rad) < 2:
        return []
    angles = sorted(math.degrees(b) % 360.0 for b in bearings_rad.values())
    gaps = [b - a for a, b in zip(angles, angles[1:])]
    gaps.append(360.0 - angles[-1] + angles[0])
    return [round(g, 3) for g in gaps]


def fault_effects(metrics: RunMetrics, faults: list, window_s: float = 10.0) -> list[dict]:
    """What each timed fault did to the formation error, agent by agent.

    For every fault: the mean true error of each agent over the ``window_s`` before it
    started, during it, and over ``window_s`` after it ended, and the recovery time: from
    the fault's end until the agent's error is back to its pre-fault mean plus 1 m (or
    within eps_d when there is no pre-fault window); None if it never is. Faults without an end (engine failure, removal) run to the end
    of the flight; the figures of the other agents show whether the formation carried on.
    """
    eps_d_m = metrics.eps_d_m
    out = []
    for index, f in enumerate(faults):
        # A tick is at or after a time 1e-9 s early counting, as the fault schedule applies
        # the event: k * dt lands just under a time (7.3999999 for 7.4 s at 60 Hz), and the
        # tick the fault ended at counted as during it, its recovery a tick late (0.016667 s).
        start = f.start_s - 1e-9
        end = getattr(f, "end_s", None)
        # an open-ended fault lasts to the end of the flight, its last tick included
        end_eff = end - 1e-9 if end is not None else math.inf
        agents = {}
        for aid, s in metrics.agents.items():
            before = [e for t, e in zip(s.times_s, s.error_m) if start - window_s <= t < start]
            during = [e for t, e in zip(s.times_s, s.error_m) if start <= t < end_eff]
            after, recovery = [], None
            threshold = _mean(before) + 1.0 if before else eps_d_m
            if end is not None:
                for t, e in zip(s.times_s, s.error_m):
                    if t < end_eff:
                        continue
                    if t < end_eff + window_s:
                        after.append(e)
                    if recovery is None and e <= threshold:
                        recovery = round(max(0.0, t - end), 6)
            agents[str(aid)] = {
                "mean_error_before_m": _mean(before), "mean_error_during_m": _mean(during),
                "max_error_during_m": max(during) if during else None,
                "mean_error_after_m": _mean(after), "recovery_time_s": recovery}
        out.append({"index": index, "type": f.type, "agent": f.agent, "start_s": f.start_s,
                    "end_s": end, "agents": agents})
    return out


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None
