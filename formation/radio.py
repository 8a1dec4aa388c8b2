"""The inter-agent radio link: real MAVLink bytes with range, loss and latency.

Every radio tick each agent broadcasts its *estimated* position as a MAVLink 2
GLOBAL_POSITION_INT (system id = agent id). The link hands the bytes to every agent within
range, drops each packet with the configured probability and delays it by the latency;
receivers parse the bytes with their own pymavlink parser. What an agent knows of the
others is only what it decoded, so quantisation, loss and staleness reach the controller.
"""

from __future__ import annotations

import heapq
import math
import struct
from typing import Any, Protocol, Sequence

from pymavlink.dialects.v20 import common as mavlink

from formation.frames import LocalFrame, wrap_2pi, wrap_pi
from formation.interfaces import Estimate, GeodeticOrigin, RadioMessage, Vec3
from formation.sensors import BlockDraws, agent_rng

NOISE_STREAM_RADIO = 2
_UNIFORMS_PER_BLOCK = 256
COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: the outer loop runs on the companion
_V2_MAGIC = mavlink.PROTOCOL_MARKER_V2
_V2_OVERHEAD = 12  # header 10 + checksum 2
_SIGNED_EXTRA = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
# The one message the link carries, from pymavlink's own definition of it.
_GPI = mavlink.MAVLink_global_position_int_message
_GPI_ID = _GPI.id
_GPI_CRC_EXTRA = bytes([_GPI.crc_extra])
_GPI_UNPACK = _GPI.unpacker.unpack
_GPI_PACK = _GPI.unpacker.pack
_GPI_SIZE = _GPI.unpacker.size
_V2_HEADER = struct.Struct("<BBBBBBBHB").pack  # pymavlink's MAVLink 2 header layout
_CRC = struct.Struct("<H").pack
_x25crc = mavlink.x25crc


class _Sink:
    """pymavlink wants a file-like object even when we only pack into bytes."""

    def write(self, data: bytes) -> None:  # pragma: no cover - never called by pack()
        pass


class AgentRadio:
    """One agent's modem: an encoder (its own system id) and a decoder."""

    def __init__(self, agent_id: int, origin: GeodeticOrigin) -> None:
        self.agent_id = agent_id
        self.origin = origin
        self._frame = LocalFrame(origin)
        self._tx_seq = 0  # MAVLink's per-sender sequence number, as a modem's stack counts
        self._rx = mavlink.MAVLink(_Sink(), srcSystem=agent_id, srcComponent=COMPONENT_ID)
        self.heard: dict[int, tuple[float, RadioMessage]] = {}  # sender -> (rx time, msg)
        self.decode_errors = 0
        self.packets_received = 0
        # neighbours() is asked every tick, the answer changes on a packet or a staleness
        self._nb_cache: list[RadioMessage] = []
        self._nb_valid_until_s = -math.inf  # earliest time an entry of the cache goes stale
        self._nb_horizon_s = math.inf       # the cache holds entries heard at or after this

    def encode(self, time_s: float, est: Estimate, velocity_ned_mps: Vec3) -> bytes:
        """One unsigned MAVLink 2 GLOBAL_POSITION_INT from this agent, the bytes pymavlink's
        ``pack`` gives for the same fields and sequence number (tested). Framed here from
        pymavlink's own payload layout, CRC and CRC_EXTRA: its generic pack cost ~9 us a
        message in the tick loop, most of it building objects around the same three steps."""
        lat, lon, alt_msl = self._frame.to_geodetic(est.position_ned_m)
        vn, ve, vd = velocity_ned_mps
        # round() of a float is already the nearest int (ties to even)
        payload = _GPI_PACK(round(time_s * 1000.0) & 0xFFFFFFFF,
                            sat_int32(lat * 1e7), sat_int32(lon * 1e7),
                            sat_int32(alt_msl * 1000.0), sat_int32(est.altitude_m * 1000.0),
                            sat_cm_int16(vn), sat_cm_int16(ve), sat_cm_int16(vd),
                            round(math.degrees(wrap_2pi(est.heading_rad)) * 100.0) % 36000)
        # MAVLink 2 sends the payload without its trailing zero bytes (at least one byte)
        payload = payload.rstrip(b"\0") or b"\0"
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFF
        frame = _V2_HEADER(_V2_MAGIC, len(payload), 0, 0, seq, self.agent_id, COMPONENT_ID,
                           _GPI_ID & 0xFFFF, _GPI_ID >> 16) + payload
        return frame + _CRC(_x25crc(frame[1:] + _GPI_CRC_EXTRA).crc)

    def receive(self, time_s: float, data: bytes) -> None:
        n = len(data)
        if (n >= _V2_OVERHEAD and data[0] == _V2_MAGIC and data[2] == 0
                and n == data[1] + _V2_OVERHEAD and data[7] == _GPI_ID
                and data[8] == 0 and data[9] == 0):
            # One unsigned MAVLink 2 GLOBAL_POSITION_INT, the datagram the link carries. Decoded
            # here with pymavlink's own CRC, CRC_EXTRA and payload layout, exactly as its
            # decode() does (zero-padding the truncated payload of MAVLink 2), but without the
            # generic machinery: in the tick loop, between JSBSim bursts that evict the caches,
            # pymavlink's decode of one message cost ~15 us. Agreement is tested.
            if (data[n - 2] | data[n - 1] << 8) != _x25crc(data[1:n - 2] + _GPI_CRC_EXTRA).crc:
                self.decode_errors += 1
                return
            payload = data[10:n - 2]
            if len(payload) < _GPI_SIZE:
                payload += bytes(_GPI_SIZE - len(payload))
            (time_boot_ms, lat, lon, alt, _rel, vx, vy, vz,
             hdg) = _GPI_UNPACK(payload[:_GPI_SIZE])
            self._heard(time_s, data[5], time_boot_ms, lat, lon, alt, vx, vy, vz, hdg)
            return
        if (n >= _V2_OVERHEAD and data[0] == _V2_MAGIC
                and n == data[1] + _V2_OVERHEAD + (_SIGNED_EXTRA if data[2] & 1 else 0)):
            # Any other single MAVLink 2 frame: pymavlink's decode() (checks the CRC).
            try:
                messages = [self._rx.decode(bytearray(data))]
            except Exception:  # bad CRC, truncated payload, ...
                self.decode_errors += 1
                return
        else:
            # Anything else is framed by the parser. The link delivers whole datagrams (a
            # packet radio), so each gets a fresh parser: a corrupted packet must not swallow
            # the start of the next good one.
            rx = mavlink.MAVLink(_Sink(), srcSystem=self.agent_id, srcComponent=COMPONENT_ID)
            rx.robust_parsing = True  # garbage must not raise out of the parser
            try:
                messages = rx.parse_buffer(data) or []
            except Exception:  # pymavlink raises bare MAVError/struct errors on hostile bytes
                self.decode_errors += 1
                return
        for m in messages:
            if m.get_type() == "GLOBAL_POSITION_INT":
                self._heard(time_s, m.get_srcSystem(), m.time_boot_ms, m.lat, m.lon, m.alt,
                            m.vx, m.vy, m.vz, m.hdg)

    def _heard(self, time_s: float, sender: int, time_boot_ms: int, lat: int, lon: int,
               alt: int, vx: int, vy: int, vz: int, hdg: int) -> None:
        """Keep a decoded GLOBAL_POSITION_INT (raw MAVLink units) as the sender's latest."""
        if sender == self.agent_id:
            return
        ned = self._frame.to_ned(lat * 1e-7, lon * 1e-7, alt * 1e-3)
        # positional, in field order: sender, sent time, position, heading, velocity
        self.keep(time_s, RadioMessage(
            sender, time_boot_ms / 1000.0, ned, wrap_pi(math.radians(hdg / 100.0)),
            (vx * 0.01, vy * 0.01, vz * 0.01)))

    def keep(self, time_s: float, msg: RadioMessage) -> None:
        """Keep a received message as its sender's latest (for a link that carries messages
        already decoded, e.g. ``formation fly``'s from the aircraft's telemetry)."""
        if msg.sender_id == self.agent_id:
            return
        self.packets_received += 1
        self.heard[msg.sender_id] = (time_s, msg)
        self._nb_valid_until_s = -math.inf

    def neighbours(self, time_s: float, stale_after_s: float) -> list[RadioMessage]:
        """The latest message of every sender heard within ``stale_after_s``, by sender id.
        The list is shared between calls until it changes: do not modify it."""
        horizon = time_s - stale_after_s
        if horizon <= self._nb_valid_until_s and horizon >= self._nb_horizon_s:
            return self._nb_cache
        fresh = [(sender, rx, msg) for sender, (rx, msg) in sorted(self.heard.items())
                 if rx >= horizon]
        self._nb_cache = [msg for _, _, msg in fresh]
        # Valid while no kept entry goes stale (oldest rx) and no dropped one would come back
        # (time never runs backwards in a run; the horizon check covers callers that ask
        # for another staleness).
        self._nb_valid_until_s = min((rx for _, rx, _ in fresh), default=math.inf)
        self._nb_horizon_s = horizon
        return self._nb_cache


def sat_int32(x: float) -> int:
    """A position field (degE7, mm) as MAVLink's int32, saturated: an estimate
    dead-reckoned on noisy velocity (gps_dropout, velocity_sigma_mps) can drift past 2,147 km
    of altitude, and struct.error ended the run with a traceback."""
    c = round(x)
    return 2147483647 if c > 2147483647 else (-2147483648 if c < -2147483648 else c)


def sat_cm_int16(v_mps: float) -> int:
    """m/s -> the int16 cm/s of GLOBAL_POSITION_INT, saturated."""
    c = round(v_mps * 100.0)
    return 32767 if c > 32767 else (-32768 if c < -32768 else c)


class Receiver(Protocol):
    """What the link hands packets to: an AgentRadio (MAVLink bytes), or a receiver of
    messages already decoded elsewhere."""

    def receive(self, time_s: float, data: Any) -> None: ...


class RadioLink:
    """The shared medium: decides who hears what, and when."""

    def __init__(self, radios: dict[int, Receiver], *, range_m: float, loss_probability: float,
                 latency_s: float, seed: int) -> None:
        self.radios = radios
        self.range_m = range_m
        self.loss_probability = loss_probability
        self.latency_s = latency_s
        # Loss draws: one uniform per reception (a packet landing at a receiver listening
        # then) from the receiver's own generator
        self._loss_draws = {aid: BlockDraws(agent_rng(seed, aid, NOISE_STREAM_RADIO).random,
                                            _UNIFORMS_PER_BLOCK) for aid in radios}
        # (deliver_s, seq, receiver, data, p_loss): plain tuples compare in C; seq is unique,
        # so the order is by delivery time, then by sending order
        self._queue: list[tuple[float, int, int, Any, float]] = []
        self._seq = 0
        self.silent: set[int] = set()   # neither sends nor receives (faulted or gone)
        self.extra_loss: dict[int, float] = {}
        self.sent = 0
        self.dropped = 0
        self._gone: set[int] = set()

    def remove(self, agent_id: int) -> None:
        """The agent is gone for good (lost, removed): silent whatever a fault says later."""
        self._gone.add(agent_id)
        self.silent.add(agent_id)

    def apply_fault(self, agent: int, kind: str, open_windows: Sequence[Any]) -> None:
        """A scenario fault on the link: ``agent``'s faults of ``kind`` now open (see
        ``scenario.FaultSchedule.open_windows``). ``radio_silent``: the agent neither sends
        nor receives while any is open; ``radio_lossy``: its links lose at least the highest
        open probability. Faults of other kinds are not the link's: nothing is done."""
        if kind == "radio_silent":
            if open_windows or agent in self._gone:
                self.silent.add(agent)
            else:
                self.silent.discard(agent)
        elif kind == "radio_lossy":
            if open_windows:
                self.extra_loss[agent] = max(w.loss_probability for w in open_windows)
            else:
                self.extra_loss.pop(agent, None)

    def broadcast(self, time_s: float, sender: int, data: Any,
                  true_positions: dict[int, Vec3]) -> None:
        if sender in self.silent:
            return
        self.sent += 1
        sp = true_positions[sender]
        for receiver in self.radios:
            # A silent receiver is judged when the packet lands (deliver), not here: with a
            # latency, what it was sent in the window's last latency_s was lost after the
            # window had closed.
            if receiver == sender or receiver not in true_positions:
                continue
            rp = true_positions[receiver]
            if math.dist(sp, rp) > self.range_m:
                continue
            p_loss = max(self.loss_probability, self.extra_loss.get(sender, 0.0),
                         self.extra_loss.get(receiver, 0.0))
            self._seq += 1
            heapq.heappush(self._queue, (time_s + self.latency_s, self._seq, receiver, data,
                                         p_loss))

    def deliver(self, time_s: float) -> None:
        """Hand every packet due by ``time_s`` to its receiver's decoder, unless the receiver
        is silent then or the packet is lost on the way (the loss of its link when sent)."""
        q = self._queue
        due = time_s + 1e-9
        while q and q[0][0] <= due:
            _, _, receiver, data, p_loss = heapq.heappop(q)
            if receiver in self.silent:
                continue   # not listening: no reception, so none lost either
            # Draw for every reception whatever p_loss is, so changing the loss probability
            # never shifts the random stream of later packets; in the order packets land, which
            # for one latency is the order they were sent.
            if self._loss_draws[receiver].one() < p_loss:
                self.dropped += 1
                continue
            self.radios[receiver].receive(time_s, data)
