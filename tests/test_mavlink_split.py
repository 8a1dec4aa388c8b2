"""Split mode on loopback: the simulator exposes GUIDED vehicles, ``formation fly`` runs the
outer loop in another process and knows the aircraft only through MAVLink.

Tolerances of the comparison with the in-process run, and why they are not zero: the split
outer loop steps at 10 Hz (in-process: 100 Hz), its commands reach the aircraft 1-3 outer
ticks after the sample they were computed from (in-process: the same tick), its turn rate
travels as a heading target + lateral-acceleration limit, and positions are quantised to
1e-7 deg / 1 mm. Measured on sine_pid over 40 s: per-agent steady-state, RMS and final errors
within 0.05 m, minimum separation within 0.05 m, join time within 0.05 s. The tolerances
below are ten times that and more; they still catch a controller input the companion fails
to reproduce (a missing formation-point velocity cost 1.5 m of steady-state error).
"""

from __future__ import annotations

import itertools
import json
import re
import time
from collections import defaultdict
from pathlib import Path

import pytest
from pymavlink import mavutil

from conftest import SCENARIOS, run_cli
from formation.frames import heading_rate_from_body_rates, wrap_pi
from mavlink_support import LOOPBACK, fly_popen, formation_popen, free_udp_port, heard

mav = mavutil.mavlink
DURATION_S = 40
ERROR_TOL_M = 0.5
SEPARATION_TOL_M = 1.0
JOIN_TOL_S = 0.5


def _flew_every_step(f: dict, steps: int, commands_per_step: int = 9) -> None:
    """fly stepped (nearly) every control instant and sent three targets per aircraft each.

    A companion that falls behind (descheduled on a busy machine) skips to the newest sample
    instead of flying stale steps, and counts what it skipped: a few steps may go so, and on a
    host stalled for seconds (a CI run 15 % slower than usual: 341 of 400 steps flown, 86 of
    100 at 4x) up to a quarter, if nearly all of those were counted as skipped."""
    _stepped_enough(f, steps)
    assert f["commands_sent"] == commands_per_step * f["control_steps"]


def _stepped_enough(f: dict, steps: int) -> None:
    """:func:`_flew_every_step`'s count of the steps flown (fly's summary ``f``)."""
    flown, skipped = f["control_steps"], f["skipped_steps"]
    assert flown <= steps, (flown, steps)
    assert flown >= 0.95 * steps or (flown >= 0.75 * steps and
                                     skipped >= 0.9 * (steps - flown)), (flown, skipped, steps)


def _wait(proc, timeout_s: float) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except Exception:
        proc.kill()
        out, err = proc.communicate()
        raise
    return proc.returncode, out, err


def test_split_mode_flies_sine_pid_like_the_in_process_run(tmp_path):
    scenario = str(SCENARIOS / "sine_pid.yaml")
    r = run_cli(["run", scenario, "--duration", str(DURATION_S), "--no-log", "--no-progress",
                 "--summary", str(tmp_path / "inproc.json")], timeout=120)
    assert r.returncode == 0, r.stderr
    port = free_udp_port()
    sim = formation_popen(["run", scenario, "--duration", str(DURATION_S), "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-log",
                           "--no-progress", "--summary", str(tmp_path / "split.json")])
    time.sleep(0.5)
    # 4x, not faster: a control step is then 25 ms of wall time, so a companion descheduled
    # for a while on a busy machine still answers within the step
    fly = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration",
                     str(DURATION_S), "--summary", str(tmp_path / "fly.json")])
    rc_fly, out_fly, err_fly = _wait(fly, 120)
    rc_sim, _, err_sim = _wait(sim, 60)
    assert rc_sim == 0, err_sim
    assert rc_fly == 0, (out_fly, err_fly)
    a = json.loads((tmp_path / "inproc.json").read_text())
    b = json.loads((tmp_path / "split.json").read_text())
    f = json.loads((tmp_path / "fly.json").read_text())
    # the companion flew every step and ArduPlane-style checks accepted every target
    _flew_every_step(f, DURATION_S * 10)
    assert f["acks_rejected"] == 0
    assert f["acks_accepted"] >= f["commands_sent"] - 9  # the last step's acks may be in flight
    # ... and counts the guided targets' answers only (SET_MESSAGE_INTERVAL's were in it)
    assert f["acks_accepted"] <= f["commands_sent"] + f["targets_resent"]
    m = re.search(r"(\d+) guided commands(?: \(and (\d+) resent\))?, (\d+) accepted", out_fly)
    assert m, out_fly
    assert int(m[3]) == f["acks_accepted"] <= int(m[1]) + int(m[2] or 0)
    assert b["status"] == "completed" and b["sim_time_s"] == pytest.approx(DURATION_S)
    _figures_agree(a, b)


def _figures_agree(a: dict, b: dict, *, keys=("steady_state_error_m", "rms_error_m",
                                                "final_error_m"), join: bool = True) -> None:
    """Summaries ``a`` (the simulator alone) and ``b`` (split) tell the same flight: minimum
    separation, join time (``join``) and each agent's ``keys``, within the tolerances above."""
    assert abs(a["min_separation_m"] - b["min_separation_m"]) < SEPARATION_TOL_M
    if join:
        assert a["join_time_s"] is not None and b["join_time_s"] is not None
        assert abs(a["join_time_s"] - b["join_time_s"]) < JOIN_TOL_S
    for aid in ("1", "2", "3"):
        pa, pb = a["per_agent"][aid], b["per_agent"][aid]
        for key in keys:
            assert abs(pa[key] - pb[key]) < ERROR_TOL_M, (aid, key, pa[key], pb[key])


def _simulator_with_ground_station(scenario: str, duration_s: str):
    """The simulator's vehicles at 2x on a free port, its telemetry to a pymavlink ground
    station: (simulator process, vehicles port, ground station)."""
    port, gcs_port = free_udp_port(), free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:{gcs_port}", source_system=255)
    sim = formation_popen(["run", scenario, "--duration", duration_s, "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--mavlink", f"udpout:{LOOPBACK}:{gcs_port}",
                           "--realtime", "2", "--no-log", "--no-progress"])
    time.sleep(0.5)
    return sim, port, gcs


def test_failsafe_loiter_when_the_companion_stops(tmp_path):
    """fly stops at 4 s; 3 s of simulated silence later every aircraft is in LOITER, says so,
    circles inside its turn-rate limit; a second fly with --engage joins the flight in
    progress, puts them back in GUIDED and flies them to the end. At 2x real time the second
    fly has ~6 s of wall time to start, plenty even on a busy machine."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    sim, port, gcs = _simulator_with_ground_station(scenario, "20")
    fly = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration", "4"])
    msgs = defaultdict(lambda: defaultdict(list))
    order = defaultdict(list)  # per aircraft, every message in arrival order
    fly2 = None
    loiter_seen = None
    try:
        for m in heard(gcs, sim, 90.0):
            msgs[m.get_srcSystem()][m.get_type()].append(m)
            order[m.get_srcSystem()].append(m)
            if loiter_seen is None and m.get_type() == "HEARTBEAT" and \
                    m.get_srcSystem() == 1 and m.custom_mode == mav.PLANE_MODE_LOITER:
                loiter_seen = time.monotonic()
            # let them circle for 1 s of wall time (2 s simulated) before taking them back
            if fly2 is None and loiter_seen is not None and time.monotonic() > loiter_seen + 1.0:
                fly2 = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}",
                                  "--duration", "20", "--engage", "--summary",
                                  str(tmp_path / "fly2.json")])
        rc_fly, out_fly, err_fly = _wait(fly, 30)
        assert fly2 is not None, "no LOITER seen"
        # 60 s: under a load average of ~5 on two cores it once took over 30 to end
        rc_fly2, out_fly2, err_fly2 = _wait(fly2, 60)
        rc_sim, _, err_sim = _wait(sim, 30)
    finally:
        for p in (fly, fly2, sim):
            if p is not None and p.poll() is None:
                p.kill()
        gcs.close()
    assert rc_fly == 0, err_fly
    assert rc_fly2 == 0, (out_fly2, err_fly2)
    assert rc_sim == 0, err_sim
    f2 = json.loads((tmp_path / "fly2.json").read_text())
    assert f2["acks"][f"{mav.MAV_CMD_DO_SET_MODE}:{mav.MAV_RESULT_ACCEPTED}"] == 3
    assert f2["acks_rejected"] == 0 and f2["control_steps"] >= 20
    for aid in (1, 2, 3):
        v = msgs[aid]
        modes = [h.custom_mode for h in v["HEARTBEAT"]]
        loiter = modes.index(mav.PLANE_MODE_LOITER)
        assert set(modes[:loiter]) == {mav.PLANE_MODE_GUIDED}, modes
        assert modes[-1] == mav.PLANE_MODE_GUIDED, modes  # re-engaged
        texts = [s.text for s in v["STATUSTEXT"]]
        assert any(t.startswith("Mode LOITER: no guided target") for t in texts), texts
        assert "Mode GUIDED: mode change requested" in texts, texts
        # LOITER: a steady right-hand turn at cruise/60 m, capped at half the 0.5 rad/s limit:
        # the ATTITUDEs between the two announcements (stream order), 1 s of roll-in skipped
        seq = order[aid]
        i_loiter = next(i for i, x in enumerate(seq) if x.get_type() == "STATUSTEXT"
                        and x.text.startswith("Mode LOITER"))
        i_guided = next(i for i, x in enumerate(seq) if x.get_type() == "STATUSTEXT"
                        and x.text.startswith("Mode GUIDED"))
        att = [x for x in seq[i_loiter:i_guided] if x.get_type() == "ATTITUDE"]
        circling = [x.yawspeed for x in att if x.time_boot_ms > att[0].time_boot_ms + 1000]
        assert len(circling) > 10 and all(0.15 < w < 0.5 for w in circling), circling
        # ATTITUDE's rates are body rates, as ArduPlane's gyros: banked ~25 deg, the yaw
        # rate r is below the heading's rate (~cos(roll) of it), which comes back from q and
        # r (the yaw angles' differences between messages say what it is)
        steady = [x for x in att if x.time_boot_ms > att[0].time_boot_ms + 1000]
        for a, b in zip(steady, steady[1:]):
            heading_rate = wrap_pi(b.yaw - a.yaw) / ((b.time_boot_ms - a.time_boot_ms) / 1e3)
            from_gyros = heading_rate_from_body_rates(b.roll, b.pitch, b.pitchspeed, b.yawspeed)
            assert from_gyros == pytest.approx(heading_rate, rel=0.03), (a, b)
            assert b.yawspeed < 0.95 * from_gyros, b   # the bank is real, not a level turn
        speeds = [h.airspeed for h in v["VFR_HUD"]]
        assert speeds and all(12.5 < s < 23.0 for s in speeds), speeds  # none heard: no check


def test_split_mode_over_tcp(tmp_path):
    """The same architecture over TCP (simulator listens, the companion connects)."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    port = free_udp_port()  # the same number is free for TCP on a quiet loopback, or near enough
    sim = formation_popen(["run", scenario, "--duration", "10", "--vehicles",
                           f"tcpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-log",
                           "--no-progress", "--summary", str(tmp_path / "split.json")])
    time.sleep(0.5)
    fly = fly_popen([scenario, "--mavlink", f"tcp:{LOOPBACK}:{port}", "--duration", "10",
                     "--summary", str(tmp_path / "fly.json")])
    rc_fly, out_fly, err_fly = _wait(fly, 60)
    rc_sim, _, err_sim = _wait(sim, 60)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    f = json.loads((tmp_path / "fly.json").read_text())
    _flew_every_step(f, 100)
    assert f["acks_rejected"] == 0
    assert f["acks_accepted"] >= f["commands_sent"] - 9


def test_fly_bad_input_and_no_aircraft():
    scenario = str(SCENARIOS / "sine_pid.yaml")
    for args, expect in (([scenario, "--mavlink", "udpout:nohost"], "not SCHEME:HOST:PORT"),
                         ([scenario, "--mavlink", "udpout:127.0.0.1:65536"], "out of range"),
                         ([scenario, "--mavlink", f"udpout:{LOOPBACK}:14550", "--rate", "0"],
                          "--rate"),
                         ([scenario, "--mavlink", f"udpout:{LOOPBACK}:14550",
                           "--source-system", "2"], "--source-system"),
                         ([scenario, "--mavlink", f"udpout:{LOOPBACK}:14550", "--agent", "9"],
                          "--agent"),
                         # checked before the flight, not when it is over
                         ([scenario, "--mavlink", f"udpout:{LOOPBACK}:14550", "--summary",
                           str(SCENARIOS)], "is a directory")):
        rc, out, err = _wait(fly_popen(args), 60)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and expect in err, (args, err)
    # nobody there: a clear failure after --wait, not a hang
    rc, out, err = _wait(fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{free_udp_port()}",
                                    "--wait", "1"]), 60)
    assert rc == 1 and "no telemetry from aircraft [1, 2, 3]" in out, (out, err)


def test_fly_summary_never_replaces_the_scenario(tmp_path):
    """``--summary`` naming the scenario flew (or waited for aircraft) and then replaced the
    scenario file with the summary JSON."""
    import shutil

    scenario = tmp_path / "s.yaml"
    shutil.copy(SCENARIOS / "sine_pid.yaml", scenario)
    before = scenario.read_bytes()
    rc, out, err = _wait(fly_popen([str(scenario), "--mavlink",
                                    f"udpout:{LOOPBACK}:{free_udp_port()}", "--wait", "1",
                                    "--summary", str(scenario)]), 60)
    assert rc == 2 and len(err.strip().splitlines()) == 1, (rc, out, err)
    assert "--summary" in err and "refusing to overwrite" in err, err
    assert scenario.read_bytes() == before


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_fly_unwritable_summary_is_refused_before_the_flight():
    """An unwritable ``--summary`` (in /proc, where not even root creates files) was only
    found when fly wrote it after the whole flight (or after --wait), losing the counters;
    docs/mavlink.md promises it as bad input before the flight, as ``formation run`` does."""
    summary = Path("/proc/formation-fly-summary.json")
    rc, out, err = _wait(fly_popen([str(SCENARIOS / "sine_pid.yaml"), "--mavlink",
                                    f"udpout:{LOOPBACK}:{free_udp_port()}", "--wait", "5",
                                    "--summary", str(summary)]), 60)
    assert rc == 2 and len(err.strip().splitlines()) == 1, (rc, out, err)
    assert "--summary" in err and "no telemetry" not in out, (out, err)


def test_split_mode_on_the_companions_own_clock(tmp_path):
    """``--clock local`` (as against real aircraft): scenario time from fly's monotonic clock,
    the simulator paced at 1x, positions carried forward by their TIMESYNC-measured age (on
    average 50 ms: fly's steps are not aligned with the samples). Wall-clock jitter reaches
    the controllers, so the tolerance is looser than with the vehicles' clock (measured over
    12 s: within 0.5 m, 1.4 m without the age correction; over 8 s, idle or with both cores
    busy: within 0.4 m).

    A simulator stalled by the host falls behind the wall clock for good, so fly's reference
    runs that far ahead of the aircraft (a 1.5 s stall: 7.8 m off; a CI run's 2.8 m is about
    a 0.5 s one): the comparison then holds nothing about fly, and the flight is flown again,
    up to three times in all. The simulator's ``realtime_behind_s`` tells it."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    duration = "8"
    r = run_cli(["run", scenario, "--duration", duration, "--no-log", "--no-progress",
                 "--summary", str(tmp_path / "inproc.json")], timeout=120)
    assert r.returncode == 0, r.stderr
    behind = []
    for attempt in range(3):
        port = free_udp_port()
        sim = formation_popen(["run", scenario, "--duration", duration, "--vehicles",
                               f"udpin:{LOOPBACK}:{port}", "--realtime", "1", "--no-log",
                               "--no-progress", "--summary", str(tmp_path / "split.json")])
        time.sleep(0.5)
        fly = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration",
                         duration, "--clock", "local", "--summary", str(tmp_path / "fly.json")])
        rc_fly, out_fly, err_fly = _wait(fly, 60)
        rc_sim, _, err_sim = _wait(sim, 60)
        assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
        b = json.loads((tmp_path / "split.json").read_text())
        if b["realtime_behind_s"] == 0.0:
            break
        behind.append(b["realtime_behind_s"])
    else:
        pytest.fail(f"the simulator fell behind real time in every flight: {behind} s")
    f = json.loads((tmp_path / "fly.json").read_text())
    _flew_every_step(f, 80)
    assert f["acks_rejected"] == 0
    assert sorted(f["timesync_rtt_ms"]) == ["1", "2", "3"]
    # fly leaves out an aircraft whose samples it never aged: an empty figure checked nothing
    assert sorted(f["sample_age_ms"]) == ["1", "2", "3"], f["sample_age_ms"]
    assert all(0.0 < age < 150.0 for age in f["sample_age_ms"].values()), f["sample_age_ms"]
    a = json.loads((tmp_path / "inproc.json").read_text())
    for aid in ("1", "2", "3"):
        for key in ("rms_error_m", "final_error_m"):
            assert abs(a["per_agent"][aid][key] - b["per_agent"][aid][key]) < 1.5, (
                aid, key, behind)


def _fly_against_simulator(scenario: Path, duration_s: str, tmp_path: Path, *,
                           realtime: str = "4", fly_args: tuple[str, ...] = ()):
    """The simulator's vehicles and one fly for the whole fleet over loopback (with
    ``fly_args``), both given ``duration_s``; their summaries go to ``tmp_path``/split.json
    and fly.json. Returns (fly's exit code, stdout, stderr), (the simulator's)."""
    port = free_udp_port()
    sim = formation_popen(["run", str(scenario), "--duration", duration_s, "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", realtime, "--no-log",
                           "--no-progress", "--summary", str(tmp_path / "split.json")])
    time.sleep(0.5)
    fly = fly_popen([str(scenario), "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration",
                     duration_s, "--summary", str(tmp_path / "fly.json"), *fly_args])
    return _wait(fly, 60), _wait(sim, 60)


def _split_flight(scenario: Path, duration_s: str, tmp_path: Path, *, realtime: str = "4",
                  fly_args: tuple[str, ...] = ()):
    """:func:`_fly_against_simulator` flown to the end; both must exit 0. Returns fly's
    summary, its stderr and the simulator's summary."""
    (rc_fly, _, err_fly), (rc_sim, _, err_sim) = _fly_against_simulator(
        scenario, duration_s, tmp_path, realtime=realtime, fly_args=fly_args)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    return (json.loads((tmp_path / "fly.json").read_text()), err_fly,
            json.loads((tmp_path / "split.json").read_text()))


def test_split_mode_runs_the_hybrid_dec_pomdp_branch(tmp_path):
    """sine_hybrid with agent 3 starting 7 m from agent 2: the companion's hybrid controller
    hands agent 3 to the Dec-POMDP at once; its action accelerations travel as guided targets,
    every one of which the vehicle accepts (the controller's clipping matches the limits)."""
    import yaml

    d = yaml.safe_load((SCENARIOS / "sine_hybrid.yaml").read_text())
    for a in d["agents"]:
        a["controller"]["policy"] = str(SCENARIOS / a["controller"]["policy"])
    d["agents"][2]["initial"].update(north_m=-15.0, east_m=7.0)
    scenario = tmp_path / "close.yaml"
    scenario.write_text(yaml.safe_dump(d))
    f, err_fly, b = _split_flight(scenario, "8", tmp_path, realtime="8")
    assert f["decpomdp_takeovers"] >= 1
    assert "agent 3 Dec-POMDP avoidance engaged" in err_fly
    _flew_every_step(f, 80)
    assert f["acks_rejected"] == 0
    assert b["status"] == "completed" and b["min_separation_m"] > 3.0


def test_fly_carries_on_when_an_aircraft_is_lost(tmp_path):
    """agent 3 removed at 4 s (the others fly on): its positions stop while its heartbeat goes
    on; fly must keep stepping the other two at full rate, not wait for agent 3 every step."""
    import yaml

    d = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    d["faults"] = [{"type": "agent_removed", "agent": 3, "start_s": 4.0}]
    d["termination"] = {"continue_on_aircraft_loss": True}
    scenario = tmp_path / "lost.yaml"
    scenario.write_text(yaml.safe_dump(d))
    f, err_fly, b = _split_flight(scenario, "12", tmp_path)
    assert "aircraft 3: agent 3 lost: removed by scenario" in err_fly
    steps = f["control_steps"]
    _stepped_enough(f, 120)
    assert f["acks_rejected"] == 0
    # 3 aircraft x 3 commands for the first 4 s (40 steps), then 2 x 3
    assert 2 * 3 * steps + 3 * 35 <= f["commands_sent"] <= 2 * 3 * steps + 3 * 41
    assert b["per_agent"]["3"]["lost"]["cause"] == "removed by scenario"
    assert b["per_agent"]["1"]["lost"] is None and b["per_agent"]["2"]["lost"] is None


def test_fly_hears_neighbours_through_the_scenarios_radio(tmp_path):
    """The companion's neighbours come through the simulator's inter-agent radio model, faults
    included: agent 2 silent for the whole flight, agent 3 for 4-8 s, 30 % packet loss."""
    import yaml

    d = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    d["faults"] = [{"type": "radio_silent", "agent": 2, "start_s": 0.0, "end_s": 100.0},
                   {"type": "radio_silent", "agent": 3, "start_s": 4.0, "end_s": 8.0}]
    d["radio"] = {"loss_probability": 0.3, "latency_s": 0.0}
    scenario = tmp_path / "radio.yaml"
    scenario.write_text(yaml.safe_dump(d))
    f, _, _ = _split_flight(scenario, "12", tmp_path)
    _stepped_enough(f, 120)
    radio = f["radio"]
    heard = radio["delivered"]
    # a silent agent neither sends nor receives
    assert heard["2"] == {} and "2" not in heard["1"] and "2" not in heard["3"], heard
    # 1 <-> 3: a sample each per step, except while 3 is silent (40 of 120 steps)
    attempts = heard["1"]["3"] + heard["3"]["1"] + radio["dropped"]
    assert 0.9 * 160 <= attempts <= 164, radio
    assert 0.15 <= radio["dropped"] / attempts <= 0.45, radio


def test_fly_on_its_own_clock_dates_neighbours_on_that_clock():
    """--clock local: an autopilot's time_boot_ms counts from its power-on, not from the
    flight's t = 0. The neighbour a controller sees must be dated on the step's clock (its
    position carried there), or it is extrapolated by the autopilots' uptime."""
    import argparse

    from formation.frames import ned_to_geodetic
    from formation.mavlink import fly
    from formation.scenario import load_scenario

    parser = argparse.ArgumentParser()
    fly.configure(parser)
    scenario = SCENARIOS / "sine_pid.yaml"
    args = parser.parse_args([str(scenario), "--mavlink", f"udpout:{LOOPBACK}:{free_udp_port()}",
                              "--clock", "local"])
    flight = fly._Flight(args)
    origin = flight.origin
    uptime_s = 600.0  # the autopilots were powered on ten minutes before the flight
    t = 10.0
    now_ns = time.monotonic_ns()
    vehicles = []
    for aid, (n, e) in {1: (0.0, 0.0), 2: (30.0, 0.0), 3: (0.0, 30.0)}.items():
        lat, lon, alt = ned_to_geodetic(origin, (n, e, -100.0))
        v = fly._Vehicle(aid, 0)
        _heard(v, int((uptime_s + t) * 1000), lat, lon, alt)
        # TIMESYNC put this sample 50 ms in our past
        v.clock_offset_ns = v.gpi.time_boot_ms * 1e6 - (now_ns - 50e6)
        vehicles.append(v)
    flight.step(t, vehicles)
    heard = flight.link.radios[1].radio.neighbours(t, load_scenario(scenario).scenario
                                                   .radio.stale_after_s)
    assert [m.sender_id for m in heard] == [2, 3]
    for m in heard:
        assert m.sent_time_s == t  # not the autopilot's 610 s
        # carried forward ~50 ms on 17 m/s north, not by the uptime
        assert 0.5 < m.position_ned_m[0] - {2: 30.0, 3: 0.0}[m.sender_id] < 1.5, m
    for tr in flight.transports:
        tr.close()


def _heard(v, time_boot_ms: int, lat: float, lon: float, alt: float) -> None:
    """fly's vehicle ``v`` hears one tick's telemetry: at (lat, lon, alt), flying north at
    17 m/s."""
    v.keep_position(mav.MAVLink_global_position_int_message(
        time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        100000, 1700, 0, 0, 0))
    v.keep_attitude(mav.MAVLink_attitude_message(time_boot_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    v.keep_hud(mav.MAVLink_vfr_hud_message(17.0, 17.0, 0, 50, alt, 0.0))


def _radio_sends(tmp_path: Path, radio_hz: int, rate_hz: float, duration_s: float) -> int:
    """What fly puts on the inter-agent radio in ``duration_s`` of steps at ``rate_hz``, each
    with a new sample from all three aircraft stamped a few ms off the step grid (as the
    vehicles' own clocks stamp them)."""
    import argparse

    import yaml

    from formation.frames import ned_to_geodetic
    from formation.mavlink import fly

    d = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    d["rates"]["radio_hz"] = radio_hz
    scenario = tmp_path / f"radio{radio_hz}.yaml"
    scenario.write_text(yaml.safe_dump(d))
    parser = argparse.ArgumentParser()
    fly.configure(parser)
    args = parser.parse_args([str(scenario), "--mavlink", f"udpout:{LOOPBACK}:{free_udp_port()}",
                              "--rate", str(rate_hz)])
    flight = fly._Flight(args)
    vehicles = [fly._Vehicle(aid, 0) for aid in (1, 2, 3)]
    jitter_s = itertools.cycle([0.003, -0.004, 0.0, -0.002, 0.004])
    for k in range(int(round(duration_s * rate_hz))):
        t = round(k / rate_hz + next(jitter_s), 3)
        for v in vehicles:
            lat, lon, alt = ned_to_geodetic(flight.origin, (17.0 * t, 30.0 * v.sysid, -100.0))
            _heard(v, int(round(t * 1000)), lat, lon, alt)
        flight.step(t, vehicles)
    for tr in flight.transports:
        tr.close()
    return flight.link.sent


@pytest.mark.parametrize("radio_hz, rate_hz, per_aircraft", [
    (10, 10.0, 20), (5, 10.0, 10), (10, 20.0, 20), (10, 15.0, 20), (20, 10.0, 20)])
def test_fly_puts_samples_on_the_radio_at_the_scenarios_radio_hz(
        tmp_path, radio_hz, rate_hz, per_aircraft):
    """2 s of steps: the radio carries each aircraft's newest sample radio_hz times a second
    as the simulator's does, not once per control step (--rate 20 made it 20 Hz against the
    scenario's 10); a radio faster than the telemetry carries every sample, once."""
    assert _radio_sends(tmp_path, radio_hz, rate_hz, 2.0) == 3 * per_aircraft


def _flight(*extra: str):
    """fly's companion state for sine_pid, as the CLI builds it (nothing is flown)."""
    import argparse

    from formation.mavlink import fly

    parser = argparse.ArgumentParser()
    fly.configure(parser)
    return fly._Flight(parser.parse_args(
        [str(SCENARIOS / "sine_pid.yaml"), "--mavlink", f"udpout:{LOOPBACK}:{free_udp_port()}",
         *extra]))


def test_a_guided_command_the_firmware_lacks_is_said_at_once(capsys):
    """ArduPlane built without AP_PLANE_OFFBOARD_GUIDED_SLEW_ENABLED (the minimized builds of
    1 MB boards) answers every GUIDED_CHANGE_* UNSUPPORTED: nothing flies, and only the
    summary's counts said so at the end. Now one line per aircraft and command, at the first
    such answer; a DENIED target (out of range) is not that."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    flight = _flight()
    sender = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mav2.MAVLink(None)

    def ack(command: int, result: int) -> None:
        wire = sender.command_ack_encode(command, result, 0, 0, 0, 0).pack(sender)
        (m,) = parser.parse_buffer(wire)
        flight._handle(0, m, time.monotonic())

    ack(mav.MAV_CMD_GUIDED_CHANGE_SPEED, mav.MAV_RESULT_DENIED)
    assert "unsupported" not in capsys.readouterr().err
    for _ in range(3):
        ack(mav.MAV_CMD_GUIDED_CHANGE_SPEED, mav.MAV_RESULT_UNSUPPORTED)
        ack(mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_RESULT_UNSUPPORTED)
    lines = capsys.readouterr().err.splitlines()
    assert lines == [
        "aircraft 1: MAV_CMD_GUIDED_CHANGE_SPEED is unsupported by its firmware (built without "
        "AP_PLANE_OFFBOARD_GUIDED_SLEW_ENABLED, as ArduPlane's minimized builds for 1 MB boards "
        "are): fly's targets cannot steer it",
        "aircraft 1: MAV_CMD_GUIDED_CHANGE_HEADING is unsupported by its firmware (built without "
        "AP_PLANE_OFFBOARD_GUIDED_SLEW_ENABLED, as ArduPlane's minimized builds for 1 MB boards "
        "are): fly's targets cannot steer it"], lines
    assert flight.acks[(mav.MAV_CMD_GUIDED_CHANGE_SPEED, mav.MAV_RESULT_UNSUPPORTED)] == 3


def test_fly_follows_an_autopilot_clock_that_jumps():
    """TIMESYNC keeps the fastest of the recent round trips, and forgets the old clock at once
    when a reply cannot be reconciled with it (an autopilot that rebooted): before, the
    fastest round trip of the whole flight was kept, and after a reboot every sample was
    carried forward by the 0.5 s limit for the rest of the flight."""
    from formation.mavlink import fly

    flight = _flight("--clock", "local")
    v = fly._Vehicle(1, 0)

    def reply(vehicle_ns: float, rtt_ms: float) -> None:
        ts1 = time.monotonic_ns() - int(rtt_ms * 1e6)
        flight._timesync_sent.append(ts1)
        flight._timesync_reply(v, mav.MAVLink_timesync_message(int(vehicle_ns), ts1))

    up_s = 2600.0  # the autopilot's clock at our t0
    t0 = time.monotonic_ns()
    reply(up_s * 1e9 + (time.monotonic_ns() - t0), 20.0)
    first = v.clock_offset_ns
    for _ in range(30):  # slower round trips later: the offset holds within them
        reply(up_s * 1e9 + (time.monotonic_ns() - t0), 25.0)
    assert abs(v.clock_offset_ns - first) < 20e6
    # the autopilot reboots: its clock restarts near 0
    reply(1.0e9, 25.0)
    assert abs(v.clock_offset_ns - (1.0e9 - time.monotonic_ns())) < 50e6
    # and ages come out right again: a sample stamped 50 ms ago is 50 ms old
    now_ns = time.monotonic_ns()
    v.gpi = mav.MAVLink_global_position_int_message(
        int((now_ns + v.clock_offset_ns) / 1e6) - 50, 0, 0, 0, 0, 0, 0, 0, 0)
    assert 0.0 < flight._sample_age_s(v, now_ns) < 0.2
    for tr in flight.transports:
        tr.close()


def test_fly_on_its_own_clock_skips_the_steps_a_stall_missed(tmp_path):
    """--clock local: a companion stopped for 1.5 s (a loaded computer) runs the step due
    when it comes back, not the 15 it missed back to back onto the radio."""
    import signal

    scenario = str(SCENARIOS / "sine_pid.yaml")
    port = free_udp_port()
    sim = formation_popen(["run", scenario, "--duration", "6", "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "1", "--no-log",
                           "--no-progress"])
    time.sleep(0.5)
    fly = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration", "6",
                     "--clock", "local", "--summary", str(tmp_path / "fly.json")])
    time.sleep(3.0)
    fly.send_signal(signal.SIGSTOP)
    time.sleep(1.5)
    fly.send_signal(signal.SIGCONT)
    rc_fly, out_fly, err_fly = _wait(fly, 60)
    rc_sim, _, err_sim = _wait(sim, 60)
    assert rc_fly == 0, err_fly
    f = json.loads((tmp_path / "fly.json").read_text())
    assert f["skipped_steps"] >= 10, f
    assert f["control_steps"] + f["skipped_steps"] <= 61, f


def test_fly_stops_when_the_vehicles_clock_restarts(tmp_path):
    """--clock vehicle: scenario time is the vehicles' clock, so a simulator started again
    under a running fly is a failure with its reason, not a silent pause of the commands
    until the new clock catches up with the old."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    port = free_udp_port()
    argv = ["run", scenario, "--duration", "60", "--vehicles", f"udpin:{LOOPBACK}:{port}",
            "--realtime", "4", "--no-log", "--no-progress"]
    first = formation_popen(argv)
    time.sleep(0.5)
    fly = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration", "60"])
    time.sleep(4.0)
    first.kill()
    first.wait()
    second = formation_popen(argv)
    try:
        rc_fly, out_fly, err_fly = _wait(fly, 60)
    finally:
        second.kill()
        second.communicate()
    assert rc_fly == 1, (out_fly, err_fly)
    assert "clock went back" in out_fly and "start fly again" in out_fly, out_fly


class _LossyRadio:
    """A UDP relay between fly and the simulator that loses the first datagram of fly's that
    carries a message ``lose`` picks, as a radio may (real datagrams both ways, parsed with
    pymavlink); ``sent`` keeps every message fly sent, in order. With ``router``, it serves
    every fly that sends to it and gives each fly's datagrams to the others too, as a MAVLink
    router does; with ``echo``, each fly's datagrams also go back to that fly (a relay that
    echoes its input, which must not look like a second sender with fly's ids)."""

    def __init__(self, sim_port: int, lose, *, delay_reply=None, delay_s: float = 0.0,
                 router: bool = False, echo: bool = False) -> None:
        import socket
        import threading

        self.lose = lose
        self.lost = 0
        # the first datagram of the simulator's carrying a message delay_reply picks reaches
        # fly delay_s late (a reply overtaken by the answer to a resent request)
        self.delay_reply = delay_reply
        self.delay_s = delay_s
        self.delayed = 0
        self._held: list = []   # (due monotonic s, datagram)
        self._reply_parser = mav.MAVLink(None)
        self._reply_parser.robust_parsing = True
        self.sent: list = []
        self.fly_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.fly_side.bind((LOOPBACK, 0))
        self.port = self.fly_side.getsockname()[1]
        self.sim_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim_side.connect((LOOPBACK, sim_port))
        self._fly_addr = None
        self.router, self.echo = router, echo
        self._flies: list = []  # every fly heard (router)
        self._stop = False
        self._parser = mav.MAVLink(None)
        self._parser.robust_parsing = True
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import select

        while not self._stop:
            ready, _, _ = select.select([self.fly_side, self.sim_side], [], [], 0.02)
            now = time.monotonic()
            while self._held and self._held[0][0] <= now:
                self.fly_side.sendto(self._held.pop(0)[1], self._fly_addr)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65536)
                except ConnectionRefusedError:  # the simulator's port is not (or no longer) open
                    continue
                if sock is self.sim_side:
                    if self._fly_addr is not None:
                        replies = self._reply_parser.parse_buffer(data) or []
                        late = [m for m in replies if self.delay_reply is not None
                                and not self.delayed and self.delay_reply(m)][:1]
                        if late:
                            # only that message is held back: the telemetry beside it
                            # arrives on time, as over a serial radio
                            self.delayed += 1
                            self._held.append((now + self.delay_s, bytes(late[0].get_msgbuf())))
                            data = b"".join(bytes(m.get_msgbuf()) for m in replies
                                            if m is not late[0])
                        for to in (self._flies if self.router else [self._fly_addr]):
                            if data:
                                self.fly_side.sendto(data, to)
                    continue
                self._fly_addr = addr
                if addr not in self._flies:
                    self._flies.append(addr)
                for to in self._flies:
                    if (to != addr and self.router) or (to == addr and self.echo):
                        self.fly_side.sendto(data, to)
                msgs = self._parser.parse_buffer(data) or []
                self.sent += msgs
                if not self.lost and any(self.lose(m) for m in msgs):
                    self.lost += 1
                    continue
                try:
                    self.sim_side.send(data)
                except ConnectionRefusedError:  # the simulator has ended its run
                    pass

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.fly_side.close()
        self.sim_side.close()


def _engage_losing_aircraft_2(scenario: str, duration: str, port: int, sim, tmp_path):
    """``fly --engage`` for ``duration`` s against the simulator on ``port``, over a relay
    that loses the first DO_SET_MODE to aircraft 2; waits for fly, then for the simulator.
    Returns the relay and the two processes' (returncode, stdout, stderr)."""
    radio = _LossyRadio(port, lambda m: m.get_type() == "COMMAND_LONG" and
                        m.command == mav.MAV_CMD_DO_SET_MODE and m.target_system == 2)
    fly = None
    try:
        fly = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{radio.port}",
                         "--duration", duration, "--engage", "--summary",
                         str(tmp_path / "fly.json")])
        flown = _wait(fly, 60)
        simulated = _wait(sim, 60)
    finally:
        if fly is not None and fly.poll() is None:
            fly.kill()
        radio.close()
    return radio, flown, simulated


def test_fly_engage_is_resent_until_the_aircraft_answers(tmp_path):
    """--engage against aircraft in a failsafe LOITER, over a radio that loses the DO_SET_MODE
    to aircraft 2: fly sends it again a second later, all three fly in GUIDED and the mode
    changes are reported. Before, it was sent once and aircraft 2 refused every guided target
    of the flight while fly still exited 0."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    sim, port, gcs = _simulator_with_ground_station(scenario, "24")
    # a first companion flies 3 s and stops: 3 s later the aircraft are in LOITER
    first = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration", "3"])
    try:
        loiter: set = set()
        deadline = time.monotonic() + 60.0
        while len(loiter) < 3 and time.monotonic() < deadline and sim.poll() is None:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            if m is not None and m.custom_mode == mav.PLANE_MODE_LOITER:
                loiter.add(m.get_srcSystem())
        assert loiter == {1, 2, 3}, loiter
        assert _wait(first, 30)[0] == 0
        radio, (rc_fly, out_fly, err_fly), (rc_sim, _, err_sim) = _engage_losing_aircraft_2(
            scenario, "24", port, sim, tmp_path)
    finally:
        for p in (first, sim):
            if p.poll() is None:
                p.kill()
        gcs.close()
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    assert radio.lost == 1
    f = json.loads((tmp_path / "fly.json").read_text())
    assert f["engage_requests"] == {"1": 1, "2": 2, "3": 1}, f["engage_requests"]
    assert f["acks"][f"{mav.MAV_CMD_DO_SET_MODE}:{mav.MAV_RESULT_ACCEPTED}"] == 3
    assert f["control_steps"] >= 50
    # (1 and 3 may be GUIDED before fly hears their first HEARTBEAT: no change to report)
    assert "aircraft 2: mode LOITER -> GUIDED" in err_fly, err_fly
    # aircraft 2 refused targets only until its GUIDED came: about a second of wall time,
    # 20 control steps at 2x, three targets each
    assert f["acks_rejected"] <= 3 * 30, f["acks"]


def test_fly_and_a_simulator_holding_t0_do_not_wait_for_each_other(tmp_path):
    """The simulator holds t = 0 until every aircraft has accepted a guided target; fly, on
    the vehicles' clock, steps when their time moves. Aircraft put in LOITER before the start
    and a lost DO_SET_MODE for aircraft 2: its t = 0 targets are refused. fly sends the last
    targets again while the aircraft's time stands still, so once the resent GUIDED arrives
    the flight starts. Before, each waited for the other (one control step, then exit 1)."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    port = free_udp_port()
    sim = formation_popen(["run", scenario, "--duration", "8", "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-log",
                           "--no-progress"])
    try:
        gcs = mavutil.mavlink_connection(f"udpout:{LOOPBACK}:{port}", source_system=251)
        loiter: set = set()
        deadline = time.monotonic() + 30.0
        while len(loiter) < 3 and time.monotonic() < deadline:
            gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            for aid in {1, 2, 3} - loiter:
                gcs.mav.command_long_send(aid, 1, mav.MAV_CMD_DO_SET_MODE, 0,
                                          mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                          mav.PLANE_MODE_LOITER, 0, 0, 0, 0, 0)
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            if m is not None and m.custom_mode == mav.PLANE_MODE_LOITER:
                loiter.add(m.get_srcSystem())
        gcs.close()
        assert loiter == {1, 2, 3}, loiter
        _, (rc_fly, out_fly, err_fly), (rc_sim, _, err_sim) = _engage_losing_aircraft_2(
            scenario, "8", port, sim, tmp_path)
    finally:
        if sim.poll() is None:
            sim.kill()
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, out_fly, err_fly)
    f = json.loads((tmp_path / "fly.json").read_text())
    assert f["engage_requests"]["2"] == 2 and f["targets_resent"] > 0, f
    # the whole flight, from the start it was held at (some steps skipped while fly catches
    # up with the simulator's first wall second, as on the vehicle clock it does)
    assert f["status"] == "completed" and f["control_steps"] >= 50, f
    assert 76 <= f["control_steps"] + f["skipped_steps"] <= 81, f


def _interval_request(m, target=None) -> bool:
    return (m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
            and (target is None or m.target_system == target))


def _flight_over_relay(tmp_path, **relay) -> "_LossyRadio":
    """sine_pid's simulator for 16 s and one fly over a relay that loses aircraft 1's first
    ATTITUDE interval request (and, with ``relay``'s options, delays a reply); both must
    exit 0. Returns the relay, which has seen everything fly sent.

    16 s at 4x is 4 s of wall time: with a reply delayed 1.5 s and the 1 s resends, the
    three requests take 2-2.5 s, and 8 s (2 s of wall time) ended a flight here before
    fly had asked for VFR_HUD."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    port = free_udp_port()
    sim = formation_popen(["run", scenario, "--duration", "16", "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-log",
                           "--no-progress"])
    time.sleep(0.5)
    radio = _LossyRadio(port, lambda m: _interval_request(m, 1)
                        and int(m.param1) == mav.MAVLINK_MSG_ID_ATTITUDE, **relay)
    fly = None
    try:
        fly = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{radio.port}",
                         "--duration", "16", "--summary", str(tmp_path / "fly.json")])
        rc_fly, out_fly, err_fly = _wait(fly, 60)
        rc_sim, _, err_sim = _wait(sim, 60)
    finally:
        for p in (fly, sim):
            if p is not None and p.poll() is None:
                p.kill()
        radio.close()
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    return radio


def test_fly_asks_for_each_stream_until_it_is_answered(tmp_path):
    """The three SET_MESSAGE_INTERVAL requests go one at a time, each resent until answered:
    a COMMAND_ACK does not say which message it answers. Over a radio that loses aircraft
    1's ATTITUDE request, that request is sent again; before, the first answer (to another
    request) counted for all three, and the lost one was never resent."""
    attitude = mav.MAVLINK_MSG_ID_ATTITUDE
    radio = _flight_over_relay(tmp_path)
    assert radio.lost == 1
    asked = defaultdict(list)
    for m in radio.sent:
        if _interval_request(m):
            asked[m.target_system].append(int(m.param1))
    telemetry = [mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, attitude, mav.MAVLINK_MSG_ID_VFR_HUD]
    # One request at a time, in order; a copy more of any of them is an answer that took over
    # the 1 s retry on a loaded machine, and the lost ATTITUDE request must have gone again.
    runs = {aid: [(mid, len(list(g))) for mid, g in itertools.groupby(asked[aid])]
            for aid in (1, 2, 3)}
    for aid in (1, 2, 3):
        assert [mid for mid, _ in runs[aid]] == telemetry, asked
    assert runs[1][1][1] >= 2, asked
    f = json.loads((tmp_path / "fly.json").read_text())
    # every request that reached the simulator was answered, the lost one not
    reached = sum(len(v) for v in asked.values()) - radio.lost
    assert f["acks"][f"{mav.MAV_CMD_SET_MESSAGE_INTERVAL}:{mav.MAV_RESULT_ACCEPTED}"] == reached


def test_a_late_answer_to_a_resent_stream_request_is_not_taken_for_the_next(tmp_path):
    """The answer to aircraft 1's first GLOBAL_POSITION_INT request comes 1.5 s late, after
    fly resent it and had the resend answered, and the ATTITUDE request that followed is
    lost: the late answer was credited to ATTITUDE, which was then never sent again (its
    stream left at the autopilot's default rate)."""
    gpi, attitude = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_ATTITUDE

    def interval_ack(m):
        return (m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == 1
                and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL)

    radio = _flight_over_relay(tmp_path, delay_reply=interval_ack, delay_s=1.5)
    assert (radio.delayed, radio.lost) == (1, 1)
    asked = [int(m.param1) for m in radio.sent if _interval_request(m, 1)]
    assert asked[:2] == [gpi, gpi], asked          # the first answer came too late
    assert asked.count(attitude) >= 2, asked       # the lost ATTITUDE request went again
    assert asked[-1] == mav.MAVLINK_MSG_ID_VFR_HUD, asked


def test_one_companion_per_aircraft(tmp_path):
    """The lab's layout: each aircraft's companion flies only its own agent (--agent) and hears
    the others as neighbours. Two fly processes (agents 1+2, agent 3) against one simulator fly
    sine_pid as the in-process run does."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    duration = "20"
    r = run_cli(["run", scenario, "--duration", duration, "--no-log", "--no-progress",
                 "--summary", str(tmp_path / "inproc.json")], timeout=120)
    assert r.returncode == 0, r.stderr
    port = free_udp_port()
    sim = formation_popen(["run", scenario, "--duration", duration, "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-log",
                           "--no-progress", "--summary", str(tmp_path / "split.json")])
    time.sleep(0.5)
    flies = [fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration",
                        duration, "--source-system", str(src), *sum((["--agent", str(a)]
                                                                     for a in agents), []),
                        "--summary", str(tmp_path / f"fly{src}.json")])
             for src, agents in ((250, (1, 2)), (251, (3,)))]
    results = [_wait(f, 90) for f in flies]
    rc_sim, _, err_sim = _wait(sim, 60)
    assert rc_sim == 0, err_sim
    assert [rc for rc, _, _ in results] == [0, 0], results
    f12 = json.loads((tmp_path / "fly250.json").read_text())
    f3 = json.loads((tmp_path / "fly251.json").read_text())
    _flew_every_step(f12, 200, 2 * 3)
    _flew_every_step(f3, 200, 3)
    assert f12["acks_rejected"] == f3["acks_rejected"] == 0
    a = json.loads((tmp_path / "inproc.json").read_text())
    b = json.loads((tmp_path / "split.json").read_text())
    _figures_agree(a, b, keys=("rms_error_m", "final_error_m"), join=False)


def test_one_radio_per_aircraft(tmp_path):
    """--vehicles once per agent: each endpoint carries one aircraft only (its own radio);
    fly takes one --mavlink per radio and answers each aircraft on its own link."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    duration = "20"
    r = run_cli(["run", scenario, "--duration", duration, "--no-log", "--no-progress",
                 "--summary", str(tmp_path / "inproc.json")], timeout=120)
    assert r.returncode == 0, r.stderr
    ports = [free_udp_port() for _ in range(3)]
    sim = formation_popen(["run", scenario, "--duration", duration, "--realtime", "4",
                           *sum((["--vehicles", f"udpin:{LOOPBACK}:{p}"] for p in ports), []),
                           "--no-log", "--no-progress", "--summary", str(tmp_path / "split.json")])
    time.sleep(0.5)
    fly = fly_popen([scenario, *sum((["--mavlink", f"udpout:{LOOPBACK}:{p}"] for p in ports), []),
                     "--duration", duration, "--summary", str(tmp_path / "fly.json")])
    # a second listener on radio 2 hears aircraft 2 and nobody else
    probe = mavutil.mavlink_connection(f"udpout:{LOOPBACK}:{ports[1]}", source_system=254)
    heard = set()
    end = time.monotonic() + 3.0
    next_hb = 0.0
    while time.monotonic() < end:
        if time.monotonic() > next_hb:
            probe.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = time.monotonic() + 0.5
        m = probe.recv_match(blocking=True, timeout=0.1)
        if m is not None and m.get_type() != "BAD_DATA":
            heard.add(m.get_srcSystem())
    probe.close()
    rc_fly, out_fly, err_fly = _wait(fly, 90)
    rc_sim, _, err_sim = _wait(sim, 60)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    assert heard == {2}, heard
    f = json.loads((tmp_path / "fly.json").read_text())
    _flew_every_step(f, 200)
    assert f["acks_rejected"] == 0
    a = json.loads((tmp_path / "inproc.json").read_text())
    b = json.loads((tmp_path / "split.json").read_text())
    for aid in ("1", "2", "3"):
        for key in ("rms_error_m", "final_error_m"):
            assert abs(a["per_agent"][aid][key] - b["per_agent"][aid][key]) < ERROR_TOL_M, \
                (aid, key)


@pytest.mark.parametrize("ending", ["completed", "aircraft_lost"])
def test_fly_ends_with_the_simulator_that_ended_first(tmp_path, ending):
    """run --duration 4 and fly of the whole 100 s: fly waited for the silence after the
    simulator's end and reported 'every aircraft silent', exit 1, for a completed flight.
    The simulator says how it ended; fly ends with it, with its status."""
    import yaml

    d = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    if ending == "aircraft_lost":
        d["faults"] = [{"type": "agent_removed", "agent": 3, "start_s": 2.0}]
    scenario = tmp_path / "short.yaml"
    scenario.write_text(yaml.safe_dump(d))
    port = free_udp_port()
    sim = formation_popen(["run", str(scenario), "--duration", "4", "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-log",
                           "--no-progress", "--summary", str(tmp_path / "split.json")])
    time.sleep(0.5)
    t0 = time.monotonic()
    fly = fly_popen([str(scenario), "--mavlink", f"udpout:{LOOPBACK}:{port}",
                     "--summary", str(tmp_path / "fly.json")])
    rc_fly, out_fly, err_fly = _wait(fly, 60)
    rc_sim, _, err_sim = _wait(sim, 60)
    took_s = time.monotonic() - t0
    f = json.loads((tmp_path / "fly.json").read_text())
    if ending == "completed":
        assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
        assert f["status"] == ("the simulator ended with status completed at 4.00 s, before "
                               "this flight's 100 s (give run and fly the same --duration)")
    else:
        assert (rc_sim, rc_fly) == (1, 1), (err_sim, err_fly)
        assert f["status"].startswith("the simulator ended with status aircraft_lost at 2.0")
    assert "silent" not in f["status"] and took_s < 5.0, took_s  # not after a 5 s link timeout


def test_fly_says_when_it_finds_its_aircraft_outside_guided(tmp_path):
    """A fly started again after the failsafe, without --engage: every target was refused
    (FAILED, the aircraft loitering) and fly said nothing about it until its final count;
    the LOITER had been announced before it listened. Now it names the mode at once."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    port, gcs_port = free_udp_port(), free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:{gcs_port}", source_system=255)
    # nobody flies it: past the 3 s failsafe every aircraft loiters
    sim = formation_popen(["run", scenario, "--duration", "12", "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--vehicles-wait", "0",
                           "--mavlink", f"udpout:{LOOPBACK}:{gcs_port}", "--realtime", "2",
                           "--no-log", "--no-progress"])
    fly = None
    try:
        deadline = time.monotonic() + 60.0
        while fly is None and time.monotonic() < deadline and sim.poll() is None:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if m is not None and m.custom_mode == mav.PLANE_MODE_LOITER:
                fly = fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:{port}",
                                 "--agent", "2", "--duration", "12"])
        assert fly is not None, "no LOITER seen"
        rc_fly, out_fly, err_fly = _wait(fly, 30)
        rc_sim, _, err_sim = _wait(sim, 30)
    finally:
        for p in (fly, sim):
            if p is not None and p.poll() is None:
                p.kill()
        gcs.close()
    assert rc_sim == 0, err_sim
    assert rc_fly == 0, err_fly
    sent, refused = re.search(r"(\d+) guided commands(?: \(and \d+ resent\))?, \d+ accepted, "
                              r"(\d+) rejected", out_fly).groups()
    # LOITER refuses every target (the last step's answers may come after fly has ended)
    assert int(sent) > 0 and int(refused) >= int(sent) - 3, out_fly
    assert "aircraft 2: in LOITER, not GUIDED" in err_fly, err_fly
    assert "aircraft 1: in" not in err_fly  # a neighbour only: its mode is not ours


def test_fly_at_a_slow_rate_sends_each_steps_targets_once(tmp_path):
    """At --rate 0.5 the telemetry fly asks for comes every 2 s of the vehicles' time; fly
    took the wait for the next sample for a clock standing still and sent the last targets
    again every 0.5 s of wall time (at --realtime 2: once a step; at 1x, 45 targets and 117
    resent). Only a clock that stands still (the simulator's t = 0 gate, samples repeated
    with the same time) is answered with the targets again."""
    f, _, _ = _split_flight(SCENARIOS / "sine_pid.yaml", "8", tmp_path, realtime="2",
                            fly_args=("--rate", "0.5"))
    assert f["status"] == "completed" and f["control_steps"] == 4, f
    assert f["commands_sent"] == 36 and f["targets_resent"] == 0, f
    # every target answered once, bar the last step's answers that may come after fly ended
    # (35 of 36 on a loaded host)
    assert 36 - 9 <= f["acks_accepted"] <= 36, f


def _two_flies(tmp_path, sources: tuple[int, int], relay: dict | None = None,
               second_after_s: float = 0.0):
    """sine_pid's simulator for 8 s and two fly processes with these --source-system ids,
    agents 1+2 and agent 3 (started ``second_after_s`` later), straight to the simulator or
    over a _LossyRadio with ``relay``'s options. Returns both flies' (returncode, stdout,
    stderr), and the relay."""
    scenario = str(SCENARIOS / "sine_pid.yaml")
    port = free_udp_port()
    sim = formation_popen(["run", scenario, "--duration", "8", "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-log",
                           "--no-progress", "--vehicles-wait", "10"])
    time.sleep(0.5)
    radio = _LossyRadio(port, lambda m: False, **relay) if relay is not None else None
    flies = []
    try:
        for src, agents in zip(sources, ((1, 2), (3,))):
            if flies:
                time.sleep(second_after_s)
            flies.append(fly_popen([scenario, "--mavlink", f"udpout:{LOOPBACK}:"
                                    f"{radio.port if radio else port}", "--duration", "8",
                                    "--source-system", str(src),
                                    *sum((["--agent", str(a)] for a in agents), []),
                                    "--wait", "10"]))
        results = [_wait(f, 60) for f in flies]
        _wait(sim, 60)
    finally:
        for p in (*flies, sim):
            if p.poll() is None:
                p.kill()
        if radio is not None:
            radio.close()
    return results, radio


def test_two_flies_with_one_source_system_are_told_apart_through_the_answers(tmp_path):
    """Two fly processes with --source-system 250 against the simulator, which relays
    neither's traffic to the other: each took the other's COMMAND_ACKs for its own and both
    commanded the fleet. One now sees more answers addressed to it than it sent commands and
    ends with exit 1 and that reason. The other ends the same way if it counted ten surplus
    answers before the first stopped; if the first stopped sooner (a process that started
    late), it flies on alone: either way one commander is left, never two."""
    results, _ = _two_flies(tmp_path, (250, 250))
    stopped = [(rc, out, err) for rc, out, err in results if rc == 1]
    assert stopped, results
    for rc, out, err in stopped:
        assert "commands addressed to system 250, this fly sent it" in out, out
        assert "another sender uses --source-system 250" in out, out
    for rc, out, err in results:
        assert rc == 1 or (rc == 0 and "fly completed" in out), (out, err)


def test_two_flies_with_one_source_system_behind_a_router(tmp_path):
    """Behind a MAVLink router each fly hears the other's HEARTBEAT and TIMESYNC under its own
    ids (the router also echoes each fly's own traffic back). The one flying when the second
    starts ends with exit 1 at its first TIMESYNC, naming where it was heard (the second may
    see the first's traffic before it ends and end too, or fly on alone: either way one
    commander is left)."""
    results, radio = _two_flies(tmp_path, (250, 250), {"router": True, "echo": True},
                                second_after_s=2.0)
    where = f"from {LOOPBACK}:{radio.port} on --mavlink udpout:{LOOPBACK}:{radio.port}"
    (rc1, out1, err1), (rc2, out2, err2) = results
    assert rc1 == 1, (out1, err1)
    assert "another sender uses this fly's ids (system 250, component 191): a TIMESYNC " \
        f"request this fly did not make, {where}" in out1, out1
    assert (rc2 == 1 and "another sender uses" in out2) or rc2 == 0, (out2, err2)


def test_own_echoes_and_other_companions_are_not_a_second_sender(tmp_path):
    """The same router and echo with two companions of their own ids (250, 251): neither
    takes its own echoed HEARTBEAT or TIMESYNC, nor the other's traffic, for a second sender
    with its ids; both fly the whole flight."""
    results, radio = _two_flies(tmp_path, (250, 251), {"router": True, "echo": True})
    for rc, out, err in results:
        assert rc == 0 and "fly completed" in out, (out, err)


def test_split_mode_flies_a_python_controller_like_the_simulator(tmp_path):
    """sine_python (the template pursuit.py, a controller of the user's own) with its outer
    loop moved onto the companion: fly builds it as run does and clips what it sends. Measured
    over 10 s (twice, the same to 1 mm): per-agent final and steady-state errors within
    0.15 m of the simulator alone (3.97/4.74/3.96 m final alone, 3.86/4.60/3.85 m split: the
    10 Hz companion a little ahead), RMS within 0.04 m, minimum separation (29.4 m) within
    0.01 m, join time within 0.07 s; the tolerances are sine_pid's, three times that and more."""
    scenario = SCENARIOS / "sine_python.yaml"
    duration = "10"
    r = run_cli(["run", str(scenario), "--duration", duration, "--no-log", "--no-progress",
                 "--summary", str(tmp_path / "inproc.json")], timeout=120)
    assert r.returncode == 0, r.stderr
    f, _, b = _split_flight(scenario, duration, tmp_path)
    a = json.loads((tmp_path / "inproc.json").read_text())
    _flew_every_step(f, 100)
    assert f["acks_rejected"] == 0 and f["acks_accepted"] >= f["commands_sent"] - 9
    assert b["status"] == "completed" and b["min_separation_m"] > 3.0
    _figures_agree(a, b)


_NAN_CONTROLLER = '''
import math
from formation.interfaces import Commands, ControllerOutput


class Straight:
    """Straight and level at the reference's speed; a NaN turn rate from nan_after_s on."""

    def __init__(self, context, *, nan_after_s=1e9):
        self.nan_after_s = nan_after_s

    def reset(self, initial):
        pass

    def step(self, inp):
        turn = math.nan if inp.time_s >= self.nan_after_s else 0.0
        return ControllerOutput(Commands(inp.reference.speed_mps, turn, 100.0), {})
'''


def _fly_python_controllers(tmp_path, source: str, name: str, agent1_options: dict):
    """sine_python for 8 s, split: every agent flown by ``name`` from ``source`` (agent 1 with
    ``agent1_options``) on a fly against the simulator (:func:`_fly_against_simulator`). (fly's
    exit code, stdout, stderr, its summary)."""
    import yaml

    (tmp_path / "ctl.py").write_text(source)
    d = yaml.safe_load((SCENARIOS / "sine_python.yaml").read_text())
    for a in d["agents"]:
        a["controller"] = {"type": "python", "factory": f"{tmp_path / 'ctl.py'}:{name}"}
    d["agents"][0]["controller"]["options"] = agent1_options
    scenario = tmp_path / "split.yaml"
    scenario.write_text(yaml.safe_dump(d))
    (rc_fly, out_fly, err_fly), _ = _fly_against_simulator(scenario, "8", tmp_path)
    return rc_fly, out_fly, err_fly, json.loads((tmp_path / "fly.json").read_text())


def test_fly_sends_no_target_for_a_nan_command_of_a_python_controller(tmp_path):
    """Agent 1's python controller commands a NaN turn rate from 2 s on. The simulator loses
    the aircraft at such a command and names it; fly clipped it inline, where min/max turned
    the NaN into the full right turn rate, and sent that (accepted: a valid heading), so the
    aircraft circled hard right and the flight completed. fly now sends nothing for it and
    ends, exit 1, naming the command (the aircraft's failsafe takes over)."""
    rc_fly, out_fly, err_fly, f = _fly_python_controllers(tmp_path, _NAN_CONTROLLER, "Straight",
                                                          {"nan_after_s": 2.0})
    assert rc_fly == 1, (rc_fly, out_fly, err_fly)
    assert "agent 1's python controller commanded" in f["status"] and "nan" in f["status"], f
    assert "agent 1's python controller commanded" in out_fly, out_fly
    # 20 steps (0-1.9 s) of 3 aircraft x 3 targets; at 2.0 s none for agent 1 (the others'
    # of that step may have gone before it)
    assert 9 * 20 <= f["commands_sent"] <= 9 * 20 + 6, f
    assert f["acks_rejected"] == 0


_RAISING_CONTROLLER = _NAN_CONTROLLER.replace(
    "turn = math.nan if inp.time_s >= self.nan_after_s else 0.0",
    "turn = 1 / 0 if inp.time_s >= self.nan_after_s else 0.0")


def test_fly_ends_with_a_status_when_a_python_controller_raises(tmp_path):
    """Agent 1's python controller raises from 2 s on: fly ended with the traceback through its
    own frames, no summary, and the aircraft left on their last targets. Now it ends like a
    bad command: nothing sent for that step, exit 1, the status naming the agent, the error
    and the user's line, the user's traceback on stderr."""
    rc_fly, out_fly, err_fly, f = _fly_python_controllers(tmp_path, _RAISING_CONTROLLER,
                                                          "Straight", {"nan_after_s": 2.0})
    assert rc_fly == 1, (rc_fly, out_fly, err_fly)
    line = next(i for i, t in enumerate(_RAISING_CONTROLLER.splitlines(), 1) if "1 / 0" in t)
    assert f["status"].startswith("agent 1's python controller raised ZeroDivisionError: "
                                  f"division by zero at ctl.py:{line} in step, t=2.00 s"), f
    assert f["status"] in out_fly, out_fly
    assert "Traceback (most recent call last):" in err_fly and "fly.py" not in err_fly, err_fly
    assert 9 * 20 <= f["commands_sent"] <= 9 * 20 + 6, f
    assert f["acks_rejected"] == 0
