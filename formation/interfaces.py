"""Plain data that crosses module boundaries, and the protocols between blocks.

Frames: positions and velocities are NED (north, east, down) in metres relative to the
scenario's geodetic origin unless a name says otherwise. ``altitude_m`` is height above the
origin (= -down). Angles are radians unless a name ends in ``_deg``; headings are measured
from North, clockwise positive, wrapped to (-pi, pi].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Protocol, Sequence

Vec3 = tuple[float, float, float]

# The per-tick records below are built ~15 times per outer-loop tick. Frozen dataclasses
# cost 2-3.4 us each to construct here against 0.8 us for plain slotted ones, which alone
# would be a fifth of the stack's budget over bare JSBSim, so they are slotted but not
# frozen. Treat them as immutable: nothing in the package writes to one after creation.
_hot = dataclass(slots=True)


@dataclass(frozen=True, slots=True)
class GeodeticOrigin:
    latitude_deg: float
    longitude_deg: float
    altitude_msl_m: float  # ground level at the origin; terrain is flat at this height


@dataclass(frozen=True, slots=True)
class InitialState:
    """Where an aircraft starts, in the air."""

    north_m: float
    east_m: float
    altitude_m: float
    heading_rad: float
    airspeed_mps: float


@_hot
class Commands:
    """The three signals the outer loop hands the inner loop (seed Fig. 3.3: v, omega, d)."""

    airspeed_mps: float
    turn_rate_rps: float
    altitude_m: float


@_hot
class AgentState:
    """True state of one aircraft, read from its JSBSim instance."""

    time_s: float
    position_ned_m: Vec3
    velocity_ned_mps: Vec3
    roll_rad: float
    pitch_rad: float
    heading_rad: float
    airspeed_mps: float
    turn_rate_rps: float  # d(heading)/dt
    sideslip_rad: float
    altitude_m: float
    latitude_deg: float
    longitude_deg: float
    throttle: float  # commanded throttle, 0..1


@_hot
class ReferenceState:
    """The virtual leader x_r(t), psi_r(t) (seed §3.2)."""

    time_s: float
    position_ned_m: Vec3
    heading_rad: float
    speed_mps: float
    turn_rate_rps: float
    altitude_m: float


@_hot
class Estimate:
    """What an agent believes about itself: GPS-corrupted position, own heading/airspeed."""

    position_ned_m: Vec3
    heading_rad: float
    airspeed_mps: float
    altitude_m: float
    velocity_ned_mps: Vec3 = (0.0, 0.0, 0.0)  # ground velocity (inertial), wind included


@_hot
class RadioMessage:
    """Position of another agent as decoded from the radio link."""

    sender_id: int
    sent_time_s: float
    position_ned_m: Vec3
    heading_rad: float
    velocity_ned_mps: Vec3 = (0.0, 0.0, 0.0)  # as sent (GLOBAL_POSITION_INT vx, vy, vz)


@_hot
class FormationTargets:
    """Target points for one agent at one instant, already resolved against the reference.

    ``main_ned_m``/``alt_ned_m`` are x_r + f_i and x_r + f'_i for this agent; the ``all_*``
    tuples hold every agent's points (Algorithm 1 uses the nearest of all formation points).
    """

    main_ned_m: Vec3
    alt_ned_m: Vec3
    all_main_ned_m: tuple[Vec3, ...]
    all_alt_ned_m: tuple[Vec3, ...]
    eps_d_m: float
    eps_p_m: float
    eps_r_m: float
    eps_c_m: float
    # d/dt of main_ned_m / alt_ned_m: the reference's velocity plus the rotation of the
    # offset when offsets turn with the reference (exact, not differenced)
    main_velocity_ned_mps: Vec3 = (0.0, 0.0, 0.0)
    alt_velocity_ned_mps: Vec3 = (0.0, 0.0, 0.0)


@_hot
class ControllerInput:
    time_s: float
    dt_s: float  # outer-loop period
    agent_id: int
    own: Estimate
    reference: ReferenceState
    targets: FormationTargets
    neighbours: Sequence[RadioMessage]  # only what this agent decoded recently


@_hot
class ControllerOutput:
    commands: Commands
    # Scalars worth logging (observation, action index, selector, e_d_m, e_psi_rad...).
    internals: Mapping[str, float] = field(default_factory=dict)


class Controller(Protocol):
    """Outer-loop controller of one agent: observation in, commands out.

    A controller never sees a JSBSim object, and keeps no clock of its own: time comes in
    ``ControllerInput``.

    A user controller (``type: python``) may also have ``close() -> None``, not part of this
    protocol since the project's controllers hold nothing to release: if it has one, it is
    called once when the flight ends, whatever the ending (see
    ``formation.control.plugin``).
    """

    def reset(self, initial: ControllerInput) -> None: ...

    def step(self, inp: ControllerInput) -> ControllerOutput: ...


class FlightModel(Protocol):
    """One aircraft's flight dynamics (implemented by ``formation.fdm.Aircraft``)."""

    agent_id: int

    def set_commands(self, commands: Commands) -> None: ...

    def step(self, n_steps: int) -> None: ...

    def state(self) -> AgentState: ...


@dataclass(frozen=True, slots=True)
class PIDGains:
    """Gains of one outer-loop channel, eq. 3.7: D(s) = Kp + Ki/s + Kd*Nf*s/(s+Nf).

    ``output_min``/``output_max`` bound the controller's correction (units of the channel:
    m/s for speed, rad/s for turn); the integrator stops winding up at the bounds.
    """

    kp: float
    ki: float
    kd: float
    n_f: float
    output_min: float
    output_max: float


@dataclass(frozen=True, slots=True)
class FlightLimits:
    """What an airframe can be commanded to do; the outer loop clips to these."""

    airspeed_min_mps: float
    airspeed_max_mps: float
    cruise_airspeed_mps: float
    turn_rate_max_rps: float
    climb_rate_max_mps: float
    altitude_min_m: float

    def clip(self, commands: Commands) -> Commands:
        """``commands`` inside these limits (airspeed, turn rate, the altitude floor), as an
        autopilot holds them; a NaN passes, so the loss it causes can name it."""
        v, w, h = commands.airspeed_mps, commands.turn_rate_rps, commands.altitude_m
        lo, hi, w_max = self.airspeed_min_mps, self.airspeed_max_mps, self.turn_rate_max_rps
        v = lo if v < lo else (hi if v > hi else v)
        w = -w_max if w < -w_max else (w_max if w > w_max else w)
        h = self.altitude_min_m if h < self.altitude_min_m else h
        return Commands(v, w, h)
