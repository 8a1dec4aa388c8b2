"""Scenarios the schema accepts that are physically extreme or odd (the origin on the
antimeridian, ...): each is either refused as bad input, or flies to a status whose figures
make sense. Short real flights of the shipped sine_pid scenario, varied."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from conftest import SCENARIOS, run_cli
from formation.frames import LocalFrame
from formation.interfaces import GeodeticOrigin


def _variant(tmp_path: Path, name: str, change) -> Path:
    doc = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    change(doc)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _fly(scenario: Path, *args: str, expect_rc: int = 0) -> dict:
    summary = scenario.with_suffix(".json")
    proc = run_cli(["run", str(scenario), "--no-progress", "--no-log", "--summary",
                    str(summary), *args])
    assert proc.returncode == expect_rc, proc.stderr
    return json.loads(summary.read_text())


def test_local_frame_across_the_antimeridian() -> None:
    """25 m east of an origin at longitude 180 is longitude -179.9998, and back 25 m east."""
    frame = LocalFrame(GeodeticOrigin(10.0, 180.0, 0.0))
    lat, lon, _ = frame.to_geodetic((0.0, 25.0, 0.0))
    assert -180.0 <= lon < -179.999
    north, east, _ = frame.to_ned(lat, lon, 0.0)
    assert abs(north) < 1e-6 and abs(east - 25.0) < 1e-6
    west = LocalFrame(GeodeticOrigin(10.0, -180.0, 0.0))
    lat, lon, _ = west.to_geodetic((0.0, -25.0, 0.0))
    assert 179.999 < lon <= 180.0
    assert abs(west.to_ned(lat, lon, 0.0)[1] + 25.0) < 1e-6


def test_origin_on_the_antimeridian_flies_as_anywhere_else(tmp_path: Path) -> None:
    """sine_pid with its origin moved to longitude 180 flies as it does at Brasilia's
    longitude (its agents straddle the antimeridian): the steady-state error was 38,577 km,
    the agents west of it taken for 40,000 km away."""
    def at(lon):
        return lambda d: d["origin"].update(longitude_deg=lon)

    here = _fly(_variant(tmp_path, "here", at(-47.8706)), "--duration", "5")
    there = _fly(_variant(tmp_path, "there", at(180.0)), "--duration", "5")
    assert there["status"] == "completed"
    assert abs(there["steady_state_error_m"] - here["steady_state_error_m"]) < 0.5
    assert abs(there["min_separation_m"] - here["min_separation_m"]) < 0.5


def test_a_wind_at_the_speed_of_sound_is_bad_input(tmp_path: Path) -> None:
    """A 1000 m/s wind validated and flew to "agent 1 lost: diverged", the health check's
    word for a numerical blow-up; it is now refused, one line naming file, line and field.
    A 100 m/s wind (a strong jet stream) still validates."""
    def wind(w):
        return lambda d: d.setdefault("environment", {}).update(wind_ned_mps=w)

    bad = _variant(tmp_path, "gale", wind([1000.0, 0.0, 0.0]))
    proc = run_cli(["validate", str(bad)])
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and "Traceback" not in line
    assert f"{bad}:" in line and "environment.wind_ned_mps" in line and "speed of sound" in line
    proc = run_cli(["run", str(bad), "--no-progress", "--out", str(tmp_path / "gale.mcap")])
    assert proc.returncode == 2 and not list(tmp_path.glob("gale.mcap*"))
    ok = run_cli(["validate", str(_variant(tmp_path, "jet", wind([0.0, 100.0, 0.0])))])
    assert ok.returncode == 0, ok.stderr


def test_a_start_too_high_to_trim_names_the_altitude_above_sea_level(tmp_path: Path) -> None:
    """sine_pid over an origin at 12,000 m MSL cannot trim; the error said "at 17.00 m/s,
    100 m", the agents' own altitude above ground, which flies anywhere lower: it now gives
    the altitude above sea level the air is thin at."""
    high = _variant(tmp_path, "high", lambda d: d["origin"].update(altitude_msl_m=12000.0))
    proc = run_cli(["validate", str(high)])
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and f"{high}:" in line and "agents[0].initial" in line
    assert "100 m above ground (12100 m MSL)" in line, line


def test_a_trim_blown_up_by_a_coarse_step_names_the_step(tmp_path: Path) -> None:
    """At integration_hz 2 the trim's model produces NaN at once; the error, which names
    agents[0].initial, gave no hint that the integration rate, not the start, was at fault."""
    def coarse(d):
        d["rates"] = dict(integration_hz=2, outer_loop_hz=1, radio_hz=1, log_hz=1, scene_hz=1)

    proc = run_cli(["validate", str(_variant(tmp_path, "coarse", coarse))])
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and "produced NaN integrated at 2 Hz" in line, line


def test_an_agent_placed_past_the_pole_is_bad_input(tmp_path: Path) -> None:
    """200 km north of an origin at 89 deg N is latitude 90.8: JSBSim folded it back to 89.2
    at the same longitude, and the run flew with agent 1 23 km from the origin instead of
    200 km (its error 23 km). Refused now, naming the field; 100 km north still flies."""
    def north(km):
        def change(d):
            d["origin"]["latitude_deg"] = 89.0
            d["agents"][0]["initial"]["north_m"] = km * 1000.0
        return change

    bad = _variant(tmp_path, "past", north(200))
    proc = run_cli(["validate", str(bad)])
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and f"{bad}:" in line and "agents[0].initial.north_m" in line
    assert "past the pole" in line
    ok = run_cli(["validate", str(_variant(tmp_path, "short", north(100)))])
    assert ok.returncode == 0, ok.stderr


def test_an_estimate_dead_reckoned_far_away_is_sent_not_a_traceback(tmp_path: Path) -> None:
    """Agent 1 without GPS from t = 0, dead-reckoning on an inertial velocity with 1e6 m/s of
    noise at a 1 Hz outer loop: within a few seconds its estimate is thousands of km off, and
    the radio's int32 altitude in millimetres overflowed (struct.error, a traceback). The
    fields now saturate; the flight ends with a status and a valid summary."""
    def drift(d):
        d["rates"] = dict(integration_hz=500, outer_loop_hz=1, radio_hz=1, log_hz=1, scene_hz=1)
        d["sensors"]["gps"] = dict(sigma_m=0.0, bandwidth_hz=5.0, velocity_sigma_mps=1e6)
        d["faults"] = [dict(type="gps_dropout", agent=1, start_s=0.0, end_s=100.0)]

    scenario = _variant(tmp_path, "drift", drift)
    s = _fly(scenario, "--duration", "20")
    assert s["status"] == "completed" and s["sim_time_s"] == 20.0
    assert s["per_agent"]["2"]["radio_packets_received"] > 0
    # the same estimate published to a ground station (GLOBAL_POSITION_INT, GPS_RAW_INT)
    s = _fly(scenario, "--duration", "20", "--mavlink", "udpout:127.0.0.1:14597")
    assert s["status"] == "completed" and s["sim_time_s"] == 20.0


def _topic_counts(mcap: Path, topics: list[str]) -> dict[str, int]:
    from mcap.reader import make_reader

    counts = dict.fromkeys(topics, 0)
    with open(mcap, "rb") as f:
        for _, channel, _ in make_reader(f).iter_messages(topics=topics):
            counts[channel.topic] += 1
    return counts


def test_the_scene_is_logged_at_scene_hz(tmp_path: Path) -> None:
    """/scene and /fleet/state come at scene_hz: scene_hz 4 with log_hz 10 gave 2 Hz (only
    ticks that were both every 25th and every 10th), scene_hz 5 with log_hz 2 gave 1 Hz
    (it is at most the log rate then: 2 Hz). 5 s of each."""
    def rates(log_hz, scene_hz):
        def change(d):
            d["rates"] = dict(integration_hz=500, outer_loop_hz=100, radio_hz=10,
                              log_hz=log_hz, scene_hz=scene_hz)
        return change

    for log_hz, scene_hz, want_hz in ((10, 4, 4), (2, 5, 2), (50, 10, 10)):
        scenario = _variant(tmp_path, f"scene{scene_hz}", rates(log_hz, scene_hz))
        mcap = tmp_path / f"scene{scene_hz}.mcap"
        proc = run_cli(["run", str(scenario), "--no-progress", "--duration", "5",
                        "--out", str(mcap)])
        assert proc.returncode == 0, proc.stderr
        want = 5 * want_hz
        assert _topic_counts(mcap, ["/scene", "/fleet/state"]) == {
            "/scene": want, "/fleet/state": want}, (log_hz, scene_hz)


def test_a_vanishing_gps_bandwidth_holds_one_draw(tmp_path: Path) -> None:
    """bandwidth_hz 1e-320 (positive, so valid) made the noise's hold period infinite and
    round() raised OverflowError: a traceback from validate and run. It now holds the first
    draw for the whole run, exactly as 1e-200 Hz does."""
    def bandwidth(hz):
        return lambda d: d["sensors"].update(gps=dict(sigma_m=3.0, bandwidth_hz=hz))

    tiny = _variant(tmp_path, "tiny", bandwidth(1e-320))
    proc = run_cli(["validate", str(tiny)])
    assert proc.returncode == 0, proc.stderr
    a = _fly(tiny, "--duration", "2")
    b = _fly(_variant(tmp_path, "small", bandwidth(1e-200)), "--duration", "2")
    assert a["status"] == "completed"
    assert a["steady_state_error_m"] == b["steady_state_error_m"]


def test_an_orbit_too_wide_to_fly_is_bad_input(tmp_path: Path) -> None:
    """orbit.turn_rate_fraction 1e-308 (valid: > 0) made the slow-reference orbit infinitely
    wide: its guidance was NaN and all three aircraft were "lost: nan" at the first tick (a
    ZeroDivisionError traceback at 5e-324). Refused now, naming the field; 1e-3 still flies."""
    def fraction(f):
        def change(d):
            d["reference"]["speed_mps"] = 0.0  # the orbit flies
            for a in d["agents"]:
                a["controller"]["orbit"] = {"turn_rate_fraction": f}
        return change

    for f in (1e-308, 5e-324):
        bad = _variant(tmp_path, "wide", fraction(f))
        proc = run_cli(["validate", str(bad)])
        assert proc.returncode == 2, proc.stderr
        line = proc.stderr.strip()
        assert "\n" not in line and f"{bad}:" in line
        assert "agents[0].controller.orbit.turn_rate_fraction" in line and "1000 km" in line
    s = _fly(_variant(tmp_path, "narrow", fraction(1e-3)), "--duration", "3")
    assert s["status"] == "completed"
