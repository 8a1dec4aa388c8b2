"""Inner-loop step responses, measured in simulation time (``formation steps AIRFRAME``).

Pure functions: an Airframe in, a metrics dataclass out, nothing printed or stored, so a tuning
tool can call them with ``load_airframe(name, gain_overrides=...)``. Each response starts from
trim at the airframe's cruise airspeed at :func:`manoeuvre_altitude_m` (100 m, or 20 m above the
airframe's ``limits.altitude_min_m`` when that floor is higher than 80 m), holds for
``settle_before_s`` and then steps one command. Turbulence is off and the seed fixed, so the
numbers are deterministic.

Definitions (classical, Ogata):
  settling time: from the step until the response stays inside the band for the rest of the run
                 (band: 2 % of the step for airspeed, 5 % for turn rate, 1 m for altitude);
  overshoot:     peak beyond the new set-point, in the channel's unit (``overshoot_mps``,
                 ``_rps``, ``_m``) and in % of the step (``overshoot_pct``); the spec limits
                 the % for airspeed, the metres for altitude;
  rise to 90 %:  first time the response reaches 90 % of the step (turn rate);
  steady-state error: |mean of the last 2 s - command|, in % of the step (not of the
                 command: 1 m/s off a 3 m/s step at 19 m/s is 33 %, not 5 %).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field

from formation.airframe import Airframe
from formation.interfaces import Commands, GeodeticOrigin, InitialState

ORIGIN = GeodeticOrigin(latitude_deg=47.0, longitude_deg=8.0, altitude_msl_m=400.0)
START_ALTITUDE_M = 100.0
FLOOR_CLEARANCE_M = 20.0


def manoeuvre_altitude_m(limits) -> float:
    """The height above the origin every standard manoeuvre starts and holds (``formation
    steps``, ``formation tune``'s inner steps and outer-loop join and turn, ``formation
    envelope``'s default): START_ALTITUDE_M, unless the airframe's floor
    (``limits.altitude_min_m``) is less than FLOOR_CLEARANCE_M below it, then that clearance
    above the floor.

    Why: the formation controllers clip every altitude command up to the floor, so a join or
    turn flown below it became a climb to the floor, and the outer-loop figures (and the
    gains searched on them) measured that climb; the inner-loop steps flew the aircraft below
    the altitude its own limits forbid. 100 m is kept wherever it is inside the limits, so
    the shipped airframes (floor 30 m) fly what they always flew. Above a higher floor the
    manoeuvres fly as low as is clearly inside the limits, where the air's density (which the
    responses depend on) is that of the heights the airframe flies; the clearance is the
    altitude step's 20 m, far more than the other manoeuvres' altitude moves (under a metre
    on the shipped airframes), so neither the command nor the aircraft reaches the floor."""
    return max(START_ALTITUDE_M, float(limits.altitude_min_m) + FLOOR_CLEARANCE_M)


@dataclass(frozen=True)
class StepSpec:
    """Acceptance limits of issue #2 (requirements, not tunables)."""

    airspeed_step_mps: float = 3.0
    airspeed_band_frac: float = 0.02
    airspeed_settle_max_s: float = 8.0
    airspeed_overshoot_max_pct: float = 10.0
    turn_step_rps: float = 0.1
    turn_rise90_max_s: float = 3.0
    turn_sse_max_pct: float = 5.0
    turn_sideslip_max_deg: float = 3.0
    altitude_step_m: float = 20.0
    altitude_band_m: float = 1.0
    altitude_settle_max_s: float = 15.0
    altitude_overshoot_max_m: float = 2.0
    altitude_airspeed_dev_max_mps: float = 2.0


# A channel's figures are in its unit, named by it as tune's --json rows name theirs.
_UNIT_KEY = {"airspeed": "mps", "turn_rate": "rps", "altitude": "m"}


@dataclass(frozen=True)
class StepMetrics:
    """One step's figures. ``step``, ``overshoot`` and ``final_value`` are in the channel's
    unit, which their names carry: ``_mps`` (airspeed), ``_rps`` (turn rate), ``_m``
    (altitude); the other two channels' fields are None. ``overshoot_pct`` is the overshoot in %
    of the step for every channel (the altitude spec is in m: ``overshoot_m``)."""

    channel: str                      # "airspeed", "turn_rate", "altitude"
    integration_rate_hz: float
    settling_time_s: float | None     # None: never settled inside the run
    overshoot_pct: float              # peak beyond the set-point, % of the step
    rise90_time_s: float | None
    steady_state_error_pct: float
    max_sideslip_deg: float
    max_airspeed_deviation_mps: float  # from the commanded airspeed, after the step
    max_altitude_deviation_m: float    # from the commanded altitude, after the step
    passed: bool
    failures: tuple[str, ...] = field(default_factory=tuple)
    lost: str | None = None  # the aircraft was lost during the step ("stall", ...)
    step_mps: float | None = None     # size of the command step
    step_rps: float | None = None
    step_m: float | None = None
    overshoot_mps: float | None = None  # peak beyond the set-point
    overshoot_rps: float | None = None
    overshoot_m: float | None = None
    final_value_mps: float | None = None  # mean of the last 2 s
    final_value_rps: float | None = None
    final_value_m: float | None = None


@dataclass
class _Trace:
    t_s: list[float]
    airspeed_mps: list[float]
    turn_rate_rps: list[float]
    altitude_m: list[float]
    sideslip_rad: list[float]


def _fly(airframe: Airframe, *, rate_hz: float, before_s: float, after_s: float,
         step_commands: Commands, seed: int) -> tuple[_Trace, Commands, str | None]:
    """The trace of one step; it ends early, with the cause, if the aircraft is lost (a
    stalled or crashed aircraft's figures would read as a slow response)."""
    from formation.tune import HEALTH_CHECK_EVERY

    from formation.fdm import Aircraft  # JSBSim import only when flying

    cruise = airframe.gains.limits.cruise_airspeed_mps
    ac = Aircraft(airframe, agent_id=0, origin=ORIGIN, integration_rate_hz=rate_hz, seed=seed)
    ac.initialise(InitialState(0.0, 0.0, manoeuvre_altitude_m(airframe.gains.limits), 0.0,
                               cruise))
    steps_before = int(round(before_s * rate_hz))
    steps_after = int(round(after_s * rate_hz))
    ac.step(steps_before)
    ac.set_commands(step_commands)
    vt = ac.property_node("velocities/vt-fps")
    psidot = ac.property_node("velocities/psidot-rad_sec")
    h = ac.property_node("position/h-agl-ft")
    beta = ac.property_node("aero/beta-rad")
    trace = _Trace([], [], [], [], [])
    dt = 1.0 / rate_hz
    lost = ac.health()
    for k in range(1, steps_after + 1):
        if lost is not None:
            break
        ac.step(1)
        trace.t_s.append(k * dt)
        trace.airspeed_mps.append(vt.get_double_value() * 0.3048)
        trace.turn_rate_rps.append(psidot.get_double_value())
        trace.altitude_m.append(h.get_double_value() * 0.3048)
        trace.sideslip_rad.append(beta.get_double_value())
        if k % HEALTH_CHECK_EVERY == 0:
            lost = ac.health()
    if lost is None:
        # the last steps since a check: a window shorter than HEALTH_CHECK_EVERY steps (15 s
        # at 1 Hz) was never checked, and its NaN trace failed with no cause given
        lost = ac.health()
    if not trace.t_s:  # lost before the step: one sample, so every figure is defined
        trace.t_s.append(0.0)
        trace.airspeed_mps.append(vt.get_double_value() * 0.3048)
        trace.turn_rate_rps.append(psidot.get_double_value())
        trace.altitude_m.append(h.get_double_value() * 0.3048)
        trace.sideslip_rad.append(beta.get_double_value())
    return trace, step_commands, lost


def _settling_time(t: list[float], y: list[float], target: float, band: float) -> float | None:
    for i in range(len(y) - 1, -1, -1):
        if abs(y[i] - target) > band:
            return t[i] if i + 1 < len(y) else None
    return 0.0


def _tail_mean(t: list[float], y: list[float], last_s: float) -> float:
    t_end = t[-1]
    vals = [v for tt, v in zip(t, y) if tt >= t_end - last_s]
    return sum(vals) / len(vals)


def _result(channel: str, step: float, rate: float, *, settle, overshoot, rise, sse, trace,
            cmd: Commands, final: float, checks: list[tuple[bool, str]],
            lost: str | None) -> StepMetrics:
    """``step``, ``overshoot`` (beyond the set-point) and ``final`` in the channel's unit."""
    checks = [(lost is None, f"aircraft lost ({lost})")] + checks
    failures = tuple(msg for ok, msg in checks if not ok)
    unit = _UNIT_KEY[channel]
    return StepMetrics(
        channel=channel, integration_rate_hz=rate, settling_time_s=settle,
        overshoot_pct=overshoot / step * 100.0, rise90_time_s=rise,
        steady_state_error_pct=sse,
        max_sideslip_deg=math.degrees(max(abs(b) for b in trace.sideslip_rad)),
        max_airspeed_deviation_mps=max(abs(v - cmd.airspeed_mps) for v in trace.airspeed_mps),
        max_altitude_deviation_m=max(abs(h - cmd.altitude_m) for h in trace.altitude_m),
        passed=not failures, failures=failures, lost=lost,
        **{f"step_{unit}": step, f"overshoot_{unit}": overshoot, f"final_value_{unit}": final})


def airspeed_step(airframe: Airframe, *, integration_rate_hz: float = 200.0,
                  spec: StepSpec = StepSpec(), seed: int = 1, settle_before_s: float = 3.0,
                  duration_s: float = 20.0) -> StepMetrics:
    v0 = airframe.gains.limits.cruise_airspeed_mps
    step = spec.airspeed_step_mps
    cmd = Commands(v0 + step, 0.0, manoeuvre_altitude_m(airframe.gains.limits))
    tr, _, lost = _fly(airframe, rate_hz=integration_rate_hz, before_s=settle_before_s,
                       after_s=duration_s, step_commands=cmd, seed=seed)
    settle = _settling_time(tr.t_s, tr.airspeed_mps, cmd.airspeed_mps,
                            spec.airspeed_band_frac * abs(step))
    overshoot_mps = max(0.0, max(tr.airspeed_mps) - cmd.airspeed_mps)
    overshoot_pct = overshoot_mps / step * 100.0
    final = _tail_mean(tr.t_s, tr.airspeed_mps, 2.0)
    return _result("airspeed", step, integration_rate_hz, settle=settle, overshoot=overshoot_mps,
                   rise=None, sse=abs(final - cmd.airspeed_mps) / step * 100.0, trace=tr,
                   cmd=cmd, final=final, lost=lost, checks=[
                       (settle is not None and settle <= spec.airspeed_settle_max_s,
                        f"settling {settle} s > {spec.airspeed_settle_max_s} s"),
                       (overshoot_pct <= spec.airspeed_overshoot_max_pct,
                        f"overshoot {overshoot_pct:.1f} % > {spec.airspeed_overshoot_max_pct} %")])


def turn_rate_step(airframe: Airframe, *, integration_rate_hz: float = 200.0,
                   spec: StepSpec = StepSpec(), seed: int = 1, settle_before_s: float = 3.0,
                   duration_s: float = 15.0) -> StepMetrics:
    v0 = airframe.gains.limits.cruise_airspeed_mps
    step = spec.turn_step_rps
    cmd = Commands(v0, step, manoeuvre_altitude_m(airframe.gains.limits))
    tr, _, lost = _fly(airframe, rate_hz=integration_rate_hz, before_s=settle_before_s,
                       after_s=duration_s, step_commands=cmd, seed=seed)
    rise = next((t for t, r in zip(tr.t_s, tr.turn_rate_rps) if r >= 0.9 * step), None)
    final = _tail_mean(tr.t_s, tr.turn_rate_rps, 2.0)
    sse = abs(final - step) / step * 100.0
    overshoot_rps = max(0.0, max(tr.turn_rate_rps) - step)
    settle = _settling_time(tr.t_s, tr.turn_rate_rps, step, 0.05 * step)
    beta_max = math.degrees(max(abs(b) for b in tr.sideslip_rad))
    return _result("turn_rate", step, integration_rate_hz, settle=settle, overshoot=overshoot_rps,
                   rise=rise, sse=sse, trace=tr, cmd=cmd, final=final, lost=lost, checks=[
                       (rise is not None and rise <= spec.turn_rise90_max_s,
                        f"90 % after {rise} s > {spec.turn_rise90_max_s} s"),
                       (sse <= spec.turn_sse_max_pct,
                        f"steady-state error {sse:.1f} % > {spec.turn_sse_max_pct} %"),
                       (beta_max <= spec.turn_sideslip_max_deg,
                        f"sideslip {beta_max:.2f} deg > {spec.turn_sideslip_max_deg} deg")])


def altitude_step(airframe: Airframe, *, integration_rate_hz: float = 200.0,
                  spec: StepSpec = StepSpec(), seed: int = 1, settle_before_s: float = 3.0,
                  duration_s: float = 30.0) -> StepMetrics:
    v0 = airframe.gains.limits.cruise_airspeed_mps
    step = spec.altitude_step_m
    cmd = Commands(v0, 0.0, manoeuvre_altitude_m(airframe.gains.limits) + step)
    tr, _, lost = _fly(airframe, rate_hz=integration_rate_hz, before_s=settle_before_s,
                       after_s=duration_s, step_commands=cmd, seed=seed)
    settle = _settling_time(tr.t_s, tr.altitude_m, cmd.altitude_m, spec.altitude_band_m)
    overshoot_m = max(0.0, max(tr.altitude_m) - cmd.altitude_m)
    final = _tail_mean(tr.t_s, tr.altitude_m, 2.0)
    v_dev = max(abs(v - v0) for v in tr.airspeed_mps)
    return _result("altitude", step, integration_rate_hz, settle=settle, overshoot=overshoot_m,
                   rise=None, sse=abs(final - cmd.altitude_m) / step * 100.0, trace=tr,
                   cmd=cmd, final=final, lost=lost, checks=[
                       (settle is not None and settle <= spec.altitude_settle_max_s,
                        f"settling {settle} s > {spec.altitude_settle_max_s} s"),
                       (overshoot_m <= spec.altitude_overshoot_max_m,
                        f"overshoot {overshoot_m:.2f} m > {spec.altitude_overshoot_max_m} m"),
                       (v_dev <= spec.altitude_airspeed_dev_max_mps,
                        f"airspeed deviation {v_dev:.2f} m/s > {spec.altitude_airspeed_dev_max_mps}")])


def all_steps(airframe: Airframe, *, integration_rate_hz: float = 200.0,
              spec: StepSpec = StepSpec()) -> list[StepMetrics]:
    return [f(airframe, integration_rate_hz=integration_rate_hz, spec=spec)
            for f in (airspeed_step, turn_rate_step, altitude_step)]


def format_table(airframe_name: str, metrics: list[StepMetrics], spec: StepSpec = StepSpec(),
                 altitude_m: float = START_ALTITUDE_M) -> str:
    """``altitude_m``: the height the steps started at (:func:`manoeuvre_altitude_m`)."""
    def f(v: float | None, fmt: str = "{:.2f}") -> str:
        return "never" if v is None else fmt.format(v)

    rows = [f"Inner-loop step responses, {airframe_name}, from trim at cruise, {altitude_m:g} m "
            f"({metrics[0].integration_rate_hz:g} Hz, simulation time)",
            f"{'step':26s} {'measured':44s} {'spec':34s} result"]
    for m in metrics:
        if m.channel == "airspeed":
            meas = (f"settle(2%) {f(m.settling_time_s)} s, overshoot {m.overshoot_pct:.1f} %")
            want = (f"<= {spec.airspeed_settle_max_s:g} s, <= {spec.airspeed_overshoot_max_pct:g} %")
            name = f"airspeed +{m.step_mps:g} m/s"
        elif m.channel == "turn_rate":
            meas = (f"90% {f(m.rise90_time_s)} s, sse {m.steady_state_error_pct:.1f} %, "
                    f"beta {m.max_sideslip_deg:.2f} deg")
            want = (f"<= {spec.turn_rise90_max_s:g} s, <= {spec.turn_sse_max_pct:g} %, "
                    f"<= {spec.turn_sideslip_max_deg:g} deg")
            name = f"turn rate 0 -> {m.step_rps:g} rad/s"
        else:
            meas = (f"settle(1m) {f(m.settling_time_s)} s, over {m.overshoot_m:.2f} m, "
                    f"dV {m.max_airspeed_deviation_mps:.2f} m/s")
            want = (f"<= {spec.altitude_settle_max_s:g} s, <= {spec.altitude_overshoot_max_m:g} m, "
                    f"<= {spec.altitude_airspeed_dev_max_mps:g} m/s")
            name = f"altitude +{m.step_m:g} m"
        if m.lost:
            # a lost aircraft's trace is cut short or blown up: its figures (an overshoot of
            # 1e98 %, a "settling" at the last sample) would read as a response, as in `tune`
            meas = "n/a"
        result = "PASS" if m.passed else (f"FAIL: aircraft lost ({m.lost})" if m.lost
                                           else "FAIL")
        rows.append(f"{name:26s} {meas:44s} {want:34s} {result}")
    return "\n".join(rows)


# ----------------------------------------------------------------------------- command

def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("airframe", help="airframe name (a folder under the aircraft root, "
                                         "$FORMATION_AIRCRAFT_PATH if set)")
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                        help="JSBSim integration rate (default 200)")


def check_rate(rate_hz: float) -> None:
    """The ``--rate`` option of ``steps`` and ``tune``, refused before any flight: JSBSim's
    Aircraft takes 1..10000 Hz (and NaN compares false with both bounds)."""
    from formation.errors import ConfigError

    if not 1.0 <= rate_hz <= 10000.0:
        raise ConfigError("--rate must be in [1, 10000] Hz", field="rate")


def execute(args: argparse.Namespace) -> int:
    from formation.airframe import load_airframe
    from formation.errors import TrimError

    check_rate(args.rate)
    airframe = load_airframe(args.airframe)
    try:
        metrics = all_steps(airframe, integration_rate_hz=args.rate)
    except TrimError as exc:
        raise airframe.cruise_trim_error(exc, "every step") from None
    print(format_table(airframe.name, metrics,
                       altitude_m=manoeuvre_altitude_m(airframe.gains.limits)))
    return 0 if all(m.passed for m in metrics) else 1


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="formation steps", description=__doc__.splitlines()[0])
    configure(p)
    raise SystemExit(execute(p.parse_args()))
