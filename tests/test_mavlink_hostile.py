"""Hostile MAVLink on the split-mode port: random bytes, corrupted and truncated frames, wrong
and spoofed system ids, out-of-range and non-finite targets, and a flood. The simulator (real
JSBSim, real sockets) must fly on, answer as ArduPlane would, never command an aircraft
outside its FlightLimits, and never spend long in one tick on the traffic.

The simulation runs in this process (so an observer can see every command the inner loops
get); the attacker is a thread with its own socket, speaking real MAVLink bytes.
"""

from __future__ import annotations

import gc
import math
import random
import socket
import threading
import time
from collections import defaultdict

from pymavlink.dialects.v20 import ardupilotmega as mav

from conftest import SCENARIOS
from mavlink_support import LOOPBACK, free_udp_port

DURATION_S = 30.0
REALTIME = 4.0


class _GcClock:
    """CPU time this thread spends in the cyclic garbage collector (gc.callbacks)."""

    def __init__(self) -> None:
        self.total_s = 0.0
        self._t0: float | None = None

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.thread_time()
        elif self._t0 is not None:
            self.total_s += time.thread_time() - self._t0
            self._t0 = None


class _Recorder:
    """Every tick's commands and true states, and the CPU time the MAVLink observer took.

    CPU time of this thread (time.thread_time), not wall time: the attacker thread holds the
    GIL while it floods and other engineers' jobs share the cores, neither of which is work
    the observer does. Nor is a collection of the garbage collector that happens to run in
    the observer's slice: in a full test session it traverses every earlier test's objects
    (measured: 104 ms once), so its time is taken out."""

    def __init__(self, gc_clock: _GcClock) -> None:
        self.commands = defaultdict(list)
        self.states = defaultdict(list)
        self.tick_start = 0.0
        self.gc_at_start = 0.0
        self.gc_clock = gc_clock
        self.observer_s: list[float] = []  # per tick
        self.ticks = 0

    def on_tick(self, snap) -> None:
        self.tick_start = time.thread_time()
        self.gc_at_start = self.gc_clock.total_s
        self.ticks += 1
        for aid, out in snap.outputs.items():
            self.commands[aid].append(out.commands)
        for aid, st in snap.states.items():
            self.states[aid].append(st)

    def on_event(self, *a) -> None:
        pass

    def close(self) -> None:
        pass


class _After:
    def __init__(self, rec: _Recorder) -> None:
        self.rec = rec

    def on_tick(self, snap) -> None:
        rec = self.rec
        spent = time.thread_time() - rec.tick_start - (rec.gc_clock.total_s - rec.gc_at_start)
        rec.observer_s.append(spent)

    def on_event(self, *a) -> None:
        pass

    def close(self) -> None:
        pass


class _Sink:
    def __init__(self) -> None:
        self.data = b""

    def write(self, b) -> None:
        self.data = bytes(b)


class Attacker(threading.Thread):
    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.addr = (LOOPBACK, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.rng = random.Random(8)
        self.acks = defaultdict(list)  # (sysid, command) -> results, in order
        self.received = 0
        self.stop = threading.Event()
        self.done = threading.Event()
        self.error: BaseException | None = None
        self._parser = mav.MAVLink(None)
        self._parser.robust_parsing = True

    def pack(self, msg, src: int = 240, comp: int = 190) -> bytes:
        sink = _Sink()
        enc = mav.MAVLink(sink, srcSystem=src, srcComponent=comp)
        enc.send(msg)
        return sink.data

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.addr)
        except (BlockingIOError, ConnectionRefusedError, OSError):
            pass

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, ConnectionRefusedError, OSError):
                return
            for m in self._parser.parse_buffer(data) or []:
                self.received += 1
                if m.get_type() == "COMMAND_ACK" and m.target_system == 240:
                    self.acks[(m.get_srcSystem(), m.command)].append(m.result)

    def command_int(self, target, command, p1=0.0, p2=0.0, p3=0.0, z=0.0,
                    frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, src=240) -> None:
        self.send(self.pack(mav.MAVLink_command_int_message(
            target, 1, frame, command, 0, 0, p1, p2, p3, 0.0, 0, 0, z), src=src))

    def pause(self, s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            self.drain()
            time.sleep(0.005)

    def pause_until(self, done, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not done() and time.monotonic() < end:
            self.drain()
            time.sleep(0.005)

    def run(self) -> None:
        try:
            self._attack()
        except BaseException as exc:  # reported by the test
            self.error = exc
        finally:
            self.done.set()
            # closed here, not left to the collector: a test that failed kept the thread in its
            # traceback, and the socket's ResourceWarning surfaced in a later test's checks
            self.sock.close()

    def _attack(self) -> None:
        rng = self.rng
        self.send(self.pack(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
        self.pause(0.3)
        # 1. garbage: random bytes, MAVLink-looking garbage, corrupted CRCs, truncations
        good = self.pack(mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_GUIDED_CHANGE_SPEED, 0, 0, 16.0, 0, 0, 0, 0, 0))
        for i in range(400):
            kind = i % 4
            if kind == 0:
                data = rng.randbytes(rng.randint(1, 1400))
            elif kind == 1:
                data = bytes([0xFD, rng.randint(0, 255)]) + rng.randbytes(rng.randint(0, 300))
            elif kind == 2:
                b = bytearray(good)
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                data = bytes(b)
            else:
                data = good[:rng.randrange(1, len(good))]
            self.send(data)
        self.pause(0.3)
        # A datagram can end inside a message, and our parser (like ArduPilot's) reads a link
        # as one byte stream: it takes the next datagram's bytes for the rest of it. Which of
        # step 2's messages that swallowed hung on which of the 400 the socket buffer kept (a
        # loaded run answered the broadcast, which failed step 3's record). 300 zero bytes end
        # any message begun (a bad CRC) and are skipped between messages; sent once the
        # simulator has read the 400, so that they are not lost with those it could not keep.
        self.send(bytes(300))
        self.pause(0.1)
        # 2. wrong and spoofed system ids
        for target in (0, 4, 7, 255):
            self.command_int(target, mav.MAV_CMD_GUIDED_CHANGE_SPEED, 0, 21.0)
        self.command_int(2, mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, z=40.0, src=2)  # claims to be 2
        self.send(self.pack(mav.MAVLink_set_mode_message(0, 1, 12)))  # broadcast mode change
        self.pause_until(lambda: all(self.acks[(t, mav.MAV_CMD_GUIDED_CHANGE_SPEED)]
                                     for t in (1, 2, 3)), 20.0)
        self.pause(0.3)
        self.phase2_acks = {k: list(v) for k, v in self.acks.items()}
        self.acks.clear()
        # 3. out-of-range and non-finite targets, for aircraft 1 (every one must be DENIED)
        S, H, A = (mav.MAV_CMD_GUIDED_CHANGE_SPEED, mav.MAV_CMD_GUIDED_CHANGE_HEADING,
                   mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE)
        nan, inf = float("nan"), float("inf")
        self.bad = [(S, 0, 1000.0, 0, 0), (S, 0, -5.0, 0, 0), (S, 0, nan, 0, 0), (S, 0, inf, 0, 0),
                    (S, 3, 15.0, 0, 0), (S, 0, 13.4, 0, 0), (H, 1, 720.0, 1, 0),
                    (H, 1, -10.0, 1, 0), (H, 1, nan, 1, 0), (H, 9, 90.0, 1, 0), (H, 1, 360.0, 1, 0),
                    (H, 1, 90.0, nan, 0), (A, 0, 0, 0, -50.0), (A, 0, 0, 0, 0.0),
                    (A, 0, 0, 0, -1.0), (A, 0, 0, 0, 1e9), (A, 0, 0, 0, nan), (A, 0, 0, 0, 29.0)]
        # GUIDED first: 3 s of simulated silence have sent every aircraft to LOITER by now
        self.send(self.pack(mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, mav.PLANE_MODE_GUIDED, 0, 0, 0, 0, 0)))
        self.command_int(1, S, 0, 16.0)
        self.pause(0.05)
        for cmd, p1, p2, p3, z in self.bad:
            self.command_int(1, cmd, p1, p2, p3, z)
            self.pause(0.01)
        self.command_int(1, A, z=100.0, frame=mav.MAV_FRAME_LOCAL_NED)  # unsupported frame
        # extreme but legal: the fastest speed, a reversal with an absurd lateral-acceleration
        # limit, the floor altitude. Accepted, and the turn must still be clipped to 0.5 rad/s.
        self.command_int(1, S, 0, 22.0)
        self.command_int(1, H, 1, 180.0, 1e9)
        self.command_int(1, A, z=30.0)
        # every one of the 23 guided commands answered (a loaded machine answers late; a fixed
        # pause then snapshotted too few), and a moment for any answer that should not come
        self.pause_until(lambda: sum(len(self.acks[(1, c)]) for c in (S, H, A)) >= 23, 20.0)
        self.pause(0.3)
        self.phase3_acks = {k: list(v) for k, v in self.acks.items()}
        # 4. flood: requests that each produce replies, and guided commands, from many ports
        flood = [self.pack(mav.MAVLink_param_request_list_message(1, 1)),
                 self.pack(mav.MAVLink_command_long_message(
                     0, 0, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)),
                 self.pack(mav.MAVLink_command_int_message(
                     2, 1, 0, S, 0, 0, 0, 20.0, 0, 0, 0, 0, 0))]
        others = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(40)]
        for s in others:
            s.setblocking(False)
        end = time.monotonic() + 1.5
        self.flood_sent = 0
        while time.monotonic() < end:
            for s in others:
                try:
                    s.sendto(flood[self.flood_sent % 3], self.addr)
                    self.flood_sent += 1
                except OSError:
                    pass
            self.drain()
        for s in others:
            s.close()
        self.pause(0.5)
        self.acks.clear()
        # 5. still answering: GUIDED again (it may have fallen back to LOITER) and a target
        for target in (1, 2, 3):
            self.send(self.pack(mav.MAVLink_command_long_message(
                target, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, mav.PLANE_MODE_GUIDED, 0, 0, 0, 0, 0)))
            self.command_int(target, S, 0, 15.0)
        self.pause_until(lambda: all(self.acks[(t, c)] for t in (1, 2, 3)
                                     for c in (mav.MAV_CMD_DO_SET_MODE, S)), 20.0)
        self.pause(0.3)
        self.stop.wait(30)


def test_hostile_traffic_never_crashes_or_escapes_the_limits():
    from formation.airframe import load_airframe
    from formation.commands.run import apply_overrides
    from formation.mavlink.telemetry import build_live
    from formation.mavlink.vehicle import ALTITUDE_CEILING_M
    from formation.orchestrator import RunStatus, Simulation
    from formation.scenario import load_scenario

    loaded = apply_overrides(load_scenario(SCENARIOS / "sine_pid.yaml"), seed=None,
                             duration_s=DURATION_S)
    lim = load_airframe("ranger_ex").gains.limits
    port = free_udp_port()
    observers, factory = build_live(loaded, mavlink_endpoints=None,
                                    vehicles_endpoint=f"udpin:{LOOPBACK}:{port}",
                                    realtime_factor=REALTIME, vehicles_wait_s=0.0)
    gc_clock = _GcClock()
    rec = _Recorder(gc_clock)
    telemetry, pacer = observers
    sim = Simulation(loaded, log_path=None, observers=[rec, telemetry, _After(rec), pacer],
                     controller_factory=factory)
    attacker = Attacker(port)
    attacker.start()
    gc.callbacks.append(gc_clock)
    try:
        result = sim.run()
    finally:
        gc.callbacks.remove(gc_clock)
        attacker.stop.set()
        attacker.join(10)
    assert attacker.error is None, attacker.error
    assert attacker.done.is_set(), "the attack outlasted the flight: nothing was checked"
    assert result.status == RunStatus.COMPLETED, result.summary["events"]
    assert rec.ticks == int(DURATION_S * 100)
    # 16 datagrams / 32 messages a tick at most: a flood costs a bounded slice of a tick, no
    # stall. Measured: 2.4 ms of CPU in the worst tick of the flood (the wall time of that
    # tick, 20-30 ms, is the attacker thread holding the GIL). One tick's CPU time swells on
    # a contended host (21.6 ms once, with other jobs on the sibling vCPU), so the bound holds
    # for 99 % of the ticks, and the worst must still be no stall (a blocked read: seconds).
    spent = sorted(rec.observer_s)
    assert len(spent) == rec.ticks
    assert spent[int(0.99 * (len(spent) - 1))] < 0.02, spent[-10:]
    assert spent[-1] < 0.1, spent[-10:]
    assert attacker.flood_sent > 5000
    link = telemetry.links[0]
    assert link.rx_errors > 0  # the garbage was seen, and survived
    # every command any inner loop got was inside the airframe's limits
    for aid, cmds in rec.commands.items():
        for c in cmds:
            assert lim.airspeed_min_mps <= c.airspeed_mps <= lim.airspeed_max_mps
            assert abs(c.turn_rate_rps) <= lim.turn_rate_max_rps + 1e-12
            assert lim.altitude_min_m <= c.altitude_m <= ALTITUDE_CEILING_M
            assert all(map(math.isfinite, (c.airspeed_mps, c.turn_rate_rps, c.altitude_m)))
    for aid, states in rec.states.items():  # and the aircraft followed inside a small margin
        assert min(s.altitude_m for s in states) > lim.altitude_min_m - 5.0
        assert max(abs(s.turn_rate_rps) for s in states) < lim.turn_rate_max_rps + 0.15
        assert lim.airspeed_min_mps - 2.0 < min(s.airspeed_mps for s in states)
        assert max(s.airspeed_mps for s in states) < lim.airspeed_max_mps + 2.0
    g1 = telemetry.guided[1]
    assert g1.rejected >= len(attacker.bad)
    # aircraft 1 flew the legal extremes: 22 m/s, floor altitude, the reversal at <= 0.5 rad/s
    ok, no = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
    # the broadcast target denied by each aircraft (not addressed to it), the absent ones
    # (4, 7, 255) unanswered, nothing from the sender that claimed to be aircraft 2
    assert attacker.phase2_acks == {(t, mav.MAV_CMD_GUIDED_CHANGE_SPEED): [no]
                                    for t in (1, 2, 3)}, attacker.phase2_acks
    acks = attacker.phase3_acks
    assert acks[(1, mav.MAV_CMD_GUIDED_CHANGE_SPEED)] == [ok] + [no] * 6 + [ok]
    assert acks[(1, mav.MAV_CMD_GUIDED_CHANGE_HEADING)] == [no] * 6 + [ok]
    assert acks[(1, mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE)] == [no] * 7 + [ok]
    assert not any(k[0] != 1 for k in acks if k[1] == mav.MAV_CMD_GUIDED_CHANGE_SPEED)
    for aid in (1, 2, 3):  # step 5: the simulator still obeys after the flood
        assert any(c.airspeed_mps == 15.0 for c in rec.commands[aid])
    assert min(c.altitude_m for c in rec.commands[1]) == lim.altitude_min_m
    assert max(abs(c.turn_rate_rps) for c in rec.commands[1]) == lim.turn_rate_max_rps
    # the final round was answered: mode change and target accepted for every aircraft
    for target in (1, 2, 3):
        assert attacker.acks[(target, mav.MAV_CMD_DO_SET_MODE)] == [mav.MAV_RESULT_ACCEPTED]
        assert attacker.acks[(target, mav.MAV_CMD_GUIDED_CHANGE_SPEED)] == [mav.MAV_RESULT_ACCEPTED]
    # nobody but the addressed aircraft took the wrong-id commands
    for aid in (2, 3):
        assert not any(abs(c.airspeed_mps - 21.0) < 1e-9 for c in rec.commands[aid])
    assert not any(abs(c.altitude_m - 40.0) < 1e-9 for c in rec.commands[2])


def test_targets_clipped_to_a_limit_float32_cannot_hold_are_accepted():
    """A companion clips its targets to the airframe's limits and sends them as float32, the
    type of COMMAND_INT's parameters (and of ArduPlane's limits): a limit such as 13.7 m/s
    arrives as 13.6999998 and must be inside the range, as on the aircraft; beyond it, by
    even one float32 step, is still DENIED."""
    import struct
    from dataclasses import replace

    from formation.airframe import load_airframe
    from formation.mavlink.vehicle import GuidedTargets

    lim = replace(load_airframe("ranger_ex").gains.limits, airspeed_min_mps=13.7,
                  airspeed_max_mps=21.1, altitude_min_m=30.3)

    def f32(x: float) -> float:
        return struct.unpack("<f", struct.pack("<f", x))[0]

    def step(x: float, k: int) -> float:  # k float32 steps from x (positive x)
        bits = struct.unpack("<i", struct.pack("<f", x))[0]
        return struct.unpack("<f", struct.pack("<i", bits + k))[0]

    g = GuidedTargets(lim, 1100.0)
    S, A = mav.MAV_CMD_GUIDED_CHANGE_SPEED, mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
    ok, no = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
    speed = lambda v: g.command(S, (0.0, v, 0.0, 0.0, 0, 0, 0.0), rel, 1.0)  # noqa: E731
    alt = lambda z: g.command(A, (0.0, 0.0, 0.0, 0.0, 0, 0, z), rel, 1.0)  # noqa: E731
    # the cases: float32 rounds the minima down and the maximum up, out of float64's range
    assert f32(13.7) < 13.7 and f32(30.3) < 30.3 and f32(21.1) > 21.1
    assert speed(f32(13.7)) == ok and speed(f32(21.1)) == ok and alt(f32(30.3)) == ok
    assert speed(step(f32(13.7), -1)) == no and speed(step(f32(21.1), 1)) == no
    assert alt(step(f32(30.3), -1)) == no
