"""Live telemetry (``formation run --mavlink``) against real ground-station code on loopback.

* MAVProxy itself (headless), judged from its own telemetry log;
* a ground station written with pymavlink that asks what ground stations ask on connect and
  checks each answer, the message rates in simulated time, and STATUSTEXT for events;
* bad endpoints on the command line;
* Ctrl-C while the run waits on the wall clock (split-mode start gate, slow pacing).
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from pymavlink import mavutil

from conftest import SCENARIOS, run_cli
from mavlink_support import (LOOPBACK, formation_popen, free_udp_port,
                             ground_station_hears, heard, read_tlog)

mav = mavutil.mavlink
AGENTS = (1, 2, 3)


def _mavproxy() -> str | None:
    here = Path(sys.executable).with_name("mavproxy.py")
    return str(here) if here.exists() else shutil.which("mavproxy.py")


def test_mavproxy_detects_three_moving_aircraft(tmp_path):
    exe = _mavproxy()
    if exe is None:
        pytest.skip("MAVProxy not installed (a test-time tool: pip install mavproxy)")
    port = free_udp_port()
    tlog = tmp_path / "gcs.tlog"
    gcs = subprocess.Popen([exe, f"--master=udpin:{LOOPBACK}:{port}", "--daemon",
                            "--non-interactive", f"--logfile={tlog}",
                            f"--state-basedir={tmp_path}"],
                           cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    try:
        # MAVProxy opens its log after binding the master port: then it is listening
        deadline = time.monotonic() + 60.0
        while not tlog.exists():
            assert gcs.poll() is None, f"MAVProxy exited: {gcs.stdout.read()}"
            assert time.monotonic() < deadline, "MAVProxy did not start"
            time.sleep(0.1)
        time.sleep(0.5)
        r = run_cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--mavlink",
                     f"udpout:{LOOPBACK}:{port}", "--realtime", "4", "--duration", "10",
                     "--no-log", "--no-progress"],
                    timeout=120)
        assert r.returncode == 0, r.stderr
        time.sleep(1.0)  # let MAVProxy write the last packets
    finally:
        gcs.terminate()
        try:
            out, _ = gcs.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            gcs.kill()
            out, _ = gcs.communicate()
    for aid in AGENTS:
        assert f"Detected vehicle {aid}:1" in out, out
    msgs = read_tlog(tlog)
    hb = {m.get_srcSystem(): m for m in msgs if m.get_type() == "HEARTBEAT"
          and m.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1}
    assert sorted(hb) == list(AGENTS)
    for m in hb.values():
        assert m.type == mav.MAV_TYPE_FIXED_WING
        assert m.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    pos = defaultdict(list)
    for m in msgs:
        if m.get_type() == "GLOBAL_POSITION_INT":
            pos[m.get_srcSystem()].append(m)
    origin_lat = -15.7639
    for aid in AGENTS:
        p = pos[aid]
        assert len(p) >= 80, f"system {aid}: {len(p)} positions in 10 s at 10 Hz"
        moved_m = math.dist((p[0].lat * 1e-7 * 111320.0, p[0].lon * 1e-7 * 111320.0 *
                             math.cos(math.radians(origin_lat))),
                            (p[-1].lat * 1e-7 * 111320.0, p[-1].lon * 1e-7 * 111320.0 *
                             math.cos(math.radians(origin_lat))))
        span_s = (p[-1].time_boot_ms - p[0].time_boot_ms) / 1000.0
        # ~17 m/s northbound: well over 100 m in the ~10 s the log covers
        assert moved_m > 10.0 * span_s, (aid, moved_m, span_s)
        assert all(b.time_boot_ms > a.time_boot_ms for a, b in zip(p, p[1:]))


def _eventful_scenario(tmp_path: Path) -> Path:
    """sine_hybrid with agent 3 starting 7 m from agent 2 (the Dec-POMDP takes over at t = 0),
    a GPS dropout on agent 1 and agent 3 removed, so every kind of STATUSTEXT occurs."""
    d = yaml.safe_load((SCENARIOS / "sine_hybrid.yaml").read_text())
    for a in d["agents"]:
        a["controller"]["policy"] = str(SCENARIOS / a["controller"]["policy"])
    d["agents"][2]["initial"].update(north_m=-15.0, east_m=7.0)
    d["faults"] = [{"type": "gps_dropout", "agent": 1, "start_s": 2.0, "end_s": 3.0},
                   {"type": "agent_removed", "agent": 3, "start_s": 6.0}]
    d["termination"] = {"continue_on_aircraft_loss": True}
    d["duration_s"] = 8.0
    path = tmp_path / "eventful.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def test_ground_station_handshake_rates_and_events(tmp_path):
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:{port}", source_system=255,
                                     source_component=mav.MAV_COMP_ID_MISSIONPLANNER)
    sim = formation_popen(["run", str(_eventful_scenario(tmp_path)), "--mavlink",
                           f"udpout:{LOOPBACK}:{port}", "--realtime", "2", "--no-log",
                           "--no-progress"])
    msgs = []
    asked = set()
    try:
        for m in heard(gcs, sim, 60.0):
            msgs.append(m)
            sysid = m.get_srcSystem()
            if m.get_type() == "HEARTBEAT" and sysid not in asked:
                asked.add(sysid)
                g = gcs.mav
                g.param_request_list_send(sysid, 1)
                g.param_request_read_send(sysid, 1, b"AIRSPEED_MIN", -1)
                g.mission_request_list_send(sysid, 1, 0)
                g.command_long_send(sysid, 1, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0,
                                    1, 0, 0, 0, 0, 0, 0)
                g.command_long_send(sysid, 1, mav.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
                g.request_data_stream_send(sysid, 1, mav.MAV_DATA_STREAM_ALL, 4, 1)
                # not in GUIDED (the in-process controller flies): FAILED, as ArduPlane in AUTO
                g.command_long_send(sysid, 1, mav.MAV_CMD_GUIDED_CHANGE_SPEED, 0, 0, 15.0, 0, 0,
                                    0, 0, 0)
                g.command_long_send(sysid, 1, mav.MAV_CMD_DO_FLIGHTTERMINATION, 0, 1, 0, 0, 0, 0,
                                    0, 0)
                g.timesync_send(0, 123456789)
                if sysid == 2:  # ATTITUDE of system 2 down to 2 Hz
                    g.command_long_send(2, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                        mav.MAVLINK_MSG_ID_ATTITUDE, 500000, 0, 0, 0, 0, 0)
        rc = sim.wait(timeout=30)
    finally:
        if sim.poll() is None:
            sim.kill()
        gcs.close()
    assert rc == 0, sim.stderr.read()
    by = defaultdict(lambda: defaultdict(list))
    for m in msgs:
        by[m.get_srcSystem()][m.get_type()].append(m)
    assert sorted(by) == list(AGENTS)
    for aid in AGENTS:
        v = by[aid]
        hb = v["HEARTBEAT"][0]
        assert (hb.type, hb.autopilot, hb.system_status) == (
            mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_STATE_ACTIVE)
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == mav.PLANE_MODE_AUTO
        names = {p.param_id: p for p in v["PARAM_VALUE"]}
        assert {"SYSID_THISMAV", "AIRSPEED_MIN", "AIRSPEED_MAX"} <= set(names)
        assert all(p.param_count == len(names) for p in v["PARAM_VALUE"])
        assert names["AIRSPEED_MIN"].param_value == pytest.approx(13.5)
        assert names["SYSID_THISMAV"].param_value == aid
        assert [m.count for m in v["MISSION_COUNT"]] == [0]
        acks = {a.command: a.result for a in v["COMMAND_ACK"]}
        assert acks[mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES] == mav.MAV_RESULT_ACCEPTED
        assert acks[mav.MAV_CMD_GET_HOME_POSITION] == mav.MAV_RESULT_ACCEPTED
        assert acks[mav.MAV_CMD_GUIDED_CHANGE_SPEED] == mav.MAV_RESULT_FAILED
        assert acks[mav.MAV_CMD_DO_FLIGHTTERMINATION] == mav.MAV_RESULT_UNSUPPORTED
        assert all(a.target_system == 255 for a in v["COMMAND_ACK"])
        assert v["AUTOPILOT_VERSION"] and v["HOME_POSITION"]
        assert any(t.ts1 == 123456789 and t.tc1 > 0 for t in v["TIMESYNC"])
        # rates in simulated time (time_boot_ms), over the stretch the aircraft flew
        gpi = v["GLOBAL_POSITION_INT"]
        span_s = (gpi[-1].time_boot_ms - gpi[0].time_boot_ms) / 1000.0
        assert span_s > 4.0
        assert (len(gpi) - 1) / span_s == pytest.approx(10.0, rel=0.1)
        # --realtime 2: simulated time runs at twice the wall clock
        wall_s = gpi[-1]._timestamp - gpi[0]._timestamp
        assert wall_s == pytest.approx(span_s / 2.0, rel=0.1)
        for kind in ("VFR_HUD", "GPS_RAW_INT"):
            assert abs(len(v[kind]) - len(gpi)) <= 2, (aid, kind)
        sim_s = max(m.time_boot_ms for m in v["SYSTEM_TIME"]) / 1000.0
        for kind in ("HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME"):
            assert abs(len(v[kind]) - (sim_s + 1.0)) <= 1.5, (aid, kind, len(v[kind]), sim_s)
    att2 = by[2]["ATTITUDE"]
    late = [m for m in att2 if m.time_boot_ms >= 2000]
    span2 = (late[-1].time_boot_ms - late[0].time_boot_ms) / 1000.0
    assert (len(late) - 1) / span2 == pytest.approx(2.0, rel=0.15)
    assert len(by[1]["ATTITUDE"]) > 3 * len(att2)
    texts = {aid: [s.text for s in by[aid]["STATUSTEXT"]] for aid in AGENTS}
    assert "Dec-POMDP avoidance engaged" in texts[3]
    assert any("gps_dropout" in t and "start" in t for t in texts[1]), texts[1]
    assert any("lost" in t for t in texts[3]), texts[3]
    assert not any("lost" in t for t in texts[1] + texts[2])
    fixes = [(g.time_usec / 1e6, g.fix_type) for g in by[1]["GPS_RAW_INT"]]
    assert all(f == mav.GPS_FIX_TYPE_NO_FIX for t, f in fixes if 2.05 < t < 2.95)
    assert all(f == mav.GPS_FIX_TYPE_3D_FIX for t, f in fixes if t < 1.95 or t > 3.05)
    assert by[3]["HEARTBEAT"][-1].system_status == mav.MAV_STATE_FLIGHT_TERMINATION
    assert max(g.time_boot_ms for g in by[3]["GLOBAL_POSITION_INT"]) < 6000
    assert max(g.time_boot_ms for g in by[1]["GLOBAL_POSITION_INT"]) > 7000


@pytest.mark.parametrize("option,endpoint,expect", [
    ("--mavlink", "udpout:nohost", "not SCHEME:HOST:PORT"),
    ("--mavlink", "udpout:127.0.0.1:70000", "out of range"),
    ("--mavlink", "udpout:127.0.0.1:0", "out of range"),
    ("--mavlink", "serial:/dev/ttyUSB0:57600", "unknown scheme"),
    ("--vehicles", "udpin::14560", "empty host"),
    ("--vehicles", "udpin:127.0.0.1:port", "not a number"),
])
def test_bad_endpoint_is_one_line_exit_2(option, endpoint, expect):
    extra = ["--realtime", "8"] if option == "--vehicles" else []
    r = run_cli(["run", str(SCENARIOS / "sine_pid.yaml"), option, endpoint, *extra, "--no-log",
                 "--no-progress", "--duration", "1"], timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0] and option in lines[0], r.stderr
    assert r.stdout == ""


def test_vehicles_without_realtime_and_bad_factor_are_refused():
    base = ["run", str(SCENARIOS / "sine_pid.yaml"), "--no-log", "--no-progress"]
    for extra, expect in ((["--vehicles", f"udpin:{LOOPBACK}:{free_udp_port()}"], "--realtime"),
                          (["--realtime", "-1"], "--realtime"),
                          (["--realtime", "2", "--vehicles", f"udpin:{LOOPBACK}:{free_udp_port()}",
                            "--vehicles", f"udpin:{LOOPBACK}:{free_udp_port()}"],
                           "one per agent (3), not 2"),
                          (["--realtime", "nan"], "--realtime")):
        r = run_cli(base + extra, timeout=60)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert expect in r.stderr


def test_wait_option_without_vehicles_and_absurd_factors_are_refused():
    # --vehicles-wait was accepted and ignored without --vehicles, even when negative;
    # --realtime 1e-300 passed "> 0" and then overflowed time.sleep with a traceback.
    base = ["run", str(SCENARIOS / "sine_pid.yaml"), "--no-log", "--no-progress",
            "--duration", "1"]
    for extra, expect in ((["--vehicles-wait", "-1"], "--vehicles-wait: only with --vehicles"),
                          (["--vehicles-wait", "5", "--realtime"], "only with --vehicles"),
                          (["--realtime", "1e-300"], "--realtime: factor must be in"),
                          (["--realtime", "1e6"], "--realtime: factor must be in")):
        r = run_cli(base + extra, timeout=60)
        assert r.returncode == 2, (extra, r.stdout, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and expect in r.stderr, r.stderr
        assert "Traceback" not in r.stderr and r.stdout == ""


def _interrupt_while_waiting(args: list[str], out: Path, sig: signal.Signals) -> dict:
    """Start a run that spends its time waiting on the wall clock, signal it once it is
    waiting, and give it 10 s to end as interrupted with a closed log."""
    proc = formation_popen(["run", str(SCENARIOS / "sine_pid.yaml"), "--out", str(out),
                            "--no-progress", *args])
    try:
        partial = out.with_name(out.name + ".partial")
        deadline = time.monotonic() + 60
        while not partial.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert partial.exists(), proc.stderr.read() if proc.poll() is not None else "no log"
        time.sleep(1.5)  # into the wait
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=10)
        assert time.monotonic() - t0 < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["status"] == "interrupted"
    with open(out, "rb") as f:
        assert make_reader(f).get_summary() is not None  # closed and indexed
    return summary


def test_ctrl_c_during_the_split_mode_start_gate_ends_the_run(tmp_path):
    # The gate (waiting for every aircraft's first guided target) did not look at the stop
    # flag: a Ctrl-C was ignored until --vehicles-wait ran out (30 s by default).
    s = _interrupt_while_waiting(["--realtime", "--vehicles", f"udpin:{LOOPBACK}:{free_udp_port()}",
                                  "--vehicles-wait", "600"], tmp_path / "gate.mcap",
                                 signal.SIGINT)
    assert s["sim_time_s"] < 0.1  # nobody flew it: still at the gate


def test_sigterm_at_a_slow_realtime_factor_ends_the_run(tmp_path):
    # At --realtime 0.001 a tick's sleep is 10 s of wall time, and a signal handler that only
    # sets a flag does not cut time.sleep short: the run ended a tick's sleep later.
    _interrupt_while_waiting(["--realtime", "0.001", "--duration", "5"], tmp_path / "slow.mcap",
                             signal.SIGTERM)


def test_a_run_event_reaches_the_aircraft_it_names_not_the_words_of_its_text(tmp_path):
    # Events reached the telemetry as text, and it read the aircraft out of "agent N" in the
    # message: a scenario named "agent 2 drill" sent its start and end STATUSTEXT to
    # aircraft 2 alone, and a fault's number came from the same parsing. RunEvent carries
    # agent and fault as fields.
    d = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    d["name"] = "agent 2 drill"
    d["duration_s"] = 2.0
    d["faults"] = [{"type": "gps_dropout", "agent": 3, "start_s": 0.5, "end_s": 1.0}]
    path = tmp_path / "drill.yaml"
    path.write_text(yaml.safe_dump(d))
    summary = tmp_path / "drill.json"
    rc, stderr, msgs = ground_station_hears([str(path), "--realtime", "4", "--no-log",
                                             "--summary", str(summary), "--no-progress"])
    assert rc == 0, stderr
    texts = defaultdict(list)
    for m in msgs:
        if m.get_type() == "STATUSTEXT":
            texts[m.get_srcSystem()].append(m.text)
    for aid in AGENTS:
        assert "scenario 'agent 2 drill', seed 1, 3 aircraft" in texts[aid], (aid, texts[aid])
        assert any(t.startswith("status completed") for t in texts[aid]), (aid, texts[aid])
        faults = [t for t in texts[aid] if t.startswith("fault 0 (gps_dropout)")]
        assert len(faults) == (2 if aid == 3 else 0), (aid, texts[aid])
    events = json.loads(summary.read_text())["events"]
    assert [(e["name"], e["agent"], e.get("fault")) for e in events] == [
        ("start", None, None), ("fault_gps_dropout_start", 3, 0),
        ("fault_gps_dropout_end", 3, 0), ("end", None, None)], events


def test_telemetry_keeps_its_rates_after_the_split_mode_start_gate(tmp_path):
    # While the gate held t = 0 it resent the t = 0 telemetry every 50 ms, and each resend
    # pushed the message's next due time one interval further: after a 1 s wait (20 resends)
    # a ground station heard nothing for 2 s of flight and no HEARTBEAT for 20 s, so it
    # declared the link lost; fly, on the vehicles' link, missed the failsafe's mode change.
    rc, stderr, msgs = ground_station_hears(
        [str(SCENARIOS / "sine_pid.yaml"), "--duration", "4", "--realtime", "4", "--vehicles",
         f"udpin:{LOOPBACK}:{free_udp_port()}", "--vehicles-wait", "1", "--no-log",
         "--no-progress"])
    assert rc == 0, stderr
    boot_ms = 0  # the simulated time of system 1's latest stamped message
    after_gate = defaultdict(list)  # type -> time_boot_ms of what came after t = 0
    for m in msgs:
        if m.get_srcSystem() != 1:
            continue
        boot_ms = getattr(m, "time_boot_ms", boot_ms)
        if boot_ms > 0:
            after_gate[m.get_type()].append(boot_ms)
    gpi = after_gate["GLOBAL_POSITION_INT"]
    assert gpi and gpi[0] <= 200, gpi[:3]  # from the first tenth of a second of flight on
    assert max(b - a for a, b in zip(gpi, gpi[1:])) <= 200
    # once per simulated second (the time stamp is that of the last stamped message before)
    assert len(after_gate["HEARTBEAT"]) >= 3, after_gate["HEARTBEAT"]
    assert len(after_gate["SYSTEM_TIME"]) >= 3


def test_the_split_mode_start_gate_says_what_it_waits_for(tmp_path):
    # With no companion the run sat silent for --vehicles-wait (30 s by default) and then
    # flew on, the aircraft holding and loitering: nothing said why it stood still, nor
    # that it went on without its outer loop.
    r = run_cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--duration", "1", "--realtime", "4",
                 "--vehicles", f"udpin:{LOOPBACK}:{free_udp_port()}", "--vehicles-wait", "1.5",
                 "--no-log", "--no-progress"], timeout=60)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert any("waiting up to 1.5 s" in line and "aircraft [1, 2, 3]" in line
               for line in lines), r.stderr
    assert any("no guided target from aircraft [1, 2, 3]" in line for line in lines), r.stderr


def test_a_stream_requested_mid_flight_goes_out_with_the_others_of_its_interval():
    # A SET_MESSAGE_INTERVAL started its stream at the tick the request came: fly asks for
    # GLOBAL_POSITION_INT, ATTITUDE and VFR_HUD one at a time, so VFR_HUD (asked for a few
    # ticks later) came that much off the others, and fly, which builds a step from one time's
    # three messages, flew each step on an airspeed 0.04-0.06 s old. Streams of one interval
    # now share its grid from boot, as ArduPilot's deferred-message buckets send them.
    from formation.airframe import load_airframe
    from formation.interfaces import AgentState, Estimate, GeodeticOrigin
    from formation.mavlink.vehicle import SimVehicle
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    v = SimVehicle(1, origin=GeodeticOrigin(47.0, 8.0, 400.0),
                   limits=load_airframe("ranger_ex").gains.limits, start_time_unix_us=0,
                   guided=None, outer_dt_s=0.01)
    gcs = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)
    sent = defaultdict(list)  # message type -> ticks it went out at
    for k in range(61):
        t = k * 0.01
        if k in (5, 23):  # (after the ticks at 0.04 and 0.22 went out)
            mid = (mavlink.MAVLINK_MSG_ID_VFR_HUD if k == 5
                   else mavlink.MAVLINK_MSG_ID_ATTITUDE)
            request = gcs.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                              mid, 1e5, 0, 0, 0, 0, 0)
            (parsed,) = mavlink.MAVLink(None).parse_buffer(request.pack(gcs))
            v.handle(parsed, t)
        state = AgentState(t, (20.0 * t, 0.0, -100.0), (20.0, 0.0, 0.0), 0.1, 0.02, 0.0,
                           20.0 + t, 0.0, 0.0, 100.0, 47.0, 8.0, 0.5)
        v.tick(t, state, Estimate((20.0 * t, 0.0, -100.0), 0.0, 20.0 + t, 100.0))
        parser = mavlink.MAVLink(None)
        for data in v.take():
            for m in parser.parse_buffer(data) or []:
                sent[m.get_type()].append(k)
    gpi = sent["GLOBAL_POSITION_INT"]
    assert gpi == list(range(0, 61, 10)), gpi
    # the first after each request is the grid's next, then every tenth tick with the rest
    assert [k for k in sent["VFR_HUD"] if k >= 5] == [10, 20, 30, 40, 50, 60], sent["VFR_HUD"]
    assert [k for k in sent["ATTITUDE"] if k >= 23] == [30, 40, 50, 60], sent["ATTITUDE"]


def test_the_fell_behind_warning_quotes_the_summarys_figure():
    # The summary keeps the dropped time to 3 decimals and the warning printed it to 2 from
    # the unrounded figure: 1.18496 s read "1.18 s" on stderr and 1.185 ("1.19") in the
    # summary, a run's two accounts of one stall differing in the last digit.
    from formation.commands.run import _fell_behind_line, _with_pacing
    from formation.mavlink.pacing import RealtimePacer

    pacer = RealtimePacer(1.0, 0.02)
    assert _fell_behind_line(_with_pacing({}, pacer), pacer) is None  # kept pace
    pacer.reanchors, pacer.behind_s = 1, 1.18496
    summary = _with_pacing({}, pacer)
    assert summary["realtime_behind_s"] == 1.185
    line = _fell_behind_line(summary, pacer)
    assert f"1 time(s), {summary['realtime_behind_s']:.2f} s in all" in line, line
    assert _fell_behind_line({}, None) is None  # unpaced


def test_a_paced_run_says_how_far_it_fell_behind_real_time(tmp_path):
    from test_user_controller_close import _wait_for

    # A stalled host (the simulator descheduled for a second) made --realtime re-anchor its
    # schedule, silently: the vehicles' clock stayed that far behind the wall clock for the
    # rest of the flight, and a companion flying on its own clock (fly --clock local) flew
    # its reference that far ahead of the aircraft (a 1.5 s stall turned sine_pid's final
    # error at 8 s from 9.3 m to 1.9 m). The summary and stderr now say so.
    summary, log = tmp_path / "paced.json", tmp_path / "paced.mcap"
    sim = formation_popen(["run", str(SCENARIOS / "sine_pid.yaml"), "--duration", "4",
                           "--realtime", "1", "--out", str(log), "--no-progress",
                           "--summary", str(summary)])
    try:
        # into the paced flight: its log is open (the build, however long it takes on a
        # loaded machine, is over), and half a second of it has flown
        _wait_for(log.with_name(log.name + ".partial"), sim)
        time.sleep(0.5)
        sim.send_signal(signal.SIGSTOP)
        time.sleep(1.2)
        sim.send_signal(signal.SIGCONT)
        _, err = sim.communicate(timeout=60)
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.communicate()
    assert sim.returncode == 0, err
    s = json.loads(summary.read_text())
    # dropped: the stall less what the pacer had slept ahead of it (at most one tick)
    assert 1.0 <= s["realtime_behind_s"] <= 4.0, s["realtime_behind_s"]
    assert s["sim_time_s"] == pytest.approx(4.0)
    lines = [line for line in err.splitlines() if "fell behind real time" in line]
    assert len(lines) == 1 and f"{s['realtime_behind_s']:.2f} s in all" in lines[0], err
    # unpaced, there is no schedule to fall behind
    r = run_cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--duration", "1", "--no-log",
                 "--no-progress", "--summary", str(tmp_path / "unpaced.json")], timeout=60)
    assert r.returncode == 0, r.stderr
    assert "realtime_behind_s" not in json.loads((tmp_path / "unpaced.json").read_text())


def test_the_pacer_keeps_the_wall_time_it_dropped():
    from formation.mavlink.pacing import MAX_LAG_S, RealtimePacer
    from formation.orchestrator import TickSnapshot

    def snap(k):
        return TickSnapshot(time_s=k * 0.01, tick=k, states={}, estimates={}, outputs={},
                            reference=None, targets={})

    p = RealtimePacer(1.0, 0.01)
    p.on_tick(snap(0))  # the start
    p.on_tick(snap(1))  # on schedule: sleeps to it
    assert (p.reanchors, p.behind_s) == (0, 0.0)
    time.sleep(MAX_LAG_S / 5)  # behind, but within the lag it catches up on
    p.on_tick(snap(2))
    assert (p.reanchors, p.behind_s) == (0, 0.0)
    k = 3
    for k in range(3, 3 + int(MAX_LAG_S / 5 / 0.01) + 2):
        p.on_tick(snap(k))  # caught up without sleeping: still no re-anchor
    assert p.reanchors == 0
    time.sleep(MAX_LAG_S + 0.3)
    p.on_tick(snap(k + 1))
    assert p.reanchors == 1
    assert MAX_LAG_S + 0.3 - 0.05 <= p.behind_s <= MAX_LAG_S + 0.3 + 0.5, p.behind_s


def test_a_dropout_nested_in_another_keeps_the_fix_lost_to_the_outer_end(tmp_path):
    """gps_dropout windows on agent 1 from 1 to 4 s and from 2 to 3 s: the sensor dead-reckons
    from 1 to 4 s (the open windows), and GPS_RAW_INT said a 3D fix again from the inner
    window's end at 3 s, the fix the aircraft did not have."""
    d = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    d["duration_s"] = 5.0
    d["faults"] = [{"type": "gps_dropout", "agent": 1, "start_s": 1.0, "end_s": 4.0},
                   {"type": "gps_dropout", "agent": 1, "start_s": 2.0, "end_s": 3.0}]
    path = tmp_path / "nested.yaml"
    path.write_text(yaml.safe_dump(d))
    rc, stderr, msgs = ground_station_hears([str(path), "--realtime", "4", "--no-log",
                                             "--no-progress"])
    assert rc == 0, stderr
    fixes = [(m.time_usec / 1e6, m.fix_type) for m in msgs
             if m.get_srcSystem() == 1 and m.get_type() == "GPS_RAW_INT"]
    assert sum(1.05 < t < 3.95 for t, _ in fixes) >= 20, fixes
    assert all(f == mav.GPS_FIX_TYPE_NO_FIX for t, f in fixes if 1.05 < t < 3.95), fixes
    assert all(f == mav.GPS_FIX_TYPE_3D_FIX for t, f in fixes if t < 0.95 or t > 4.05), fixes
    assert any(t > 4.05 for t, _ in fixes)
