"""``formation tune AIRFRAME``: standard manoeuvres, a table per channel, optional gain search.

Manoeuvres (all from trim at the airframe's cruise airspeed, simulation time, at the height of
:func:`formation.stepresponse.manoeuvre_altitude_m`: 100 m, or 20 m above the airframe's
``limits.altitude_min_m`` when that floor is higher than 80 m - the controllers clip altitude
commands up to the floor, so a join or turn below it was a climb, measured and tuned as the
manoeuvre):

* inner loop (the JSBSim autopilot alone, flown as :mod:`formation.stepresponse` flies them,
  same start, durations, seed and rate): airspeed +3 m/s, turn rate 0 -> 0.1 rad/s,
  altitude +20 m;
* outer loop (the real orchestrator on small in-memory scenarios, gains from the airframe's
  file): ``join`` - one aircraft starts 30 m behind and 20 m left of its formation point on a
  straight reference; ``turn`` - three aircraft in the shipped 15 m formation, on their
  points, follow a reference that turns at a constant rate after 10 s.

Per channel the table gives: rise time (step to 90 % of the step; for the join, until the
error is down to 10 % of its initial value), overshoot (% of the step beyond the set-point;
for the outer loop, in metres past zero), settling time (until the response stays in the
band: 2 % of the step for airspeed, 5 % for turn rate, 1 m for altitude and outer-loop
errors), steady-state error (mean of the last 2 s, % of the step; outer loop: mean |error|
over the last quarter, m, as :mod:`formation.metrics`), integrated absolute error (IAE, over
the response window, in channel units x s) and actuator saturation time (s during which
throttle, aileron, elevator or rudder was asked beyond its travel; outer loop: s at an
airspeed or turn-rate command limit). Inner-loop rows are checked against the step specs of
:class:`formation.stepresponse.StepSpec`.

``--auto`` searches inner-loop gains in two groups, each with
``scipy.optimize.differential_evolution`` in log10(gain) space, the current gains being one
member of the first population: longitudinal (throttle and elevator loops) on the airspeed and
altitude steps together - they are coupled: the throttle holds the airspeed through the climb,
and the pitch that holds altitude moves as the speed changes - then lateral (bank, rudder) on
the turn-rate step, with the new longitudinal gains. Candidates of a generation are flown in
parallel on the backends of :mod:`formation.backends` (local process pool or Ray). Default
gains searched: longitudinal: speed_kp, speed_ki, alt_kp, climb_kp, climb_ki; lateral:
roll_kp, turn_ki (``--gains`` chooses others). A candidate's cost is the sum over its group's
steps of (stated, dimensionless):

    J = 10 * sum_k max(0, m_k / (0.8 limit_k) - 1)       spec excess (20 % margin), calm air
        + mean over air cases of IAE / (|step| * t_limit)  tracking, calm + each wind seed
        + 0.5 * overshoot / step                           overshoot, calm air (turn rate has
                                                           no spec for it, but should not ring)
        + 0.05 * mean over air cases of t_saturated / T    actuator saturation

where m_k are the channel's spec figures (a response that never settles or never reaches
90 % counts the whole window), t_limit is the channel's settling (or 90 %) limit and T the
window. Each wind seed adds a flight in a 3 m/s wind from a seed-dependent direction with
light (severity 1) turbulence. A candidate that loses the aircraft costs 1000. ``--budget``
evaluations are shared among the groups by their number of gains (at least 5 per group,
DE's smallest population, plus one: the start, evaluated exactly when clipping to the search
range or rounding moved it); a group's population is a Latin hypercube of a third of its
share (at least 5, at most 10 per gain) holding the current gains, and it flies as many whole
generations as its share holds, at least one (``--budget 12``: 5 + 5 for shares of 9 and 3).
The result is never worse than the start: the start is kept unless a candidate beat it.

``--auto --loop outer`` searches the formation PIDs instead (default: outer_loop.speed.kp/kd,
outer_loop.turn.kp/kd; the inner loop flies the file's gains) on both outer-loop manoeuvres,
in calm air and each wind seed, each flight costing

    J = sum over along-track and cross-track (worst agent) of
        IAE / (30 m * T) + steady-state error / 5 m + 0.05 * t_at_command_limit / T

The candidates are passed to the orchestrator as the scenario's per-agent PID overrides.

With ``--write`` the airframe's gains file gets the result: the previous file is kept as
``gains.yaml.bak-<UTC time>``, only the changed values are edited (comments stay), and the
difference is printed. A PNG of the step responses before and after goes to ``--png``.

``--json`` prints the report; each row's figures name their unit in their key, which depends
on the row's channel (its response's ``unit``: m/s for airspeed, rad/s for turn rate, m for
altitude and the outer-loop errors): ``step_mps`` / ``step_rps`` / ``step_m`` (null for a
disturbance), ``overshoot_mps`` / ``overshoot_rps`` / ``overshoot_m`` beside
``overshoot_pct``, ``steady_state_error_pct`` (inner loop, % of the step) or
``steady_state_error_m`` (outer loop), and the IAE, the response's unit times seconds:
``iae_m`` (airspeed: m/s x s), ``iae_rad`` (turn rate: rad/s x s), ``iae_m_s`` (altitude,
along- and cross-track: m x s); an inner-loop row's ``extra.final_value_mps`` / ``_rps`` /
``_m`` (mean of the last 2 s, as ``formation steps``).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import difflib
import json
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation.backends import (BackendSpec, JobFailure, Runner, StderrProgress, add_arguments,
                                spec_from_args)
from formation.errors import EXIT_FLIGHT_FAILED, EXIT_OK, AirframeError, ConfigError

TABLE_ORDER = ("airspeed", "turn_rate", "altitude")        # the order `formation steps` prints
# --auto searches two groups of gains, each on the steps its gains act on: longitudinal
# (throttle and elevator: airspeed and altitude are coupled through the climb, which trades
# speed for height, and through the pitch that holds altitude as speed changes) and lateral
# (bank and rudder: the turn). Longitudinal first, as the loops are closed from the inside out.
SEARCH_GROUPS = {"longitudinal": ("airspeed", "altitude"), "lateral": ("turn_rate",)}
DEFAULT_GAINS = {"longitudinal": ("speed_kp", "speed_ki", "alt_kp", "climb_kp", "climb_ki"),
                 "lateral": ("roll_kp", "turn_ki")}
# --loop outer: the formation PIDs (seed eq. 3.7) on the join and the reference turn
OUTER_GAINS = ("outer_loop.speed.kp", "outer_loop.speed.kd", "outer_loop.turn.kp",
               "outer_loop.turn.kd")
OUTER_SEARCHABLE = {f"outer_loop.{ch}.{k}" for ch in ("speed", "turn") for k in ("kp", "ki", "kd")}
GAIN_GROUP = {
    "speed_kp": "longitudinal", "speed_ki": "longitudinal", "throttle_climb_ff": "longitudinal",
    "alt_kp": "longitudinal", "climb_kp": "longitudinal", "climb_ki": "longitudinal",
    "pitch_kp": "longitudinal", "pitch_kd": "longitudinal",
    "pitch_turn_ff": "lateral", "turn_kp": "lateral", "turn_ki": "lateral",
    "turn_rate_filter_rps": "lateral", "roll_kp": "lateral", "roll_ki": "lateral",
    "roll_kd": "lateral", "yaw_damper_kr": "lateral", "sideslip_kp": "lateral",
    "sideslip_ki": "lateral",
}
# Outer-loop search ranges: speed in (m/s) per m of along-track error, turn in (rad/s) per
# rad of heading error; ki from 0.001 (log space cannot hold 0).
OUTER_BOUNDS = {"outer_loop.speed.kp": (0.005, 2.0), "outer_loop.speed.ki": (0.001, 0.5),
                "outer_loop.speed.kd": (0.01, 10.0), "outer_loop.turn.kp": (0.2, 20.0),
                "outer_loop.turn.ki": (0.001, 1.0), "outer_loop.turn.kd": (0.05, 10.0)}
# Outer-loop cost scales: the join's initial offset (36 m) and a tolerable steady error.
OUTER_DISTANCE_M = 30.0
OUTER_STEADY_ERROR_M = 5.0
# Search ranges: wide enough to hold both shipped airframes' values with an order of
# magnitude to spare on each side for the small-UAV scale these autopilots are written for
# (normalised surfaces and throttle). Limits (bank, pitch, climb rate) are not searched:
# they are envelope decisions, not gains.
SEARCH_BOUNDS = {
    "speed_kp": (0.02, 2.0), "speed_ki": (0.005, 1.0), "throttle_climb_ff": (0.005, 0.5),
    "alt_kp": (0.1, 2.0), "climb_kp": (0.01, 1.0), "climb_ki": (0.005, 1.0),
    "pitch_kp": (0.3, 20.0), "pitch_kd": (0.01, 2.0), "pitch_turn_ff": (0.01, 1.0),
    "turn_kp": (0.001, 1.0), "turn_ki": (0.01, 1.0), "turn_rate_filter_rps": (1.0, 20.0),
    "roll_kp": (0.3, 10.0), "roll_ki": (0.01, 1.0), "roll_kd": (0.005, 1.0),
    "yaw_damper_kr": (0.05, 5.0), "sideslip_kp": (0.1, 10.0), "sideslip_ki": (0.05, 5.0),
}
# (property of the unclipped command, lower travel limit, upper travel limit)
ACTUATORS = {"throttle": ("autopilot/internal/throttle-unclipped", 0.0, 1.0),
             "aileron": ("autopilot/internal/aileron-unclipped", -1.0, 1.0),
             "elevator": ("autopilot/internal/elevator-unclipped", -1.0, 1.0),
             "rudder": ("autopilot/internal/rudder-unclipped", -1.0, 1.0)}
WIND_SPEED_MPS = 3.0
WIND_TURBULENCE_SEVERITY = 1
LOST_COST = 1000.0
# The search aims inside the specs: a figure costs from 80 % of its limit on, so the result
# keeps a margin for the rates and speeds the specs are not measured at.
SPEC_MARGIN = 0.8
OUTER_BAND_M = 1.0
HEALTH_CHECK_EVERY = 20          # integration steps between crash checks in a step response
PLOT_POINTS = 1500               # per trace, for the PNG


# ----------------------------------------------------------------------------- data

@dataclass(frozen=True)
class AirCase:
    """Calm air (seed None) or a steady wind with light turbulence from a seed."""

    seed: int | None = None

    @property
    def label(self) -> str:
        return "calm" if self.seed is None else f"wind seed {self.seed}"

    def wind_ned_mps(self) -> tuple[float, float, float]:
        if self.seed is None:
            return (0.0, 0.0, 0.0)
        # golden-angle directions: any number of seeds covers the compass evenly
        from_rad = math.radians((self.seed * 137.508) % 360.0)
        return (-WIND_SPEED_MPS * math.cos(from_rad), -WIND_SPEED_MPS * math.sin(from_rad), 0.0)


@dataclass(frozen=True)
class ChannelMetrics:
    manoeuvre: str                  # "airspeed +3 m/s", "join", "turn"
    channel: str                    # airspeed, turn_rate, altitude, along_track, cross_track
    unit: str                       # of the response
    step: float | None              # size of the commanded step (None: disturbance)
    rise_time_s: float | None
    overshoot_pct: float | None     # % of the step (None for a disturbance)
    overshoot: float                # in the response's unit (outer loop: peak past zero / peak)
    settling_time_s: float | None   # None: never settled inside the window
    steady_state_error: float       # inner: % of step; outer: m
    steady_state_unit: str
    iae: float                      # unit x s
    saturation_time_s: float
    saturated: tuple[str, ...]      # which actuators (or command limits) saturated
    window_s: float
    extra: dict = field(default_factory=dict)
    failures: tuple[str, ...] | None = None   # None: no spec for this row; () passed
    lost: str | None = None


# ----------------------------------------------------------------------------- inner loop

def _inner_setup(channel: str, cruise_mps: float, spec,
                 altitude_m: float) -> tuple[float, Any, float]:
    from formation.interfaces import Commands

    if channel == "airspeed":
        step = spec.airspeed_step_mps
        return step, Commands(cruise_mps + step, 0.0, altitude_m), 20.0
    if channel == "turn_rate":
        step = spec.turn_step_rps
        return step, Commands(cruise_mps, step, altitude_m), 15.0
    if channel == "altitude":
        step = spec.altitude_step_m
        return step, Commands(cruise_mps, 0.0, altitude_m + step), 30.0
    raise ValueError(channel)


def fly_inner(airframe, channel: str, *, rate_hz: float, air: AirCase = AirCase(),
              settle_before_s: float = 3.0, seed: int = 1) -> dict:
    """One inner-loop step, as :mod:`formation.stepresponse` flies it (same trim, hold, seed,
    window), also recording actuator saturation. Returns the trace as plain lists."""
    from formation.fdm import Aircraft, process_trim_cache
    from formation.interfaces import InitialState
    from formation.stepresponse import ORIGIN, StepSpec, manoeuvre_altitude_m

    spec = StepSpec()
    cruise = airframe.gains.limits.cruise_airspeed_mps
    altitude_m = manoeuvre_altitude_m(airframe.gains.limits)
    step, cmd, after_s = _inner_setup(channel, cruise, spec, altitude_m)
    ac = Aircraft(airframe, agent_id=0, origin=ORIGIN, integration_rate_hz=rate_hz,
                  seed=seed if air.seed is None else 1000 + air.seed,
                  wind_ned_mps=air.wind_ned_mps(),
                  turbulence_severity=0 if air.seed is None else WIND_TURBULENCE_SEVERITY)
    ac.initialise(InitialState(0.0, 0.0, altitude_m, 0.0, cruise),
                  trim_cache=process_trim_cache())
    ac.step(int(round(settle_before_s * rate_hz)))
    ac.set_commands(cmd)
    nodes = {"airspeed": ac.property_node("velocities/vt-fps"),
             "turn_rate": ac.property_node("velocities/psidot-rad_sec"),
             "altitude": ac.property_node("position/h-agl-ft"),
             "sideslip": ac.property_node("aero/beta-rad")}
    scale = {"airspeed": 0.3048, "turn_rate": 1.0, "altitude": 0.3048, "sideslip": 1.0}
    act = {name: (ac.property_node(prop), lo, hi) for name, (prop, lo, hi) in ACTUATORS.items()}
    tr: dict[str, list[float]] = {k: [] for k in ("t_s", *nodes)}
    sat_steps = {name: 0 for name in act}
    dt = 1.0 / rate_hz
    lost = None
    for k in range(1, int(round(after_s * rate_hz)) + 1):
        ac.step(1)
        tr["t_s"].append(k * dt)
        for name, node in nodes.items():
            tr[name].append(node.get_double_value() * scale[name])
        for name, (node, lo, hi) in act.items():
            u = node.get_double_value()
            if u > hi or u < lo:
                sat_steps[name] += 1
        if k % HEALTH_CHECK_EVERY == 0:
            lost = ac.health()
            if lost is not None:
                break
    if lost is None:   # the steps since the last check, as formation.stepresponse does
        lost = ac.health()
    return {"channel": channel, "step": step, "command": {
        "airspeed_mps": cmd.airspeed_mps, "turn_rate_rps": cmd.turn_rate_rps,
        "altitude_m": cmd.altitude_m}, "cruise_mps": cruise, "window_s": after_s,
        "trace": tr, "saturated_s": {n: c * dt for n, c in sat_steps.items()}, "lost": lost}


def inner_metrics(flight: dict, air: AirCase = AirCase()) -> ChannelMetrics:
    """The table's figures and the spec checks of one inner-loop flight (definitions as in
    :mod:`formation.stepresponse`, so a calm-air row agrees with ``formation steps``)."""
    from formation.stepresponse import StepSpec, _settling_time, _tail_mean

    spec = StepSpec()
    ch = flight["channel"]
    step = flight["step"]
    tr = flight["trace"]
    t = tr["t_s"]
    cmd = flight["command"]
    name = {"airspeed": f"airspeed +{step:g} m/s", "turn_rate": f"turn rate 0 -> {step:g} rad/s",
            "altitude": f"altitude +{step:g} m"}[ch]
    unit = {"airspeed": "m/s", "turn_rate": "rad/s", "altitude": "m"}[ch]
    if flight["lost"] is not None or len(t) < 2 or any(math.isnan(v) for v in tr[ch]):
        return ChannelMetrics(name, ch, unit, step, None, None, math.nan, None, math.nan, "%",
                              math.nan, flight["window_s"], (), flight["window_s"],
                              failures=(f"aircraft lost ({flight['lost'] or 'nan'})",),
                              lost=flight["lost"] or "nan")
    target = {"airspeed": cmd["airspeed_mps"], "turn_rate": cmd["turn_rate_rps"],
              "altitude": cmd["altitude_m"]}[ch]
    y = tr[ch]
    band = {"airspeed": spec.airspeed_band_frac * abs(step), "turn_rate": 0.05 * step,
            "altitude": spec.altitude_band_m}[ch]
    start = target - step
    rise = next((tt for tt, v in zip(t, y) if (v - start) >= 0.9 * step), None)
    settle = _settling_time(t, y, target, band)
    over_units = max(0.0, max(y) - target)
    final = _tail_mean(t, y, 2.0)
    sse_pct = abs(final - target) / step * 100.0
    dt = t[1] - t[0]
    iae = sum(abs(v - target) for v in y) * dt
    beta_deg = math.degrees(max(abs(b) for b in tr["sideslip"]))
    v_dev = max(abs(v - flight["cruise_mps"]) for v in tr["airspeed"])
    h_dev = max(abs(h - cmd["altitude_m"]) for h in tr["altitude"])
    sat = {k: v for k, v in flight["saturated_s"].items() if v > 0}
    checks: list[tuple[bool, str]] = []
    if ch == "airspeed":
        over_pct = over_units / step * 100.0
        checks = [(settle is not None and settle <= spec.airspeed_settle_max_s,
                   f"settling {_fmt(settle)} s > {spec.airspeed_settle_max_s:g} s"),
                  (over_pct <= spec.airspeed_overshoot_max_pct,
                   f"overshoot {over_pct:.1f} % > {spec.airspeed_overshoot_max_pct:g} %")]
    elif ch == "turn_rate":
        checks = [(rise is not None and rise <= spec.turn_rise90_max_s,
                   f"90 % after {_fmt(rise)} s > {spec.turn_rise90_max_s:g} s"),
                  (sse_pct <= spec.turn_sse_max_pct,
                   f"steady-state error {sse_pct:.1f} % > {spec.turn_sse_max_pct:g} %"),
                  (beta_deg <= spec.turn_sideslip_max_deg,
                   f"sideslip {beta_deg:.2f} deg > {spec.turn_sideslip_max_deg:g} deg")]
    else:
        checks = [(settle is not None and settle <= spec.altitude_settle_max_s,
                   f"settling {_fmt(settle)} s > {spec.altitude_settle_max_s:g} s"),
                  (over_units <= spec.altitude_overshoot_max_m,
                   f"overshoot {over_units:.2f} m > {spec.altitude_overshoot_max_m:g} m"),
                  (v_dev <= spec.altitude_airspeed_dev_max_mps,
                   f"airspeed deviation {v_dev:.2f} m/s > {spec.altitude_airspeed_dev_max_mps:g}")]
    return ChannelMetrics(
        manoeuvre=name + ("" if air.seed is None else f" ({air.label})"), channel=ch, unit=unit,
        step=step, rise_time_s=rise, overshoot_pct=over_units / step * 100.0,
        overshoot=over_units, settling_time_s=settle, steady_state_error=sse_pct,
        steady_state_unit="%", iae=iae, saturation_time_s=max(sat.values(), default=0.0),
        saturated=tuple(sorted(sat)), window_s=flight["window_s"],
        extra={"max_sideslip_deg": beta_deg, "max_airspeed_deviation_mps": v_dev,
               "max_altitude_deviation_m": h_dev, "final_value": final},
        failures=tuple(msg for ok, msg in checks if not ok) if air.seed is None else None)


def channel_cost(calm: ChannelMetrics, others: list[ChannelMetrics]) -> float:
    """The stated cost J of one manoeuvre (module docstring)."""
    from formation.stepresponse import StepSpec

    spec = StepSpec()
    cases = [calm, *others]
    if any(m.lost for m in cases):
        return LOST_COST
    w = calm.window_s
    ch = calm.channel
    settle = calm.settling_time_s if calm.settling_time_s is not None else w
    rise = calm.rise_time_s if calm.rise_time_s is not None else w
    if ch == "airspeed":
        ratios = [settle / spec.airspeed_settle_max_s,
                  calm.overshoot_pct / spec.airspeed_overshoot_max_pct]
        t_limit = spec.airspeed_settle_max_s
    elif ch == "turn_rate":
        ratios = [rise / spec.turn_rise90_max_s,
                  calm.steady_state_error / spec.turn_sse_max_pct,
                  calm.extra["max_sideslip_deg"] / spec.turn_sideslip_max_deg]
        t_limit = spec.turn_rise90_max_s
    else:
        ratios = [settle / spec.altitude_settle_max_s,
                  calm.overshoot / spec.altitude_overshoot_max_m,
                  calm.extra["max_airspeed_deviation_mps"] / spec.altitude_airspeed_dev_max_mps]
        t_limit = spec.altitude_settle_max_s
    excess = sum(max(0.0, r / SPEC_MARGIN - 1.0) for r in ratios)
    tracking = sum(m.iae for m in cases) / len(cases) / (abs(calm.step) * t_limit)
    saturation = sum(m.saturation_time_s for m in cases) / len(cases) / w
    cost = 10.0 * excess + tracking + 0.5 * calm.overshoot_pct / 100.0 + 0.05 * saturation
    return cost if math.isfinite(cost) else LOST_COST


# ----------------------------------------------------------------------------- outer loop

def outer_scenario(airframe, manoeuvre: str, *, pid: dict | None = None,
                   air: AirCase = AirCase()) -> dict:
    """A small scenario document flying ``manoeuvre`` with this airframe's file gains, or
    with ``pid`` ({"speed": {"kp": ..}, "turn": {..}}) replacing fields of its outer loop."""
    from formation.stepresponse import manoeuvre_altitude_m

    lim = airframe.gains.limits
    v = lim.cruise_airspeed_mps
    # inside the airframe's limits: below its floor the PIDs' altitude command is clipped up
    # to it and the join or turn becomes a climb, which the errors then measure
    h = manoeuvre_altitude_m(lim)
    controller: dict = {"type": "pid", **(pid or {})}
    base = {
        "name": f"tune-{manoeuvre}-{airframe.name}", "duration_s": 40.0,
        "seed": 1 if air.seed is None else 1000 + air.seed,
        "environment": {"wind_ned_mps": list(air.wind_ned_mps()),
                        "turbulence": {"severity": 0 if air.seed is None
                                       else WIND_TURBULENCE_SEVERITY}},
        "rates": {"integration_hz": 500, "outer_loop_hz": 100, "radio_hz": 10, "log_hz": 50,
                  "scene_hz": 10},
        "origin": {"latitude_deg": 47.0, "longitude_deg": 8.0, "altitude_msl_m": 400.0},
        "sensors": {"gps": {"sigma_m": 0.0}},
        "radio": {"loss_probability": 0.0, "latency_s": 0.0},
    }
    if manoeuvre == "join":
        # one aircraft, 30 m behind and 20 m left of its point, same heading and speed
        base["reference"] = {"speed_mps": v, "altitude_m": h}
        base["formation"] = {"margins": {"eps_d_m": 10.0, "eps_p_m": 10.0, "eps_r_m": 25.0,
                                         "eps_c_m": 100.0},
                             "offsets": [{"agent": 1, "main_m": [0.0, 0.0, 0.0]}]}
        base["agents"] = [{"id": 1, "airframe": airframe.name, "controller": controller,
                           "initial": {"north_m": -30.0, "east_m": -20.0, "altitude_m": h,
                                       "heading_deg": 0.0, "airspeed_mps": v}}]
        return base
    if manoeuvre == "turn":
        # the shipped formation (scenarios/sine_pid.yaml), on its points; the reference turns
        # at 40 % of the airframe's turn-rate limit (at most 0.1 rad/s) from 10 s on
        omega = min(0.1, 0.4 * lim.turn_rate_max_rps)
        offsets = {1: (-15.0, -15.0), 2: (15.0, 0.0), 3: (-15.0, 15.0)}
        base["reference"] = {"speed_mps": v, "altitude_m": h,
                             "turn_rate_rps": {"type": "steps", "initial": 0.0,
                                               "steps": [[10.0, omega]]}}
        base["formation"] = {"margins": {"eps_d_m": 10.0, "eps_p_m": 10.0, "eps_r_m": 25.0,
                                         "eps_c_m": 100.0},
                             "offsets": [{"agent": a, "main_m": [f, r, 0.0]}
                                         for a, (f, r) in offsets.items()]}
        base["agents"] = [{"id": a, "airframe": airframe.name, "controller": controller,
                           "initial": {"north_m": f, "east_m": r, "altitude_m": h,
                                       "heading_deg": 0.0, "airspeed_mps": v}}
                          for a, (f, r) in offsets.items()]
        return base
    raise ValueError(manoeuvre)


class _ErrorRecorder:
    """Tick observer: along-track and cross-track error of each agent to its formation point
    (reference-heading frame; + along = the point is ahead, + cross = it is to the right),
    and whether the outer loop's command sits at a limit."""

    def __init__(self, limits) -> None:
        self.limits = limits
        self.t_s: list[float] = []
        self.along: dict[int, list[float]] = {}
        self.cross: dict[int, list[float]] = {}
        self.sat_speed: dict[int, int] = {}
        self.sat_turn: dict[int, int] = {}
        self.dt_s = 0.0

    def on_tick(self, snap) -> None:
        if len(self.t_s) == 1:
            self.dt_s = snap.time_s - self.t_s[0]
        self.t_s.append(snap.time_s)
        c, s = math.cos(snap.reference.heading_rad), math.sin(snap.reference.heading_rad)
        lim = self.limits
        for aid, st in snap.states.items():
            tn, te, _ = snap.targets[aid].main_ned_m
            dn, de = tn - st.position_ned_m[0], te - st.position_ned_m[1]
            self.along.setdefault(aid, []).append(dn * c + de * s)
            self.cross.setdefault(aid, []).append(-dn * s + de * c)
            cmd = snap.outputs[aid].commands
            at_v = (cmd.airspeed_mps <= lim.airspeed_min_mps + 1e-6 or
                    cmd.airspeed_mps >= lim.airspeed_max_mps - 1e-6)
            at_w = abs(cmd.turn_rate_rps) >= lim.turn_rate_max_rps - 1e-9
            self.sat_speed[aid] = self.sat_speed.get(aid, 0) + at_v
            self.sat_turn[aid] = self.sat_turn.get(aid, 0) + at_w

    def on_event(self, *args) -> None:
        pass

    def close(self) -> None:
        pass


def fly_outer(manoeuvre: str, airframe_name: str, *, pid: dict | None = None,
              air: AirCase = AirCase()) -> dict:
    """Fly an outer-loop manoeuvre with the real orchestrator; plain-data result."""
    from formation.airframe import load_airframe
    from formation.fdm import process_trim_cache
    from formation.orchestrator import Simulation
    from formation.scenario import LoadedScenario, Scenario
    from formation.yamlsrc import SourcedDocument

    airframe = load_airframe(airframe_name)
    data = outer_scenario(airframe, manoeuvre, pid=pid, air=air)
    doc = SourcedDocument(data=data, lines={}, source=f"<tune {manoeuvre}>")
    loaded = LoadedScenario(Scenario.model_validate(data), doc, Path.cwd() / "tune.yaml")
    rec = _ErrorRecorder(airframe.gains.limits)
    result = Simulation(loaded, log_path=None, observers=[rec],
                        trim_cache=process_trim_cache()).run()
    return {"manoeuvre": manoeuvre, "status": result.status.value,
            "min_separation_m": result.summary.get("min_separation_m"),
            "turn_start_s": 10.0 if manoeuvre == "turn" else 0.0,
            "t_s": rec.t_s, "along": rec.along, "cross": rec.cross, "dt_s": rec.dt_s,
            "sat_speed_s": {a: n * rec.dt_s for a, n in rec.sat_speed.items()},
            "sat_turn_s": {a: n * rec.dt_s for a, n in rec.sat_turn.items()}}


def outer_metrics(flight: dict) -> list[ChannelMetrics]:
    """Rows of one outer-loop flight: along-track and cross-track, worst agent (largest IAE)."""
    rows = []
    t_all = flight["t_s"]
    t0 = flight["turn_start_s"]
    lost = None if flight["status"] == "completed" else flight["status"]
    for ch, series, sat in (("along_track", flight["along"], flight["sat_speed_s"]),
                            ("cross_track", flight["cross"], flight["sat_turn_s"])):
        candidates = []
        for aid, e_all in series.items():
            pairs = [(t - t0, e) for t, e in zip(t_all, e_all) if t >= t0]
            if len(pairs) < 2:
                continue
            t = [p[0] for p in pairs]
            e = [p[1] for p in pairs]
            dt = t[1] - t[0]
            e0 = e[0]
            iae = sum(abs(v) for v in e) * dt
            tail = [abs(v) for tt, v in zip(t, e) if tt >= 0.75 * t[-1]]
            settle = None
            for i in range(len(e) - 1, -1, -1):
                if abs(e[i]) > OUTER_BAND_M:
                    settle = t[i] if i + 1 < len(e) else None
                    break
            else:
                settle = 0.0
            if flight["manoeuvre"] == "join":
                rise = next((tt for tt, v in zip(t, e) if abs(v) <= 0.1 * abs(e0)), None)
                past = max(0.0, max(-math.copysign(1.0, e0) * v for v in e))
                over_pct = past / abs(e0) * 100.0 if e0 else 0.0
                step, over = -e0, past
            else:
                rise, over_pct, step = None, None, None
                over = max(abs(v) for v in e)          # peak error: the disturbance's effect
            candidates.append((iae, ChannelMetrics(
                manoeuvre=flight["manoeuvre"], channel=ch, unit="m", step=step, rise_time_s=rise,
                overshoot_pct=over_pct, overshoot=over, settling_time_s=settle,
                steady_state_error=sum(tail) / len(tail), steady_state_unit="m", iae=iae,
                saturation_time_s=sat.get(aid, 0.0),
                saturated=(("airspeed limit",) if ch == "along_track" else ("turn-rate limit",))
                if sat.get(aid, 0.0) > 0 else (),
                window_s=t[-1], extra={"agent": aid, "initial_error_m": e0,
                                       "agents": len(series),
                                       "min_separation_m": flight["min_separation_m"]},
                lost=lost)))
        if candidates:
            rows.append(max(candidates, key=lambda c: c[0])[1])
    return rows


# ----------------------------------------------------------------------------- jobs (workers)

def _load(job: dict):
    from formation.airframe import load_airframe

    return load_airframe(job["airframe"], gain_overrides=job.get("overrides") or None,
                         root=Path(job["root"]) if job.get("root") else None)


def measure_job(job: dict) -> dict:
    """Worker: one manoeuvre of the table. Returns metrics rows and a decimated trace."""
    if job["kind"] == "inner":
        flight = fly_inner(_load(job), job["channel"], rate_hz=job["rate_hz"])
        m = inner_metrics(flight)
        tr = flight["trace"]
        k = max(1, len(tr["t_s"]) // PLOT_POINTS)
        return {"rows": [dataclasses.asdict(m)],
                "plot": {"t_s": tr["t_s"][::k], "y": tr[job["channel"]][::k],
                         "target": _target(flight), "unit": m.unit}}
    flight = fly_outer(job["manoeuvre"], job["airframe"], pid=job.get("pid"))
    rows = outer_metrics(flight)
    k = max(1, len(flight["t_s"]) // PLOT_POINTS)
    plot = {"t_s": flight["t_s"][::k],
            "along": {str(a): v[::k] for a, v in flight["along"].items()},
            "cross": {str(a): v[::k] for a, v in flight["cross"].items()}}
    return {"rows": [dataclasses.asdict(m) for m in rows], "plot": plot,
            "status": flight["status"]}


def _target(flight: dict) -> float:
    c = flight["command"]
    return {"airspeed": c["airspeed_mps"], "turn_rate": c["turn_rate_rps"],
            "altitude": c["altitude_m"]}[flight["channel"]]


def cost_job(job: dict) -> dict:
    """Worker: the cost J of one candidate for one group's search: the sum of J over the
    group's steps, each in calm air and every wind seed."""
    airframe = _load(job)       # also checks the overridden values make a valid gains file
    if job["group"] == "outer":
        return _outer_cost(job)
    total = 0.0
    failures: list[str] = []
    for manoeuvre in SEARCH_GROUPS[job["group"]]:
        calm = inner_metrics(fly_inner(airframe, manoeuvre, rate_hz=job["rate_hz"]))
        others = []
        if not calm.lost:
            for seed in job["wind_seeds"]:
                air = AirCase(seed)
                others.append(inner_metrics(fly_inner(airframe, manoeuvre,
                                                      rate_hz=job["rate_hz"], air=air), air))
        total += channel_cost(calm, others)
        failures.extend(calm.failures or ())
    return {"cost": min(total, LOST_COST), "failures": failures}


def pid_overrides(values: dict[str, float]) -> dict:
    """{"outer_loop.speed.kp": v} -> {"speed": {"kp": v}} (a scenario controller's fields)."""
    pid: dict[str, dict[str, float]] = {}
    for key, v in values.items():
        _, channel, name = key.split(".")
        pid.setdefault(channel, {})[name] = v
    return pid


def outer_cost(rows: list[ChannelMetrics]) -> float:
    """J of one outer-loop flight (module docstring)."""
    if not rows or any(r.lost for r in rows):
        return LOST_COST
    j = 0.0
    for r in rows:
        j += r.iae / (OUTER_DISTANCE_M * r.window_s) + r.steady_state_error / OUTER_STEADY_ERROR_M
        j += 0.05 * r.saturation_time_s / r.window_s
    return j if math.isfinite(j) else LOST_COST


def _outer_cost(job: dict) -> dict:
    pid = pid_overrides({k: v for k, v in job["overrides"].items() if k.startswith("outer_loop.")})
    total = 0.0
    for manoeuvre in ("join", "turn"):
        for air in [AirCase()] + [AirCase(seed) for seed in job["wind_seeds"]]:
            total += outer_cost(outer_metrics(fly_outer(manoeuvre, job["airframe"], pid=pid,
                                                        air=air)))
    return {"cost": min(total, LOST_COST), "failures": []}


# ----------------------------------------------------------------------------- search

@dataclass
class GroupResult:
    group: str
    gains: tuple[str, ...]
    start: dict[str, float]
    final: dict[str, float]
    start_cost: float
    final_cost: float
    evaluations: int
    failures_after: list[str]


def _round_gain(v: float) -> float:
    return float(f"{v:.3g}")


def search_group(runner: Runner, base_job: dict, group: str, gains: tuple[str, ...],
                 current: dict[str, float], budget: int, seed: int,
                 progress: StderrProgress | None) -> GroupResult:
    """Differential evolution over log10(gains) of one group, candidates in parallel."""
    import numpy as np
    from scipy.optimize import differential_evolution

    lo = np.array([math.log10(_bounds(g)[0]) for g in gains])
    hi = np.array([math.log10(_bounds(g)[1]) for g in gains])
    x0 = np.clip([math.log10(max(current[g], _bounds(g)[0])) for g in gains], lo, hi)
    dim = len(gains)
    # Population: a third of the budget (so at least three generations), at least the 5 DE
    # needs, at most 10 per gain; a Latin hypercube with the current gains as member 0.
    members = max(5, min(10 * dim, budget // 3))
    maxiter = max(0, budget // members - 1)
    from scipy.stats import qmc

    init = qmc.scale(qmc.LatinHypercube(d=dim, seed=seed).random(members), lo, hi)
    init[0] = x0
    seen: list[tuple[float, dict[str, float], list[str]]] = []   # cost, values, failures
    counter = {"n": 0, "total": members * (maxiter + 1)}

    def job_for(x) -> dict:
        values = {g: _round_gain(10.0 ** float(v)) for g, v in zip(gains, x)}
        return {**base_job, "kind": "cost", "group": group,
                "overrides": {**base_job["overrides"], **values}}

    def mapper(_func, xs):
        xs = list(xs)
        jobs = [job_for(x) for x in xs]
        results = runner.map(cost_job, jobs)
        costs = []
        for job, res in zip(jobs, results):
            failed = isinstance(res, JobFailure)
            cost = LOST_COST if failed else float(res["cost"])
            costs.append(cost)
            seen.append((cost, {g: job["overrides"][g] for g in gains},
                         [res.message] if failed else res["failures"]))
        counter["n"] += len(xs)
        if progress is not None:
            progress(min(counter["n"], counter["total"]), counter["total"])
        return costs

    start_values = {g: current[g] for g in gains}
    differential_evolution(_never_called, list(zip(lo, hi)), init=init,
                           maxiter=maxiter, workers=mapper, updating="deferred", polish=False,
                           seed=seed, tol=0.0, atol=0.0,
                           mutation=(0.5, 1.0), recombination=0.7)
    # The start is member 0 of the first population, but clipped to the bounds and rounded:
    # unless that left it as it was, evaluate it exactly. It is kept unless a candidate beat it.
    start = next((e for e in seen if e[1] == start_values), None)
    extra = 0
    if start is None:
        res = runner.map(cost_job, [{**base_job, "kind": "cost", "group": group,
                                     "overrides": {**base_job["overrides"], **start_values}}])[0]
        failed = isinstance(res, JobFailure)
        start = (LOST_COST if failed else res["cost"], start_values,
                 [res.message] if failed else res["failures"])
        extra = 1
    best = min(seen, key=lambda e: e[0]) if seen else start
    if best[0] >= start[0]:
        best = start
    return GroupResult(group, gains, start_values, best[1], start[0], best[0],
                       len(seen) + extra, best[2])


def _never_called(x):  # differential_evolution wants a function; the mapper flies instead
    raise AssertionError("objective evaluated outside the backend mapper")


def choose_gains(airframe, text: str | None, loop: str = "inner") -> dict[str, tuple[str, ...]]:
    """The gains to search, grouped; ``loop`` "outer" searches the formation PIDs."""
    if loop == "outer":
        # None: not given; "" (an unset shell variable) names no gain, not the defaults
        names = [p.strip() for p in (",".join(OUTER_GAINS) if text is None else text).split(",")
                 if p.strip()]
        for name in names:
            if name not in OUTER_SEARCHABLE:
                raise ConfigError(f"--gains with --loop outer: {name!r} is not one of "
                                  f"{', '.join(sorted(OUTER_SEARCHABLE))}")
        if not names:
            raise ConfigError("--gains names no gain")
        return {"outer": tuple(dict.fromkeys(names))}
    if text is None:
        return dict(DEFAULT_GAINS)
    declared = set(airframe.gains.inner_loop)
    chosen: dict[str, list[str]] = {group: [] for group in SEARCH_GROUPS}
    for name in (p.strip() for p in text.split(",") if p.strip()):
        if name not in declared:
            raise ConfigError(f"--gains: {name!r} is not an inner-loop gain of "
                              f"{airframe.name!r} (known: {', '.join(sorted(declared))}; "
                              "outer-loop gains need --loop outer)")
        if name not in SEARCH_BOUNDS:
            raise ConfigError(f"--gains: {name!r} is a limit, not a gain; it is not searched "
                              f"(searchable: {', '.join(sorted(SEARCH_BOUNDS))})")
        if name not in chosen[GAIN_GROUP[name]]:
            chosen[GAIN_GROUP[name]].append(name)
    result = {ch: tuple(v) for ch, v in chosen.items() if v}
    if not result:
        raise ConfigError("--gains names no gain")
    return result


def file_values(airframe) -> dict[str, float]:
    """Every searchable value of the airframe's gains file: inner by name, outer dotted."""
    values = dict(airframe.gains.inner_loop)
    for ch in ("speed", "turn"):
        pid = getattr(airframe.gains, ch)
        for k in ("kp", "ki", "kd"):
            values[f"outer_loop.{ch}.{k}"] = getattr(pid, k)
    return values


def _bounds(gain: str) -> tuple[float, float]:
    return SEARCH_BOUNDS[gain] if gain in SEARCH_BOUNDS else OUTER_BOUNDS[gain]


# ----------------------------------------------------------------------------- gains file

def _yaml_number(v: float) -> str:
    text = repr(_round_gain(v))
    # PyYAML reads 1e-05 as a string: YAML 1.1 floats need a dot in the mantissa
    if "e" in text and "." not in text.split("e")[0]:
        m, e = text.split("e")
        text = f"{m}.0e{e}"
    return text


def edit_gains_text(text: str, new_values: dict[str, float], source: str | None = None) -> str:
    """Replace values in the gains file's text, keeping layout and comments: inner_loop
    keys (block style, one per line) and ``outer_loop.<channel>.<field>``, either on the
    flow-style ``  speed: {kp: ..., kd: ...}`` lines of the shipped files or one per line
    under a block-style ``  speed:``."""
    import yaml

    lines = text.splitlines(keepends=True)
    section = None
    channel, channel_indent = None, 0      # a block-style outer_loop channel being read
    inner = {k: v for k, v in new_values.items() if "." not in k}
    outer = {k: v for k, v in new_values.items() if k.startswith("outer_loop.")}
    pattern = re.compile(r"^(\s+)([A-Za-z0-9_]+)(\s*:\s*)([^\s#]+)(.*)$", re.S)

    def plain(token: str, i: int, key: str) -> None:
        # "kp: &k 1.46" matched the anchor as the value: the edit wrote "1.46 1.46", a string
        if token[0] in "&*!":
            raise ConfigError(f"gains file: cannot edit {key}: its value carries a YAML anchor, "
                              "alias or tag; write the number itself", source=source,
                              line=i + 1, field=key)

    for i, line in enumerate(lines):
        top = re.match(r"^([A-Za-z_]+)\s*:", line)
        if top:
            section = top.group(1)
            channel = None
            continue
        if section == "inner_loop":
            m = pattern.match(line)
            if m and m.group(2) in inner:
                plain(m.group(4), i, f"inner_loop.{m.group(2)}")
                lines[i] = (m.group(1) + m.group(2) + m.group(3) +
                            _yaml_number(inner.pop(m.group(2))) + m.group(5))
        elif section == "outer_loop":
            header = re.match(r"^(\s+)(speed|turn)\s*:\s*(#.*)?$", line)
            if header:
                channel, channel_indent = header.group(2), len(header.group(1))
                continue
            m = pattern.match(line)
            if channel is not None and m:
                if len(m.group(1)) <= channel_indent:
                    channel = None
                else:
                    key = f"outer_loop.{channel}.{m.group(2)}"
                    if key in outer:
                        plain(m.group(4), i, key)
                        lines[i] = (m.group(1) + m.group(2) + m.group(3) +
                                    _yaml_number(outer.pop(key)) + m.group(5))
                    continue
            m = re.match(r"^(\s+)(speed|turn)(\s*:\s*\{)(.*)$", line, re.S)
            if not m:
                continue
            body = m.group(4)
            for key in [k for k in outer if k.split(".")[1] == m.group(2)]:
                field_name = key.split(".")[2]
                value = re.search(rf"\b{field_name}\s*:\s*([^,}}\s]+)", body)
                if value:
                    plain(value.group(1), i, key)
                body, n = re.subn(rf"(\b{field_name}\s*:\s*)([^,}}\s]+)",
                                  lambda mm, v=outer[key]: mm.group(1) + _yaml_number(v), body,
                                  count=1)
                if n:
                    outer.pop(key)
            lines[i] = m.group(1) + m.group(2) + m.group(3) + body
    remaining = sorted([*inner, *outer])
    if remaining:
        raise ConfigError(f"gains file: cannot find the lines of {', '.join(remaining)} "
                          "to edit (inner_loop one key per line, outer_loop channels as "
                          "{kp: ...} or one key per line)", source=source)
    out = "".join(lines)
    check = yaml.safe_load(out)
    for k, v in new_values.items():
        node = check["inner_loop"] if "." not in k else check
        for part in ([k] if "." not in k else k.split(".")):
            node = node[part]
        if not math.isclose(float(node), _round_gain(v), rel_tol=1e-12):
            raise ConfigError(f"gains file: editing {k} did not give {v}", source=source)
    return out


def write_gains(airframe, new_values: dict[str, float], *,
                expected_text: str | None = None) -> tuple[Path, Path, str]:
    """Write the new inner-loop values; keep the old file as gains.yaml.bak-<UTC time>.
    ``expected_text``: the file as the search read it; if it changed since, nothing is
    written (the search flew the old values: merged into the edit, the file would hold a
    combination never flown, or undo a value edited by hand)."""
    from formation.airframe import GAINS_FILENAME, load_airframe

    # through a symbolic link to the file it names: replacing the link itself would leave
    # the linked file (a lab's shared copy, say) unchanged and the airframe on a private copy
    path = (airframe.directory / GAINS_FILENAME).resolve()
    old = path.read_text()
    if expected_text is not None and old != expected_text:
        found = ", ".join(f"{k} {_yaml_number(v)}" for k, v in sorted(new_values.items()))
        raise ConfigError(f"--write: the file changed while tune ran, not written (the search "
                          f"flew it as it was; run again). The search found: {found}",
                          source=str(path), field="write")
    new = edit_gains_text(old, new_values, str(path))
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    backup = path.with_name(f"{GAINS_FILENAME}.bak-{stamp}")
    n = 1
    while backup.exists():   # two writes in one second must not overwrite a backup
        backup = path.with_name(f"{GAINS_FILENAME}.bak-{stamp}-{n}")
        n += 1
    # a name of its own: a fixed one was shared with another tune --write on the same file,
    # which truncated or removed this one's temporary under it
    fd, tmp_name = tempfile.mkstemp(prefix=path.name + ".", suffix=".partial", dir=path.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(new)
            f.flush()
            os.fsync(f.fileno())     # a crash after the rename must not leave an empty file
        shutil.copymode(path, tmp)
        # checked before it replaces anything: a file that does not load was put in place,
        # and the error reported, leaving the airframe unusable until the backup was restored
        try:
            load_airframe(airframe.name, root=airframe.root, gains_file=tmp)
        except AirframeError as exc:
            raise AirframeError(f"--write: the edited file would not load, left unchanged "
                                f"({exc.message})", source=str(path), line=exc.line,
                                field=exc.field) from None
        backup.write_text(old)
        shutil.copymode(path, backup)
        os.replace(tmp, path)
    finally:   # an error or Ctrl-C above leaves the old file and no temporary
        tmp.unlink(missing_ok=True)
    diff = "".join(difflib.unified_diff(old.splitlines(keepends=True),
                                        new.splitlines(keepends=True),
                                        fromfile=str(backup), tofile=str(path)))
    return path, backup, diff


# ----------------------------------------------------------------------------- table

def _fmt(v: float | None, fmt: str = "{:.2f}") -> str:
    return "never" if v is None else ("n/a" if isinstance(v, float) and math.isnan(v)
                                      else fmt.format(v))


def format_table(title: str, rows: list[dict]) -> str:
    head = (f"{'manoeuvre':26s} {'channel':12s} {'rise s':>7s} {'overshoot':>15s} "
            f"{'settle s':>8s} {'ss error':>9s} {'IAE':>14s} {'saturated s':>22s}  spec")
    out = [title, head]
    for r in rows:
        if r["lost"]:
            out.append(f"{r['manoeuvre']:26s} {r['channel']:12s} aircraft lost ({r['lost']})")
            continue
        unit = r["unit"]
        if r["overshoot_pct"] is None:
            over = f"peak {r['overshoot']:.2f} {unit}"
        elif unit == "m" and r["channel"] == "altitude":
            over = f"{r['overshoot']:.2f} m"
        elif r["channel"] in ("along_track", "cross_track"):
            over = f"{r['overshoot']:.2f} m"
        else:
            over = f"{r['overshoot_pct']:.1f} %"
        sse = f"{r['steady_state_error']:.2f} {r['steady_state_unit']}"
        iae = f"{r['iae']:.3g} {unit}.s"
        sat = f"{r['saturation_time_s']:.2f}" + (f" {'+'.join(r['saturated'])}"
                                                 if r["saturated"] else "")
        if r["failures"] is None:
            spec = "-"
        else:
            spec = "PASS" if not r["failures"] else "FAIL: " + "; ".join(r["failures"])
        # a disturbance (the reference turn) has no step to rise to: "never" read as a failure
        rise = "-" if r["step"] is None else _fmt(r["rise_time_s"])
        out.append(f"{r['manoeuvre']:26s} {r['channel']:12s} {rise:>7s} "
                   f"{over:>15s} {_fmt(r['settling_time_s']):>8s} {sse:>9s} {iae:>14s} "
                   f"{sat:>22s}  {spec}")
    return "\n".join(out)


def measure_all(runner: Runner, airframe, overrides: dict, rate_hz: float, *,
                outer: bool, outer_pid: dict | None = None) -> tuple[list[dict], dict]:
    jobs = [{"kind": "inner", "channel": ch, "airframe": airframe.name,
             "root": str(airframe.root), "overrides": overrides, "rate_hz": rate_hz}
            for ch in TABLE_ORDER]
    if outer:
        jobs += [{"kind": "outer", "manoeuvre": m, "airframe": airframe.name,
                  "pid": outer_pid or None} for m in ("join", "turn")]
    results = runner.map(measure_job, jobs)
    rows, plots = [], {}
    for job, res in zip(jobs, results):
        name = job.get("channel") or job["manoeuvre"]
        if isinstance(res, JobFailure):
            rows.append({"manoeuvre": name, "channel": name, "lost": res.message})
            continue
        rows.extend(res["rows"])
        plots[name] = res["plot"]
    return rows, plots


def write_png(path: Path, airframe_name: str, before: dict, after: dict | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [c for c in TABLE_ORDER if c in before] + [m for m in ("join", "turn")
                                                         if m in before]
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.6 * len(panels)), squeeze=False)
    labels = {"airspeed": "airspeed [m/s]", "turn_rate": "turn rate [rad/s]",
              "altitude": "altitude [m]", "join": "join: error to point [m]",
              "turn": "reference turn: error to point [m]"}
    for ax, name in zip(axes[:, 0], panels):
        for data, style, tag in ((before, "--", "before"), (after, "-", "after")):
            if not data or name not in data:
                continue
            p = data[name]
            if name in TABLE_ORDER:
                ax.plot(p["t_s"], p["y"], style, color="C0" if tag == "before" else "C1",
                        label=tag)
                if tag == "before":
                    ax.axhline(p["target"], color="k", lw=0.6, label="command")
            else:
                # one colour per agent and channel, the same before and after
                for i, aid in enumerate(sorted(p["along"], key=int)):
                    ax.plot(p["t_s"], p["along"][aid], style, lw=1, color=f"C{2 * i}",
                            label=f"{tag} along-track, agent {aid}")
                    ax.plot(p["t_s"], p["cross"][aid], style, lw=1, color=f"C{2 * i + 1}",
                            label=f"{tag} cross-track, agent {aid}")
        ax.set_ylabel(labels[name])
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6, loc="best")
    axes[-1, 0].set_xlabel("time since the step [s] (outer loop: since the start)")
    fig.suptitle(f"formation tune {airframe_name}: step responses"
                 + (" before (dashed) and after (solid)" if after else ""))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- command

def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("airframe", help="airframe name (a folder under the aircraft root, "
                                         "$FORMATION_AIRCRAFT_PATH if set)")
    parser.add_argument("--auto", action="store_true",
                        help="search gains (differential evolution, candidates in parallel)")
    parser.add_argument("--write", action="store_true",
                        help="with --auto: write the gains file (old one kept as .bak-<time>)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of tables")
    parser.add_argument("--budget", type=int, default=60, metavar="N",
                        help="candidate evaluations in all (default 60), split over groups "
                             "(longitudinal, lateral) by their number of gains, each share "
                             "rounded down to whole generations of its population (so a few "
                             "fewer may fly: the report says how many each group used); at "
                             "least 5 per group (differential evolution's smallest "
                             "population), plus the start when clipping to the search range "
                             "or rounding moved it")
    parser.add_argument("--loop", choices=("inner", "outer"), default="inner",
                        help="with --auto: search the inner-loop autopilot gains (default) or "
                             "the outer-loop formation PIDs on the join and turn manoeuvres")
    parser.add_argument("--gains", metavar="G1,G2,...",
                        help="gains to search (default: speed_kp, speed_ki, alt_kp, "
                             "climb_kp, climb_ki, roll_kp, turn_ki; with --loop outer: "
                             "outer_loop.speed.kp, .speed.kd, .turn.kp, .turn.kd)")
    parser.add_argument("--wind-seeds", type=int, default=1, metavar="N",
                        help="wind/turbulence cases in the cost besides calm air (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                        help="JSBSim rate of the inner-loop steps (default 200, as "
                             "`formation steps`)")
    parser.add_argument("--no-outer", action="store_true",
                        help="skip the outer-loop manoeuvres (join, turn)")
    parser.add_argument("--png", type=Path, metavar="PATH",
                        help="figure of the responses (default logs/tune-<airframe>.png)")
    parser.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    add_arguments(parser)


def check_png(png: Path, airframe=None) -> None:
    """Refuse, before any flight, a --png that cannot be written: found only after minutes of
    flying, and after --write has changed the gains file, it would lose the run's figure.
    Nor a device, a pipe or a file of the airframe tuned (``--png .../gains.yaml``)."""
    from formation.outputs import airframe_inputs, check_output_file

    if png.is_dir():
        raise ConfigError("--png is a directory, not a file", source=str(png), field="png")
    for parent in png.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"--png cannot be written: {parent} is not a directory",
                                  source=str(png), field="png")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise ConfigError(f"--png cannot be written: {parent} is not writable",
                                  source=str(png), field="png")
            break
    check_output_file(png, "--png", airframe_inputs([airframe]) if airframe is not None else ())


def check_trims(airframe, rate_hz: float) -> None:
    """Refuse, before any flight, an airframe that does not trim at its cruise airspeed: every
    manoeuvre starts from that trim, so each job would fail alone (the table a column of
    errors, the figure empty, a search minutes of candidates that all cost LOST_COST)."""
    from formation.errors import TrimError
    from formation.fdm import Aircraft
    from formation.interfaces import InitialState
    from formation.stepresponse import ORIGIN, manoeuvre_altitude_m

    cruise = airframe.gains.limits.cruise_airspeed_mps
    ac = Aircraft(airframe, agent_id=0, origin=ORIGIN, integration_rate_hz=rate_hz, seed=1)
    try:
        ac.initialise(InitialState(0.0, 0.0, manoeuvre_altitude_m(airframe.gains.limits), 0.0,
                                   cruise))
    except TrimError as exc:
        raise airframe.cruise_trim_error(exc, "every manoeuvre") from None


def execute(args: argparse.Namespace) -> int:
    from formation.airframe import ENV_AIRCRAFT_PATH, is_installed_copy, load_airframe
    from formation.stepresponse import check_rate

    backend: BackendSpec = spec_from_args(args)
    if args.write and not args.auto:
        raise ConfigError("--write needs --auto (there is nothing new to write)")
    # without --auto nothing is searched: these were ignored, and the tables of the file's
    # gains read as the answer to the search asked for
    if args.gains is not None and not args.auto:
        raise ConfigError("--gains needs --auto (it chooses the gains to search)",
                          field="gains")
    if args.loop == "outer" and not args.auto:
        raise ConfigError("--loop outer needs --auto (the tables always fly the outer-loop "
                          "manoeuvres; --loop chooses what --auto searches)", field="loop")
    if args.budget < 1:
        raise ConfigError("--budget must be at least 1", field="budget")
    if args.wind_seeds < 0:
        raise ConfigError("--wind-seeds must not be negative", field="wind-seeds")
    if args.seed < 0:   # numpy's seeding refuses it, after the first table had been flown
        raise ConfigError("--seed must not be negative", field="seed")
    check_rate(args.rate)
    airframe = load_airframe(args.airframe)           # unknown airframe: ConfigError here
    if args.loop == "outer" and args.no_outer:
        raise ConfigError("--loop outer needs the outer-loop manoeuvres (drop --no-outer)")
    chosen = choose_gains(airframe, args.gains, args.loop) if args.auto else {}
    png = args.png or Path("logs") / f"tune-{airframe.name}.png"
    check_png(png, airframe)
    check_trims(airframe, args.rate)
    # the file write_gains replaces: through links, as it writes
    gains_dir = (airframe.directory / "gains.yaml").resolve().parent
    if args.write and is_installed_copy(gains_dir):
        raise ConfigError("--write: this is the installed package's copy of the airframe, "
                          "which the next install replaces; copy the airframe folder and "
                          f"systems/ to a folder of your own and set {ENV_AIRCRAFT_PATH} to it",
                          source=str(gains_dir), field="write")
    if args.write and not os.access(gains_dir, os.W_OK | os.X_OK):
        # write_gains puts the new file, its backup and a temporary next to the old one
        raise ConfigError("--write: the gains file's directory is not writable",
                          source=str(gains_dir), field="write")
    gains_text = None
    if args.write:
        # a layout the editor cannot change was found only after the whole search
        gains_path = airframe.directory / "gains.yaml"
        values = file_values(airframe)
        gains_text = gains_path.read_text()
        edit_gains_text(gains_text, {g: values[g] for group in chosen.values() for g in group},
                        str(gains_path))
    show = not args.no_progress
    report: dict[str, Any] = {"airframe": airframe.name, "gains_file":
                              str(airframe.directory / "gains.yaml")}
    outer = not args.no_outer
    with Runner(backend) as runner:
        before_rows, before_plot = measure_all(runner, airframe, {}, args.rate, outer=outer)
        report["before"] = before_rows
        after_rows, after_plot = None, None
        if args.auto:
            base_job = {"airframe": airframe.name, "root": str(airframe.root), "overrides": {},
                        "rate_hz": args.rate, "wind_seeds": list(range(1, args.wind_seeds + 1))}
            dims = sum(len(g) for g in chosen.values())
            current = file_values(airframe)
            results = []
            for group in (*SEARCH_GROUPS, "outer"):
                if group not in chosen:
                    continue
                share = max(1, round(args.budget * len(chosen[group]) / dims))
                prog = StderrProgress(f"tune {airframe.name} {group}", enabled=show)
                res = search_group(runner, {**base_job, "overrides": _changed(
                    airframe, current)}, group, chosen[group], current, share, args.seed, prog)
                current.update(res.final)
                results.append(res)
            new_values = _changed(airframe, current)
            report["search"] = [dataclasses.asdict(r) for r in results]
            report["start_gains"] = {g: file_values(airframe)[g]
                                     for r in results for g in r.gains}
            report["final_gains"] = {g: current[g] for r in results for g in r.gains}
            # outer-loop rows can fly new outer gains (scenario overrides), not new inner ones
            # (the orchestrator loads those from the file)
            after_rows, after_plot = measure_all(
                runner, airframe, {k: v for k, v in new_values.items() if "." not in k},
                args.rate, outer=args.loop == "outer",
                outer_pid=pid_overrides({k: v for k, v in new_values.items() if "." in k}))
            report["after"] = after_rows
            if args.write and new_values:
                path, backup, diff = write_gains(airframe, new_values, expected_text=gains_text)
                report["written"] = {"path": str(path), "backup": str(backup), "diff": diff}
                if outer and args.loop == "inner":   # the file now holds the new inner gains
                    rows, plots = measure_all(runner, load_airframe(airframe.name), {},
                                              args.rate, outer=True)
                    after_rows = rows
                    after_plot = plots
                    report["after"] = rows
    try:
        write_png(png, airframe.name, before_plot, after_plot)
        report["png"] = str(png)
    except ImportError:  # matplotlib is the optional [plot] extra: the tables still stand
        report["png"] = "not written (matplotlib missing: pip install 'formation[plot]')"
    final_rows = after_rows if after_rows is not None else before_rows
    specs_met = all(not r.get("failures") for r in final_rows if r.get("failures") is not None
                    ) and not any(r.get("lost") for r in final_rows)
    report["specs_met"] = specs_met
    if args.json:
        # NaN (a lost aircraft's figures) is not JSON: jq, JavaScript and strict parsers
        # refuse the whole report; null says "no figure"
        print(json.dumps(_json_safe(_json_report(report)), indent=1, default=str,
                         allow_nan=False))
    else:
        print(_text_report(airframe, report, args))
    return EXIT_OK if specs_met else EXIT_FLIGHT_FAILED


_UNIT_KEY = {"m/s": "mps", "rad/s": "rps", "m": "m"}
_IAE_UNIT_KEY = {"m/s": "m", "rad/s": "rad", "m": "m_s"}    # unit x s
_PERCENT_OR_UNIT_KEY = {"%": "pct", **_UNIT_KEY}


def json_row(row: dict) -> dict:
    """A table row as ``--json`` prints it: each figure with its unit in its key (module
    docstring). The figures' units differ by channel, and a separate ``unit`` field was easy
    to miss: the IAE, in unit x s, read as being in ``unit`` itself."""
    unit = row["unit"]
    renamed = {"step": f"step_{_UNIT_KEY[unit]}", "overshoot": f"overshoot_{_UNIT_KEY[unit]}",
               "iae": f"iae_{_IAE_UNIT_KEY[unit]}",
               "steady_state_error":
                   f"steady_state_error_{_PERCENT_OR_UNIT_KEY[row['steady_state_unit']]}"}
    out = {renamed.get(k, k): v for k, v in row.items() if k != "steady_state_unit"}
    extra = out.get("extra")
    if isinstance(extra, dict) and "final_value" in extra:
        # the mean of the last 2 s is in the response's unit too (formation steps names it
        # final_value_mps/_rps/_m): bare, an altitude row's 120.0 read as whatever one guessed
        out["extra"] = {(f"final_value_{_UNIT_KEY[unit]}" if k == "final_value" else k): v
                        for k, v in extra.items()}
    return out


def _json_report(report: dict) -> dict:
    out = dict(report)
    for key in ("before", "after"):
        if out.get(key) is not None:
            out[key] = [json_row(r) for r in out[key]]
    return out


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _changed(airframe, current: dict[str, float]) -> dict[str, float]:
    before = file_values(airframe)
    return {k: v for k, v in current.items() if v != before[k]}


def _text_report(airframe, report: dict, args) -> str:
    from formation.stepresponse import manoeuvre_altitude_m

    tag = "current gains" if not args.auto else "before (the gains file)"
    parts = [format_table(f"formation tune {airframe.name}: {tag}; inner-loop steps at "
                          f"{args.rate:g} Hz from trim at "
                          f"{airframe.gains.limits.cruise_airspeed_mps:g} m/s, "
                          f"{manoeuvre_altitude_m(airframe.gains.limits):g} m",
                          report["before"])]
    if args.auto:
        lines = ["", "search (differential evolution in log10 space; cost J, module docstring):"]
        for r in report["search"]:
            gains = ", ".join(f"{g} {r['start'][g]:g} -> {r['final'][g]:g}" for g in r["gains"])
            lines.append(f"  {r['group']:12s} J {r['start_cost']:.3f} -> {r['final_cost']:.3f}"
                         f" in {r['evaluations']} evaluations: {gains}")
        parts.append("\n".join(lines))
        written = report.get("written")
        parts.append("")
        parts.append(format_table(f"after{' (written)' if written else ' (not written)'}",
                                  report["after"]))
        if written:
            parts.append(f"\nwrote {written['path']} (previous: {written['backup']})\n"
                         + written["diff"].rstrip())
        elif args.write:
            parts.append("\nnothing to write: the search kept every gain")
        elif args.loop == "inner":
            parts.append("\nnot written (add --write); outer-loop rows fly the gains file, "
                         "so they are shown for the written gains only")
        else:
            parts.append("\nnot written (add --write)")
    parts.append(f"\ninner-loop specs {'met' if report['specs_met'] else 'NOT met'}; "
                 f"figure: {report['png']}")
    return "\n".join(parts)
