"""FlightLog, repair and the frame conversions, checked by three independent MCAP readers."""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation import repair as repair_cmd
from formation.errors import ConfigError
from formation.frames import euler_ned_frd_to_quat_enu_flu, ned_to_enu, ned_to_geodetic, \
    rotate_ned_by_heading, wrap_pi
from formation.interfaces import (AgentState, Commands, Estimate, FormationTargets,
                                  GeodeticOrigin, ReferenceState)
from formation.log import FlightLog, double_message_descriptor

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mcap_check  # noqa: E402

ORIGIN = GeodeticOrigin(latitude_deg=47.3977, longitude_deg=8.5456, altitude_msl_m=408.0)
START_NS = 1_767_261_600_000_000_000  # 2026-01-01T10:00:00Z, as a scenario would fix it
AGENTS = (1, 2, 3)
OFFSETS_FRD_M = {1: (0.0, 0.0, 0.0), 2: (-20.0, -20.0, 0.0), 3: (-20.0, 20.0, 0.0)}
G_MPS2 = 9.80665
DT_S = 0.02


# ------------------------------------------------------------------------- a flight to log

def track(duration_s: float, *, turn_after_s: float, turn_rate_rps: float):
    """Yield (t, reference, states, targets, estimates, commands, values) of a V formation:
    a straight leg, then a coordinated turn (bank = atan(V omega / g)), 3 agents holding their
    slots with a small deterministic wobble so the errors are not all zero."""
    speed_mps, alt_m = 16.0, 120.0
    north = east = 0.0
    heading = math.radians(30.0)
    n_ticks = int(round(duration_s / DT_S))
    for k in range(n_ticks + 1):
        t = k * DT_S
        omega = turn_rate_rps if t >= turn_after_s else 0.0
        ref = ReferenceState(t, (north, east, -alt_m), wrap_pi(heading), speed_mps, omega, alt_m)
        mains = {a: tuple(r + o for r, o in zip(ref.position_ned_m,
                                                 rotate_ned_by_heading(OFFSETS_FRD_M[a], heading)))
                 for a in AGENTS}
        alts = {a: (m[0], m[1] + 8.0, m[2]) for a, m in mains.items()}
        states, targets, estimates, commands, values = {}, {}, {}, {}, {}
        for i, a in enumerate(AGENTS):
            wob = 1.5 * math.sin(0.7 * t + i)
            pos = (mains[a][0] + wob, mains[a][1] - 0.5 * wob, mains[a][2] + 0.2 * wob)
            roll = math.atan(speed_mps * omega / G_MPS2)
            lat, lon, _ = ned_to_geodetic(ORIGIN, pos)
            states[a] = AgentState(
                time_s=t, position_ned_m=pos,
                velocity_ned_mps=(speed_mps * math.cos(heading), speed_mps * math.sin(heading), 0.0),
                roll_rad=roll, pitch_rad=0.03, heading_rad=wrap_pi(heading),
                airspeed_mps=speed_mps + 0.1 * i, turn_rate_rps=omega, sideslip_rad=0.0,
                altitude_m=-pos[2], latitude_deg=lat, longitude_deg=lon, throttle=0.55)
            gps = (0.8 * math.sin(1.3 * t + i), 0.6 * math.cos(0.9 * t), 0.3)
            estimates[a] = Estimate(tuple(p + g for p, g in zip(pos, gps)), wrap_pi(heading),
                                    speed_mps, -pos[2] - 0.3)
            commands[a] = Commands(speed_mps + 0.5 * wob, omega, alt_m)
            targets[a] = FormationTargets(mains[a], alts[a], tuple(mains.values()),
                                          tuple(alts.values()), 3.0, 10.0, 2.0, 5.0)
            values[a] = {"observation": float(k % 4), "action": float((k // 5) % 3),
                         "selector": float(t > 5.0), "e_d_m": abs(wob), "e_psi_rad": 0.01 * wob,
                         "decpomdp_active": float(t > 5.0),
                         # named like a built-in field: kept as value_time_s
                         "time_s": t}
        yield t, ref, states, targets, estimates, commands, values
        north += speed_mps * math.cos(heading) * DT_S
        east += speed_mps * math.sin(heading) * DT_S
        heading += omega * DT_S


def fly(path: Path, *, duration_s: float = 20.0, flush_interval_s: float | None = None,
        wall_clock=None, status: str = "completed", **kwargs) -> list:
    if wall_clock is not None:
        kwargs["wall_clock"] = wall_clock
    log = FlightLog(path, start_time_ns=START_NS, agent_ids=AGENTS, origin=ORIGIN,
                    metadata={"scenario": "test-v", "seed": "7"},
                    flush_interval_s=flush_interval_s, **kwargs)
    ticks = []
    log.log_event(0.0, "info", "flight.start", "test flight")
    for t, ref, states, targets, estimates, commands, values in track(
            duration_s, turn_after_s=8.0, turn_rate_rps=0.15):
        log.log_reference(t, ref)
        for a in AGENTS:
            log.log_agent(t, a, states[a], estimates[a], commands[a], targets[a], values[a])
        log.log_scene(t, states, targets, ref)
        d = [math.dist(states[a].position_ned_m, states[b].position_ned_m)
             for a, b in ((1, 2), (1, 3), (2, 3))]
        log.log_global(t, {"global_state": float(t > 5.0), "min_separation_m": min(d)})
        ticks.append((t, ref, states, values))
    log.close(status=status, summary={"duration_s": duration_s, "min_separation_m": 12.5})
    log.close(status="again", summary={})  # idempotent: must not add anything
    return ticks


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "flight.mcap"
    ticks = fly(path)
    return path, ticks


# ------------------------------------------------------------------------- frames

def _rot_ned_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body FRD -> world NED, aerospace Z-Y-X (yaw, pitch, roll)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def _rot_of_quat(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


NED_TO_ENU = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
FLU_TO_FRD = np.diag([1, -1, -1])


@settings(max_examples=300, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_quaternion_is_the_ned_frd_attitude_seen_in_enu_flu(roll, pitch, yaw):
    q = euler_ned_frd_to_quat_enu_flu(roll, pitch, yaw)
    assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
    expected = NED_TO_ENU @ _rot_ned_frd(roll, pitch, yaw) @ FLU_TO_FRD
    np.testing.assert_allclose(_rot_of_quat(*q), expected, atol=1e-12)


def test_heading_east_is_yaw_zero_in_enu():
    q = euler_ned_frd_to_quat_enu_flu(0.0, 0.0, math.radians(90.0))
    np.testing.assert_allclose(q, (0.0, 0.0, 0.0, 1.0), atol=1e-12)
    # Heading north: nose along ENU +y, i.e. yaw +90 deg about ENU z (up).
    q = euler_ned_frd_to_quat_enu_flu(0.0, 0.0, 0.0)
    np.testing.assert_allclose(q, (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)),
                               atol=1e-12)


def test_pitch_up_and_right_roll_seen_in_enu():
    nose, left_wing = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])  # FLU axes
    r = _rot_of_quat(*euler_ned_frd_to_quat_enu_flu(0.0, math.radians(20.0), math.radians(90.0)))
    assert (r @ nose)[2] > 0.3 and (r @ nose)[0] > 0.9  # nose east and up
    r = _rot_of_quat(*euler_ned_frd_to_quat_enu_flu(math.radians(30.0), 0.0, 0.0))
    assert (r @ left_wing)[2] > 0.4  # right wing down = left wing up
    assert (r @ nose)[1] > 0.99  # still heading north
    assert ned_to_enu((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)


# ------------------------------------------------------------------------- contents

def test_flight_passes_all_three_checkers(flight):
    path, _ = flight
    py = mcap_check.check_all(path)
    topics = set(py.channels)
    expected = {f"/uav{a}/{k}" for a in AGENTS for k in ("tf", "fix", "state")} | {
        "/reference/tf", "/reference/state", "/scene", "/trails", "/fleet/state", "/events"}
    assert topics == expected
    schemas = {t: c["schema"] for t, c in py.channels.items()}
    assert schemas["/uav1/tf"] == "foxglove.FrameTransform"
    assert schemas["/uav2/fix"] == "foxglove.LocationFix"
    assert schemas["/scene"] == "foxglove.SceneUpdate"
    assert schemas["/events"] == "foxglove.Log"


def test_decoded_messages_match_what_was_logged(flight):
    path, ticks = flight
    py = mcap_check.check_with_python_reader(path)
    n = len(ticks)
    for a in AGENTS:
        for kind in ("tf", "state"):
            assert py.channels[f"/uav{a}/{kind}"]["count"] == n
        # fixes decimated to 10 Hz on a fixed grid: every 5th tick at 50 Hz
        assert py.channels[f"/uav{a}/fix"]["count"] == len(range(0, n, 5))
    k = 3 * n // 4  # in the turn
    k -= k % 5  # a tick with a fix
    t, ref, states, values = ticks[k]
    ns = START_NS + round(t * 1e9)
    s2 = states[2]
    log_time, tf = py.messages["/uav2/tf"][k]
    assert log_time == ns
    assert tf["timestamp"] == {"seconds": ns // 10**9, "nanos": ns % 10**9}
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "uav2")
    e, nn, u = ned_to_enu(s2.position_ned_m)
    assert (tf["translation"]["x"], tf["translation"]["y"], tf["translation"]["z"]) == (e, nn, u)
    q = euler_ned_frd_to_quat_enu_flu(s2.roll_rad, s2.pitch_rad, s2.heading_rad)
    assert tuple(tf["rotation"][c] for c in "xyzw") == pytest.approx(q, abs=1e-15)
    fix_time, fix = py.messages["/uav2/fix"][k // 5]
    assert fix_time == ns
    assert fix["latitude"] == s2.latitude_deg and fix["longitude"] == s2.longitude_deg
    assert fix["altitude"] == pytest.approx(ORIGIN.altitude_msl_m + s2.altitude_m)
    # the schema's unit: radians clockwise from north, in [0, 2 pi)
    assert fix["heading"] == pytest.approx(s2.heading_rad % (2 * math.pi), abs=1e-12)
    _, state = py.messages["/uav2/state"][k]
    assert state["time_s"] == t
    assert state["true_north_m"] == s2.position_ned_m[0]
    assert state["airspeed_mps"] == s2.airspeed_mps
    assert state["heading_deg"] == pytest.approx(math.degrees(s2.heading_rad))
    for key, v in values[2].items():
        assert state[key if key != "time_s" else "value_time_s"] == v
    assert state["true_formation_error_m"] > 0
    _, rs = py.messages["/reference/state"][k]
    assert rs["speed_mps"] == ref.speed_mps and rs["turn_rate_rps"] == ref.turn_rate_rps
    # Metadata: run description, eps of the formation, and the summary written by close().
    assert py.metadata["run"]["scenario"] == "test-v"
    assert py.metadata["run"]["start_time_ns"] == str(START_NS)
    assert float(py.metadata["formation"]["eps_p_m"]) == 10.0
    assert py.metadata["summary"]["status"] == "completed"
    assert py.metadata["summary"]["min_separation_m"] == "12.5"
    events = [m for _, m in py.messages["/events"]]
    assert [e["name"] for e in events] == ["flight.start", "log.close"]  # close() once only


def test_scene_entities_keep_their_ids(flight):
    path, ticks = flight
    py = mcap_check.check_with_python_reader(path)
    scenes = [m for _, m in py.messages["/scene"]]
    assert len(scenes) == pytest.approx(len(ticks) * DT_S / 0.1, abs=2)  # decimated to 10 Hz
    ids = [{e["id"] for e in s["entities"]} for s in scenes]
    fixed = {f"aircraft/uav{a}" for a in AGENTS} | {f"target/uav{a}" for a in AGENTS} | {
        "reference"}
    for s_ids in ids:
        assert fixed <= s_ids  # the same ids every update: Foxglove replaces, never piles up
    body = next(e for e in scenes[0]["entities"] if e["id"] == "aircraft/uav1")
    assert body["frame_id"] == "uav1" and body["frame_locked"] and len(body["cubes"]) == 4
    # The trail: the stretch since the last second in every /scene update (one fixed id), the
    # history in /trails once a second (one line per aircraft). After a seek Foxglove keeps
    # only the latest message of each topic: at any time, the latest of both must still
    # draw the whole path flown, joined, from the first scene point on.
    for s_ids in ids:
        assert {f"trail/uav{a}/recent" for a in AGENTS} <= s_ids
        assert not any(i.startswith("trail/uav1/") and i != "trail/uav1/recent" for i in s_ids)
    trails = py.messages["/trails"]
    assert len(trails) == pytest.approx(len(ticks) * DT_S, abs=2)  # once a second
    scene_times = [t for t, _ in py.messages["/scene"]]

    def line(msg, entity_id):
        e = next(e for e in msg["entities"] if e["id"] == entity_id)
        assert e["frame_id"] == "world" and len(e["lines"]) == 1
        return [(p["x"], p["y"], p["z"]) for p in e["lines"][0]["points"]]

    flown = [line(m, "trail/uav1/recent")[-1] for _, m in py.messages["/scene"]]
    for k in (len(scenes) // 3, len(scenes) - 1):  # "seek" to two scene times
        t = scene_times[k]
        hist = line(max((x for x in trails if x[0] <= t), key=lambda x: x[0])[1], "trail/uav1")
        recent = line(scenes[k], "trail/uav1/recent")
        last = k - k % 10  # the last whole second: 10 scene updates a second
        assert hist == flown[0:last + 1:10]  # a point a second, from the start
        assert recent == flown[last:k + 1]  # and every point since, from where it ends


def test_values_added_later_are_reported_and_missing_ones_are_nan(tmp_path):
    path = tmp_path / "keys.mcap"
    log = FlightLog(path, start_time_ns=START_NS, agent_ids=(1,), origin=ORIGIN, metadata={},
                    flush_interval_s=None)
    gen = track(0.1, turn_after_s=0.0, turn_rate_rps=0.0)
    for k, (t, ref, states, targets, estimates, commands, values) in enumerate(gen):
        vals = {"a": 1.0, "b": 2.0} if k == 0 else ({"a": 3.0, "c": 4.0} if k == 1 else {"b": 5.0})
        log.log_agent(t, 1, states[1], estimates[1], commands[1], targets[1], vals)
    log.close(status="completed", summary={})
    py = mcap_check.check_with_python_reader(path)
    rows = [m for _, m in py.messages["/uav1/state"]]
    assert (rows[0]["a"], rows[0]["b"]) == (1.0, 2.0)
    assert rows[1]["a"] == 3.0 and math.isnan(rows[1]["b"]) and "c" not in rows[1]
    assert math.isnan(rows[2]["a"]) and rows[2]["b"] == 5.0
    warnings = [m for _, m in py.messages["/events"] if m["name"] == "log.unknown_value"]
    assert len(warnings) == 1 and "'c'" in warnings[0]["message"]


def test_existing_file_is_not_overwritten(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(ConfigError):
        FlightLog(path, start_time_ns=START_NS, agent_ids=(1,), origin=ORIGIN, metadata={})
    assert path.read_bytes() == b"precious"


def test_state_descriptor_is_a_valid_file_descriptor_set():
    data = double_message_descriptor("formation.Test", ["x_m", "y_m"] + [f"f{i}" for i in range(20)])
    dec = mcap_check.ProtoDecoder.from_descriptor_set(data)
    fields = dec.messages["formation.Test"]
    assert [f.name for f in fields.values()][:2] == ["x_m", "y_m"]
    assert fields[22].name == "f19" and fields[22].type == 1  # double, two-byte tag


# ------------------------------------------------------------------------- determinism & flush

class _FakeWall:
    """A wall clock that advances 0.05 s per reading: flushes happen on a fixed schedule."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 0.05
        return self.now


def test_same_inputs_give_byte_identical_files(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    fly(a, duration_s=6.0)
    fly(b, duration_s=6.0)
    assert a.read_bytes() == b.read_bytes()
    # With wall-time flushing the chunk boundaries depend on the wall clock, nothing else:
    # the same flush schedule gives the same bytes again.
    c, d = tmp_path / "c.mcap", tmp_path / "d.mcap"
    fly(c, duration_s=6.0, flush_interval_s=1.0, wall_clock=_FakeWall())
    fly(d, duration_s=6.0, flush_interval_s=1.0, wall_clock=_FakeWall())
    assert c.read_bytes() == d.read_bytes()
    assert c.read_bytes() != a.read_bytes()  # more chunks...
    pa, pc = mcap_check.check_with_python_reader(a), mcap_check.check_with_python_reader(c)
    assert pa.messages == pc.messages  # ...same messages
    assert mcap_check.content_digest(a) == mcap_check.content_digest(c)


def test_sim_time_flushes_are_deterministic(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    fly(a, duration_s=6.0, flush_interval_sim_s=1.0)
    fly(b, duration_s=6.0, flush_interval_sim_s=1.0)
    assert a.read_bytes() == b.read_bytes()
    node = mcap_check.check_with_node(a)
    assert node["chunk_count"] >= 6  # a chunk per simulated second


def test_flush_puts_complete_chunks_on_disk_before_close(tmp_path):
    path = tmp_path / "f.mcap"
    clock = _FakeWall()
    log = FlightLog(path, start_time_ns=START_NS, agent_ids=AGENTS, origin=ORIGIN, metadata={},
                    flush_interval_s=1.0, wall_clock=clock)
    sizes = []
    for t, ref, states, targets, estimates, commands, values in track(
            4.0, turn_after_s=1.0, turn_rate_rps=0.1):
        log.log_reference(t, ref)
        sizes.append((log.flush_count, path.stat().st_size))
    assert log.flush_count >= 5
    grown = [s for n, s in sizes if n >= 2]
    assert grown and grown[-1] > sizes[0][1]  # bytes reached the file while still open
    # What is on disk now (before close) is a truncated file whose chunks a repair recovers.
    snapshot = tmp_path / "snapshot.mcap"
    snapshot.write_bytes(path.read_bytes())
    log.close(status="completed", summary={})
    report = repair_cmd.repair(snapshot, tmp_path / "snapshot.repaired.mcap")
    assert not report.complete and report.messages > 0


# ------------------------------------------------------------------------- SIGKILL + repair

CHILD = textwrap.dedent("""
    import sys, time
    sys.path[:0] = [{tests!r}, {repo!r}]
    from pathlib import Path
    import test_log as T
    from formation.log import FlightLog
    log = FlightLog(Path({path!r}), start_time_ns=T.START_NS, agent_ids=T.AGENTS,
                    origin=T.ORIGIN, metadata={{"scenario": "killed"}}, flush_interval_s=0.2)
    seen = 0
    def report(t):
        # A flush ends the call that triggered it: every message logged so far is in a chunk
        # handed to the OS.
        global seen
        if log.flush_count != seen:
            seen = log.flush_count
            print("FLUSHED", log.message_count, t, flush=True)
    for t, ref, states, targets, estimates, commands, values in T.track(
            600.0, turn_after_s=5.0, turn_rate_rps=0.1):
        log.log_reference(t, ref)
        report(t)
        for a in T.AGENTS:
            log.log_agent(t, a, states[a], estimates[a], commands[a], targets[a], values[a])
            report(t)
        log.log_global(t, {{"s": 1.0}})
        report(t)
        time.sleep(0.002)
""")


def test_sigkill_then_repair_keeps_everything_flushed(tmp_path):
    path = tmp_path / "killed.mcap"
    tests_dir = Path(__file__).resolve().parent
    code = CHILD.format(tests=str(tests_dir), repo=str(tests_dir.parent), path=str(path))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    flushed = []
    try:
        for line in proc.stdout:
            if line.startswith("FLUSHED"):
                _, count, t = line.split()
                flushed.append((int(count), float(t)))
                if len(flushed) >= 4:
                    break
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # no close(), no atexit: the file stays truncated
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert len(flushed) >= 4
    with pytest.raises(AssertionError):
        mcap_check.check_with_pymcap_cli(path)  # the killed file itself is not a valid MCAP
    out = tmp_path / "killed.repaired.mcap"
    args = argparse.Namespace(log=path, out=None, in_place=False, force=False)
    assert repair_cmd.execute(args) == 0
    assert out.exists()
    py = mcap_check.check_all(out)
    count, t_flushed = flushed[-1]
    assert py.message_count >= count
    # Every topic holds an unbroken run of ticks from t=0 to at least the last flushed tick.
    for topic in ("/uav1/tf", "/uav3/state", "/reference/state", "/fleet/state"):
        times = [lt for lt, _ in py.messages[topic]]
        expected = [START_NS + round(k * DT_S * 1e9) for k in range(len(times))]
        assert times == expected
        # The flush may have come before this topic's message of the last reported tick.
        assert times[-1] >= START_NS + round((t_flushed - DT_S) * 1e9)
    assert py.metadata["run"]["scenario"] == "killed"
    assert py.metadata["repair"]["source_complete"] == "false"


def test_repair_salvages_the_messages_of_a_cut_chunk(tmp_path):
    from mcap.reader import make_reader

    whole = tmp_path / "whole.mcap"
    # One big chunk: zstd compresses it as many blocks, like the SDK's stream while it fills a
    # chunk, so a prefix of it decompresses (a small chunk is one block: nothing to salvage).
    fly(whole, duration_s=30.0, chunk_size_bytes=64 * 1024 * 1024)
    with open(whole, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    last = max(chunks, key=lambda c: c.compressed_size)
    assert last.uncompressed_size > 1_000_000
    assert last.compression == "zstd"
    cut = tmp_path / "cut.mcap"
    # Keep 60 % of the last chunk's compressed bytes, as if the writer died while filling it.
    keep = last.chunk_start_offset + last.chunk_length - int(0.4 * last.compressed_size)
    cut.write_bytes(whole.read_bytes()[:keep])
    report = repair_cmd.repair(cut, tmp_path / "cut.repaired.mcap")
    assert not report.complete and report.salvaged_messages > 0
    py = mcap_check.check_all(report.path_out)
    full = mcap_check.check_with_python_reader(whole)
    # Everything before the cut chunk, and a prefix of it: for every topic a prefix of the
    # original messages, byte for byte.
    for topic, msgs in py.messages.items():
        assert msgs == full.messages[topic][:len(msgs)], topic
    before_last = sum(1 for m in full.messages["/uav1/tf"] if m[0] < last.message_start_time)
    assert len(py.messages["/uav1/tf"]) > before_last


def test_repair_refuses_non_mcap_and_existing_output(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not an mcap file\n")
    with pytest.raises(ConfigError, match="not an MCAP"):
        repair_cmd.repair(bad, tmp_path / "out.mcap")
    with pytest.raises(ConfigError, match="no such file"):
        repair_cmd.repair(tmp_path / "missing.mcap", tmp_path / "out.mcap")
    good = tmp_path / "good.mcap"
    fly(good, duration_s=1.0)
    existing = tmp_path / "good.repaired.mcap"
    existing.write_bytes(b"keep")
    with pytest.raises(ConfigError, match="exists"):
        repair_cmd.execute(argparse.Namespace(log=good, out=None, in_place=False, force=False))
    assert existing.read_bytes() == b"keep"
    before = mcap_check.check_with_python_reader(good).messages
    assert repair_cmd.execute(argparse.Namespace(log=good, out=None, in_place=True,
                                                 force=False)) == 0
    after = mcap_check.check_with_python_reader(good)
    assert after.messages == before
    assert after.metadata["repair"]["source_complete"] == "true"


def test_repair_cli_parser():
    parser = argparse.ArgumentParser()
    repair_cmd.configure(parser)
    args = parser.parse_args(["x.mcap", "--out", "y.mcap"])
    assert args.log == Path("x.mcap") and args.out == Path("y.mcap") and not args.in_place


def _repair_cli(argv: list[str], capsys) -> tuple[int, list[str]]:
    """Exit code and stderr lines of ``formation repair ARGV``, as formation.cli.main maps
    them, without its 12 ms parser build (one test repairs a thousand cuts). Anything but a
    FormationError propagates: a traceback fails the test."""
    from formation.errors import FormationError

    parser = argparse.ArgumentParser()
    repair_cmd.configure(parser)
    try:
        code = repair_cmd.execute(parser.parse_args(argv))
        err = capsys.readouterr().err
    except FormationError as exc:
        code, err = exc.exit_code, f"formation repair: {exc}"
    return code, err.strip().splitlines()


def test_repair_handles_a_cut_at_any_byte(tmp_path, capsys):
    """A killed writer can stop at any byte: inside the header (nothing to recover: one line,
    exit 2, nothing written), inside a chunk, a MessageIndex record, DataEnd or the summary
    (an indexed file of everything complete before the cut)."""
    from mcap.reader import make_reader

    whole = tmp_path / "whole.mcap"
    fly(whole, duration_s=3.0, chunk_size_bytes=32 * 1024)  # a dozen chunks, each indexed
    data = whole.read_bytes()
    with open(whole, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 3
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")
    ends = [(c.chunk_start_offset + c.chunk_length,
             c.chunk_start_offset + c.chunk_length + c.message_index_length) for c in chunks]
    data_end = ends[-1][1]
    cuts = set(range(header_end + 20))
    # Every byte of the first chunk's MessageIndex records (each field of each record), a
    # sample of the second's.
    for step, c, (chunk_end, index_end) in zip((1, 37), chunks, ends):
        cuts.update(range(c.chunk_start_offset, c.chunk_start_offset + 50, 3))
        cuts.update(range(chunk_end - 2, index_end, step))
        cuts.update(range(index_end - 2, index_end + 2))
    cuts.update(range(data_end - 2, data_end + 30))  # DataEnd and the summary's first records
    cuts.update(range(header_end, len(data), 9973))
    cuts.update(range(len(data) - 20, len(data)))
    full_check = {ends[0][0] + 1, ends[0][1] - 1, ends[1][0] + 5, data_end, len(data) - 1}
    # the second chunk's index is sampled every 37 bytes: its point 5 bytes in was no cut, so
    # that decode never ran; every point checked in full is also a cut
    cuts |= full_check
    cut, out = tmp_path / "cut.mcap", tmp_path / "out" / "cut.repaired.mcap"
    out.parent.mkdir()
    recovered: dict[int, int] = {}
    checked: set[int] = set()
    for n in sorted(cuts):
        cut.write_bytes(data[:n])
        out.unlink(missing_ok=True)
        code, err = _repair_cli([str(cut), "--out", str(out)], capsys)
        if n < header_end:
            assert code == 2 and len(err) == 1 and err[0].startswith(
                f"formation repair: {cut}: "), (n, err)
            assert not any(out.parent.iterdir()), n  # nothing written, not even a temp file
            continue
        assert code == 0, (n, err)
        assert [p.name for p in out.parent.iterdir()] == [out.name], n
        with open(out, "rb") as f:  # indexed: a summary with statistics and the repair record
            reader = make_reader(f)
            recovered[n] = reader.get_summary().statistics.message_count
            assert "repair" in {m.name for m in reader.iter_metadata()}, n
        if n in full_check:  # every message decoded, through the index, as counted
            assert mcap_check.check_with_python_reader(
                out, keep_messages=False).message_count == recovered[n]
            checked.add(n)
    assert checked == full_check, sorted(full_check - checked)
    counts = [recovered[n] for n in sorted(recovered)]
    assert counts == sorted(counts)  # a longer prefix never recovers less
    total = mcap_check.check_with_python_reader(whole, keep_messages=False).message_count
    assert recovered[data_end] == recovered[len(data) - 1] == total
    for chunk_end, index_end in ends[:2]:  # a cut index loses nothing of its chunk
        in_index = {recovered[n] for n in recovered if chunk_end <= n <= index_end}
        assert len(in_index) == 1 and in_index.pop() > 0


def _unfinished_header(data: bytes, chunk) -> bytes:
    """``data`` cut at the end of ``chunk``, the chunk's header as the SDK left it between the
    two writes that end a chunk (seen with strace): the chunk starts with a placeholder length
    and a header of placeholders (times 0, uncompressed size, CRC and records length all
    ones); at its end the length is patched first, the header in a second write."""
    import struct

    start = chunk.chunk_start_offset
    body = start + 9
    clen = struct.unpack_from("<I", data, body + 28)[0]
    records = body + 32 + clen
    return (data[:body] + bytes(16) + b"\xff" * 12 + data[body + 28:records]
            + b"\xff" * 8 + data[records + 8:start + chunk.chunk_length])


def test_repair_recovers_a_chunk_killed_between_its_two_header_writes(tmp_path, capsys):
    """Killed between patching a chunk's length and its header, the file holds a whole chunk
    with a placeholder records length: repair crashed (mcap's reader tried to read 2^64 bytes:
    OverflowError, a traceback), and catching that alone lost the chunk whose bytes are all on
    disk, the last one before close included."""
    from mcap.reader import make_reader

    whole = tmp_path / "whole.mcap"
    fly(whole, duration_s=3.0, chunk_size_bytes=32 * 1024)
    data = whole.read_bytes()
    with open(whole, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 3
    out = tmp_path / "out.mcap"
    for chunk in (chunks[0], chunks[len(chunks) // 2], chunks[-1]):
        finished = tmp_path / "finished.mcap"  # the same cut, the header already patched
        finished.write_bytes(data[:chunk.chunk_start_offset + chunk.chunk_length])
        expected = mcap_check.check_with_python_reader(
            repair_cmd.repair(finished, tmp_path / "finished.repaired.mcap", in_place=False)
            .path_out)
        (tmp_path / "finished.repaired.mcap").unlink()
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(_unfinished_header(data, chunk))
        out.unlink(missing_ok=True)
        code, err = _repair_cli([str(cut), "--out", str(out)], capsys)
        assert code == 0, err
        py = mcap_check.check_all(out)
        assert py.messages == expected.messages, chunk.chunk_start_offset
        assert py.metadata["repair"]["stop_reason"].startswith("unfinished chunk at the end")


def _file_states(trace_prefix: Path, name: str) -> list[bytes]:
    """The bytes of the file ``name`` after each write a traced run made to it, rebuilt from
    ``strace -ff -xx`` output: what a SIGKILL after that syscall would leave (the writer's
    buffers die with it, the kernel's page cache does not)."""
    import re

    call = re.compile(r"^(\w+)\((.*)\)\s+= (-?\d+)")
    text = re.compile(r'"((?:\\x[0-9a-f]{2})*)"')

    def unescape(arg: str) -> bytes:
        return bytes.fromhex(text.search(arg).group(1).replace("\\x", ""))

    sessions: list[list[tuple]] = []
    for trace in sorted(trace_prefix.parent.glob(trace_prefix.name + ".*")):
        fd, ops = None, None
        for line in trace.read_text().splitlines():
            m = call.match(line)
            if m is None:
                continue
            fn, args, ret = m.group(1), m.group(2), int(m.group(3))
            if fn == "openat" and ret >= 0 and unescape(args).decode().endswith(name):
                fd, ops = ret, [("open", "O_TRUNC" in args)]
                sessions.append(ops)
                continue
            if fd is None or not args.startswith(f"{fd}, ") and args != str(fd):
                continue
            if fn == "close":
                fd = None
            elif fn == "write":
                ops.append(("write", unescape(args)))
            elif fn == "pwrite64":
                ops.append(("pwrite", unescape(args), int(args.rsplit(", ", 1)[1])))
            elif fn == "lseek":
                ops.append(("seek", ret))
            else:  # a syscall this replay does not model: the test would prove nothing
                raise AssertionError(f"unmodelled {fn} on the log file: {line[:200]}")
    written = [ops for ops in sessions if any(op[0] != "seek" for op in ops[1:])]
    assert len(written) == 1, f"{len(written)} writers of {name}"
    buf, pos, states = bytearray(), 0, [b""]
    for op in written[0][1:]:
        if op[0] == "seek":
            pos = op[1]
            continue
        at = pos if op[0] == "write" else op[2]
        buf[len(buf):at] = bytes(max(0, at - len(buf)))
        buf[at:at + len(op[1])] = op[1]
        if op[0] == "write":
            pos = at + len(op[1])
        states.append(bytes(buf))
    return states


@pytest.mark.skipif(not shutil.which("strace"), reason="needs strace to record the writes")
@pytest.mark.parametrize("writer", ["inline", "process"])
def test_repair_after_a_kill_at_every_write_of_a_real_run(tmp_path, capsys, writer):
    """A real 3 s run, its log writes recorded with strace; the file as a SIGKILL after each
    of them would leave it (the first second, every chunk's end, close) is repaired: exit 0
    with a prefix of every topic of the finished log (nothing duplicated or reordered), never
    fewer messages than an earlier kill gave, all of them once the log was closed; an empty or
    header-less file is refused in one line."""
    from conftest import REPO, SCENARIOS

    out = tmp_path / "run.mcap"
    prefix = tmp_path / "trace"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        ["strace", "-ff", "-xx", "-s", "100000000", "-o", str(prefix),
         "-e", "trace=openat,write,pwrite64,writev,pwritev,lseek,close,ftruncate,dup,dup2,dup3",
         sys.executable, "-m", "formation", "run", str(SCENARIOS / "sine_pid.yaml"),
         "--duration", "3", "--out", str(out), "--no-progress", "--log-writer", writer],
        capture_output=True, text=True, timeout=300, env=env)
    if proc.returncode != 0 and "ptrace" in proc.stderr:
        pytest.skip(f"strace cannot trace here: {proc.stderr.strip()[:200]}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    states = _file_states(prefix, out.name + ".partial")
    assert states[-1] == out.read_bytes()
    final = mcap_check.check_with_python_reader(out)
    header_end = 8 + 9 + int.from_bytes(states[-1][9:17], "little")
    cut, fixed = tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    counts = []
    for i, state in enumerate(states):
        cut.write_bytes(state)
        fixed.unlink(missing_ok=True)
        code, err = _repair_cli([str(cut), "--out", str(fixed)], capsys)
        if len(state) < header_end:  # no whole Header record: nothing to recover
            assert code == 2 and len(err) == 1 and err[0].startswith(
                f"formation repair: {cut}: "), (i, err)
            continue
        assert code == 0, (i, len(state), err)
        py = mcap_check.check_with_python_reader(fixed)
        for topic, msgs in py.messages.items():
            assert msgs == final.messages[topic][:len(msgs)], (i, topic)
        counts.append(py.message_count)
    assert counts == sorted(counts), counts
    assert counts[-1] == final.message_count
    assert len(counts) > 50  # chunks, their indexes, the summary: many states were tried


def test_repair_of_a_file_cut_in_its_header_is_one_line_exit_2(tmp_path):
    from conftest import run_cli

    whole = tmp_path / "whole.mcap"
    fly(whole, duration_s=1.0)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[:20])
    proc = run_cli(["repair", str(cut)], cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [
        f"formation repair: {cut}: cut inside the MCAP header (20 bytes): nothing to recover"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "whole.mcap"]


def test_repair_says_what_is_wrong_with_an_input_it_cannot_use(tmp_path, capsys):
    """A directory was reported as "no such file", and the empty file a run killed before its
    log writer started leaves (the process writer's parent creates it), or one cut inside the
    magic, as "not an MCAP file"."""
    log = tmp_path / "good.mcap"
    fly(log, duration_s=1.0)
    empty = tmp_path / "run.mcap.partial"
    empty.write_bytes(b"")
    short = tmp_path / "short.mcap"
    short.write_bytes(log.read_bytes()[:5])
    folder = tmp_path / "folder.mcap"
    folder.mkdir()
    afile = tmp_path / "afile"
    afile.write_text("keep")
    before = sorted(tmp_path.iterdir())
    for argv, line in (
            ([str(folder)], f"{folder}: is a directory, not a log"),
            ([str(empty)], f"{empty}: empty file: nothing to recover"),
            ([str(short)], f"{short}: cut inside the MCAP magic (5 bytes): nothing to recover"),
            ([str(log), "--out", str(afile / "x.mcap")],
             f"{afile / 'x.mcap'}: output directory {afile} is not a directory")):
        code, err = _repair_cli(argv, capsys)
        assert (code, err) == (2, [f"formation repair: {line}"]), argv
    assert sorted(tmp_path.iterdir()) == before and afile.read_text() == "keep"
    assert not any(folder.iterdir())


def test_repair_output_in_a_missing_directory_is_one_line_exit_2(tmp_path, capsys):
    log = tmp_path / "good.mcap"
    fly(log, duration_s=1.0)
    before = sorted(tmp_path.iterdir())
    code, err = _repair_cli([str(tmp_path / "nodir" / "x.mcap"), "--in-place"], capsys)
    assert code == 2 and err == [f"formation repair: {tmp_path / 'nodir' / 'x.mcap'}: no such file"]
    code, err = _repair_cli([str(log), "--out", str(tmp_path / "nodir" / "x.mcap")], capsys)
    assert code == 2 and len(err) == 1 and "does not exist" in err[0], err
    code, err = _repair_cli([str(log), "--out", str(tmp_path), "--force"], capsys)
    assert code == 2 and len(err) == 1 and "is a directory" in err[0], err
    assert sorted(tmp_path.iterdir()) == before


def test_repair_of_a_damaged_chunk_skips_only_that_chunk(tmp_path, capsys):
    """A log damaged inside a chunk (a bad copy off the field laptop, a flaky card) made zstd
    fail in mcap's reader: a ZstdError traceback, nothing written; then reading stopped there
    like at a cut, losing every later chunk. Now that chunk alone is skipped (more cases, on
    real simulator logs, in test_repair_damage.py)."""
    import io

    from mcap.exceptions import EndOfFile
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    whole = tmp_path / "whole.mcap"
    fly(whole, duration_s=3.0, chunk_size_bytes=32 * 1024)
    data = bytearray(whole.read_bytes())
    with open(whole, "rb") as f:
        summary = make_reader(f).get_summary()
    damaged = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    start = damaged.chunk_start_offset
    in_damaged = []
    try:
        for r in StreamReader(io.BytesIO(bytes(data[start:start + damaged.chunk_length])),
                              skip_magic=True).records:
            if isinstance(r, Message):
                in_damaged.append((summary.channels[r.channel_id].topic, r.log_time))
    except EndOfFile:  # a lone chunk: no footer after it
        pass
    assert len(in_damaged) > 100
    middle = start + damaged.chunk_length // 2
    data[middle:middle + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "fixed.mcap"
    code, err = _repair_cli([str(bad), "--out", str(out)], capsys)
    assert code == 0, err
    py = mcap_check.check_all(out)
    full = mcap_check.check_with_python_reader(whole)
    # Chunks end on size here: one tick's messages can straddle two chunks, so a message is
    # lost only if its own chunk was the damaged one.
    lost = {}
    for topic, t in in_damaged:
        lost[topic, t] = lost.get((topic, t), 0) + 1
    for topic, msgs in full.messages.items():
        kept = py.messages.get(topic, [])
        assert len(kept) == len(msgs) - sum(n for (tp, _), n in lost.items() if tp == topic)
        assert all(m in msgs for m in kept), topic
    assert max(m[0] for m in py.messages["/uav1/state"]) == max(
        m[0] for m in full.messages["/uav1/state"])
    assert py.metadata["repair"]["source_complete"] == "true"
    assert py.metadata["repair"]["messages_lost"] == str(len(in_damaged))


# ------------------------------------------------------------------------- hand encoders

def _sdk_decoded(msg) -> dict:
    schema = type(msg).get_schema()
    dec = mcap_check.ProtoDecoder.from_descriptor_set(schema.data)
    return dec.decode(schema.name, msg.encode())


def _decoded(schema_cls, data: bytes) -> dict:
    schema = schema_cls.get_schema()
    return mcap_check.ProtoDecoder.from_descriptor_set(schema.data).decode(schema.name, data)


finite = st.floats(-1e7, 1e7, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, (2**32 - 1) * 10**9), finite, finite, finite, finite, finite, finite, finite)
def test_frame_transform_encoder_matches_the_sdk(ns, x, y, z, qx, qy, qz, qw):
    from foxglove import messages as m

    from formation import foxglove_pb as pb
    enc = pb.FrameTransformEncoder("world", "uav7")
    mine = enc.encode(pb.timestamp_field(1, ns), x, y, z, qx, qy, qz, qw)
    sdk = m.FrameTransform(timestamp=m.Timestamp(sec=ns // 10**9, nsec=ns % 10**9),
                           parent_frame_id="world", child_frame_id="uav7",
                           translation=m.Vector3(x=x, y=y, z=z),
                           rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw))
    assert _decoded(m.FrameTransform, mine) == _sdk_decoded(sdk)


@given(st.lists(st.integers(0, 2**63), min_size=1, max_size=50))
def test_timestamp_fields_cache_gives_plain_encoding(times_ns):
    from formation import foxglove_pb as pb
    cache = pb.TimestampFields()
    for ns in times_ns + times_ns[::-1]:
        assert cache.fields(ns) == (pb.timestamp_field(1, ns), pb.timestamp_field(6, ns))


@settings(max_examples=100, deadline=None)
@given(st.integers(0, (2**32 - 1) * 10**9), st.floats(-90, 90), st.floats(-180, 180), finite,
       st.floats(0, 6.28))
def test_location_fix_encoder_matches_the_sdk(ns, lat, lon, alt, heading):
    from foxglove import messages as m

    from formation import foxglove_pb as pb
    rgba = (0.1, 0.2, 0.3, 1.0)
    mine = pb.LocationFixEncoder("uav2", rgba).encode(pb.timestamp_field(6, ns), lat, lon, alt,
                                                      heading)
    sdk = m.LocationFix(timestamp=m.Timestamp(sec=ns // 10**9, nsec=ns % 10**9),
                        frame_id="uav2", latitude=lat, longitude=lon, altitude=alt,
                        heading=heading, color=m.Color(r=0.1, g=0.2, b=0.3, a=1.0))
    assert _decoded(m.LocationFix, mine) == _sdk_decoded(sdk)


def test_scene_encoders_match_the_sdk():
    from foxglove import messages as m

    from formation import foxglove_pb as pb
    ns = START_NS + 123_456_789
    ts = pb.timestamp_field(1, ns)
    stamp = m.Timestamp(sec=ns // 10**9, nsec=ns % 10**9)
    ident = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    col = m.Color(r=0.9, g=0.2, b=0.2, a=0.5)
    rgba = (0.9, 0.2, 0.2, 0.5)
    pts = [(1.0, 2.0, 3.0), (4.0, 5.0, 6.5)]
    mine = (pb.deletion(ts, "aircraft/uav9")
            + pb.scene_entity(ts, pb.entity_head("uav1", "aircraft/uav1", True)
                              + pb.arrow((1.0, 0.0, 0.0), 2.0, 0.1, 0.5, 0.3, rgba)
                              + pb.cube((0.0, 0.0, 0.5), (1.0, 2.0, 0.1), rgba)
                              + pb.sphere((3.0, 4.0, 5.0), 6.0, rgba)
                              + pb.line_strip([pb.point3_field(*p) for p in pts], 2.0, rgba)))

    def pose(x, y, z):
        return m.Pose(position=m.Vector3(x=x, y=y, z=z), orientation=ident)

    sdk = m.SceneUpdate(
        deletions=[m.SceneEntityDeletion(timestamp=stamp, type=m.SceneEntityDeletionType.MatchingId,
                                         id="aircraft/uav9")],
        entities=[m.SceneEntity(
            timestamp=stamp, frame_id="uav1", id="aircraft/uav1", frame_locked=True,
            arrows=[m.ArrowPrimitive(pose=pose(1.0, 0.0, 0.0), shaft_length=2.0,
                                     shaft_diameter=0.1, head_length=0.5, head_diameter=0.3,
                                     color=col)],
            cubes=[m.CubePrimitive(pose=pose(0.0, 0.0, 0.5), size=m.Vector3(x=1.0, y=2.0, z=0.1),
                                   color=col)],
            spheres=[m.SpherePrimitive(pose=pose(3.0, 4.0, 5.0),
                                       size=m.Vector3(x=6.0, y=6.0, z=6.0), color=col)],
            lines=[m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, pose=pose(0, 0, 0),
                                   thickness=2.0, scale_invariant=True,
                                   points=[m.Point3(x=a, y=b, z=c) for a, b, c in pts],
                                   color=col)])])
    assert _decoded(m.SceneUpdate, mine) == _sdk_decoded(sdk)


# ------------------------------------------------------------------------- signals

SIGNAL_CHILD = textwrap.dedent("""
    import signal, sys, time
    sys.path[:0] = [{tests!r}, {repo!r}]
    from pathlib import Path
    import test_log as T
    from formation.log import FlightLog
    log = FlightLog(Path({path!r}), start_time_ns=T.START_NS, agent_ids=T.AGENTS,
                    origin=T.ORIGIN, metadata={{"scenario": "signalled"}}, flush_interval_s=0.2)
    def on_term(signum, frame):
        # The harsh case: close() from inside the handler, possibly in the middle of a tick;
        # the rest of that tick's log calls must become no-ops.
        log.close(status="interrupted", summary={{"signal": signum}})
    signal.signal(signal.SIGTERM, on_term)
    print("READY", flush=True)
    for t, ref, states, targets, estimates, commands, values in T.track(
            600.0, turn_after_s=5.0, turn_rate_rps=0.1):
        log.log_reference(t, ref)
        for a in T.AGENTS:
            log.log_agent(t, a, states[a], estimates[a], commands[a], targets[a], values[a])
        log.log_scene(t, states, targets, ref)
        log.log_global(t, {{"s": 1.0}})
        if log.closed:
            print("CLOSED", t, flush=True)
            break
        time.sleep(0.001)
""")


def test_close_from_a_sigterm_handler_gives_a_complete_file(tmp_path):
    path = tmp_path / "signalled.mcap"
    tests_dir = Path(__file__).resolve().parent
    code = SIGNAL_CHILD.format(tests=str(tests_dir), repo=str(tests_dir.parent), path=str(path))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("READY")
    import time as _time
    _time.sleep(1.5)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "CLOSED" in out
    py = mcap_check.check_all(path)  # indexed and complete: no repair needed
    assert py.metadata["summary"]["status"] == "interrupted"
    assert py.metadata["summary"]["signal"] == str(int(signal.SIGTERM))
    assert py.messages["/events"][-1][1]["name"] == "log.close"
    assert py.channels["/uav1/tf"]["count"] > 50
