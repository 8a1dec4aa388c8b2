"""The virtual leader x_r(t) (seed §3.2) and the time profiles that drive it.

The leader obeys the agents' planar kinematics: north' = v cos(psi), east' = v sin(psi),
psi' = omega; its altitude follows d_r(t) directly. Integration uses the exact arc of a
constant (v, omega) over each step, so the path does not drift with the step size.
"""

from __future__ import annotations

import bisect
import math
from typing import Callable

from formation.frames import wrap_pi
from formation.interfaces import ReferenceState, Vec3
from formation.scenario import (ConstantProfile, Formation, PiecewiseLinearProfile, Profile,
                                Reference, SineProfile, StepsProfile)

ProfileFn = Callable[[float], float]


def make_profile(spec: Profile) -> ProfileFn:
    """A function of time (s) for a profile spec."""
    if isinstance(spec, (int, float)):
        value = float(spec)
        return lambda t: value
    if isinstance(spec, ConstantProfile):
        value = spec.value
        return lambda t: value
    if isinstance(spec, PiecewiseLinearProfile):
        times = [p[0] for p in spec.points]
        values = [p[1] for p in spec.points]

        def piecewise(t: float) -> float:
            # strictly before: a jump at the first time takes its value after at that time,
            # as a jump between other points does (and a step), not a tick later
            if t < times[0]:
                return values[0]
            if t >= times[-1]:
                return values[-1]
            k = bisect.bisect_right(times, t)
            t0, t1, v0, v1 = times[k - 1], times[k], values[k - 1], values[k]
            return v0 if t1 == t0 else v0 + (v1 - v0) * (t - t0) / (t1 - t0)

        return piecewise
    if isinstance(spec, SineProfile):
        before = spec.offset if spec.before is None else spec.before
        off, amp, w, ph, start = (spec.offset, spec.amplitude, spec.angular_frequency_rps,
                                  spec.phase_rad, spec.start_s)
        return lambda t: off + amp * math.sin(w * t + ph) if t > start else before
    if isinstance(spec, StepsProfile):
        times = [s[0] for s in spec.steps]
        values = [s[1] for s in spec.steps]
        initial = spec.initial

        def steps(t: float) -> float:
            k = bisect.bisect_right(times, t)
            return initial if k == 0 else values[k - 1]

        return steps
    raise TypeError(f"unknown profile {spec!r}")


class VirtualLeader:
    """Integrates the reference; call :meth:`advance` once per outer-loop tick."""

    def __init__(self, spec: Reference) -> None:
        self._speed = make_profile(spec.speed_mps)
        self._turn = make_profile(spec.turn_rate_rps)
        self._alt = make_profile(spec.altitude_m)
        self._north = spec.initial.north_m
        self._east = spec.initial.east_m
        self._heading = math.radians(spec.initial.heading_deg)
        self._time = 0.0
        # The clock is n x dt since the last change of dt, as the orchestrator's k x dt: a
        # running sum of dt drifts off it (300 x 0.01 s sums to 2.99999999999998), and a step
        # or a sine start written at a tick's time came a tick late or early.
        self._dt = math.nan
        self._t0 = 0.0
        self._steps = 0
        self._vw_at = (math.nan, 0.0, 0.0)

    def state(self) -> ReferenceState:
        t = self._time
        alt = self._alt(t)
        v, w = self._speed(t), self._turn(t)
        self._vw_at = (t, v, w)  # advance() integrates from the same instant, every tick
        return ReferenceState(t, (self._north, self._east, -alt), wrap_pi(self._heading),
                              v, w, alt)

    def advance(self, dt_s: float) -> None:
        t = self._time
        at, v, w = self._vw_at
        if at != t:
            v, w = self._speed(t), self._turn(t)
        psi = self._heading
        if abs(w * dt_s) < 1e-9:
            self._north += v * dt_s * math.cos(psi)
            self._east += v * dt_s * math.sin(psi)
        else:
            r = v / w
            self._north += r * (math.sin(psi + w * dt_s) - math.sin(psi))
            self._east += r * (math.cos(psi) - math.cos(psi + w * dt_s))
        self._heading = psi + w * dt_s
        if dt_s != self._dt:
            self._dt, self._t0, self._steps = dt_s, t, 0
        self._steps += 1
        self._time = self._t0 + self._steps * dt_s


class FormationGeometry:
    """Each agent's main and alternative offsets, with their timed changes."""

    def __init__(self, spec: Formation) -> None:
        self.frame = spec.frame
        self.margins = spec.margins
        self._main: dict[int, Vec3] = {o.agent: tuple(o.main_m) for o in spec.offsets}
        self._alt: dict[int, Vec3] = {o.agent: tuple(o.alt_m or o.main_m) for o in spec.offsets}
        # An agent given no alternative has none: its alternative is its main point, through
        # changes too (it stayed at the first main point, drawn and measured against there)
        self._alt_given = {o.agent for o in spec.offsets if o.alt_m is not None}
        self._changes = sorted(spec.changes, key=lambda c: c.at_s)
        self._next_change = 0

    def apply_changes(self, time_s: float) -> list[tuple[int, str]]:
        """Apply the changes due by ``time_s``; return (agent, a description for the log) of
        each."""
        applied = []
        while self._next_change < len(self._changes) and \
                self._changes[self._next_change].at_s <= time_s + 1e-9:
            ch = self._changes[self._next_change]
            self._main[ch.agent] = tuple(ch.main_m)
            if ch.alt_m is not None:
                self._alt[ch.agent] = tuple(ch.alt_m)
                self._alt_given.add(ch.agent)
            elif ch.agent not in self._alt_given:
                self._alt[ch.agent] = self._main[ch.agent]
            applied.append((ch.agent, f"agent {ch.agent} formation point -> {list(ch.main_m)} m"))
            self._next_change += 1
        return applied

    def points(self, ref: ReferenceState) -> tuple[dict[int, Vec3], dict[int, Vec3]]:
        """x_r + f_i and x_r + f'_i for every agent, NED metres."""
        main, alt, _, _ = self.resolve(ref)
        return main, alt

    def point_velocities(self, ref: ReferenceState) -> tuple[dict[int, Vec3], dict[int, Vec3]]:
        """d/dt of :meth:`points`: the leader's velocity plus omega x offset when the offsets
        turn with it (altitude profiles are taken as piecewise constant here)."""
        _, _, main_v, alt_v = self.resolve(ref)
        return main_v, alt_v

    def has_changes_due(self, time_s: float) -> bool:
        """Whether :meth:`apply_changes` has anything to do at ``time_s`` (cheap, per tick)."""
        return (self._next_change < len(self._changes)
                and self._changes[self._next_change].at_s <= time_s + 1e-9)

    def resolve(self, ref: ReferenceState) -> tuple[dict[int, Vec3], dict[int, Vec3],
                                                     dict[int, Vec3], dict[int, Vec3]]:
        """:meth:`points` and :meth:`point_velocities` in one pass (the orchestrator needs
        both every tick, and they share the heading's cosine and sine)."""
        rn, re, rd = ref.position_ned_m
        c, s = math.cos(ref.heading_rad), math.sin(ref.heading_rad)
        vn, ve = ref.speed_mps * c, ref.speed_mps * s
        w = ref.turn_rate_rps
        main_pts: dict[int, Vec3] = {}
        alt_pts: dict[int, Vec3] = {}
        main_vel: dict[int, Vec3] = {}
        alt_vel: dict[int, Vec3] = {}
        alt = self._alt
        v0 = (vn, ve, 0.0)  # every point's velocity when the offsets do not turn (shared)
        if self.frame == "reference":
            # rotate_ned_by_heading(offset, heading) with c, s computed once; the velocity
            # adds omega x offset while the reference turns
            still = w == 0.0
            for agent, (f, r, d) in self._main.items():
                main_pts[agent] = (rn + (f * c - r * s), re + (f * s + r * c), rd + d)
                main_vel[agent] = v0 if still else \
                    (vn + w * (-f * s - r * c), ve + w * (f * c - r * s), 0.0)
                f, r, d = alt[agent]
                alt_pts[agent] = (rn + (f * c - r * s), re + (f * s + r * c), rd + d)
                alt_vel[agent] = v0 if still else \
                    (vn + w * (-f * s - r * c), ve + w * (f * c - r * s), 0.0)
        else:
            for agent, (f, r, d) in self._main.items():
                main_pts[agent] = (rn + f, re + r, rd + d)
                main_vel[agent] = v0
                f, r, d = alt[agent]
                alt_pts[agent] = (rn + f, re + r, rd + d)
                alt_vel[agent] = v0
        return main_pts, alt_pts, main_vel, alt_vel
