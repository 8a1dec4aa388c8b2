"""The Ranger-EX airframe: inner-loop step specs, trim across the envelope, trim failures.

Real JSBSim, real files, no mocks. Step responses run at 200 Hz, the orchestrator's likely rate;
the autopilot must also stay stable from 100 to 1000 Hz: all three steps are rerun at both ends.
"""

from __future__ import annotations

import math
import pathlib
import subprocess
import sys
import time

import pytest

from formation import stepresponse as sr
from formation.airframe import load_airframe
from formation.errors import TrimError
from formation.fdm import Aircraft
from formation.interfaces import GeodeticOrigin, InitialState

REPO = pathlib.Path(__file__).resolve().parents[1]
ORIGIN = GeodeticOrigin(47.0, 8.0, 400.0)
SPEC = sr.StepSpec()


@pytest.fixture(scope="module")
def ranger():
    return load_airframe("ranger_ex")


def _aircraft(airframe, rate_hz=200.0, seed=1):
    return Aircraft(airframe, agent_id=0, origin=ORIGIN, integration_rate_hz=rate_hz, seed=seed)


# ------------------------------------------------------------------ step responses (acceptance)

def test_airspeed_step_settles_within_spec(ranger):
    m = sr.airspeed_step(ranger, integration_rate_hz=200.0)
    assert m.settling_time_s is not None and m.settling_time_s <= SPEC.airspeed_settle_max_s, m
    assert m.overshoot_pct <= SPEC.airspeed_overshoot_max_pct, m
    assert m.passed, m.failures


def test_turn_rate_step_within_spec(ranger):
    m = sr.turn_rate_step(ranger, integration_rate_hz=200.0)
    assert m.rise90_time_s is not None and m.rise90_time_s <= SPEC.turn_rise90_max_s, m
    assert m.steady_state_error_pct <= SPEC.turn_sse_max_pct, m
    assert m.max_sideslip_deg <= SPEC.turn_sideslip_max_deg, m
    assert m.passed, m.failures


def test_altitude_step_within_spec(ranger):
    m = sr.altitude_step(ranger, integration_rate_hz=200.0)
    assert m.settling_time_s is not None and m.settling_time_s <= SPEC.altitude_settle_max_s, m
    assert m.overshoot_m <= SPEC.altitude_overshoot_max_m, m
    assert m.max_airspeed_deviation_mps <= SPEC.altitude_airspeed_dev_max_mps, m
    assert m.passed, m.failures


def test_step_figures_name_their_unit(ranger):
    # step, overshoot and final_value were in m/s, rad/s or m by channel (the overshoot in % of
    # the step, or in m for altitude) with nothing in their names to say which: named as
    # tune's --json rows name them, each channel fills its own unit's fields.
    import dataclasses

    unitless = {"channel", "passed", "failures", "lost"}
    suffixes = ("_mps", "_rps", "_m", "_pct", "_s", "_deg", "_hz")
    names = {f.name for f in dataclasses.fields(sr.StepMetrics)}
    assert all(n in unitless or n.endswith(suffixes) for n in names), sorted(names)
    for m, unit, cmd in ((sr.airspeed_step(ranger, duration_s=4.0), "mps", 3.0),
                         (sr.turn_rate_step(ranger, duration_s=4.0), "rps", 0.1),
                         (sr.altitude_step(ranger, duration_s=4.0), "m", 20.0)):
        fields = dataclasses.asdict(m)
        assert fields[f"step_{unit}"] == cmd, m
        assert fields[f"overshoot_{unit}"] >= 0.0 and math.isfinite(fields[f"final_value_{unit}"])
        assert m.overshoot_pct == pytest.approx(fields[f"overshoot_{unit}"] / cmd * 100.0)
        others = {n for n in names if n.endswith(("_mps", "_rps", "_m"))
                  and n.startswith(("step_", "overshoot_", "final_value_"))
                  and not n.endswith(f"_{unit}")}
        assert all(fields[n] is None for n in others), (m.channel, others)
    # altitude above ground, climbing from 100 m towards 120 m
    assert 100.0 < m.final_value_m <= 120.0 + m.overshoot_m, m


def test_step_responses_are_deterministic(ranger):
    a = sr.turn_rate_step(ranger, duration_s=5.0)
    b = sr.turn_rate_step(ranger, duration_s=5.0)
    assert a == b


@pytest.mark.parametrize("rate_hz", [100.0, 1000.0])
def test_autopilot_meets_specs_across_integration_rates(ranger, rate_hz):
    metrics = sr.all_steps(ranger, integration_rate_hz=rate_hz)
    # each channel measured: a loop over no steps passed
    assert [m.channel for m in metrics] == ["airspeed", "turn_rate", "altitude"], metrics
    for m in metrics:
        assert m.passed, (rate_hz, m.channel, m.failures)


def test_step_table_command_prints_every_channel():
    out = subprocess.run([sys.executable, "-c",
                          "import sys, argparse; from formation import stepresponse as s; "
                          "p = argparse.ArgumentParser(); s.configure(p); "
                          "sys.exit(s.execute(p.parse_args(['ranger_ex'])))"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for word in ("airspeed +3 m/s", "turn rate 0 -> 0.1 rad/s", "altitude +20 m"):
        assert word in out.stdout
    assert "FAIL" not in out.stdout


@pytest.mark.parametrize("command", ["steps", "envelope"])
@pytest.mark.parametrize("rate", ["0", "nan", "1e9", "-inf"])
def test_step_table_command_refuses_a_bad_rate_in_one_line(command, rate, capsys):
    """JSBSim's Aircraft raised ValueError with a traceback; `tune --rate` already said this."""
    from formation.cli import main

    assert main([command, "ranger_ex", f"--rate={rate}"]) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [
        f"formation {command}: rate: --rate must be in [1, 10000] Hz"]
    assert captured.out == ""


@pytest.mark.parametrize("altitude", ["nan", "-100", "1e308", "2"])
def test_envelope_refuses_a_bad_altitude_naming_it(altitude, capsys):
    """An altitude nothing can trim at was reported as "does not trim at its own cruise
    airspeed", blaming the airframe, not --altitude."""
    from formation.cli import main

    assert main(["envelope", "ranger_ex", f"--altitude={altitude}"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("formation envelope: --altitude: "), err


# ------------------------------------------------------------------ trim

@pytest.mark.parametrize("airspeed_mps", [13.5, 16.0, 20.0, 26.0, 28.0])
def test_trims_level_across_the_envelope(ranger, airspeed_mps):
    ac = _aircraft(ranger)
    ac.initialise(InitialState(0.0, 0.0, 100.0, 0.3, airspeed_mps))
    t = ac.trim_result
    assert abs(t.residual_udot_mps2) < 1e-3 and abs(t.residual_wdot_mps2) < 1e-3
    assert 0.0 < t.throttle < 1.0
    # the trim holds: 3 s later speed, height and heading have not moved
    ac.step(600)
    s = ac.state()
    assert s.airspeed_mps == pytest.approx(airspeed_mps, abs=0.1)
    assert s.altitude_m == pytest.approx(100.0, abs=0.3)
    assert s.heading_rad == pytest.approx(0.3, abs=0.01)
    assert ac.health() is None


def test_trim_throttle_rises_with_speed_above_best_range(ranger):
    ac = _aircraft(ranger)
    throttles = [ac.trim_steady(InitialState(0, 0, 100, 0, v)).throttle for v in (14.0, 18.0, 24.0)]
    assert throttles == sorted(throttles)


@pytest.mark.parametrize("airspeed_mps,cause", [(8.0, "below the stall speed"),
                                                (34.0, "above the maximum level speed")])
def test_trim_outside_envelope_fails_fast_and_clearly(ranger, airspeed_mps, cause):
    ac = _aircraft(ranger)
    t0 = time.perf_counter()
    with pytest.raises(TrimError) as err:
        ac.initialise(InitialState(0.0, 0.0, 100.0, 0.0, airspeed_mps))
    assert time.perf_counter() - t0 < 10.0
    msg = str(err.value)
    assert "ranger_ex" in msg and cause in msg and f"{airspeed_mps:.2f} m/s" in msg


def test_placed_at_requested_position_heading_and_height(ranger):
    ac = _aircraft(ranger)
    ac.initialise(InitialState(north_m=120.0, east_m=-80.0, altitude_m=60.0,
                               heading_rad=-2.0, airspeed_mps=16.0))
    s = ac.state()
    assert s.position_ned_m[0] == pytest.approx(120.0, abs=0.05)
    assert s.position_ned_m[1] == pytest.approx(-80.0, abs=0.05)
    assert s.altitude_m == pytest.approx(60.0, abs=0.01)
    assert s.position_ned_m[2] == pytest.approx(-60.0, abs=0.01)
    assert s.heading_rad == pytest.approx(-2.0, abs=1e-6)
    assert s.time_s == pytest.approx(0.0)
    ac.step(200)
    assert ac.time_s == pytest.approx(1.0)
    vn, ve, _ = ac.state().velocity_ned_mps
    assert math.atan2(ve, vn) == pytest.approx(-2.0, abs=0.02)


# ------------------------------------------------------------------ model file provenance

def test_model_file_is_what_derive_py_generates(tmp_path):
    """ranger_ex.xml must not drift from its derivation."""
    src = REPO / "aircraft" / "ranger_ex"
    for name in ("derive.py", "ranger_ex.xml.in"):
        (tmp_path / name).write_text((src / name).read_text())
    out = subprocess.run([sys.executable, str(tmp_path / "derive.py")], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "ranger_ex.xml").read_text() == (src / "ranger_ex.xml").read_text()


# ------------------------------------------------------------------ envelope

def test_envelope_is_computed_and_contains_the_configured_limits(ranger):
    from formation.envelope import compute_envelope, format_envelope

    env = compute_envelope(ranger)
    lim = ranger.gains.limits
    # plausible for a 2 m, ~2.8 kg foam aircraft (model-notes section 6: relatives stall ~9 m/s,
    # cruise 14-17 m/s)
    assert 8.0 < env.stall_speed_mps < 12.0
    assert env.stall_speed_mps < env.cruise_speed_mps < env.max_level_speed_mps
    assert env.best_climb_rate_mps > 1.0 and env.max_turn_rate_rps > 0.2
    # what gains.yaml lets the outer loop command must be inside what the model can do
    assert lim.airspeed_min_mps >= 1.3 * env.stall_speed_mps - 0.05
    assert lim.airspeed_max_mps <= env.max_level_speed_mps
    assert lim.climb_rate_max_mps <= env.best_climb_rate_mps
    assert lim.turn_rate_max_rps <= env.max_turn_rate_rps
    table = format_envelope(env)
    for row in ("stall speed", "cruise speed", "maximum level speed", "best climb rate",
                "max sustained turn rate"):
        assert row in table


def test_envelope_of_every_airframe_under_an_empty_root_is_an_error(tmp_path, monkeypatch,
                                                                    capsys):
    """`formation envelope` with no names and no airframe found printed nothing, exit 0."""
    from formation.cli import main

    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tmp_path))
    assert main(["envelope"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "no airframes under" in captured.err
    assert len(captured.err.strip().splitlines()) == 1


def _ranger_ex_copy(tmp_path, **inner_gains: str):
    """An aircraft root under ``tmp_path`` holding ranger_ex and the shared systems, with
    the given inner-loop gains (name=value as written in gains.yaml) changed in its copy."""
    import re
    import shutil

    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    gains = root / "ranger_ex" / "gains.yaml"
    text = gains.read_text()
    for name, value in inner_gains.items():
        text, n = re.subn(rf"^(  {name}:\s*)[^\s#]+", rf"\g<1>{value}", text, flags=re.M)
        assert n == 1, name
    gains.write_text(text)
    return root


def test_envelope_of_an_airframe_lost_in_every_turn_test_gives_no_turn_rate(tmp_path,
                                                                            monkeypatch, capsys):
    """A new airframe whose bank loop diverges (roll_kp of the wrong sign) is lost in every
    turn test: the row read "max sustained turn rate 0.000 rad/s", an airframe figure the
    README tells the user to set limits.turn_rate_max_rps from."""
    from formation.cli import main

    root = _ranger_ex_copy(tmp_path, roll_kp="-4.0")
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(root))
    assert main(["envelope", "ranger_ex"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines()
               if line.startswith("max sustained turn rate"))
    assert "rad/s" not in row and "aircraft lost (" in row and "every turn test" in row, row


def test_envelope_turn_rate_is_not_capped_below_the_lifted_bank_limit(tmp_path):
    """The turn bisection searched 0..2 g/V, i.e. banks up to atan(2) = 63.4 deg, while the
    test lifts the bank limit to 75 deg "so the airframe sets the limit": at a 22 m/s cruise
    the Ranger sustains 0.95 rad/s (65 deg), and the envelope printed the search's top,
    0.888 rad/s, as the airframe's maximum."""
    from formation.envelope import compute_envelope

    root = _ranger_ex_copy(tmp_path, cruise_airspeed_mps="22.0", airspeed_max_mps="24.0")
    env = compute_envelope(load_airframe("ranger_ex", root=root))
    assert env.turn_test_airspeed_mps == 22.0
    assert env.max_turn_rate_rps > 2.0 * 9.80665 / 22.0 + 0.02, env.max_turn_rate_rps
    assert env.max_turn_bank_deg > 64.0, env.max_turn_bank_deg


def test_envelope_checks_every_airframe_name_before_computing_any(capsys):
    """`formation envelope ranger_ex typo` computed and printed ranger_ex's envelope, then
    reported the unknown name: bad input must be refused before anything is flown or printed."""
    from formation.cli import main

    assert main(["envelope", "ranger_ex", "no_such_airframe"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "", captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "unknown airframe 'no_such_airframe'" in err[0], err


def test_envelope_says_when_its_climb_rate_is_only_a_lower_bound(tmp_path):
    """With three times the motor power the full-throttle climb is steeper than the trim's
    0.6 rad below 25 m/s: those speeds were skipped and the best of the rest printed as the
    best climb rate, with nothing to say it was not."""
    from formation.envelope import compute_envelope, format_envelope

    root = _ranger_ex_copy(tmp_path)
    motor = root / "ranger_ex" / "motor_ranger_ex.xml"
    text = motor.read_text()
    assert "<power unit=\"WATTS\"> 300.0 </power>" in text
    motor.write_text(text.replace("300.0", "900.0"))
    env = compute_envelope(load_airframe("ranger_ex", root=root))
    missed = env.climb_untrimmed_speeds_mps
    assert missed and max(missed) < env.best_climb_speed_mps
    row = next(r for r in format_envelope(env).splitlines() if r.startswith("best climb rate"))
    assert "a lower bound" in row and f"{min(missed):.1f}-{max(missed):.1f} m/s" in row


def test_step_table_reports_a_lost_aircraft(tmp_path, monkeypatch, capsys):
    """Gains that stall the aircraft: `steps` says it was lost, as `tune` does, instead of
    reporting a stalled trace's figures as a slow response."""
    from formation.cli import main

    root = _ranger_ex_copy(tmp_path, pitch_kp="-8.0")
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(root))
    assert main(["steps", "ranger_ex"]) == 1
    out = capsys.readouterr().out
    assert "FAIL: aircraft lost (stall)" in out, out


def test_step_table_gives_no_figures_for_a_lost_aircraft(capsys):
    """At 1 Hz the aerosonde trims but every step blows up: the table printed the wrecked
    traces' figures (an overshoot of 1e98 %, a 'settling' at 7 s), and the 15-step turn window
    was never health-checked, so that row failed with no cause."""
    from formation.cli import main

    assert main(["steps", "aerosonde", "--rate", "1"]) == 1
    rows = capsys.readouterr().out.splitlines()[2:]
    assert len(rows) == 3
    for row in rows:
        assert "FAIL: aircraft lost (" in row, row
        assert "settle(" not in row and "90%" not in row and " n/a " in row, row


# ------------------------------------------------------------------ health
# No scenario produces a stall or a NaN (the autopilot keeps alpha well below the deep-stall
# threshold): the health checks are shown on the model with its autopilot disengaged.

def _hand_flown(ranger):
    from formation.interfaces import Commands

    ac = _aircraft(ranger)
    ac.initialise(InitialState(0.0, 0.0, 300.0, 0.0, 16.0))
    ac.set_commands(Commands(16.0, 0.0, 300.0))
    ac.property_node("autopilot/engaged").set_double_value(0.0)
    return ac


def _first_failure(ac, seconds: float) -> tuple[str | None, float]:
    for k in range(int(seconds * 100)):
        ac.step(2)   # 200 Hz, ticks of 0.01 s
        cause = ac.health()
        if cause is not None:
            return cause, (k + 1) * 0.01
    return None, seconds


def test_full_up_elevator_held_is_a_deep_stall_after_two_seconds(ranger):
    ac = _hand_flown(ranger)
    ac.property_node("fcs/elevator-cmd-norm").set_double_value(-1.0)
    ac.property_node("fcs/throttle-cmd-norm").set_double_value(0.0)
    alpha = ac.property_node("aero/alpha-rad")
    cause, t = _first_failure(ac, 20.0)
    assert cause == "stall", (cause, t)
    assert 2.0 < t < 6.0 and alpha.get_double_value() > math.radians(25.0)


def test_a_short_excursion_beyond_the_stall_alpha_is_not_a_stall(ranger):
    """Alpha beyond 25 deg for under 2 s (a pull, then the stick released) recovers."""
    ac = _hand_flown(ranger)
    elevator = ac.property_node("fcs/elevator-cmd-norm")
    alpha = ac.property_node("aero/alpha-rad")
    elevator.set_double_value(-1.0)
    peak = 0.0
    for _ in range(100):                         # 1 s of full up elevator
        ac.step(2)
        peak = max(peak, alpha.get_double_value())
        assert ac.health() is None
    assert peak > math.radians(25.0)
    elevator.set_double_value(0.0)
    cause, _ = _first_failure(ac, 10.0)
    assert cause is None


def test_a_nan_control_input_is_reported_as_nan(ranger):
    ac = _hand_flown(ranger)
    ac.property_node("fcs/elevator-cmd-norm").set_double_value(math.nan)
    assert _first_failure(ac, 1.0)[0] == "nan"
