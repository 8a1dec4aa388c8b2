"""Bad scenarios: exit 2, one line naming file, line and field, no traceback, nothing written."""

from __future__ import annotations

import datetime as dt
import re
from pathlib import Path

import pytest

from conftest import SCENARIOS, run_cli
from formation.errors import ConfigError
from formation.scenario import load_scenario

BASE = (SCENARIOS / "sine_pid.yaml").read_text()


def _mutate(old: str, new: str) -> str:
    assert old in BASE, old
    return BASE.replace(old, new, 1)


CASES = {
    "syntax_error": (_mutate("duration_s: 100", "duration_s: [100"), None, None),
    "wrong_type": (_mutate("duration_s: 100", "duration_s: long"), 12, "duration_s"),
    # a missing key is said at its mapping's first line: here the document's, name: at 10
    "missing_required": (_mutate("duration_s: 100\n", ""), 10, "duration_s"),
    "unknown_key": (_mutate("seed: 1\n", "seed: 1\nsede: 2\n"), 14, "sede"),
    "negative_duration": (_mutate("duration_s: 100", "duration_s: -5"), 12, "duration_s"),
    "rate_not_dividing": (_mutate("log_hz: 50", "log_hz: 30"), 15, "rates.log_hz"),
    "unknown_airframe": (_mutate("airframe: ranger_ex", "airframe: ranger_zz"), None,
                         "agents[0].airframe"),
    "duplicate_agent_id": (_mutate("  - id: 2\n", "  - id: 1\n"), None, "agents[1].id"),
    "unknown_nested_key": (_mutate("loss_probability: 0.0", "loss_probabilty: 0.0"), None,
                           "radio.loss_probabilty"),
    "unknown_profile_type": (_mutate("type: sine", "type: sawtooth"), 20,
                             "reference.turn_rate_rps"),
    # two steps at one time: the first was silently never taken
    "steps_at_one_time": (_mutate("turn_rate_rps: {type: sine, amplitude: 0.05, "
                                  "angular_frequency_rps: 0.23, start_s: 25.0, before: 0.0}",
                                  "turn_rate_rps: {type: steps, initial: 0.0, "
                                  "steps: [[5.0, 0.05], [5.0, 0.02]]}"),
                          20, "reference.turn_rate_rps.steps"),
    # two points at one time are a jump; the middle one of three was never used
    "points_three_at_one_time": (_mutate("speed_mps: 17.0", "speed_mps: {type: piecewise_linear,"
                                         " points: [[0, 17.0], [5, 16.0], [5, 18.0], [5, 17.0]]}"),
                                 19, "reference.speed_mps.points"),
    # two changes of one agent's point at one time: the first never took effect
    "changes_at_one_time": (_mutate("agents:\n", "  changes:\n"
                                    "    - {at_s: 20.0, agent: 2, main_m: [20.0, 0.0, 0.0]}\n"
                                    "    - {at_s: 20.0, agent: 2, main_m: [25.0, 0.0, 0.0]}\n"
                                    "agents:\n"), 31, "formation.changes[1].at_s"),
    # values no reference can have, which flew: backwards, underground, a rate in deg/s
    "reference_speed_negative": (_mutate("speed_mps: 17.0", "speed_mps: -17.0"), 19,
                                 "reference.speed_mps"),
    "reference_altitude_underground": (_mutate("  altitude_m: 100.0\nformation",
                                               "  altitude_m: {type: sine, amplitude: 150.0, "
                                               "angular_frequency_rps: 0.1, offset: 100.0}\n"
                                               "formation"), 21, "reference.altitude_m"),
    "speed_in_kmh": (_mutate("speed_mps: 17.0", "speed_mps: 61.2"), 19, "reference.speed_mps"),
    "turn_rate_in_degrees": (_mutate("amplitude: 0.05, angular_frequency_rps",
                                     "amplitude: 3.0, angular_frequency_rps"), 20,
                             "reference.turn_rate_rps"),
    # under the airframe's turn_rate_max_rps (0.5) but steeper than its autopilot banks
    # (bank_max_rad 0.6): 0.45 rad/s at 17 m/s flew off its points with no word why
    "turn_beyond_bank_limit": (_mutate("amplitude: 0.05, angular_frequency_rps",
                                       "amplitude: 0.45, angular_frequency_rps"), 20,
                               "reference.turn_rate_rps: the reference turns at 0.45 rad/s"),
    # 0.307 rad/s needs 38.6 deg of bank at 17 + 0.307 x 15 m/s (a point 15 m to the outer
    # side), under the 0.6 rad limit; the same point is 15 m behind, which adds 0.307 x 15 m/s
    # across the track: 22.1 m/s, 40.5 deg, which the check did not count
    "turn_beyond_bank_limit_offset_ahead": (
        _mutate("amplitude: 0.05, angular_frequency_rps", "amplitude: 0.307, angular_frequency_rps"),
        20, "reference.turn_rate_rps: the reference turns at 0.307 rad/s"),
    # 21 m/s, under the airframe's 22 m/s airspeed_max_mps, turning at up to 0.2 rad/s (38
    # deg of bank at the point's speed, under the 0.6 rad limit): the points 15 m aside fly
    # 21 + 0.2 x 15 = 24 m/s, which only the reference's own speed was checked against
    "turn_puts_a_point_past_airspeed_max": (
        _mutate("speed_mps: 17.0", "speed_mps: 21.0").replace(
            "amplitude: 0.05, angular_frequency_rps", "amplitude: 0.2, angular_frequency_rps"),
        20, "reference.turn_rate_rps: the reference turns at 0.2 rad/s"),
    # a misspelt required key was reported as the real one missing, on its mapping's line
    "misspelt_required_key": (_mutate("    initial: {north_m: -15.0, east_m: 0.0, altitude_m: "
                                      "100.0, heading_deg: 0.0, airspeed_mps: 17.0}",
                                      "    initial:\n      north_m: -15.0\n      eats_m: 0.0\n"
                                      "      altitude_m: 100.0\n      heading_deg: 0.0\n"
                                      "      airspeed_mps: 17.0"), 38,
                              "agents[1].initial.eats_m: unknown field (did you mean 'east_m'?)"),
    # a steps profile's tag is also one of its keys: its other keys' errors were put under
    # "steps" (reference.altitude_m.steps.initial), on the steps' line
    "steps_profile_misspelt_key": (_mutate("  altitude_m: 100.0\n", "  altitude_m:\n"
                                           "    type: steps\n    intial: 100.0\n"
                                           "    steps:\n      - [20.0, 120.0]\n"), 23,
                                   "reference.altitude_m.intial: unknown field"),
    "steps_profile_bad_initial": (_mutate("  altitude_m: 100.0\n", "  altitude_m:\n"
                                          "    type: steps\n    initial: high\n"
                                          "    steps:\n      - [20.0, 120.0]\n"), 23,
                                  "reference.altitude_m.initial: Input should be a valid number"),
    # an agent's block copied and not edited: two aircraft flew through each other, "completed"
    "two_agents_start_at_one_point": (_mutate("north_m: -40.0, east_m: 25.0",
                                              "north_m: -40.0, east_m: -25.0"), 40,
                                      "agents[2].initial: agent 3 starts at the same point as "
                                      "agent 1"),
    "two_agents_share_a_formation_point": (_mutate("{agent: 3, main_m: [-15.0, 15.0, 0.0]",
                                                   "{agent: 3, main_m: [-15.0, -15.0, 0.0]"), 28,
                                           "formation.offsets[2].main_m: agents 1 and 3 have "
                                           "the same formation point"),
    "change_onto_a_taken_point": (_mutate("agents:\n", "  changes:\n"
                                          "    - {at_s: 20.0, agent: 2, main_m: [-15.0, 15.0, 0.0]}\n"
                                          "agents:\n"), 30,
                                  "formation.changes[0].main_m: agents 2 and 3 have the same "
                                  "formation point from 20 s"),
    # a boolean given as text or a number validated (pydantic's bool takes "yes", "off", 0,
    # 1.0), where a quoted number is refused and the JSON Schema says "type": "boolean"
    "boolean_as_text": (BASE + 'termination: {continue_on_aircraft_loss: "yes"}\n', 45,
                        "termination.continue_on_aircraft_loss: Input should be a valid boolean"),
    "boolean_as_number": (BASE + "termination: {continue_on_aircraft_loss: 1}\n", 45,
                          "termination.continue_on_aircraft_loss: Input should be a valid "
                          "boolean"),
    "controller_boolean_as_text": (_mutate("    controller: {type: pid}",
                                           '    controller: {type: pid, orbit: {enabled: "off"}}'),
                                   33, "agents[0].controller.orbit.enabled: Input should be a "
                                       "valid boolean"),
    # a number (or a text of digits) was taken as Unix time, where the schema says a date-time
    "start_time_as_unix_time": (_mutate('start_time_utc: "2026-01-01T12:00:00Z"',
                                        "start_time_utc: 12345"), 14,
                                "start_time_utc: expected an ISO 8601 date and time"),
    "start_time_as_digits": (_mutate('start_time_utc: "2026-01-01T12:00:00Z"',
                                     'start_time_utc: "1767268800"'), 14,
                             "start_time_utc: expected an ISO 8601 date and time"),
    # a typed mapping without its type read "Unable to extract tag using discriminator 'type'"
    "fault_without_type": (BASE + "faults:\n  - {agent: 1, start_s: 1.0}\n", 46,
                           "faults[0].type: required field is missing"),
    "profile_without_type": (_mutate("{type: sine, amplitude", "{amplitude"), 20,
                             "reference.turn_rate_rps.type: required field is missing"),
    "controller_without_type": (_mutate("    controller: {type: pid}", "    controller: {}"),
                                33, "agents[0].controller.type: required field is missing"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scenario_is_one_clear_line(case: str, tmp_path: Path) -> None:
    text, line, field = CASES[case]
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    logs = tmp_path / "logs"
    logs.mkdir()
    existing = logs / "keep.mcap"
    existing.write_bytes(b"precious")
    for command in (["validate", str(bad)], ["run", str(bad), "--out", str(existing)]):
        proc = run_cli(command, cwd=tmp_path)
        assert proc.returncode == 2, (case, proc.stdout, proc.stderr)
        err = proc.stderr.strip()
        assert "Traceback" not in proc.stderr
        assert len(err.splitlines()) == 1, err
        assert str(bad) in err
        if line is not None:
            assert f"{bad}:{line}:" in err, err
        else:
            assert re.search(rf"{re.escape(str(bad))}:\d+:", err), err
        if field is not None:
            assert field in err, err
    assert sorted(p.name for p in logs.iterdir()) == ["keep.mcap"]
    assert existing.read_bytes() == b"precious"


def test_missing_file(tmp_path: Path) -> None:
    proc = run_cli(["run", str(tmp_path / "nope.yaml")], cwd=tmp_path)
    assert proc.returncode == 2
    assert "nope.yaml: file not found" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "logs").exists()


def test_shipped_scenarios_validate() -> None:
    paths = sorted(SCENARIOS.glob("*.yaml"))
    assert paths, f"no scenario found in {SCENARIOS}"  # an empty glob validated nothing
    for path in paths:
        proc = run_cli(["validate", str(path)])
        assert proc.returncode == 0, (path, proc.stderr)
        assert ": ok (" in proc.stdout


@pytest.mark.parametrize("given, got", [("[2.0, 0.0]", 2), ("[2.0]", 1), ("[]", 0)])
def test_a_vector_of_the_wrong_length_says_how_many_values(given: str, got: int,
                                                           tmp_path: Path) -> None:
    """A wind of two components named a third 'field' that was 'missing'
    (environment.wind_ned_mps[2]: required field is missing); it now says what the list
    needs, at the list."""
    bad = tmp_path / "wind.yaml"
    bad.write_text(_mutate("sensors:", f"environment: {{wind_ned_mps: {given}}}\nsensors:"))
    proc = run_cli(["validate", str(bad)], cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().endswith(
        f"{bad}:42: environment.wind_ned_mps: needs 3 values, got {got}"), proc.stderr


def test_a_point_left_by_a_removed_agent_may_be_taken(tmp_path: Path) -> None:
    """The shared-point check counts the agents still flying: taking over the point of an
    agent removed earlier is a formation change a fault study makes."""
    good = tmp_path / "good.yaml"
    good.write_text(_mutate("agents:\n", "  changes:\n"
                            "    - {at_s: 20.0, agent: 2, main_m: [-15.0, 15.0, 0.0]}\n"
                            "agents:\n") + "faults:\n  - {type: agent_removed, agent: 3, "
                            "start_s: 10.0}\ntermination: {continue_on_aircraft_loss: true}\n")
    proc = run_cli(["validate", str(good)], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("written, heading_deg", [("045", 45.0), ("090", 90.0), ("0o55", 45.0)])
def test_a_leading_zero_is_decimal(written: str, heading_deg: float, tmp_path: Path) -> None:
    """YAML 1.1 reads 045 as octal: a compass heading written with three digits flew 37 deg,
    and 090 (no octal digit 9) was refused as text "(remove the quotes)"."""
    good = tmp_path / "good.yaml"
    good.write_text(_mutate("  initial: {north_m: 0.0, east_m: 0.0, heading_deg: 0.0}",
                            f"  initial: {{north_m: 0.0, east_m: 0.0, heading_deg: {written}}}"))
    assert load_scenario(good).scenario.reference.initial.heading_deg == heading_deg


def test_minutes_and_seconds_are_not_a_number(tmp_path: Path) -> None:
    """YAML 1.1 reads 1:30 as 90 (base 60), which a reader of the file may take for 1.5 min,
    1 h 30 min or a typo; it is text, and text where a number belongs is refused."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(_mutate("duration_s: 100", "duration_s: 1:30"))
    with pytest.raises(ConfigError) as err:
        load_scenario(bad)
    assert str(err.value) == (f"{bad}:12: duration_s: Input should be a valid number, unable "
                              "to parse string as a number (got '1:30')")


@pytest.mark.parametrize("value", ['"no"', "0", "1", "1.0", '"off"', '"t"', '"true"'])
def test_a_set_boolean_must_be_a_boolean(value: str) -> None:
    """--set ...reference_is_obstacle='"no"' (or 0, 1.0, "off") validated with exit 0:
    pydantic read "no" as false and 1.0 as true."""
    scenario = SCENARIOS / "sine_hybrid.yaml"
    proc = run_cli(["validate", str(scenario),
                    "--set", f"agents.0.controller.reference_is_obstacle={value}"])
    assert proc.returncode == 2, (value, proc.stdout, proc.stderr)
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr
    assert len(err.splitlines()) == 1, err
    assert re.search(rf"{re.escape(str(scenario))}:\d+: agents\[0\]\.controller\."
                     r"reference_is_obstacle: Input should be a valid boolean", err), err


@pytest.mark.parametrize("value", ["true", "false"])
def test_a_set_yaml_boolean_stays_a_boolean(value: str) -> None:
    proc = run_cli(["validate", str(SCENARIOS / "sine_hybrid.yaml"),
                    "--set", f"agents.0.controller.reference_is_obstacle={value}",
                    "--set", f"termination.continue_on_aircraft_loss={value}"])
    assert proc.returncode == 0, proc.stderr


def test_yaml_booleans_and_date_times_stay_accepted(tmp_path: Path) -> None:
    """YAML's own booleans, and a start time quoted or not (PyYAML reads it unquoted as a
    timestamp), with a 'T' or a space, in any zone."""
    good = tmp_path / "good.yaml"
    good.write_text(_mutate('start_time_utc: "2026-01-01T12:00:00Z"',
                            "start_time_utc: 2026-01-01T14:00:00+02:00")
                    + "termination: {continue_on_aircraft_loss: true}\n")
    sc = load_scenario(good).scenario
    assert sc.start_time_utc == dt.datetime(2026, 1, 1, 12, tzinfo=dt.timezone.utc)
    assert sc.termination.continue_on_aircraft_loss is True
    good.write_text(_mutate('start_time_utc: "2026-01-01T12:00:00Z"',
                            'start_time_utc: "2026-01-01 12:00:00.5+00:00"')
                    + "termination: {continue_on_aircraft_loss: false}\n")
    sc = load_scenario(good).scenario
    assert sc.start_time_utc == dt.datetime(2026, 1, 1, 12, 0, 0, 500000, tzinfo=dt.timezone.utc)
    assert sc.termination.continue_on_aircraft_loss is False
