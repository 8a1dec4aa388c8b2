"""The flight envelope an airframe really has, computed from its JSBSim model
(``formation envelope [AIRFRAME ...]``).

Nothing here is typed in: every figure comes from trims of the model (formation.fdm's own
trim) or from closed-loop flight with the inner-loop autopilot.

  stall speed          lowest airspeed that trims in level flight (bisection on trim success)
  maximum level speed  highest airspeed that trims in level flight with throttle <= 1
  best-range speed     range per unit of battery energy is maximal where V / P is, P the
                       electrical power the model reports (Aircraft.electric_power_w: throttle
                       is not proportional to power for every motor model)
  cruise speed         the best-range speed, but not below 1.3 x stall (the usual margin; on
                       a light polar the best-range speed sits close to the stall)
  best endurance       the level-flight speed of least electrical power
  best climb rate      steady climb at full throttle (trim with the flight-path angle free,
                       up to 0.6 rad), maximised over airspeed; printed as a lower bound when
                       it does not trim at speeds where level flight needs less than full
                       throttle (a steeper climb)
  max turn rate        at cruise speed, the largest commanded turn rate the aircraft sustains
                       for 10 s holding speed (0.5 m/s) and height (2 m) with throttle < 1, the
                       autopilot's bank limit lifted to 75 deg so the airframe, not the gains,
                       sets the limit (bisection on the command)
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

from formation.airframe import Airframe
from formation.errors import ConfigError, TrimError
from formation.interfaces import Commands, GeodeticOrigin, InitialState

ALTITUDE_MIN_M, ALTITUDE_MAX_M = 5.0, 10000.0  # --altitude, above the origin
ORIGIN = GeodeticOrigin(latitude_deg=47.0, longitude_deg=8.0, altitude_msl_m=400.0)
SPEED_RESOLUTION_MPS = 0.05
SWEEP_STEP_MPS = 0.5
TURN_RESOLUTION_RPS = 0.005
TURN_TEST_BANK_LIMIT_RAD = math.radians(75.0)


@dataclass(frozen=True)
class LevelPoint:
    airspeed_mps: float
    alpha_deg: float
    throttle: float
    power_w: float


@dataclass(frozen=True)
class Envelope:
    airframe: str
    altitude_m: float
    stall_speed_mps: float
    stall_alpha_deg: float
    max_level_speed_mps: float
    cruise_speed_mps: float
    best_range_speed_mps: float
    best_range_throttle: float
    best_range_power_w: float
    configured_cruise_mps: float
    best_endurance_speed_mps: float
    best_endurance_throttle: float
    best_endurance_power_w: float
    best_climb_rate_mps: float
    best_climb_speed_mps: float
    # swept speeds that trim level below full throttle but give no full-throttle climb trim
    # (the trim's flight-path angle stops at 0.6 rad): best_climb_rate_mps is then only the
    # best of the other speeds, a lower bound
    climb_untrimmed_speeds_mps: tuple[float, ...]
    max_turn_rate_rps: float
    max_turn_bank_deg: float
    turn_test_airspeed_mps: float
    level_sweep: tuple[LevelPoint, ...]
    # every turn test lost the aircraft (e.g. "nan" at too coarse a rate): max_turn_rate_rps
    # 0 is then no turn limit of the airframe
    turn_test_lost: str | None = None
    # 1.3 x stall is above the maximum level speed: the cruise is that speed, with no margin
    cruise_capped: bool = False
    # gains.yaml's limits.airspeed_min_mps / airspeed_max_mps (inputs, compared in the table)
    configured_min_mps: float = math.nan
    configured_max_mps: float = math.nan


def _aircraft(airframe: Airframe, rate_hz: float):
    from formation.fdm import Aircraft

    return Aircraft(airframe, agent_id=0, origin=ORIGIN, integration_rate_hz=rate_hz, seed=1)


def _trims(ac, v: float, altitude_m: float, throttle: float | None = None):
    try:
        return ac.trim_steady(InitialState(0.0, 0.0, altitude_m, 0.0, v), throttle=throttle)
    except TrimError:
        return None


def _boundary(ac, altitude_m: float, ok_v: float, bad_v: float) -> float:
    """Bisection between a trimmable and an untrimmable airspeed; returns the last good one."""
    while abs(bad_v - ok_v) > SPEED_RESOLUTION_MPS:
        mid = 0.5 * (ok_v + bad_v)
        if _trims(ac, mid, altitude_m) is not None:
            ok_v = mid
        else:
            bad_v = mid
    return ok_v


def _sustains_turn(airframe: Airframe, rate_hz: float, airspeed_mps: float, altitude_m: float,
                   turn_rps: float) -> tuple[bool, float, str | None]:
    """(sustained, bank [deg], why the aircraft was lost or None)."""
    ac = _aircraft(airframe, rate_hz)
    ac.initialise(InitialState(0.0, 0.0, altitude_m, 0.0, airspeed_mps))
    ac.set_commands(Commands(airspeed_mps, turn_rps, altitude_m))
    ac.step(int(10.0 * rate_hz))   # roll in, let the integrators settle
    worst_v = worst_h = worst_r = 0.0
    max_throttle = 0.0
    bank = 0.0
    n = int(10.0 * rate_hz / 10)
    for _ in range(10 * 10):        # 10 s checked at 10 Hz
        ac.step(max(1, n // 10))
        lost = ac.health()
        if lost is not None:
            return False, 0.0, lost
        s = ac.state()
        worst_v = max(worst_v, abs(s.airspeed_mps - airspeed_mps))
        worst_h = max(worst_h, abs(s.altitude_m - altitude_m))
        worst_r = max(worst_r, abs(s.turn_rate_rps - turn_rps))
        max_throttle = max(max_throttle, s.throttle)
        bank = abs(s.roll_rad)
    ok = (worst_v <= 0.5 and worst_h <= 2.0 and worst_r <= 0.05 * turn_rps
          and max_throttle < 0.999)
    return ok, math.degrees(bank), None


def compute_envelope(airframe: Airframe, *, altitude_m: float | None = None,
                     integration_rate_hz: float = 200.0, trimmed=None) -> Envelope:
    """``altitude_m`` above the origin; by default the height ``formation steps`` and ``tune``
    fly (:func:`formation.stepresponse.manoeuvre_altitude_m`: 100 m, or 20 m above the
    airframe's floor when that is higher than 80 m), so the envelope is the one at which the
    airframe is tuned and flown, not one below the floor its limits forbid."""
    from formation.stepresponse import manoeuvre_altitude_m

    if altitude_m is None:
        altitude_m = manoeuvre_altitude_m(airframe.gains.limits)
    # ``trimmed``: check_cruise_trim's aircraft for these arguments, when the caller has it
    ac = trimmed if trimmed is not None else check_cruise_trim(
        airframe, altitude_m=altitude_m, integration_rate_hz=integration_rate_hz)
    cruise_guess = airframe.gains.limits.cruise_airspeed_mps
    # bracket the low and high ends by halving/doubling from cruise
    low_bad = cruise_guess
    while _trims(ac, low_bad, altitude_m) is not None and low_bad > 1.0:
        low_bad *= 0.7
    stall = _boundary(ac, altitude_m, ok_v=cruise_guess if low_bad == cruise_guess else low_bad / 0.7,
                      bad_v=low_bad)
    high_bad = cruise_guess
    while _trims(ac, high_bad, altitude_m) is not None and high_bad < 200.0:
        high_bad *= 1.3
    vmax = _boundary(ac, altitude_m, ok_v=high_bad / 1.3, bad_v=high_bad)
    stall_trim = _trims(ac, stall, altitude_m)

    sweep: list[LevelPoint] = []
    best_climb, best_climb_v = -math.inf, stall
    climb_untrimmed: list[float] = []
    v = stall
    speeds = []
    while v < vmax:
        speeds.append(v)
        v += SWEEP_STEP_MPS
    speeds.append(vmax)
    for v in speeds:
        t = _trims(ac, v, altitude_m)
        if t is not None:
            sweep.append(LevelPoint(v, math.degrees(t.alpha_rad), t.throttle,
                                    ac.electric_power_w()))
        c = _trims(ac, v, altitude_m, throttle=1.0)
        if c is not None and v * math.sin(c.gamma_rad) > best_climb:
            best_climb, best_climb_v = v * math.sin(c.gamma_rad), v
        elif c is None and t is not None:
            climb_untrimmed.append(v)
    best_range = max(sweep, key=lambda p: p.airspeed_mps / p.power_w)
    cruise_v = max(best_range.airspeed_mps, 1.3 * stall)
    # a heavy airframe's 1.3 x stall can lie past its top speed: printed as its cruise, it
    # was a speed the aircraft cannot fly
    cruise_capped = cruise_v > vmax
    cruise_v = min(cruise_v, vmax)
    endurance = min(sweep, key=lambda p: p.power_w)

    # turns at the airframe's cruise airspeed, with the bank limit out of the way
    from formation.airframe import load_airframe

    turn_airframe = load_airframe(airframe.name, root=airframe.root, gain_overrides={
        **airframe.gains.inner_loop, "bank_max_rad": TURN_TEST_BANK_LIMIT_RAD})
    v_turn = cruise_guess
    # the search's top above what the lifted bank limit allows (g tan(75 deg) / V, and a
    # margin for the bank held a little past it): 2 g / V capped the bank at atan(2) =
    # 63.4 deg, and an airframe that sustains more was printed at that cap as its limit
    lo, hi, bank_lo = 0.0, 1.1 * 9.80665 * math.tan(TURN_TEST_BANK_LIMIT_RAD) / v_turn, 0.0
    lost_hi = None      # why the aircraft was lost at the smallest failing command, if it was
    while hi - lo > TURN_RESOLUTION_RPS:
        mid = 0.5 * (lo + hi)
        ok, bank, lost = _sustains_turn(turn_airframe, integration_rate_hz, v_turn, altitude_m,
                                        mid)
        if ok:
            lo, bank_lo = mid, bank
        else:
            hi, lost_hi = mid, lost
    return Envelope(
        airframe=airframe.name, altitude_m=altitude_m, stall_speed_mps=stall,
        stall_alpha_deg=math.degrees(stall_trim.alpha_rad) if stall_trim else float("nan"),
        max_level_speed_mps=vmax, cruise_speed_mps=cruise_v,
        best_range_speed_mps=best_range.airspeed_mps, best_range_throttle=best_range.throttle,
        best_range_power_w=best_range.power_w, best_endurance_power_w=endurance.power_w,
        configured_cruise_mps=cruise_guess, best_endurance_speed_mps=endurance.airspeed_mps,
        best_endurance_throttle=endurance.throttle, best_climb_rate_mps=best_climb,
        best_climb_speed_mps=best_climb_v, climb_untrimmed_speeds_mps=tuple(climb_untrimmed),
        max_turn_rate_rps=lo, max_turn_bank_deg=bank_lo,
        turn_test_airspeed_mps=v_turn, level_sweep=tuple(sweep),
        turn_test_lost=lost_hi if lo == 0.0 else None, cruise_capped=cruise_capped,
        configured_min_mps=airframe.gains.limits.airspeed_min_mps,
        configured_max_mps=airframe.gains.limits.airspeed_max_mps)


def check_cruise_trim(airframe: Airframe, *, altitude_m: float | None = None,
                      integration_rate_hz: float = 200.0):
    """The aircraft trimmed at its gains file's cruise airspeed, where the envelope's search
    starts; a TrimError naming that file if it does not trim there."""
    from formation.stepresponse import manoeuvre_altitude_m

    if altitude_m is None:
        altitude_m = manoeuvre_altitude_m(airframe.gains.limits)
    ac = _aircraft(airframe, integration_rate_hz)
    try:
        ac.trim_steady(InitialState(0.0, 0.0, altitude_m, 0.0,
                                    airframe.gains.limits.cruise_airspeed_mps))
    except TrimError as exc:
        # the trim's own message says on which side of the envelope the speed lies (below the
        # stall, above the maximum): without it a user whose new airframe stalls above the
        # cruise copied from another could not tell which way to move it
        raise airframe.cruise_trim_error(exc, "the envelope") from None
    return ac


def format_envelope(env: Envelope, *, integration_rate_hz: float = 200.0) -> str:
    rows = [
        # True airspeeds scale with 1/sqrt(density): "at 100 m" alone hid that the origin is
        # at 400 m MSL, and the shipped scenarios fly 700 m higher, where the stall is ~3 % faster
        f"Envelope of {env.airframe} at {env.altitude_m:g} m above an origin at "
        f"{ORIGIN.altitude_msl_m:g} m MSL ({ORIGIN.altitude_msl_m + env.altitude_m:g} m MSL, "
        f"standard atmosphere; computed from the JSBSim model: trims and closed-loop turns, "
        f"{integration_rate_hz:g} Hz)",
        f"{'quantity':36s} {'value':>12s}  condition",
        f"{'stall speed (1 g, level)':36s} {env.stall_speed_mps:8.2f} m/s  lowest speed that "
        f"trims level, alpha {env.stall_alpha_deg:.1f} deg",
        f"{'1.3 x stall speed':36s} {1.3 * env.stall_speed_mps:8.2f} m/s",
        f"{'best endurance speed':36s} {env.best_endurance_speed_mps:8.2f} m/s  least power "
        f"({env.best_endurance_power_w:.0f} W, throttle {env.best_endurance_throttle:.3f})"
        + ("; at the stall: the minimum-power speed lies below it"
           if env.best_endurance_speed_mps <= env.stall_speed_mps + SWEEP_STEP_MPS / 2 else ""),
        f"{'best-range speed':36s} {env.best_range_speed_mps:8.2f} m/s  max airspeed/power"
        f" ({env.best_range_power_w:.0f} W, throttle {env.best_range_throttle:.3f})",
        f"{'cruise speed':36s} {env.cruise_speed_mps:8.2f} m/s  "
        + ("the maximum level speed: no speed keeps 1.3 x stall" if env.cruise_capped
           else "best range, not below 1.3 x stall"),
        f"{'configured formation cruise':36s} {env.configured_cruise_mps:8.2f} m/s  gains.yaml "
        "limits.cruise_airspeed_mps (input, not computed)",
        f"{'maximum level speed':36s} {env.max_level_speed_mps:8.2f} m/s  full throttle",
        _climb_row(env),
        _turn_row(env, integration_rate_hz),
    ]
    return "\n".join(rows + limit_notes(env))


def limit_notes(env: Envelope) -> list[str]:
    """A line per gains.yaml speed limit outside this envelope. The controllers command speeds
    down to airspeed_min_mps and up to airspeed_max_mps: limits copied with the gains of a
    lighter airframe asked a heavier one to fly below its stall, which it did by sinking."""
    notes = []
    if env.configured_min_mps < env.stall_speed_mps:
        notes.append(f"note: gains.yaml limits.airspeed_min_mps {env.configured_min_mps:g} m/s "
                     f"is below the stall speed here: the controllers may command a speed the "
                     f"aircraft sinks at; 1.3 x stall is {1.3 * env.stall_speed_mps:.2f} m/s")
    if env.configured_max_mps > env.max_level_speed_mps:
        notes.append(f"note: gains.yaml limits.airspeed_max_mps {env.configured_max_mps:g} m/s "
                     f"is above the maximum level speed here: a speed command above "
                     f"{env.max_level_speed_mps:.2f} m/s is flown at full throttle, descending")
    return notes


def _turn_row(env: Envelope, integration_rate_hz: float) -> str:
    if env.turn_test_lost is not None:
        # printed as 0.000 rad/s, a figure of the airframe, when no turn had been flown at all
        return (f"{'max sustained turn rate':36s} {'n/a':>12s}  aircraft lost "
                f"({env.turn_test_lost}) in every turn test ({env.turn_test_airspeed_mps:.1f} "
                f"m/s, {integration_rate_hz:g} Hz): the inner loop fails, see `formation steps`")
    return (f"{'max sustained turn rate':36s} {env.max_turn_rate_rps:8.3f} rad/s at "
            f"{env.turn_test_airspeed_mps:.1f} m/s (configured cruise), bank "
            f"{env.max_turn_bank_deg:.0f} deg ({math.degrees(env.max_turn_rate_rps):.1f} deg/s)")


def _climb_row(env: Envelope) -> str:
    missed = env.climb_untrimmed_speeds_mps
    where = (f"no full-throttle climb trims at {len(missed)} speeds of "
             f"{min(missed, default=0):.1f}-{max(missed, default=0):.1f} m/s that trim level "
             "below full throttle (steeper than the trim's 0.6 rad?)")
    if not math.isfinite(env.best_climb_rate_mps):
        return f"{'best climb rate':36s} {'n/a':>12s}  {where}"
    row = (f"{'best climb rate':36s} {env.best_climb_rate_mps:8.2f} m/s  full throttle, at "
           f"{env.best_climb_speed_mps:.1f} m/s")
    if missed:
        row += f"; a lower bound: {where}"
    return row


# ----------------------------------------------------------------------------- command

def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("airframes", nargs="*", metavar="AIRFRAME",
                        help="airframe names (default: every airframe under the aircraft "
                             "root, $FORMATION_AIRCRAFT_PATH if set)")
    parser.add_argument("--altitude", type=float, default=None, metavar="M",
                        help=f"height above the origin, which is at "
                             f"{ORIGIN.altitude_msl_m:g} m MSL (default: where `formation "
                             f"steps` flies, 100, or 20 m above the airframe's "
                             f"limits.altitude_min_m when that is higher than 80)")
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                        help="JSBSim integration rate (default 200)")


def execute(args: argparse.Namespace) -> int:
    from formation.airframe import aircraft_root, list_airframes, load_airframe, root_hint
    from formation.stepresponse import check_rate

    check_rate(args.rate)
    # Below a few metres the aircraft is in ground contact; far above, nothing here trims.
    # Either would be reported as the airframe not trimming at all, naming the wrong cause
    # (NaN fails the comparison too).
    if args.altitude is not None and not ALTITUDE_MIN_M <= args.altitude <= ALTITUDE_MAX_M:
        raise ConfigError(f"{args.altitude:g} m: must be {ALTITUDE_MIN_M:g}..{ALTITUDE_MAX_M:g} m "
                          "above the origin", field="--altitude")
    names = args.airframes or list_airframes()
    if not names:   # printed nothing and exited 0, as if every envelope had been computed
        root = aircraft_root()
        raise ConfigError(f"no airframes under {root} (a folder NAME holding NAME.xml; "
                          f"{root_hint()})", source=str(root))
    # every name checked before any is flown: a typo in the last one was reported only after
    # the others' envelopes (~10 s each) had been computed and printed, exit 2 after output
    airframes = [load_airframe(name) for name in names]
    # ... and trimmed at its cruise, where the search starts: one that did not printed the
    # envelopes before it, then exit 2
    trimmed = [check_cruise_trim(airframe, altitude_m=args.altitude,
                                 integration_rate_hz=args.rate) for airframe in airframes]
    for i, (airframe, ac) in enumerate(zip(airframes, trimmed)):
        env = compute_envelope(airframe, altitude_m=args.altitude,
                               integration_rate_hz=args.rate, trimmed=ac)
        if i:
            print()
        print(format_envelope(env, integration_rate_hz=args.rate))
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="formation envelope", description=__doc__.splitlines()[0])
    configure(p)
    raise SystemExit(execute(p.parse_args()))
