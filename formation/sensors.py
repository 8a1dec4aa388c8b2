"""GPS with band-limited white noise (seed §4.2.5), and the agent's own position estimate.

Each agent draws from its own generator, seeded from the scenario seed and the agent id,
so adding an agent or a fault never changes the noise another agent sees.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from formation.interfaces import AgentState, Estimate, Vec3

if TYPE_CHECKING:
    from formation.scenario import Gps

NOISE_STREAM_GPS = 1
NOISE_STREAM_DEAD_RECKONING = 3  # 2 is the radio's loss draws
_DRAWS_PER_BLOCK = 64


def agent_rng(seed: int, agent_id: int, stream: int) -> np.random.Generator:
    """Independent generator per (scenario seed, agent, purpose)."""
    return np.random.default_rng(np.random.SeedSequence([seed, agent_id, stream]))


class BlockDraws:
    """Numbers of one generator method (``draw(n)``, e.g. ``rng.standard_normal``) fetched
    ``block`` at a time: the same numbers in the same order as one call per number (numpy
    fills sequentially; tested), at one numpy call per block instead of one per draw. Only
    for a generator nothing else draws from."""

    __slots__ = ("_draw", "_block", "_values", "_next")

    def __init__(self, draw, block: int) -> None:
        self._draw = draw
        self._block = block
        self._values: list[float] = []
        self._next = 0

    def take(self, n: int) -> list[float]:
        """The next ``n`` numbers."""
        i = self._next
        if i + n > len(self._values):
            self._values = self._values[i:] + self._draw(self._block).tolist()
            i = 0
        self._next = i + n
        return self._values[i:i + n]

    def one(self) -> float:
        """The next number."""
        i = self._next
        if i >= len(self._values):
            self._values = self._draw(self._block).tolist()
            i = 0
        self._next = i + 1
        return self._values[i]


class GpsSensor:
    """Position fix = truth + held Gaussian noise; optional inertial fusion.

    Noise is drawn at twice the bandwidth and held between draws (band-limited white noise).
    During a dropout no fix arrives and the estimate dead-reckons on the inertial velocity
    plus a horizontal velocity error (:meth:`set_dropout`).
    """

    def __init__(self, spec: "Gps", *, seed: int, agent_id: int, outer_dt_s: float) -> None:
        self._rng = agent_rng(seed, agent_id, NOISE_STREAM_GPS)
        self.sigma_m = spec.sigma_m
        hold = 1.0 / (2.0 * spec.bandwidth_hz) / outer_dt_s
        # a bandwidth so small its period overflows (1e-320 Hz: inf, an OverflowError, a
        # traceback) holds the first draw for the whole run, as 1e-200 Hz does
        self._hold_ticks = max(1, round(hold)) if hold < 2.0 ** 62 else 2 ** 62
        self._tick = 0
        # the held draw in units of sigma: scaled by the sigma in force at every tick, so a
        # gps_degraded window acts from its first tick to its last, not from the next draw to
        # the draw after its end (at 0.2 Hz a 1 s window between draws changed nothing)
        self._unit: Vec3 = (0.0, 0.0, 0.0)
        self._dt = outer_dt_s
        self._tau = spec.fusion_time_constant_s
        self._vel_sigma = spec.velocity_sigma_mps
        self._est: Vec3 | None = None
        self.dropout = False
        # its own stream: a dropout's draw leaves every other noise of the run as it was
        self._dr_rng = agent_rng(seed, agent_id, NOISE_STREAM_DEAD_RECKONING)
        self._dr_direction = (1.0, 0.0)
        self._dr_error_ned_mps: Vec3 = (0.0, 0.0, 0.0)
        self._normals = BlockDraws(self._rng.standard_normal, 3 * _DRAWS_PER_BLOCK)

    def set_dropout(self, error_mps: float | None) -> None:
        """No fix from now on while ``error_mps`` is not None: the estimate dead-reckons on the
        velocity with a horizontal error of ``error_mps`` (m/s), in a direction drawn when the
        dropout starts and kept while it lasts (a window opening inside another changes only
        the size). None: fixes again."""
        if error_mps is None:
            self.dropout = False
            self._dr_error_ned_mps = (0.0, 0.0, 0.0)
            return
        if not self.dropout:
            bearing = float(self._dr_rng.uniform(0.0, 2.0 * math.pi))
            self._dr_direction = (math.cos(bearing), math.sin(bearing))
        self.dropout = True
        cn, ce = self._dr_direction
        self._dr_error_ned_mps = (error_mps * cn, error_mps * ce, 0.0)

    def _draw(self) -> None:
        # Always draw, even at sigma 0, so a degraded-sigma window keeps later noise aligned.
        if self._vel_sigma > 0.0:  # velocity draws interleave with these: one at a time
            z = self._rng.standard_normal(3)
            z0, z1, z2 = float(z[0]), float(z[1]), float(z[2])
        else:
            z0, z1, z2 = self._normals.take(3)
        self._unit = (z0, z1, z2)

    def estimate(self, truth: AgentState) -> Estimate:
        if self._tick % self._hold_ticks == 0:
            self._draw()
        self._tick += 1
        tn, te, td = truth.position_ned_m
        vn, ve, vd = truth.velocity_ned_mps
        if self._vel_sigma > 0.0:
            z = self._rng.standard_normal(3)
            vn, ve, vd = (vn + self._vel_sigma * float(z[0]), ve + self._vel_sigma * float(z[1]),
                          vd + self._vel_sigma * float(z[2]))
        s = self.sigma_m
        un, ue, ud = self._unit
        fix = (tn + s * un, te + s * ue, td + s * ud)
        est = self._est
        if est is None:
            est = fix
        elif self.dropout:
            en, ee, _ = self._dr_error_ned_mps
            vn, ve = vn + en, ve + ee  # what the agent believes its velocity is, as logged
            est = (est[0] + vn * self._dt, est[1] + ve * self._dt, est[2] + vd * self._dt)
        elif self._tau > 0.0:
            k = self._dt / (self._tau + self._dt)
            pn, pe, pd = est[0] + vn * self._dt, est[1] + ve * self._dt, est[2] + vd * self._dt
            est = (pn + k * (fix[0] - pn), pe + k * (fix[1] - pe), pd + k * (fix[2] - pd))
        else:
            est = fix
        self._est = est
        # positional, in field order: once per agent per tick
        return Estimate(est, truth.heading_rad, truth.airspeed_mps, -est[2], (vn, ve, vd))


def distance_m(a: Vec3, b: Vec3) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)
