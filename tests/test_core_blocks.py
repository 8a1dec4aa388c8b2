"""The orchestrator's blocks on their own: virtual leader, profiles, GPS, radio link."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import SCENARIOS
from formation.frames import wrap_pi
from formation.interfaces import (AgentState, Estimate, GeodeticOrigin, RadioMessage,
                                  ReferenceState)
from formation.radio import AgentRadio, RadioLink
from formation.reference import FormationGeometry, VirtualLeader, make_profile
from formation.scenario import Formation, Gps, Reference
from formation.sensors import GpsSensor

ORIGIN = GeodeticOrigin(-15.7639, -47.8706, 1100.0)


def test_leader_flies_the_exact_circle() -> None:
    v, w = 17.0, 0.1
    leader = VirtualLeader(Reference.model_validate(
        {"speed_mps": v, "turn_rate_rps": w, "altitude_m": 100.0}))
    dt = 0.01
    for _ in range(int(round(2 * math.pi / w / dt))):  # one full turn
        leader.advance(dt)
    s = leader.state()
    # Radius v/w = 170 m; after one period the leader is back where it started.
    assert math.hypot(*s.position_ned_m[:2]) < 1e-6 * 170 + 0.2 * v * dt
    leader2 = VirtualLeader(Reference.model_validate(
        {"speed_mps": v, "turn_rate_rps": w, "altitude_m": 100.0}))
    steps = int(round(math.pi / w / dt))  # about half a turn
    for _ in range(steps):
        leader2.advance(dt)
    t = steps * dt
    n, e, d = leader2.state().position_ned_m
    r = v / w
    assert n == pytest.approx(r * math.sin(w * t), abs=1e-6)
    assert e == pytest.approx(r * (1 - math.cos(w * t)), abs=1e-6)
    assert d == -100.0


def test_profiles() -> None:
    sine = make_profile(Reference.model_validate({
        "speed_mps": 1, "altitude_m": 1,
        "turn_rate_rps": {"type": "sine", "amplitude": 0.05, "angular_frequency_rps": 0.23,
                          "start_s": 25.0, "before": 0.0}}).turn_rate_rps)
    assert sine(10.0) == 0.0 and sine(25.0) == 0.0
    assert sine(30.0) == pytest.approx(0.05 * math.sin(0.23 * 30.0))
    ramp = make_profile(Reference.model_validate({
        "speed_mps": {"type": "piecewise_linear", "points": [[350, 2], [370, 10]]},
        "altitude_m": 1}).speed_mps)
    assert ramp(0) == 2 and ramp(360) == pytest.approx(6.0) and ramp(1000) == 10
    steps = make_profile(Reference.model_validate({
        "speed_mps": {"type": "steps", "initial": 1.0, "steps": [[5, 2.0], [7, 3.0]]},
        "altitude_m": 1}).speed_mps)
    assert [steps(t) for t in (0, 5, 6, 7, 100)] == [1.0, 2.0, 2.0, 3.0, 3.0]


def test_leader_takes_profile_times_at_the_tick_of_that_time() -> None:
    """A step written at 3.0 s is in force from the 300th 0.01 s tick, and a sine starting
    at 25.0 s is still 'before' there: the leader's clock summed its steps (300 x 0.01 =
    2.99999999999998), so steps on a tick came a tick late and sine starts a tick early."""
    leader = VirtualLeader(Reference.model_validate({
        "speed_mps": {"type": "steps", "initial": 16.0, "steps": [[3.0, 18.0], [8.0, 17.0]]},
        "turn_rate_rps": {"type": "sine", "amplitude": 0.05, "angular_frequency_rps": 0.23,
                          "start_s": 25.0, "before": 0.0},
        "altitude_m": {"type": "piecewise_linear", "points": [[0.0, 100.0], [8.0, 108.0]]}}))
    seen = {}
    for tick in range(2502):
        if tick in (299, 300, 800, 2500, 2501):
            s = leader.state()
            seen[tick] = (s.time_s, s.speed_mps, s.turn_rate_rps, s.altitude_m)
        leader.advance(0.01)
    assert seen[299][1] == 16.0 and seen[300][1] == 18.0
    assert seen[800][0] == 8.0 and seen[800][1] == 17.0 and seen[800][3] == 108.0
    assert seen[2500][0] == 25.0 and seen[2500][2] == 0.0
    assert seen[2501][2] == pytest.approx(0.05 * math.sin(0.23 * 25.01))


def test_formation_offsets_turn_with_the_reference() -> None:
    geo = FormationGeometry(Formation.model_validate({
        "margins": {"eps_d_m": 1, "eps_p_m": 2, "eps_r_m": 3, "eps_c_m": 4},
        "offsets": [{"agent": 2, "main_m": [15, 0, 0]}],
        "changes": [{"at_s": 50, "agent": 2, "main_m": [0, 15, 0]}]}))
    ref = ReferenceState(0.0, (100.0, 50.0, -100.0), math.pi / 2, 17.0, 0.0, 100.0)
    main, alt = geo.points(ref)
    assert main[2] == pytest.approx((100.0, 65.0, -100.0))  # "in front" while heading east
    assert alt == main
    assert geo.apply_changes(49.9) == []
    assert len(geo.apply_changes(50.0)) == 1
    main, _ = geo.points(ref)
    assert main[2] == pytest.approx((85.0, 50.0, -100.0))  # "right" of an eastbound leader


def test_an_agent_given_no_alternative_point_keeps_none_through_a_change() -> None:
    # time_varying_detached's alternative points stayed at the first formation's, drawn there
    # in Foxglove and measured against (true_alt_target_distance_m) after the change
    geo = FormationGeometry(Formation.model_validate({
        "margins": {"eps_d_m": 1, "eps_p_m": 2, "eps_r_m": 3, "eps_c_m": 4},
        "offsets": [{"agent": 1, "main_m": [15, 0, 0]},
                    {"agent": 2, "main_m": [0, 15, 0], "alt_m": [0, -15, 0]},
                    {"agent": 3, "main_m": [-15, 0, 0]}],
        "changes": [{"at_s": 10, "agent": 1, "main_m": [10, 0, 0]},
                    {"at_s": 10, "agent": 2, "main_m": [0, 10, 0]},
                    {"at_s": 10, "agent": 3, "main_m": [-15, 5, 0], "alt_m": [-15, -5, 0]},
                    {"at_s": 20, "agent": 3, "main_m": [-10, 0, 0]}]}))
    ref = ReferenceState(0.0, (0.0, 0.0, -100.0), 0.0, 17.0, 0.0, 100.0)
    geo.apply_changes(10.0)
    main, alt = geo.points(ref)
    assert alt[1] == main[1] == pytest.approx((10.0, 0.0, -100.0))   # none given: follows
    assert main[2] == pytest.approx((0.0, 10.0, -100.0))
    assert alt[2] == pytest.approx((0.0, -15.0, -100.0))             # its own: kept
    assert alt[3] == pytest.approx((-15.0, -5.0, -100.0))
    geo.apply_changes(20.0)
    main, alt = geo.points(ref)
    assert main[3] == pytest.approx((-10.0, 0.0, -100.0))
    assert alt[3] == pytest.approx((-15.0, -5.0, -100.0))            # given by a change: kept


def _truth(n: float, e: float) -> AgentState:
    return AgentState(0.0, (n, e, -100.0), (17.0, 0.0, 0.0), 0.0, 0.0, 0.0, 17.0, 0.0, 0.0,
                      100.0, 0.0, 0.0, 0.5)


def test_gps_noise_statistics_hold_and_seeding() -> None:
    def series(seed: int, agent: int) -> np.ndarray:
        gps = GpsSensor(Gps(sigma_m=4.0, bandwidth_hz=5.0), seed=seed, agent_id=agent,
                        outer_dt_s=0.01)
        return np.array([gps.estimate(_truth(0.0, 0.0)).position_ned_m for _ in range(20000)])

    a = series(1, 1)
    assert np.array_equal(a, series(1, 1))            # same seed, same noise
    assert not np.array_equal(a, series(1, 2))        # each agent its own generator
    assert not np.array_equal(a, series(2, 1))
    assert a[:, 0].std() == pytest.approx(4.0, rel=0.08)
    assert abs(a[:, 0].mean()) < 0.4
    # 5 Hz bandwidth -> a new draw every 0.1 s = 10 ticks, held in between.
    assert np.all(a[0:10, 0] == a[0, 0]) and a[10, 0] != a[9, 0]


def test_block_draws_keep_the_stream_across_block_edges() -> None:
    """Takes that straddle a block's end (3 from blocks of 5) still give the stream in order."""
    from formation.sensors import BlockDraws

    draws = BlockDraws(np.random.default_rng(4).standard_normal, 5)
    got = [x for _ in range(40) for x in draws.take(3)] + [draws.one() for _ in range(7)]
    assert got == np.random.default_rng(4).standard_normal(127).tolist()


def test_gps_block_draws_are_the_one_at_a_time_stream() -> None:
    """The sensor draws its normals in blocks; they must be the numbers (and the order) of
    three-at-a-time draws from the same generator, including across a sigma change."""
    from formation.sensors import NOISE_STREAM_GPS, agent_rng

    gps = GpsSensor(Gps(sigma_m=4.0, bandwidth_hz=50.0), seed=11, agent_id=2, outer_dt_s=0.01)
    ref = agent_rng(11, 2, NOISE_STREAM_GPS)
    truth = AgentState(0.0, (0.0, 0.0, -100.0), (17.0, 0.0, 0.0), 0.0, 0.0, 0.0, 17.0, 0.0,
                       0.0, 100.0, 0.0, 0.0, 0.5)
    for k in range(500):  # bandwidth 50 Hz at 100 Hz: a new draw every tick
        if k == 200:
            gps.sigma_m = 9.0
        sigma = 4.0 if k < 200 else 9.0
        z = ref.standard_normal(3)
        est = gps.estimate(truth).position_ned_m
        assert est == (sigma * float(z[0]), sigma * float(z[1]), -100.0 + sigma * float(z[2]))


def test_gps_fusion_reduces_error_and_dropout_dead_reckons() -> None:
    raw = GpsSensor(Gps(sigma_m=4.0), seed=3, agent_id=1, outer_dt_s=0.01)
    fused = GpsSensor(Gps(sigma_m=4.0, fusion_time_constant_s=2.0), seed=3, agent_id=1,
                      outer_dt_s=0.01)
    err_raw, err_fused = [], []
    for k in range(6000):
        truth = _truth(17.0 * k * 0.01, 0.0)
        err_raw.append(math.dist(raw.estimate(truth).position_ned_m, truth.position_ned_m))
        err_fused.append(math.dist(fused.estimate(truth).position_ned_m, truth.position_ned_m))
    assert np.mean(err_fused[1000:]) < 0.5 * np.mean(err_raw[1000:])
    fused.set_dropout(0.0)
    before = fused.estimate(_truth(1020.0, 0.0)).position_ned_m
    after = fused.estimate(_truth(1020.17, 0.0)).position_ned_m
    assert after[0] - before[0] == pytest.approx(0.17)  # inertial velocity only


def test_a_dropout_dead_reckons_with_its_velocity_error() -> None:
    """A dropout coasts on the velocity with a held horizontal error, in a direction drawn at
    its start from the agent's own stream: 1 m/s for 10 s ends 10 m off (it drifted ~1 cm on
    the true velocity), the same way for the same seed, and the GPS noise is untouched."""
    def fly(seed: int, plan) -> list[tuple[float, float, float]]:
        gps = GpsSensor(Gps(sigma_m=2.0), seed=seed, agent_id=1, outer_dt_s=0.01)
        out = []
        for k in range(3000):
            if k in plan:
                gps.set_dropout(plan[k])
            out.append(gps.estimate(_truth(17.0 * k * 0.01, 0.0)).position_ned_m)
        return out

    def off(est, k):  # estimate minus truth at tick k
        return (est[k][0] - 17.0 * k * 0.01, est[k][1], est[k][2] + 100.0)

    plain = fly(5, {})
    coast = fly(5, {1000: 1.0, 2000: None})
    assert coast[:1000] == plain[:1000]
    start = off(coast, 999)  # the last fix's noise, carried on by the dead reckoning
    end = off(coast, 1999)
    drift = math.hypot(end[0] - start[0], end[1] - start[1])
    assert drift == pytest.approx(10.0, abs=1e-6) and end[2] == pytest.approx(start[2])
    # fixes again after the window: the raw fix, the same noise as without the dropout
    assert coast[2100:] == plain[2100:]
    assert fly(5, {1000: 1.0, 2000: None}) == coast
    other = fly(6, {1000: 1.0, 2000: None})
    assert off(other, 1999) != pytest.approx(off(coast, 1999), abs=1.0)  # seeded direction
    # a window opening inside another changes the size, not the direction
    nested = fly(5, {1000: 1.0, 1500: 3.0, 2000: None})
    a = off(nested, 1499)
    b = off(nested, 1999)
    first = (a[0] - start[0], a[1] - start[1])
    second = (b[0] - a[0], b[1] - a[1])
    assert math.hypot(*second) == pytest.approx(15.0, abs=1e-6)
    assert second[0] * first[1] - second[1] * first[0] == pytest.approx(0.0, abs=1e-6)


def _link(**kw) -> tuple[RadioLink, dict[int, AgentRadio]]:
    radios = {i: AgentRadio(i, ORIGIN) for i in (1, 2, 3)}
    params = dict(range_m=100.0, loss_probability=0.0, latency_s=0.0, seed=7)
    params.update(kw)
    return RadioLink(radios, **params), radios


def _est(n: float, e: float) -> Estimate:
    return Estimate((n, e, -100.0), 0.3, 17.0, 100.0)


def test_radio_delivers_real_mavlink_within_range_only() -> None:
    link, radios = _link()
    pos = {1: (0.0, 0.0, -100.0), 2: (50.0, 0.0, -100.0), 3: (250.0, 0.0, -100.0)}
    data = radios[1].encode(1.0, _est(0.0, 0.0), (17.0, 0.0, 0.0))
    assert data[0] == 0xFD  # MAVLink 2 frame
    link.broadcast(1.0, 1, data, pos)
    link.deliver(1.0)
    heard = radios[2].neighbours(1.0, 1.0)
    assert [m.sender_id for m in heard] == [1]
    assert heard[0].position_ned_m[0] == pytest.approx(0.0, abs=0.02)
    assert heard[0].heading_rad == pytest.approx(0.3, abs=1e-3)
    assert radios[3].neighbours(1.0, 1.0) == []        # 250 m > 100 m range
    assert radios[2].neighbours(2.5, 1.0) == []        # stale after 1 s


def test_radio_latency_loss_and_silence() -> None:
    link, radios = _link(latency_s=0.2)
    pos = {1: (0.0, 0.0, -100.0), 2: (10.0, 0.0, -100.0), 3: (20.0, 0.0, -100.0)}
    link.broadcast(0.0, 1, radios[1].encode(0.0, _est(0, 0), (0, 0, 0)), pos)
    link.deliver(0.1)
    assert radios[2].neighbours(0.1, 1.0) == []
    link.deliver(0.2)
    assert len(radios[2].neighbours(0.2, 1.0)) == 1
    link.silent.add(1)
    link.broadcast(1.0, 1, radios[1].encode(1.0, _est(0, 0), (0, 0, 0)), pos)
    link.deliver(2.0)
    assert radios[3].packets_received == 1  # only the packet sent before the silence

    def delivered(seed: int) -> list[int]:
        lossy, r = _link(loss_probability=0.3, seed=seed)
        got = []
        for k in range(500):
            lossy.broadcast(k * 0.1, 1, r[1].encode(k * 0.1, _est(0, 0), (0, 0, 0)), pos)
            lossy.deliver(k * 0.1)
            got.append(r[2].packets_received)
        return got

    a = delivered(5)
    assert a == delivered(5)
    assert a[-1] == pytest.approx(350, abs=35)
    assert a != delivered(6)


def test_radio_fault_windows_that_overlap_and_a_loss_during_one() -> None:
    """Overlapping windows of one kind on one agent: the first to end ended the effect for
    both (in fly too, which shares the schedule and the link); the end of a silence
    un-silenced a lost agent."""
    from formation.scenario import (FaultSchedule, RadioLossyFault as RadioLossy,
                                    RadioSilentFault as RadioSilent, load_scenario)

    base = load_scenario(SCENARIOS / "sine_pid.yaml").scenario

    def flown(faults, link):
        """Step a schedule of ``faults`` as the orchestrator does; the link's state after
        each time asked for."""
        schedule = FaultSchedule(base.model_copy(update={"faults": faults}))

        def at(t: float) -> None:
            for _, _, f in schedule.due(t):
                link.apply_fault(f.agent, f.type, schedule.open_windows(f.agent, f.type))
        return at

    link, _ = _link()
    long_s = RadioSilent(type="radio_silent", agent=2, start_s=5.0, end_s=25.0)
    short_s = RadioSilent(type="radio_silent", agent=2, start_s=10.0, end_s=15.0)
    weak = RadioLossy(type="radio_lossy", agent=3, start_s=0.0, end_s=20.0, loss_probability=0.2)
    strong = RadioLossy(type="radio_lossy", agent=3, start_s=5.0, end_s=10.0,
                        loss_probability=0.9)
    at = flown([long_s, short_s, weak, strong], link)
    at(5.0)
    assert 2 in link.silent and link.extra_loss[3] == 0.9   # the strongest open window
    at(10.0)
    assert link.extra_loss[3] == 0.2         # back to the one still open
    at(15.0)
    assert 2 in link.silent                  # the 5-25 s window is still open
    at(20.0)
    assert 3 not in link.extra_loss
    at(25.0)
    assert 2 not in link.silent

    link, _ = _link()
    at = flown([short_s], link)
    at(10.0)
    link.remove(2)                           # lost during its silence
    at(15.0)
    assert 2 in link.silent


def test_radio_loss_draws_are_the_one_at_a_time_stream() -> None:
    """Loss is decided by each receiver's generator, drawn in blocks: the same numbers as one
    random() per in-range link, in order."""
    from formation.radio import NOISE_STREAM_RADIO
    from formation.sensors import agent_rng

    link, r = _link(loss_probability=0.5, seed=9)
    ref = {aid: agent_rng(9, aid, NOISE_STREAM_RADIO) for aid in r}
    pos = {1: (0.0, 0.0, -100.0), 2: (50.0, 0.0, -100.0), 3: (80.0, 0.0, -100.0)}
    expected_dropped = 0
    for k in range(700):
        sender = 1 + k % 3
        for receiver in sorted(r):
            if receiver != sender:
                expected_dropped += float(ref[receiver].random()) < 0.5
        link.broadcast(k * 0.1, sender, r[sender].encode(k * 0.1, _est(0, 0), (0, 0, 0)), pos)
        link.deliver(k * 0.1)
    assert link.dropped == expected_dropped


def test_radio_decoder_survives_garbage() -> None:
    rx = AgentRadio(2, ORIGIN)
    rng = np.random.default_rng(0)
    good = AgentRadio(1, ORIGIN).encode(0.0, _est(5.0, 5.0), (0, 0, 0))
    for _ in range(300):
        junk = rng.bytes(int(rng.integers(1, 300)))
        rx.receive(0.0, junk)
        flipped = bytearray(good)
        flipped[int(rng.integers(0, len(good)))] ^= 0xFF
        rx.receive(0.0, bytes(flipped))
    assert rx.packets_received <= 300  # corrupted frames fail their CRC
    rx.receive(0.0, good)
    assert 1 in rx.heard


def test_radio_fast_decoder_agrees_with_pymavlink() -> None:
    """The receiver's own GLOBAL_POSITION_INT decoder gives what pymavlink's parser gives,
    for random field values (zeros included: MAVLink 2 truncates trailing zero bytes of the
    payload) and every sender, and rejects every single-byte corruption the parser rejects."""
    from pymavlink.dialects.v20 import common as mavlink

    rng = np.random.default_rng(3)
    checked = truncated = 0
    for k in range(400):
        sender = int(rng.integers(1, 255))
        tx = mavlink.MAVLink(None, srcSystem=sender, srcComponent=191)
        tx.seq = int(rng.integers(0, 256))
        fields = [int(rng.integers(0, 2**32)), int(rng.integers(-2**31, 2**31)),
                  int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**31, 2**31)),
                  int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**15, 2**15)),
                  int(rng.integers(-2**15, 2**15)), int(rng.integers(-2**15, 2**15)),
                  int(rng.integers(0, 2**16))]
        for i in range(9):
            if rng.random() < 0.25:
                fields[i] = 0
        data = mavlink.MAVLink_global_position_int_message(*fields).pack(tx)
        truncated += len(data) < 12 + 28
        ref = mavlink.MAVLink(None, srcSystem=250, srcComponent=1).parse_buffer(data)[0]
        rx = AgentRadio(0 if sender != 0 else 1, ORIGIN)
        rx.receive(1.0, data)
        got = rx.heard[sender][1]
        want = RadioMessage(sender, ref.time_boot_ms / 1000.0,
                            rx._frame.to_ned(ref.lat * 1e-7, ref.lon * 1e-7, ref.alt * 1e-3),
                            wrap_pi(math.radians(ref.hdg / 100.0)),
                            (ref.vx * 0.01, ref.vy * 0.01, ref.vz * 0.01))
        assert got == want
        bad = bytearray(data)
        i = int(rng.integers(0, len(bad)))
        bad[i] ^= 1 << int(rng.integers(0, 8))
        parser = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
        parser.robust_parsing = True
        parsed = [m for m in (parser.parse_buffer(bytes(bad)) or [])
                  if m.get_type() == "GLOBAL_POSITION_INT"]
        rx2 = AgentRadio(0, ORIGIN)
        rx2.receive(1.0, bytes(bad))
        assert rx2.packets_received == len(parsed)
        checked += 1
    assert checked == 400 and truncated > 50


def test_radio_encoder_frames_exactly_as_pymavlink() -> None:
    """The sender's own framing gives pymavlink's bytes: every frame parses with pymavlink,
    re-packing the parsed fields with pymavlink's pack (same sender, component and sequence
    number) gives the same bytes, the fields are the estimate's, and the sequence number
    counts up and wraps at 256 like a real MAVLink stack's."""
    from pymavlink.dialects.v20 import common as mavlink

    from formation.frames import LocalFrame

    rng = np.random.default_rng(11)
    frame = LocalFrame(ORIGIN)
    tx = AgentRadio(7, ORIGIN)
    zero_fields = 0
    for k in range(600):
        n, e = rng.uniform(-5e4, 5e4, size=2)
        if k % 7 == 0:
            n = e = 0.0
        alt = 0.0 if k % 11 == 0 else float(rng.uniform(-50.0, 3000.0))
        vel = tuple(float(v) for v in rng.uniform(-400.0, 400.0, size=3))  # beyond int16 cm/s
        if k % 5 == 0:
            vel = (0.0, 0.0, 0.0)
        heading = 0.0 if k % 5 == 0 else float(rng.uniform(-10.0, 10.0))
        t = float(rng.uniform(0.0, 5e6))  # past 2**32 ms: the time field wraps
        est = Estimate((float(n), float(e), -alt), heading, 17.0, alt)
        data = tx.encode(t, est, vel)
        parsed = mavlink.MAVLink(None, srcSystem=250, srcComponent=1).parse_buffer(data)
        assert parsed is not None and len(parsed) == 1
        m = parsed[0]
        assert (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (7, 191, k % 256)
        ref = mavlink.MAVLink(None, srcSystem=7, srcComponent=191)
        ref.seq = k % 256
        again = mavlink.MAVLink_global_position_int_message(
            m.time_boot_ms, m.lat, m.lon, m.alt, m.relative_alt, m.vx, m.vy, m.vz,
            m.hdg).pack(ref)
        assert again == data
        zero_fields += len(data) < 12 + 28
        lat, lon, alt_msl = frame.to_geodetic(est.position_ned_m)
        assert m.lat == round(lat * 1e7) and m.lon == round(lon * 1e7)
        assert m.alt == round(alt_msl * 1000.0) and m.relative_alt == round(alt * 1000.0)
        assert (m.vx, m.vy, m.vz) == tuple(max(-32768, min(32767, round(v * 100.0)))
                                           for v in vel)
        assert m.hdg == round(math.degrees(heading % (2 * math.pi)) * 100.0) % 36000
        assert m.time_boot_ms == round(t * 1000.0) % 2**32
    assert zero_fields > 50  # frames whose trailing zero bytes MAVLink 2 leaves out


def test_point_velocity_is_the_derivative_of_the_point() -> None:
    geo = FormationGeometry(Formation.model_validate({
        "margins": {"eps_d_m": 1, "eps_p_m": 2, "eps_r_m": 3, "eps_c_m": 4},
        "offsets": [{"agent": 1, "main_m": [-15, 15, 0], "alt_m": [10, -5, 0]}]}))
    leader = VirtualLeader(Reference.model_validate(
        {"speed_mps": 17.0, "turn_rate_rps": 0.08, "altitude_m": 100.0,
         "initial": {"heading_deg": 30.0}}))
    dt = 1e-4
    for _ in range(100):
        leader.advance(0.01)
    ref0 = leader.state()
    p0 = geo.points(ref0)
    v_main, v_alt = geo.point_velocities(ref0)
    leader.advance(dt)
    p1 = geo.points(leader.state())
    for which, vel in ((0, v_main), (1, v_alt)):
        fd = [(b - a) / dt for a, b in zip(p0[which][1], p1[which][1])]
        assert fd == pytest.approx(list(vel[1]), abs=2e-3)


def test_radio_carries_velocity() -> None:
    link, radios = _link()
    pos = {1: (0.0, 0.0, -100.0), 2: (10.0, 0.0, -100.0)}
    link.broadcast(0.0, 1, radios[1].encode(0.0, _est(0, 0), (12.34, -5.6, 0.7)), pos)
    link.deliver(0.0)
    assert radios[2].neighbours(0.0, 1.0)[0].velocity_ned_mps == pytest.approx((12.34, -5.6, 0.7))
