"""The scenario file: a typed schema that rejects unknown keys, and its loader.

Every key carries its unit. Time-dependent reference signals are *profiles*: a constant
number, or one of ``constant``, ``piecewise_linear``, ``sine``, ``steps`` (see
:mod:`formation.reference`). Formation offsets are given per agent, in the reference's
heading-aligned frame (forward, right, down) by default, because "agent 2 right in front of
the reference" only stays true through a turn if the offsets turn with the reference.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from pathlib import Path
from typing import Annotated, Any, Iterator, Literal, Union

from pydantic import (BaseModel, ConfigDict, Field, StrictBool, ValidationError,
                      field_validator, model_validator)

from formation.control.config import ControllerConfig
from formation.errors import ConfigError
from formation.yamlsrc import SourcedDocument, load_yaml, pydantic_error


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec3Field = tuple[float, float, float]
# A GPS error beyond a kilometre is no fix at all; far larger ones (1e6 m) put a noisy altitude
# outside the radio's int32 millimetres and crashed the run mid-flight.
GpsSigma = Annotated[float, Field(ge=0, le=1000.0)]


# ---------------------------------------------------------------- profiles
class ConstantProfile(Strict):
    type: Literal["constant"]
    value: float


def _times_not_decreasing(points: list[tuple[float, float]], *,
                          most_at_one_time: int) -> list[tuple[float, float]]:
    """A profile's [time_s, value] points, checked to be in time order, with no more than
    ``most_at_one_time`` at one time: any more are never used (a steps profile takes the
    last step given for a time, a piecewise_linear one jumps between the first and last)."""
    run = 1
    for (t0, _), (t1, _) in zip(points, points[1:]):
        if t1 < t0:
            raise ValueError("times must not decrease")
        run = run + 1 if t1 == t0 else 1
        if run > most_at_one_time:
            raise ValueError(f"{run} steps at {t1:g} s: only the last would be taken"
                             if most_at_one_time == 1 else
                             f"{run} points at {t1:g} s: a jump takes two, the value before "
                             "and after; the ones between would never be used")
    return points


class PiecewiseLinearProfile(Strict):
    """Linear between ``points`` ([time_s, value] pairs), held before the first and after the last."""

    type: Literal["piecewise_linear"]
    points: list[tuple[float, float]] = Field(min_length=1)

    @field_validator("points")
    @classmethod
    def _increasing(cls, v):
        return _times_not_decreasing(v, most_at_one_time=2)


class SineProfile(Strict):
    """``offset + amplitude * sin(angular_frequency_rps * t + phase_rad)`` from ``start_s``;
    ``before`` (default: offset) until then."""

    type: Literal["sine"]
    offset: float = 0.0
    amplitude: float
    angular_frequency_rps: float
    phase_rad: float = 0.0
    start_s: float = 0.0
    before: float | None = None


class StepsProfile(Strict):
    """``initial`` until the first step; each [time_s, value] step holds until the next."""

    type: Literal["steps"]
    initial: float
    steps: list[tuple[float, float]] = Field(default_factory=list)

    @field_validator("steps")
    @classmethod
    def _increasing(cls, v):
        # formation.reference looks the time up by bisection: out of order, a step was
        # silently never taken (the schema checked this for piecewise_linear only); so was
        # the first of two steps at one time
        return _times_not_decreasing(v, most_at_one_time=1)


Profile = Union[float, Annotated[Union[ConstantProfile, PiecewiseLinearProfile, SineProfile,
                                       StepsProfile], Field(discriminator="type")]]


def profile_bounds(spec: Profile) -> tuple[float, float]:
    """The least and greatest value a profile takes from t = 0 on (a sine's: its offset +-
    its amplitude, whether or not the run is long enough to reach them)."""
    if isinstance(spec, (int, float)):
        return float(spec), float(spec)
    if isinstance(spec, ConstantProfile):
        return spec.value, spec.value
    if isinstance(spec, SineProfile):
        values = [spec.offset - abs(spec.amplitude), spec.offset + abs(spec.amplitude)]
        if spec.start_s >= 0.0 and spec.before is not None:
            values.append(spec.before)
        return min(values), max(values)
    from formation.reference import make_profile  # it imports this module

    # The value at 0 and every point after: a point before 0 is never flown (a ramp from
    # [-10 s, 0 m] to [10 s, 100 m] starts at 50 m, and was refused as reaching 0 m).
    points = spec.points if isinstance(spec, PiecewiseLinearProfile) else spec.steps
    values = [make_profile(spec)(0.0)] + [v for t, v in points if t > 0.0]
    return min(values), max(values)


# ---------------------------------------------------------------- sections
class Rates(Strict):
    """Integer ratios of one clock: JSBSim's integration rate. Every other rate divides it."""

    integration_hz: Annotated[int, Field(gt=0, le=10000)] = 500
    outer_loop_hz: Annotated[int, Field(gt=0)] = 100
    radio_hz: Annotated[int, Field(gt=0)] = 10
    log_hz: Annotated[int, Field(gt=0)] = 50
    scene_hz: Annotated[int, Field(gt=0)] = 10


class Origin(Strict):
    latitude_deg: Annotated[float, Field(ge=-89.0, le=89.0)]
    longitude_deg: Annotated[float, Field(ge=-180.0, le=180.0)]
    altitude_msl_m: float = 0.0


class Turbulence(Strict):
    """MIL-F-8785C Dryden gusts at the height above ground (formation.fdm._DrydenGusts, not
    JSBSim's own model, which reads its tables at altitude ASL); severity 0 (off) to 7, numbered
    as JSBSim's Milspec severity (3 light, 4 moderate, 6 severe)."""

    severity: Annotated[int, Field(ge=0, le=7)] = 0


# A steady wind at or beyond the speed of sound (sea level) is no wind on Earth (the strongest
# gusts measured are ~113 m/s): an aircraft turning in it reaches Mach 1 airspeed, which the
# health check takes for a numerical blow-up, so a 1000 m/s wind flew to "lost: diverged".
MAX_WIND_MPS = 340.0


class Environment(Strict):
    wind_ned_mps: Vec3Field = (0.0, 0.0, 0.0)
    turbulence: Turbulence = Turbulence()

    @field_validator("wind_ned_mps")
    @classmethod
    def _subsonic(cls, v):
        speed = math.hypot(*v)
        if math.isfinite(speed) and speed >= MAX_WIND_MPS:  # NaN, inf: _check_finite's
            raise ValueError(f"a wind of {speed:g} m/s is at or above the speed of sound "
                             f"({MAX_WIND_MPS:g} m/s): no atmosphere has it")
        return v


class ReferenceInitial(Strict):
    north_m: float = 0.0
    east_m: float = 0.0
    heading_deg: float = 0.0


class Reference(Strict):
    """The virtual leader (seed §3.2), driven by v_r(t), omega_r(t), d_r(t)."""

    initial: ReferenceInitial = ReferenceInitial()
    speed_mps: Profile
    turn_rate_rps: Profile = 0.0
    altitude_m: Profile


class Margins(Strict):
    """eps_d <= eps_p <= eps_r <= eps_c (seed §3.2)."""

    eps_d_m: PositiveFloat
    eps_p_m: PositiveFloat
    eps_r_m: PositiveFloat
    eps_c_m: PositiveFloat

    @model_validator(mode="after")
    def _ordered(self):
        if not (self.eps_d_m <= self.eps_p_m <= self.eps_r_m <= self.eps_c_m):
            raise ValueError("margins must satisfy eps_d_m <= eps_p_m <= eps_r_m <= eps_c_m")
        return self


class AgentOffsets(Strict):
    agent: int
    main_m: Vec3Field
    alt_m: Vec3Field | None = None  # defaults to main_m


class FormationChange(Strict):
    """At ``at_s`` an agent's main (and optionally alternative) offset changes. Without
    ``alt_m`` the alternative stays as it was: the point last given, or, for an agent never
    given one, the main point (the new one)."""

    at_s: NonNegFloat
    agent: int
    main_m: Vec3Field
    alt_m: Vec3Field | None = None


class Formation(Strict):
    frame: Literal["reference", "ned"] = "reference"
    margins: Margins
    offsets: list[AgentOffsets] = Field(min_length=1)
    changes: list[FormationChange] = Field(default_factory=list)


class AgentInitial(Strict):
    north_m: float
    east_m: float
    altitude_m: Annotated[float, Field(gt=0)]
    heading_deg: float
    airspeed_mps: PositiveFloat


MAX_AGENT_ID = 250  # MAVLink system ids go to 255: the last few are left to ground stations


class Agent(Strict):
    id: Annotated[int, Field(ge=1, le=MAX_AGENT_ID)]  # doubles as the MAVLink system id
    airframe: Annotated[str, Field(min_length=1)]
    initial: AgentInitial
    controller: ControllerConfig


class Gps(Strict):
    """Band-limited white noise on position: i.i.d. N(0, sigma^2) per axis, drawn at
    2 x bandwidth (the Nyquist rate) and held between draws, as Simulink's block does."""

    sigma_m: GpsSigma = 0.0
    bandwidth_hz: PositiveFloat = 5.0
    # 0: the estimate is the raw fix. > 0: a complementary filter blends the fix with
    # dead reckoning on the inertial velocity, with this time constant (noise / lag trade).
    fusion_time_constant_s: NonNegFloat = 0.0
    velocity_sigma_mps: NonNegFloat = 0.0  # white noise on the inertial velocity used


class Sensors(Strict):
    gps: Gps = Gps()


class Radio(Strict):
    range_m: PositiveFloat | None = None  # default: the formation's eps_c_m
    loss_probability: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    latency_s: NonNegFloat = 0.0
    stale_after_s: PositiveFloat = 1.0  # a neighbour not heard for this long is unknown


class RadioSilentFault(Strict):
    type: Literal["radio_silent"]
    agent: int
    start_s: NonNegFloat
    end_s: NonNegFloat


class RadioLossyFault(Strict):
    type: Literal["radio_lossy"]
    agent: int
    start_s: NonNegFloat
    end_s: NonNegFloat
    loss_probability: Annotated[float, Field(ge=0.0, le=1.0)]


class GpsDegradedFault(Strict):
    type: Literal["gps_degraded"]
    agent: int
    start_s: NonNegFloat
    end_s: NonNegFloat
    sigma_m: GpsSigma


class GpsDropoutFault(Strict):
    type: Literal["gps_dropout"]
    agent: int
    start_s: NonNegFloat
    end_s: NonNegFloat
    # The horizontal error of the velocity the estimate dead-reckons on while no fix comes
    # (an autopilot's EKF coasts on airspeed, heading and its last wind estimate): held for
    # the dropout, in a direction drawn at its start, so a 10 s dropout ends ~10 m off at
    # 1 m/s. 0: the true inertial velocity (only velocity_sigma_mps's white noise), which
    # drifts centimetres and made a dropout almost harmless.
    dead_reckoning_error_mps: NonNegFloat = 1.0


class EngineFailureFault(Strict):
    type: Literal["engine_failure"]
    agent: int
    start_s: NonNegFloat


class AgentRemovedFault(Strict):
    type: Literal["agent_removed"]
    agent: int
    start_s: NonNegFloat


Fault = Annotated[Union[RadioSilentFault, RadioLossyFault, GpsDegradedFault, GpsDropoutFault,
                        EngineFailureFault, AgentRemovedFault], Field(discriminator="type")]


class Termination(Strict):
    # With True, a lost aircraft is recorded and the others fly on; the run's status then
    # says so only if fewer than two aircraft remain.
    continue_on_aircraft_loss: StrictBool = False  # why strict: formation.control.config


# A date, 'T' (or a space, as ISO 8601 and RFC 3339 allow) and a time: what pydantic parses
# then decides the rest (seconds, fractions, the zone).
_ISO_DATE_TIME = re.compile(r"\d{4}-\d{2}-\d{2}[Tt ]\d{2}:\d{2}")
_EARLIEST_START = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
_LATEST_START = dt.datetime(2100, 1, 1, tzinfo=dt.timezone.utc)


class Scenario(Strict):
    # Names the default log (logs/<name>-seed<seed>.mcap) and sweep folder: "../x" or "/x"
    # wrote outside logs/ (an absolute name anywhere), "a/b" into a new subfolder.
    name: Annotated[str, Field(min_length=1, max_length=100)]
    description: str = ""
    duration_s: PositiveFloat
    seed: Annotated[int, Field(ge=0, lt=2**31)] = 0
    start_time_utc: dt.datetime = dt.datetime(2026, 1, 1, tzinfo=dt.timezone.utc)
    rates: Rates = Rates()
    origin: Origin
    environment: Environment = Environment()
    reference: Reference
    formation: Formation
    agents: list[Agent] = Field(min_length=1)
    sensors: Sensors = Sensors()
    radio: Radio = Radio()
    faults: list[Fault] = Field(default_factory=list)
    termination: Termination = Termination()

    @field_validator("name")
    @classmethod
    def _file_name(cls, v: str) -> str:
        if v[0] in ". \t" or any(c in "/\\" or not c.isprintable() for c in v):
            raise ValueError("a name must not start with '.' or a space, nor contain '/', "
                             "'\\' or control characters: it names the log file")
        return v

    @field_validator("start_time_utc", mode="before")
    @classmethod
    def _iso_text(cls, v: Any) -> Any:
        # pydantic's datetime also takes a number, or a text of digits, as Unix time:
        # start_time_utc: 12345 validated as 1970-01-01T03:25:45Z where the schema says a
        # date-time text. A YAML timestamp written without quotes is read as a datetime.
        if isinstance(v, dt.datetime) or isinstance(v, str) and _ISO_DATE_TIME.match(v):
            return v
        raise ValueError("expected an ISO 8601 date and time with a time zone, e.g. "
                         "\"2026-01-01T00:00:00Z\"")

    @field_validator("start_time_utc")
    @classmethod
    def _aware(cls, v: dt.datetime) -> dt.datetime:
        if v.tzinfo is None:
            raise ValueError("start_time_utc needs a time zone, e.g. 2026-01-01T00:00:00Z")
        # The log's clock: MCAP times are unsigned nanoseconds since 1970 and the log's
        # Timestamp seconds stop in 2106, so a start outside these years used to validate and
        # then fail the run when the first message was written (a traceback with
        # --log-writer inline, exit 1 and a stray .partial file otherwise).
        if not _EARLIEST_START <= v < _LATEST_START:
            raise ValueError(f"start_time_utc must lie in [{_EARLIEST_START:%Y-%m-%d}, "
                             f"{_LATEST_START:%Y-%m-%d}) (the log's time base)")
        return v

    @property
    def start_time_ns(self) -> int:
        return int(self.start_time_utc.timestamp()) * 1_000_000_000 + \
            self.start_time_utc.microsecond * 1000

    @property
    def radio_range_m(self) -> float:
        return self.radio.range_m if self.radio.range_m is not None else \
            self.formation.margins.eps_c_m

    def fault_timeline(self) -> list[tuple[float, str, int, Any]]:
        """Every fault's start and end as ``(time_s, "start" | "end", index, fault)``, in the
        order they take effect: by time, an end before a start at the same time (a window
        that ends as another begins never overlaps it), then by the fault's index."""
        return sorted(
            [(f.start_s, "start", i, f) for i, f in enumerate(self.faults)]
            + [(f.end_s, "end", i, f) for i, f in enumerate(self.faults) if hasattr(f, "end_s")],
            key=lambda e: (e[0], 0 if e[1] == "end" else 1, e[2]))


def random_sources(sc: Scenario) -> list[str]:
    """The scenario's fields through which its seed can matter (each makes draws from a
    generator seeded from it). Empty: every seed flies the same run (the log's messages are
    the same bytes, bar the start event naming the seed), so a sweep over seeds says so up
    front instead of flying N copies of one run without a word. Not empty: seeds may still
    fly alike where the draws change nothing (a lossy link between aircraft out of range)."""
    found = []
    gps = sc.sensors.gps
    if gps.sigma_m > 0.0:
        found.append("sensors.gps.sigma_m")
    if gps.velocity_sigma_mps > 0.0:
        found.append("sensors.gps.velocity_sigma_mps")
    # 0 and 1 lose no packet or every one, whatever is drawn
    if 0.0 < sc.radio.loss_probability < 1.0:
        found.append("radio.loss_probability")
    if sc.environment.turbulence.severity > 0:
        found.append("environment.turbulence.severity")
    # a controller of the user's own is told the seed, and may draw from it
    found += [f"agents[{i}].controller (type: python)" for i, a in enumerate(sc.agents)
              if a.controller.type == "python"]
    late = {path for path, _ in late_events(sc)}
    for i, f in enumerate(sc.faults):
        if ("faults", i, "start_s") in late:  # never happens in this run's time
            continue
        if (f.type == "gps_degraded" and f.sigma_m > 0.0) or (
                f.type == "radio_lossy" and 0.0 < f.loss_probability < 1.0) or (
                f.type == "gps_dropout" and f.dead_reckoning_error_mps > 0.0):
            found.append(f"faults[{i}] ({f.type})")
    return found


def last_tick_time_s(sc: Scenario) -> float:
    """The time of the run's last outer-loop tick (9.99 s of a 10 s run at 100 Hz)."""
    hz = sc.rates.outer_loop_hz
    return (int(round(sc.duration_s * hz)) - 1) / hz


def late_events(sc: Scenario) -> list[tuple[tuple, str]]:
    """The faults and formation changes timed after the run's last tick, which the run never
    applies: ``(field path, what)`` each. A ``--duration`` or a sweep's ``duration_s`` shorter
    than the file's used to drop them without a word (a fault study of nothing)."""
    last_tick_s = last_tick_time_s(sc)
    late = []
    for i, f in enumerate(sc.faults):
        if f.start_s > last_tick_s + 1e-9:
            late.append((("faults", i, "start_s"), f"{f.type} at {f.start_s:g} s"))
    for i, ch in enumerate(sc.formation.changes):
        if ch.at_s > last_tick_s + 1e-9:
            late.append((("formation", "changes", i, "at_s"),
                         f"formation change for agent {ch.agent} at {ch.at_s:g} s"))
    return late


def unended_faults(sc: Scenario) -> list[tuple[tuple, str]]:
    """The faults that start within the run but end after its last tick: ``(field path,
    what)`` each. Such a fault lasts to the end of the flight, and no recovery from it is
    measured (a sweep scored its recovery "never", the worst, for a 40-70 s fault flown 45 s).
    Faults that never start are :func:`late_events`'."""
    last_tick_s = last_tick_time_s(sc)
    return [(("faults", i, "end_s"), f"{f.type} for agent {f.agent} ends at {f.end_s:g} s")
            for i, f in enumerate(sc.faults)
            if getattr(f, "end_s", None) is not None and f.start_s <= last_tick_s + 1e-9
            and f.end_s > last_tick_s + 1e-9]


def first_tick(time_s: float, outer_loop_hz: int) -> int:
    """The outer-loop tick at which an event timed at ``time_s`` acts: the first k whose time
    k * (1 / hz) is at or after it, 1e-9 s early counting, as the orchestrator's tick clock,
    its fault schedule and FormationGeometry compare (the product, not the quotient, so the
    rounding is theirs)."""
    dt_s = 1.0 / outer_loop_hz
    k = max(0, math.ceil((time_s - 1e-9) * outer_loop_hz))
    while k > 0 and (k - 1) * dt_s + 1e-9 >= time_s:
        k -= 1
    while k * dt_s + 1e-9 < time_s:
        k += 1
    return k


def idle_radio_faults(sc: Scenario) -> list[tuple[tuple, str]]:
    """The radio faults whose window holds no radio tick, so they change nothing: ``(field
    path, what)`` each. Agents broadcast only every ``1 / radio_hz`` s; a window between two
    broadcasts drops nothing, and a silent receiver misses nothing either unless a packet sent
    earlier lands in the window (a latency). A 50 ms dropout at 10 Hz was a no-op in silence.
    Windows after the run's last tick are :func:`late_events`' and not repeated here."""
    hz = sc.rates.outer_loop_hz
    div = hz // sc.rates.radio_hz
    n_ticks = int(round(sc.duration_s * hz))
    latency_s = sc.radio.latency_s
    idle = []
    for i, f in enumerate(sc.faults):
        if f.type not in ("radio_silent", "radio_lossy"):
            continue
        k0, k1 = first_tick(f.start_s, hz), min(first_tick(f.end_s, hz), n_ticks)
        if k0 >= n_ticks:
            continue
        # k1 <= k0: no tick between start and end, whose events both act at one tick
        if -(-k0 // div) * div < k1:  # a broadcast while it is open
            continue
        if f.type == "radio_silent" and latency_s > 0.0 and any(
                k0 <= first_tick(r / hz + latency_s, hz) < k1 for r in range(0, n_ticks, div)):
            continue  # a packet lands while the receiver is silent
        idle.append((("faults", i, "start_s"),
                     f"{f.type} for agent {f.agent} from {f.start_s:g} s to {f.end_s:g} s "
                     f"falls between two radio broadcasts (radio_hz {sc.rates.radio_hz}: "
                     f"every {1.0 / sc.rates.radio_hz:g} s)"))
    return idle


def faults_after_removal(sc: Scenario) -> list[tuple[tuple, str]]:
    """The faults that start on an agent an ``agent_removed`` fault has already taken out of
    the flight: ``(field path, what)`` each. The run logs them as "already lost: no effect",
    and a sweep's table listed them with figures as if they had been flown. Taken in the order
    the run applies fault events (:meth:`Scenario.fault_timeline`)."""
    removed: dict[int, tuple[int, float]] = {}   # agent -> (removing fault's index, time)
    found = []
    for time_s, phase, i, f in sc.fault_timeline():
        if phase != "start":
            continue
        if f.agent in removed:
            j, at_s = removed[f.agent]
            found.append((("faults", i, "start_s"),
                          f"{f.type} for agent {f.agent} at {time_s:g} s comes after the "
                          f"agent_removed of faults[{j}] took it out at {at_s:g} s"))
        elif f.type == "agent_removed":
            removed[f.agent] = (i, time_s)
    return found


def ineffective_faults(sc: Scenario) -> list[tuple[tuple, str]]:
    """The GPS and lossy-radio faults that change nothing however they are flown: ``(field
    path, what)`` each. A fault's value is the one in force, never better than the scenario's
    own (README), so a gps_degraded sigma_m at or below sensors.gps.sigma_m (3 m written as
    "3 m worse" on a 4 m GPS) or a radio_lossy loss_probability at or below
    radio.loss_probability (0 on a perfect link) flew as no fault at all, without a word; so
    did a GPS window holding no outer-loop tick (its start and end act at one tick). Radio
    windows between broadcasts are :func:`idle_radio_faults`', late ones
    :func:`late_events`'."""
    hz = sc.rates.outer_loop_hz
    last_tick_s = last_tick_time_s(sc)
    gps, radio = sc.sensors.gps, sc.radio
    found = []
    for i, f in enumerate(sc.faults):
        if f.type not in ("gps_degraded", "gps_dropout", "radio_lossy"):
            continue
        if f.start_s > last_tick_s + 1e-9:
            continue  # late: late_events' line, in late_events' test
        k0 = first_tick(f.start_s, hz)
        what = f"{f.type} for agent {f.agent} from {f.start_s:g} s to {f.end_s:g} s"
        if f.type == "gps_degraded" and f.sigma_m <= gps.sigma_m:
            found.append((("faults", i, "sigma_m"),
                          f"{what}: sigma_m {f.sigma_m:g} m is not above the GPS's own "
                          f"(sensors.gps.sigma_m {gps.sigma_m:g} m), the sigma in force"))
        elif f.type == "radio_lossy" and f.loss_probability <= radio.loss_probability:
            found.append((("faults", i, "loss_probability"),
                          f"{what}: loss_probability {f.loss_probability:g} is not above the "
                          f"link's own (radio.loss_probability {radio.loss_probability:g}), "
                          f"the loss in force"))
        elif f.type != "radio_lossy" and first_tick(f.end_s, hz) <= k0:
            found.append((("faults", i, "start_s"),
                          f"{what} holds no outer-loop tick (outer_loop_hz {hz}: every "
                          f"{1.0 / hz:g} s)"))
    return found


def late_event_warnings(loaded) -> list[str]:
    """One line per scheduled event that never acts, naming file, line and field: the late
    ones (see :func:`late_events`), the radio faults between broadcasts
    (:func:`idle_radio_faults`), the faults no worse than what is in force anyway
    (:func:`ineffective_faults`) and those on an agent already removed
    (:func:`faults_after_removal`); and one per fault the run never sees end
    (:func:`unended_faults`)."""
    sc = loaded.scenario
    # the last tick, not the duration: "at 9.995 s comes after the run's end (10 s)" read as
    # a contradiction; a 10 s run at 100 Hz flies its last tick at 9.99 s
    last_tick_s = last_tick_time_s(sc)
    lines = [str(loaded.doc.error(f"warning: {what} comes after the run's last tick "
                                  f"({last_tick_s:g} s of {sc.duration_s:g} s): it never happens",
                                  path))
             for path, what in late_events(sc)]
    lines += [str(loaded.doc.error(f"warning: {what}: it changes nothing", path))
              for path, what in (idle_radio_faults(sc) + ineffective_faults(sc)
                                 + faults_after_removal(sc))]
    lines += [str(loaded.doc.error(f"warning: {what}, after the run's last tick "
                                  f"({last_tick_s:g} s of {sc.duration_s:g} s): it lasts to "
                                  f"the end, and no recovery from it is measured", path))
              for path, what in unended_faults(sc)]
    lines += [str(loaded.doc.error(f"warning: {what}", path))
              for path, what in radio_warnings(sc) + rate_warnings(sc)]
    return lines


def radio_warnings(sc: Scenario) -> list[tuple[tuple, str]]:
    """(field path, what follows) for a radio that validates but cannot work as meant: a
    latency no packet outlives within the run, or neighbours forgotten between broadcasts."""
    found = []
    radio = sc.radio
    last_tick_s = last_tick_time_s(sc)
    if radio.latency_s > last_tick_s:
        found.append((("radio", "latency_s"),
                      f"a latency of {radio.latency_s:g} s is longer than the run "
                      f"({last_tick_s:g} s to its last tick): no packet is ever delivered, "
                      "every agent flies without its neighbours"))
    period_s = 1.0 / sc.rates.radio_hz
    if radio.stale_after_s < period_s:
        found.append((("radio", "stale_after_s"),
                      f"forgetting a neighbour after {radio.stale_after_s:g} s, shorter than "
                      f"the radio period ({period_s:g} s at radio_hz {sc.rates.radio_hz:g}): each "
                      "neighbour is forgotten between its broadcasts, known for part of "
                      "every period"))
    return found


def _first_ticks_s(ticks_s: list, every_hz: int) -> list:
    """The first of ``ticks_s`` (one second of them, as Fractions) at or after each slot of
    a channel decimated to ``every_hz``, and the next second's first."""
    from fractions import Fraction

    ticks = ticks_s + [t + 1 for t in ticks_s[:1]]
    return [next(t for t in ticks if t >= Fraction(j, every_hz)) for j in range(every_hz + 1)]


def rate_warnings(sc: Scenario) -> list[tuple[tuple, str]]:
    """(field path, what follows) for rates that validate but decimate unevenly: the fleet's
    values go with the first log tick of each scene period, /scene and the fixes with the
    first of theirs, so a rate that does not divide the one below it comes at alternating
    intervals (scene_hz 20 at log_hz 50: 0.04 and 0.06 s), which a plot of the channel's
    derivative shows as noise."""
    from fractions import Fraction

    from formation.log import FIX_PERIOD_S, SCENE_PERIOD_S

    scene_max_hz, fix_hz = round(1.0 / SCENE_PERIOD_S), round(1.0 / FIX_PERIOD_S)
    r = sc.rates
    log_ticks = [Fraction(k, r.log_hz) for k in range(r.log_hz)]
    fleet_ticks = _first_ticks_s(log_ticks, r.scene_hz)[:-1] if r.scene_hz < r.log_hz \
        else log_ticks
    # (path, channel, its rate, the ticks it goes with, the rate a multiple of which fixes it)
    if r.scene_hz <= scene_max_hz:
        channels = [(("rates", "scene_hz"), "/scene and /fleet/state", r.scene_hz, log_ticks,
                     "a log_hz")]
    else:
        channels = [(("rates", "scene_hz"), "/fleet/state", r.scene_hz, log_ticks, "a log_hz"),
                    (("rates", "scene_hz"), "/scene", scene_max_hz,
                     sorted(set(fleet_ticks)), "a scene_hz")]
    channels.append((("rates", "log_hz"), "/uavN/fix", fix_hz, log_ticks, "a log_hz"))
    found = []
    for path, name, hz, ticks, fix in channels:
        if hz >= len(ticks):
            continue  # at every tick it goes with
        times = _first_ticks_s(ticks, hz)
        gaps = sorted({float(b - a) for a, b in zip(times, times[1:])})
        if len(gaps) > 1:
            found.append((path, f"{name} ({hz} Hz) at log_hz {r.log_hz} and scene_hz "
                                f"{r.scene_hz}: {' and '.join(f'{g:g}' for g in gaps)} s "
                                f"apart, not every {1.0 / hz:g} s (written at log ticks); "
                                f"{fix} that is a multiple of {hz} Hz spaces them evenly"))
    return found


class FaultSchedule:
    """A scenario's fault timeline taken in order as simulated time passes: the simulator
    and ``formation fly`` each keep one, so both apply the same events at the same times.

    Windows of one kind on one agent may overlap: what is in force is what
    :meth:`open_windows` gives (the effect lasts while any is open, at the strongest one),
    never the event alone (the first window to end must not end another)."""

    def __init__(self, scenario: Scenario) -> None:
        self._events = scenario.fault_timeline()
        self._next = 0
        # checked every tick, so a plain number: the time of the next event, inf when none
        self.next_time_s = self._events[0][0] if self._events else math.inf
        self._open: dict[tuple[int, str], dict[int, Any]] = {}  # (agent, type) -> index -> fault

    def due(self, time_s: float) -> Iterator[tuple[str, int, Any]]:
        """``(phase, index, fault)`` of every event due by ``time_s`` not taken yet; the open
        windows already include (or no longer include) the event's own."""
        events = self._events
        while self._next < len(events) and events[self._next][0] <= time_s + 1e-9:
            _, phase, index, fault = events[self._next]
            self._next += 1
            self.next_time_s = events[self._next][0] if self._next < len(events) else math.inf
            windows = self._open.setdefault((fault.agent, fault.type), {})
            if phase == "start":
                windows[index] = fault
            else:
                windows.pop(index, None)
            yield phase, index, fault

    def open_windows(self, agent: int, kind: str) -> list[Any]:
        """The faults of ``kind`` on ``agent`` open now, in scenario order."""
        return list(self._open.get((agent, kind), {}).values())


# ---------------------------------------------------------------- loading
class LoadedScenario:
    """A validated scenario with the document it came from (for sourced errors later)."""

    def __init__(self, scenario: Scenario, doc: SourcedDocument, path: Path) -> None:
        self.scenario = scenario
        self.doc = doc
        self.path = path
        self.base_dir = path.parent


def load_scenario(path: str | Path, *, check_airframes: bool = True) -> LoadedScenario:
    """Parse and validate; every problem raises ConfigError naming file, line and field."""
    return validate_document(load_yaml(path), path, check_airframes=check_airframes)


def validate_document(doc: SourcedDocument, path: str | Path, *,
                      check_airframes: bool = True) -> LoadedScenario:
    """Validate an already-parsed document (e.g. one with overrides applied) like a file."""
    if not isinstance(doc.data, dict):
        raise ConfigError("a scenario must be a mapping of keys", source=doc.source, line=1)
    try:
        scenario = Scenario.model_validate(doc.data)
    except ValidationError as exc:
        raise pydantic_error(doc, exc) from None
    # before _check_finite: the text "nan" is a text first, a NaN only once converted
    _check_numbers_are_numbers(scenario, doc)
    _check_finite(scenario, doc)
    _check_semantics(scenario, doc, check_airframes)
    return LoadedScenario(scenario, doc, Path(path))


# Fields where an infinity means something: no radio range limit, neighbours never stale, a
# plain-difference derivative (docs/controllers.md: "Nf = inf"), an unbounded PID output.
# ``None`` matches any list index. NaN is never accepted, anywhere.
_INFINITY_ALLOWED: tuple[tuple[Any, ...], ...] = (
    ("radio", "range_m"), ("radio", "stale_after_s"),
    *((("agents", None, "controller", channel, key)
       for channel in ("speed", "turn") for key in ("n_f", "output_min", "output_max"))),
)


def _infinity_allowed(path: tuple[Any, ...]) -> bool:
    return any(len(path) == len(pattern) and all(
        want is None and isinstance(got, int) or want == got for want, got in zip(pattern, path))
        for pattern in _INFINITY_ALLOWED)


# Largest magnitude of any number in a scenario (outside the fields above): 1000 km, 11 days,
# 1000 km/s. Beyond it a value is a typo, and one of 1e300 overflowed mid-flight (a squared
# distance to inf, a position to a latitude no MAVLink field holds) into a traceback.
MAX_MAGNITUDE = 1e6


def _non_finite(value: Any, path: tuple[Any, ...]) -> Iterator[tuple[tuple[Any, ...], float]]:
    if isinstance(value, float):  # the schema converts ints given for floats
        if not (math.isfinite(value) and abs(value) <= MAX_MAGNITUDE):
            yield path, value
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _non_finite(item, path + (key,))
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _non_finite(item, path + (i,))


def _check_finite(sc: Scenario, doc: SourcedDocument) -> None:
    """No NaN, and no infinity or huge number outside the few fields where it means
    "unlimited".

    Checked on the validated values, not the YAML, because pydantic also turns the strings
    "nan", "inf" and "1e999" into floats. A NaN or an infinity elsewhere used to pass and then
    crash the run mid-flight (or when its summary was written) with a traceback."""
    for path, value in _non_finite(sc.model_dump(), ()):
        if _infinity_allowed(path) and not math.isnan(value):
            continue
        if not math.isfinite(value):
            raise doc.error(f"must be a finite number (got {value!r})", path)
        raise doc.error(f"{value:g} is out of range (at most {MAX_MAGNITUDE:g} in magnitude)",
                        path)


def _text_and_booleans(value: Any, path: tuple[Any, ...]) -> Iterator[tuple[tuple[Any, ...], Any]]:
    if isinstance(value, (bool, str)):
        yield path, value
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _text_and_booleans(item, path + (key,))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _text_and_booleans(item, path + (i,))


def _check_numbers_are_numbers(sc: Scenario, doc: SourcedDocument) -> None:
    """A YAML boolean or a text where a number belongs is a mistake, not a number. pydantic
    took ``loss_probability: on`` for 1.0 (every packet lost), ``duration_s: yes`` for a
    one-second flight, and converted text silently: ``kp: "0.02"`` (a gain copied with its
    quotes) or ``integration_hz: "500"`` validated and flew, where the airframe's gains file,
    validated strictly, refuses the same line. A YAML int for a float field is a number and
    stays accepted; so does a plain ``1e-3`` (read as a number, see formation.yamlsrc)."""
    dumped = sc.model_dump()
    for path, value in _text_and_booleans(doc.data, ()):
        node: Any = dumped
        for part in path:
            try:
                node = node[part]
            except (KeyError, IndexError, TypeError):
                node = None
                break
        if not isinstance(node, (int, float)) or isinstance(node, bool):
            continue
        if isinstance(value, bool):
            raise doc.error(f"expected a number, got a YAML boolean ({str(value).lower()}: "
                            "yes, no, on and off are booleans too)", path)
        shown = repr(value) if len(value) <= 40 else repr(value[:30]) + "..."
        hint = ""
        if value.strip().lower().lstrip("+-") in ("nan", "inf", "infinity"):
            hint = " (YAML writes .nan, .inf and -.inf)"
        else:
            try:
                float(value)
                hint = " (remove the quotes)"
            except ValueError:
                pass
        raise doc.error(f"expected a number, got the text {shown}{hint}", path)


def check_duration(duration_s: float, rates: Rates) -> str | None:
    """Why ``duration_s`` cannot be flown at ``rates``, or None."""
    if not (math.isfinite(duration_s) and duration_s > 0):
        return f"must be a positive finite number of seconds (got {duration_s!r})"
    if duration_s > MAX_MAGNITUDE:
        return f"{duration_s:g} s is out of range (at most {MAX_MAGNITUDE:g} s)"
    if round(duration_s * rates.outer_loop_hz) < 1:
        return (f"{duration_s:g} s is shorter than one outer-loop tick "
                f"({1 / rates.outer_loop_hz:g} s at {rates.outer_loop_hz} Hz): nothing would fly")
    return None


# Two points closer than this are one point: a copied line not edited.
SAME_POINT_M = 0.01


def _check_no_shared_points(sc: Scenario, doc: SourcedDocument) -> None:
    """No two aircraft start at one point, and no two flying agents are given one formation
    point, at the start or after a change. Both validated and flew: two aircraft at one spot
    (an agent's block copied and not edited) flew through each other ("completed", minimum
    separation 0 m), and two agents sent to one point can never both reach it. A point an
    agent removed or with a failed engine held may be given to another once it is gone."""
    starts: list[tuple[int, tuple[float, float, float]]] = []
    for i, agent in enumerate(sc.agents):
        at = (agent.initial.north_m, agent.initial.east_m, agent.initial.altitude_m)
        for j, other in starts:
            if math.dist(at, other) < SAME_POINT_M:
                raise doc.error(f"agent {agent.id} starts at the same point as agent "
                                f"{sc.agents[j].id} (agents[{j}].initial)",
                                ("agents", i, "initial"))
        starts.append((i, at))
    gone_s = {}
    for f in sc.faults:
        if f.type in ("agent_removed", "engine_failure"):
            gone_s[f.agent] = min(f.start_s, gone_s.get(f.agent, math.inf))
    # agent -> (main point, field path that set it)
    points = {off.agent: (off.main_m, ("formation", "offsets", i, "main_m"))
              for i, off in enumerate(sc.formation.offsets)}
    order = sorted(range(len(sc.formation.changes)), key=lambda i: sc.formation.changes[i].at_s)
    batches: list[tuple[float, list[int]]] = [(0.0, [])]
    for i in order:
        at_s = sc.formation.changes[i].at_s
        if batches[-1][0] == at_s:
            batches[-1][1].append(i)
        else:
            batches.append((at_s, [i]))
    for at_s, changed in batches:
        for i in changed:
            ch = sc.formation.changes[i]
            points[ch.agent] = (ch.main_m, ("formation", "changes", i, "main_m"))
        flying = [a for a in points if gone_s.get(a, math.inf) > at_s]
        for k, a in enumerate(flying):
            for b in flying[:k]:
                if math.dist(points[a][0], points[b][0]) < SAME_POINT_M:
                    # named at the later of the two lines that made them meet
                    path = max(points[a][1], points[b][1], key=lambda p: doc.line_of(p) or 0)
                    when = f" from {at_s:g} s" if at_s > 0.0 else ""
                    raise doc.error(f"agents {b} and {a} have the same formation point"
                                    f"{when}: two aircraft cannot both fly it", path)


def _check_semantics(sc: Scenario, doc: SourcedDocument, check_airframes: bool) -> None:
    r = sc.rates
    for name in ("outer_loop_hz", "radio_hz", "log_hz", "scene_hz"):
        value = getattr(r, name)
        if r.integration_hz % value:
            raise doc.error(f"{value} Hz does not divide integration_hz ({r.integration_hz} Hz)",
                            ("rates", name))
    for name in ("radio_hz", "log_hz", "scene_hz"):
        value = getattr(r, name)
        if r.outer_loop_hz % value:
            raise doc.error(f"{value} Hz does not divide outer_loop_hz ({r.outer_loop_hz} Hz)",
                            ("rates", name))
    problem = check_duration(sc.duration_s, r)
    if problem:
        raise doc.error(problem, ("duration_s",))
    # The virtual leader flew backwards and underground without a word
    low_speed_mps, _ = profile_bounds(sc.reference.speed_mps)
    if low_speed_mps < 0.0:
        raise doc.error(f"the reference speed must not be negative (it reaches "
                        f"{low_speed_mps:g} m/s)", ("reference", "speed_mps"))
    low_alt_m, _ = profile_bounds(sc.reference.altitude_m)
    if low_alt_m <= 0.0:
        raise doc.error(f"the reference altitude must stay above the origin's ground (it "
                        f"reaches {low_alt_m:g} m)", ("reference", "altitude_m"))
    ids: dict[int, int] = {}
    for i, agent in enumerate(sc.agents):
        if agent.id in ids:
            raise doc.error(f"agent id {agent.id} is used twice (also agents[{ids[agent.id]}])",
                            ("agents", i, "id"))
        ids[agent.id] = i
    from formation.frames import LocalFrame  # deferred, like the airframe check
    from formation.interfaces import GeodeticOrigin

    frame = LocalFrame(GeodeticOrigin(sc.origin.latitude_deg, sc.origin.longitude_deg,
                                      sc.origin.altitude_msl_m))
    for i, agent in enumerate(sc.agents):
        # JSBSim folds a latitude past the pole back (90.8 -> 89.2) at the same longitude:
        # an agent 200 km north of an origin at 89 deg was placed 23 km from it
        lat, _, _ = frame.to_geodetic((agent.initial.north_m, agent.initial.east_m, 0.0))
        if abs(lat) >= 90.0:
            raise doc.error(f"{agent.initial.north_m:g} m from an origin at latitude "
                            f"{sc.origin.latitude_deg:g} deg is past the pole (latitude "
                            f"{lat:.2f} deg)", ("agents", i, "initial", "north_m"))
    seen_offsets: dict[int, int] = {}
    for i, off in enumerate(sc.formation.offsets):
        if off.agent not in ids:
            raise doc.error(f"no agent with id {off.agent}", ("formation", "offsets", i, "agent"))
        if off.agent in seen_offsets:
            raise doc.error(f"agent {off.agent} has two offsets", ("formation", "offsets", i, "agent"))
        seen_offsets[off.agent] = i
    for agent_id, i in ids.items():
        if agent_id not in seen_offsets:
            raise doc.error(f"agent {agent_id} has no formation offset", ("formation", "offsets"))
    change_at: dict[tuple[int, float], int] = {}
    for i, ch in enumerate(sc.formation.changes):
        if ch.agent not in ids:
            raise doc.error(f"no agent with id {ch.agent}", ("formation", "changes", i, "agent"))
        # as two steps at one time in a profile: the first would never take effect
        first = change_at.setdefault((ch.agent, ch.at_s), i)
        if first != i:
            raise doc.error(f"agent {ch.agent} already changes point at {ch.at_s:g} s (change "
                            f"{first}): only the last would take effect",
                            ("formation", "changes", i, "at_s"))
    for i, fault in enumerate(sc.faults):
        if fault.agent not in ids:
            raise doc.error(f"no agent with id {fault.agent}", ("faults", i, "agent"))
        end = getattr(fault, "end_s", None)
        if end is not None and end <= fault.start_s:
            raise doc.error("end_s must be after start_s", ("faults", i, "end_s"))
    _check_no_shared_points(sc, doc)
    if check_airframes:
        from formation.airframe import list_airframes, unknown_airframe_error  # deferred

        known = list_airframes()
        for i, agent in enumerate(sc.agents):
            if agent.airframe not in known:
                # the words `formation steps` and `tune` use: where it looked (a new airframe
                # is "unknown" in a shell without the README's export), and what to set for
                # an airframe given as a path or a root set to the airframe folder itself
                raise doc.error(unknown_airframe_error(agent.airframe).message,
                                ("agents", i, "airframe"))
