"""``formation fly SCENARIO --mavlink ENDPOINT``: the outer loop on a companion computer.

Runs the scenario's per-agent controllers (formation.control, built exactly as the simulator
builds them) against aircraft it knows only through MAVLink: their GLOBAL_POSITION_INT,
ATTITUDE and VFR_HUD telemetry in, ArduPlane GUIDED targets out. The aircraft may be the
simulator's split mode (``formation run SCENARIO --vehicles udpin:... --realtime``) or real
ArduPlanes in GUIDED; see docs/mavlink.md for the messages and rates.

It flies every agent of the scenario, or with ``--agent`` only some (one companion computer
per aircraft); the others are then neighbours only.

Per control step (``--rate`` Hz, default 10), for each flown aircraft with fresh telemetry:

- own estimate = its GLOBAL_POSITION_INT (lat/lon -> NED about the scenario origin,
  relative_alt = height above home = the origin, vx/vy/vz), ATTITUDE yaw, VFR_HUD airspeed;
- neighbours = the other aircraft's GLOBAL_POSITION_INT, through the scenario's inter-agent
  radio as the simulator models it (formation.radio.RadioLink: range between the reported
  positions, loss from the scenario's seed, latency, the ``radio_silent`` and ``radio_lossy``
  faults), each aircraft's newest sample sent at the scenario's ``radio_hz``, only those
  heard within ``radio.stale_after_s``. On real aircraft the radio is
  real: give such a flight a scenario without radio loss, latency and faults;
- reference = formation.reference.VirtualLeader integrated at the scenario's outer-loop step
  up to the step's time, formation points and their velocities from FormationGeometry;
- commands -> three COMMAND_INT to that system: MAV_CMD_GUIDED_CHANGE_SPEED (airspeed),
  MAV_CMD_GUIDED_CHANGE_HEADING (target = heading + omega * HEADING_LEAD_S, lateral
  acceleration limit = V |omega|: the vehicle turns at omega, see formation.mavlink.vehicle),
  MAV_CMD_GUIDED_CHANGE_ALTITUDE (frame GLOBAL_RELATIVE_ALT).

Clock (``--clock``): ``vehicle`` (default, for the simulator) takes scenario time from the
vehicles' time_boot_ms, which the simulator sets to simulated time, and steps when every live
aircraft has reported a sample at or after the step's time, so latency and pacing do not
shift the reference against the aircraft; each step is built from each aircraft's samples of
that step's time, kept by time, however many newer ones came meanwhile. ``local`` (real
aircraft, whose time_boot_ms counts from their own power-on) runs on this computer's
monotonic clock, t = 0 when every flown aircraft has been heard, and uses the latest sample
of each, carried forward on its velocity by its age, which TIMESYNC round trips (once a
second per link) put on our clock.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import select
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from formation.errors import (EXIT_FLIGHT_FAILED, EXIT_INTERRUPTED, EXIT_OK, ConfigError,
                              ControllerFailure, LogWriterError)
from formation.frames import geodetic_to_ned, heading_rate_from_body_rates, wrap_2pi, wrap_pi
from formation.interfaces import (AgentState, ControllerInput, Estimate, FormationTargets,
                                  RadioMessage)
from formation.signals import StopFlag, signals_to_flag

HEADING_LEAD_S = 2.0  # > the vehicle's HEADING_TIME_CONSTANT_S: it turns at omega meanwhile
HEARTBEAT_PERIOD_S = 1.0
INTERVAL_RETRY_S = 1.0
STEP_WAIT_WALL_S = 0.5  # vehicle clock: step anyway once a sample is this late
MAX_EXTRAPOLATION_S = 0.5  # local clock: positions are carried forward by at most this
STALE_SAMPLE_S = 1.0  # vehicle clock: positions this much older than the newest are not waited for
STATUSTEXT_CHARS = 50  # a STATUSTEXT's text field: a longer text comes in chunks
CLOCK_BACK_S = 1.0  # vehicle clock: a sample this much older than the last is a restarted clock
TIMESYNC_WINDOW = 8  # round trips (~8 s) of which the fastest gives the clock offset
# Two offsets agree within half their round trips plus this (clock resolution, drift over the
# window); one that does not means the vehicle's clock jumped (a reboot, a re-anchored simulator)
TIMESYNC_SLACK_NS = 5e6
COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
# Another sender with our system and component ids (a second fly with the same
# --source-system). Evidence that an echo of our own traffic cannot give: a TIMESYNC request
# whose stamp we never made (one is enough), or FOREIGN_EVIDENCE_MIN HEARTBEATs not byte for
# byte among our last OWN_HEARTBEATS_KEPT (an echo is one; another sender's may be by chance).
OWN_HEARTBEATS_KEPT = 8
FOREIGN_EVIDENCE_MIN = 2
# Where the vehicle does not relay the other sender's traffic (the simulator): more answers
# addressed to us than commands we sent it. The slack covers the last step of a fly that
# ended under our id just before this one started (its answers still in flight).
ACK_SURPLUS_MAX = 9
ACKS_KEPT = 16  # an aircraft's recent answers, byte for byte: a duplicated datagram is not two
# What formation run's vehicles say as the simulation ends (telemetry.py sends the first, the
# second is the run's end event): a real aircraft never does, so these only end a flight
# against the simulator.
SIM_ENDED_TEXT = "simulation ended"
# what one step's targets are sent as (_send_targets)
GUIDED_COMMANDS = frozenset((mavlink.MAV_CMD_GUIDED_CHANGE_SPEED,
                             mavlink.MAV_CMD_GUIDED_CHANGE_HEADING,
                             mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE))
_SIM_STATUS = re.compile(r"status (\w+) at (\d+(?:\.\d*)?) s")
_TELEMETRY = (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE,
              mavlink.MAVLINK_MSG_ID_VFR_HUD)
# Each aircraft's recent samples of each message, by time: a fly descheduled for a while finds
# several steps' telemetry waiting, and on the vehicle clock each step is built from its own
# time's (25 s at 10 Hz, 5 s at the 50 Hz most an interval request gets)
SAMPLES_KEPT = 256


@dataclass(frozen=True, slots=True)
class _Sample:
    """One aircraft's telemetry of one time: its GLOBAL_POSITION_INT, and the ATTITUDE and
    VFR_HUD of that time, or of the newest before it that came."""

    time_s: float  # the GLOBAL_POSITION_INT's time_boot_ms
    gpi: object
    yaw_rad: float
    roll_rad: float
    pitch_rad: float
    pitchspeed_rps: float  # ATTITUDE's body rates about the pitch and yaw axes
    yawspeed_rps: float
    airspeed_mps: float
    throttle: float  # VFR_HUD's, 0..1


def _kept_at(kept: deque, until_s: float):
    """The value of the newest (stamp, value) in ``kept`` stamped before ``until_s``, else
    the oldest kept (the step is older than anything still kept)."""
    for stamp_s, value in reversed(kept):
        if stamp_s < until_s:
            return value
    return kept[0][1]


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario YAML file (agents, controllers, reference)")
    parser.add_argument("--mavlink", action="append", metavar="ENDPOINT", required=True,
                        help="where the aircraft are, e.g. udpout:127.0.0.1:14560 "
                             "(repeatable: one per radio; each aircraft is answered on the "
                             "link it was heard on)")
    parser.add_argument("--agent", type=int, action="append", metavar="ID",
                        help="fly only this agent (repeatable; default: all): one companion "
                             "computer per aircraft, the others heard as neighbours only")
    parser.add_argument("--rate", type=float, default=10.0, metavar="HZ",
                        help="control and guided-command rate (default 10 Hz)")
    parser.add_argument("--clock", choices=("vehicle", "local"), default="vehicle",
                        help="scenario time from the vehicles' time_boot_ms (simulator) or "
                             "from this computer's clock (real aircraft)")
    parser.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--wait", type=float, default=30.0, metavar="S",
                        help="wait up to S seconds for every aircraft's telemetry")
    parser.add_argument("--link-timeout", type=float, default=5.0, metavar="S",
                        help="an aircraft silent this long is dropped; all silent ends the flight")
    parser.add_argument("--source-system", type=int, default=250,
                        help="our MAVLink system id (not one of the aircraft's)")
    parser.add_argument("--engage", action="store_true",
                        help="ask each aircraft for GUIDED at start (MAV_CMD_DO_SET_MODE); "
                             "off by default: on a real aircraft the pilot selects GUIDED")
    parser.add_argument("--summary", type=Path,
                        help="write counters (commands, acks, rates) as JSON")
    parser.add_argument("--log", type=Path, metavar="LOG.mcap",
                        help="log the flight as `formation run` logs one (the aircraft's "
                             "telemetry for their state, the commands sent, the controllers' "
                             "internals), for Foxglove, `formation plot` and `formation repair`")
    parser.add_argument("--live", metavar="[HOST:]PORT",
                        help="serve that log to Foxglove as it is written (needs --log), as "
                             "`formation run --live` does")


@dataclass
class _Vehicle:
    """What we know of one aircraft, from its own telemetry only."""

    sysid: int
    link: int
    heard_wall_s: float = 0.0
    custom_mode: int | None = None
    gpi: object | None = None
    gpi_time_s: float = -1.0
    gpi_wall_s: float = -1e9  # when its last GLOBAL_POSITION_INT arrived (local clock)
    # when a GLOBAL_POSITION_INT last came stamped with the time of the one before: the
    # vehicle's clock stands still (the simulator's start gate resends t = 0 every 50 ms)
    gpi_repeat_wall_s: float = -1e9
    attitude_time_s: float = -1.0
    counts: Counter = field(default_factory=Counter)
    first_wall_s: float | None = None
    intervals_acked: set = field(default_factory=set)  # message ids answered
    interval_pending: int | None = None  # the one request awaiting its COMMAND_ACK
    interval_sends: int = 0  # copies of the pending request sent so far
    # answers still owed to copies of an already answered request: not the next request's
    interval_stale_acks: int = 0
    # TIMESYNC: vehicle clock - our monotonic clock [ns], from the fastest round trip so far
    clock_offset_ns: float | None = None
    best_rtt_ns: float = math.inf
    timesync: list = field(default_factory=list)  # recent (rtt ns, offset ns), oldest first
    age_sum_s: float = 0.0
    age_n: int = 0
    intervals_sent_wall_s: float = -1e9
    started: bool = False
    on_air_gpi_time_s: float = -1.0  # the last sample put on the inter-agent radio
    next_on_air_s: float = -math.inf  # the radio slot (1 / radio_hz grid) its next one waits for
    targets: tuple | None = None  # the last guided targets sent (speed, heading, accel, alt)
    # --engage: DO_SET_MODE GUIDED resent until the aircraft answers it or reports GUIDED
    engage_sent_wall_s: float = -1e9
    engage_requests: int = 0
    engage_settled: bool = False
    left_guided: int = 0
    sim_status: tuple[str, float] | None = None  # the simulator's end: (status, time_s)
    commands_to: int = 0  # COMMAND_LONG/INT we sent it
    acks_to_us: int = 0  # its COMMAND_ACKs addressed to our system id, duplicates not counted
    recent_acks: list = field(default_factory=list)  # their bytes, newest last
    sim_ended: bool = False
    text_pending: tuple | None = None  # a long STATUSTEXT's (id, severity, chunks) so far
    unsupported: set = field(default_factory=set)  # guided commands it answered UNSUPPORTED
    # (time_boot_ms [s], sample) of each telemetry message, oldest first; a VFR_HUD, which
    # has no time of its own, is stamped with the newest time heard before it (the simulator
    # sends each tick's GLOBAL_POSITION_INT, ATTITUDE and VFR_HUD in that order)
    gpi_kept: deque = field(default_factory=lambda: deque(maxlen=SAMPLES_KEPT))
    attitude_kept: deque = field(default_factory=lambda: deque(maxlen=SAMPLES_KEPT))
    hud_kept: deque = field(default_factory=lambda: deque(maxlen=SAMPLES_KEPT))

    def ready(self) -> bool:
        return bool(self.gpi_kept and self.attitude_kept and self.hud_kept)

    def keep_position(self, m) -> None:
        self.gpi = m
        self.gpi_time_s = m.time_boot_ms / 1000.0
        self.gpi_kept.append((self.gpi_time_s, m))

    def keep_attitude(self, m) -> None:
        self.attitude_time_s = m.time_boot_ms / 1000.0
        self.attitude_kept.append((self.attitude_time_s,
                                   (m.yaw, m.roll, m.pitch, m.pitchspeed, m.yawspeed)))

    def keep_hud(self, m) -> None:
        self.hud_kept.append((max(self.gpi_time_s, self.attitude_time_s),
                              (m.airspeed, m.throttle / 100.0)))

    def statustexts(self, m) -> list[tuple[str, int]]:
        """The (text, severity) of each whole STATUSTEXT ``m`` completes. A text over 50
        characters comes in MAVLink 2 chunks sharing an id, the last one shorter; one whose
        last chunk never comes (lost, or a length a multiple of 50) is whole when the
        aircraft's next text begins."""
        done = []
        msg_id = getattr(m, "id", 0)  # MAVLink 1 has no id: a text of one chunk
        if self.text_pending is not None and self.text_pending[0] != msg_id:
            done.append(("".join(self.text_pending[2]), self.text_pending[1]))
            self.text_pending = None
        if not msg_id:
            return done + [(m.text, m.severity)]
        if self.text_pending is None:
            self.text_pending = (msg_id, m.severity, [])
        self.text_pending[2].append(m.text)
        if len(m.text) < STATUSTEXT_CHARS:
            done.append(("".join(self.text_pending[2]), self.text_pending[1]))
            self.text_pending = None
        return done

    def sample_at(self, until_s: float) -> _Sample:
        """Of each message, the newest stamped before ``until_s`` (math.inf: the newest)."""
        gpi = _kept_at(self.gpi_kept, until_s)
        yaw, roll, pitch, q, r = _kept_at(self.attitude_kept, until_s)
        airspeed, throttle = _kept_at(self.hud_kept, until_s)
        return _Sample(gpi.time_boot_ms / 1000.0, gpi, yaw, roll, pitch, q, r, airspeed,
                       throttle)


class _Companion:
    """One flown aircraft's end of the inter-agent radio (a RadioLink receiver): the link
    delivers the other aircraft's samples already decoded from their telemetry, and the
    agent's AgentRadio keeps them and answers for its neighbours, as in the simulator."""

    def __init__(self, agent_id: int, origin) -> None:
        from formation.radio import AgentRadio

        self.radio = AgentRadio(agent_id, origin)
        self.delivered: Counter = Counter()  # sender -> samples delivered

    def receive(self, time_s: float, msg) -> None:
        self.radio.keep(time_s, msg)
        self.delivered[msg.sender_id] += 1


class _Flight:
    def __init__(self, args: argparse.Namespace) -> None:
        from formation.commands.run import _prepare_outputs, apply_overrides, check_outputs
        from formation.interfaces import GeodeticOrigin
        from formation.control.plugin import closed_if_raises
        from formation.mavlink.transport import open_transports, parse_endpoint
        from formation.orchestrator import build_agent_controller
        from formation.radio import RadioLink
        from formation.reference import FormationGeometry, VirtualLeader
        from formation.scenario import FaultSchedule, load_scenario

        if not (math.isfinite(args.rate) and 0.2 <= args.rate <= 50.0):
            raise ConfigError(f"must be in [0.2, 50] Hz, got {args.rate}", field="--rate")
        for name in ("wait", "link_timeout"):
            v = getattr(args, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"must be > 0 s, got {v}",
                                  field=f"--{name.replace('_', '-')}")
        endpoints = [parse_endpoint(e, option="--mavlink") for e in args.mavlink]
        loaded = apply_overrides(load_scenario(args.scenario), seed=args.seed,
                                 duration_s=args.duration)
        sc = loaded.scenario
        self.ids = [a.id for a in sc.agents]
        if not 1 <= args.source_system <= 255 or args.source_system in self.ids:
            raise ConfigError(f"{args.source_system} must be 1..255 and not an "
                              f"aircraft's id {self.ids}", field="--source-system")
        # a directory, a path under a file, or the scenario or a policy file it would replace
        check_outputs(loaded, args.log, args.summary, log_option="--log")
        self.live = None
        if args.live is not None:
            from formation.live import check_listen, live_address

            if args.log is None:
                raise ConfigError("serves the flight's log: give --log too", field="--live")
            self.live = check_listen(live_address(args.live))
        # and one it cannot write is found now, not after the whole flight; the log's folder
        # is made when the log is opened, once the aircraft answer
        _prepare_outputs(args.log, args.summary, log_option="--log", log_opened_later=True)
        self.loaded = loaded
        self.log = None
        self._last_time_s = 0.0
        self.controlled = sorted(set(args.agent)) if args.agent else list(self.ids)
        for aid in self.controlled:
            if aid not in self.ids:
                raise ConfigError(f"{aid} is not in the scenario's fleet {self.ids}",
                                  field="--agent")
        self.args = args
        self.sc = sc
        self.origin = GeodeticOrigin(sc.origin.latitude_deg, sc.origin.longitude_deg,
                                     sc.origin.altitude_msl_m)
        self.controllers = {}
        self.limits = {}
        self.airframes = {}
        self.python_ids: set[int] = set()
        self.bad_command: str | None = None
        # Each controller is registered as it is built: bad input after it (a later agent's
        # options, a --mavlink port in use) closes those built, as the flight's end does;
        # fly's close around the flight came too late for them.
        with closed_if_raises(self.controllers):
            for index, spec in enumerate(sc.agents):
                if spec.id not in self.controlled:
                    continue
                # a user controller's factory is told the step it is flown at, this --rate's
                airframe, controller = build_agent_controller(loaded, index,
                                                              outer_dt_s=1.0 / args.rate)
                self.controllers[spec.id] = controller
                self.limits[spec.id] = airframe.gains.limits
                self.airframes[airframe.name] = airframe
                if spec.controller.type == "python":
                    self.python_ids.add(spec.id)
            self.leader = VirtualLeader(sc.reference)
            self.geometry = FormationGeometry(sc.formation)
            # The simulator's inter-agent radio, between the aircraft as they report themselves
            self.link = RadioLink({aid: _Companion(aid, self.origin) for aid in self.controlled},
                                  range_m=sc.radio_range_m,
                                  loss_probability=sc.radio.loss_probability,
                                  latency_s=sc.radio.latency_s, seed=sc.seed)
            self._faults = FaultSchedule(sc)
            self.outer_dt_s = 1.0 / sc.rates.outer_loop_hz
            self.leader_steps = 0
            self.dt_s = 1.0 / args.rate
            self.transports = open_transports([(e, "--mavlink") for e in endpoints])
        self.mav = [mavlink.MAVLink(_Sink(t), srcSystem=args.source_system,
                                    srcComponent=COMPANION_COMPONENT) for t in self.transports]
        self.parsers: dict[tuple[int, object], mavlink.MAVLink] = {}
        self.vehicles: dict[int, _Vehicle] = {}
        self.acks: Counter = Counter()
        self.commands_sent = 0
        self.steps = 0
        self.rx_errors = 0
        self.stop_reason: str | None = None
        self.decpomdp_active: dict[int, bool] = {}
        self._timesync_sent: list[int] = []
        self.decpomdp_takeovers = 0
        self.skipped_steps = 0
        self.targets_resent = 0
        self.targets_wall_s = -math.inf
        self.clock_went_back: tuple[int, float, float] | None = None
        self._own_heartbeats: list[bytes] = []
        self._timesync_all: set[int] = set()  # every stamp we sent: echoes carry one
        self._foreign: list[str] = []  # evidence of another sender with our ids, as text
        self.same_id_reason: str | None = None

    # ------------------------------------------------------------------ I/O
    def poll(self, timeout_s: float) -> None:
        fds = [fd for t in self.transports for fd in t.fileno_list()]
        if fds and timeout_s > 0.0:
            try:
                select.select(fds, [], [], timeout_s)
            except (InterruptedError, ValueError):
                pass
        now = time.monotonic()
        for li, t in enumerate(self.transports):
            for peer, data in t.receive():
                key = (li, peer)
                p = self.parsers.get(key)
                if p is None:
                    p = self.parsers[key] = mavlink.MAVLink(None)
                    p.robust_parsing = True
                try:
                    msgs = p.parse_buffer(data) or []
                except Exception:  # hostile bytes: pymavlink raises bare errors
                    self.rx_errors += 1
                    self.parsers.pop(key, None)
                    continue
                for m in msgs:
                    self._handle(li, m, now, peer)

    def _same_ids(self, link: int, m, peer) -> None:
        """A message from our own system and component ids: our echo, or another sender."""
        kind = m.get_type()
        if kind == "HEARTBEAT" and bytes(m.get_msgbuf()) not in self._own_heartbeats:
            what = "a HEARTBEAT this fly did not send"
        elif kind == "TIMESYNC" and m.tc1 == 0 and m.ts1 not in self._timesync_all:
            what = "a TIMESYNC request this fly did not make"
        else:
            return
        self._foreign.append(f"{what}, from {_peer_text(peer)} on "
                             f"--mavlink {self.transports[link].endpoint}")
        # a stamp we never made is no echo; a HEARTBEAT may match ours by chance (two fly
        # processes start at the same seq with the same payload), so it takes two
        if (kind == "TIMESYNC" or len(self._foreign) >= FOREIGN_EVIDENCE_MIN) \
                and self.same_id_reason is None:
            self.same_id_reason = (
                f"another sender uses this fly's ids (system {self.args.source_system}, "
                f"component {COMPANION_COMPONENT}): {self._foreign[-1]}; two commanders for "
                "one aircraft: stop the other or give each its own --source-system")

    def _ack_to_us(self, v: _Vehicle, m) -> None:
        buf = bytes(m.get_msgbuf())
        if buf in v.recent_acks:
            return  # the same datagram twice (a relay), not a second answer
        v.recent_acks.append(buf)
        del v.recent_acks[:-ACKS_KEPT]
        v.acks_to_us += 1
        surplus = v.acks_to_us - v.commands_to
        if surplus > ACK_SURPLUS_MAX and self.same_id_reason is None:
            self.same_id_reason = (
                f"aircraft {v.sysid} answered {v.acks_to_us} commands addressed to system "
                f"{self.args.source_system}, this fly sent it {v.commands_to}: another sender "
                f"uses --source-system {self.args.source_system} (its address unknown: the "
                "aircraft does not relay it) or a link delivers each command twice"
                + (f"; heard: {self._foreign[-1]}" if self._foreign else "")
                + "; two commanders for one aircraft: stop the other or give each its own "
                "--source-system")

    def _handle(self, link: int, m, now: float, peer=None) -> None:
        kind = m.get_type()
        sysid = m.get_srcSystem()
        if kind != "BAD_DATA" and sysid == self.args.source_system \
                and m.get_srcComponent() == COMPANION_COMPONENT:
            self._same_ids(link, m, peer)
            return
        if kind == "BAD_DATA" or sysid not in self.ids or m.get_srcComponent() != 1:
            return  # not one of our aircraft's autopilots
        v = self.vehicles.get(sysid)
        if v is None:
            v = self.vehicles[sysid] = _Vehicle(sysid, link)
        v.link = link  # answer on the link it was last heard on
        v.heard_wall_s = now
        if v.first_wall_s is None:
            v.first_wall_s = now
        v.counts[kind] += 1
        if kind == "HEARTBEAT":
            if sysid in self.controllers and v.custom_mode is not None \
                    and m.custom_mode != v.custom_mode:
                # the aircraft refuses guided targets outside GUIDED: say so, once per change
                left = m.custom_mode != mavlink.PLANE_MODE_GUIDED
                v.left_guided += left
                self._say(f"aircraft {sysid}: mode {_mode_name(v.custom_mode)} -> "
                          f"{_mode_name(m.custom_mode)}"
                          + (": its guided targets are refused until it is back in GUIDED"
                             if left else ""), "mode", "warning" if left else "info")
            elif sysid in self.controllers and v.custom_mode is None \
                    and m.custom_mode != mavlink.PLANE_MODE_GUIDED and not self.args.engage:
                # found outside GUIDED (a failsafe LOITER announced before we listened, a
                # pilot's mode): otherwise every target is refused with no word but the count
                print(f"aircraft {sysid}: in {_mode_name(m.custom_mode)}, not GUIDED: its "
                      "guided targets are refused until it is (select GUIDED, or fly "
                      "--engage)", file=sys.stderr)
            v.custom_mode = m.custom_mode
            if m.custom_mode == mavlink.PLANE_MODE_GUIDED:
                v.engage_settled = True
        elif kind == "GLOBAL_POSITION_INT":
            t = m.time_boot_ms / 1000.0
            if self.args.clock == "vehicle" and t < v.gpi_time_s - CLOCK_BACK_S \
                    and self.clock_went_back is None:
                # scenario time is the vehicles' clock: it cannot run backwards
                self.clock_went_back = (sysid, v.gpi_time_s, t)
            if t == v.gpi_time_s:
                v.gpi_repeat_wall_s = now
            v.keep_position(m)
            v.gpi_wall_s = now
        elif kind == "ATTITUDE":
            v.keep_attitude(m)
        elif kind == "VFR_HUD":
            v.keep_hud(m)
        elif kind == "COMMAND_ACK":
            if getattr(m, "target_system", 0) not in (0, self.args.source_system) or \
                    getattr(m, "target_component", 0) not in (0, COMPANION_COMPONENT):
                return
            if getattr(m, "target_system", 0) == self.args.source_system:
                # (an answer to system 0 may be anyone's: it cannot count against us)
                self._ack_to_us(v, m)
            self.acks[(m.command, m.result)] += 1
            if m.command in GUIDED_COMMANDS and m.result == mavlink.MAV_RESULT_UNSUPPORTED \
                    and m.command not in v.unsupported:
                # a firmware without the command: every target of the flight is refused, which
                # only the summary's counts said, at the end, of an aircraft nobody steered
                v.unsupported.add(m.command)
                name = mavlink.enums["MAV_CMD"][m.command].name
                self._say(f"aircraft {sysid}: {name} is unsupported by its firmware (built "
                          "without AP_PLANE_OFFBOARD_GUIDED_SLEW_ENABLED, as ArduPlane's "
                          "minimized builds for 1 MB boards are): fly's targets cannot steer "
                          "it", "guided_unsupported", "error")
            if m.command == mavlink.MAV_CMD_DO_SET_MODE and not v.engage_settled:
                v.engage_settled = True  # answered: resending would not change the answer
                if m.result != mavlink.MAV_RESULT_ACCEPTED:
                    print(f"aircraft {sysid}: GUIDED refused (result {m.result})",
                          file=sys.stderr)
            if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and \
                    v.interval_stale_acks > 0:
                # A late answer to a resent copy of the request answered before: crediting it
                # to the next request would leave that one unsent if it was lost. Where the
                # copy itself was lost, the next request's answer is taken for it instead, and
                # that request is only resent a second later.
                v.interval_stale_acks -= 1
            elif m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and \
                    v.interval_pending is not None:
                # one request in flight at a time: this answer is that request's
                if m.result != mavlink.MAV_RESULT_ACCEPTED:
                    print(f"aircraft {sysid}: message {v.interval_pending} interval refused "
                          f"(result {m.result}): it comes at the autopilot's own rate",
                          file=sys.stderr)
                v.intervals_acked.add(v.interval_pending)
                v.interval_pending = None
                v.interval_stale_acks = v.interval_sends - 1
                v.interval_sends = 0
        elif kind == "TIMESYNC":
            self._timesync_reply(v, m)
        elif kind == "STATUSTEXT":
            for text, severity in v.statustexts(m):
                self._say(f"aircraft {sysid}: {text}", "statustext", _statustext_level(severity))
                if text == SIM_ENDED_TEXT:
                    v.sim_ended = True
                elif (end := _SIM_STATUS.fullmatch(text)) is not None:
                    v.sim_status = (end.group(1), float(end.group(2)))

    def heartbeat(self) -> None:
        """HEARTBEAT and a TIMESYNC request on every link, once a second."""
        stamp = time.monotonic_ns()
        self._timesync_sent.append(stamp)
        del self._timesync_sent[:-8]
        self._timesync_all.add(stamp)
        for mav in self.mav:
            hb = mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                      mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                      mavlink.MAV_STATE_ACTIVE)
            mav.send(hb)
            self._own_heartbeats.append(bytes(hb.get_msgbuf()))
            mav.timesync_send(0, stamp)
        del self._own_heartbeats[:-OWN_HEARTBEATS_KEPT * len(self.mav)]

    def _timesync_reply(self, v: _Vehicle, m) -> None:
        # A reply carries our stamp in ts1 and the vehicle's clock in tc1 (ns, the time base of
        # its time_boot_ms). Assuming a symmetric path, the vehicle read its clock half a round
        # trip after ts1; the fastest round trip bounds that assumption's error best.
        if m.tc1 == 0 or m.ts1 not in self._timesync_sent:
            return
        rtt = time.monotonic_ns() - m.ts1
        if rtt < 0:
            return
        offset = m.tc1 - (m.ts1 + rtt / 2.0)
        # The fastest of the recent round trips, not of the whole flight: a clock that jumps
        # must be followed, and one that jumped is forgotten at once.
        if v.clock_offset_ns is not None and abs(offset - v.clock_offset_ns) > \
                (rtt + v.best_rtt_ns) / 2.0 + TIMESYNC_SLACK_NS:
            v.timesync.clear()
            if self.args.clock == "local":  # (on the vehicle clock a paced simulator drifts)
                print(f"aircraft {v.sysid}: its clock jumped by "
                      f"{(offset - v.clock_offset_ns) * 1e-9:+.3f} s (a reboot?): re-synced",
                      file=sys.stderr)
                v.intervals_acked.clear()  # a rebooted autopilot has forgotten the intervals
                v.interval_pending = None
                v.interval_sends = v.interval_stale_acks = 0  # nor will it answer old requests
        v.timesync.append((rtt, offset))
        del v.timesync[:-TIMESYNC_WINDOW]
        v.best_rtt_ns, v.clock_offset_ns = min(v.timesync)

    def _sample_age_s(self, v: _Vehicle, now_ns: int) -> float:
        """How old v's GLOBAL_POSITION_INT is on our clock (0 until TIMESYNC has answered)."""
        if v.clock_offset_ns is None:
            return 0.0
        sampled_ns = v.gpi.time_boot_ms * 1e6 - v.clock_offset_ns
        age = (now_ns - sampled_ns) * 1e-9
        return min(max(age, 0.0), MAX_EXTRAPOLATION_S)

    def _long(self, v: _Vehicle, command: int, *p: float) -> None:
        params = list(p) + [0.0] * (7 - len(p))
        v.commands_to += 1
        self.mav[v.link].command_long_send(v.sysid, 1, command, 0, *params)

    def request_streams(self, v: _Vehicle, now: float) -> None:
        """Ask for the three flight messages at the control rate (ArduPilot honours
        SET_MESSAGE_INTERVAL per link), one at a time: a COMMAND_ACK does not say which
        message it answers, so each request is resent each second until answered before the
        next goes out (a lost one would leave its stream at the autopilot's default rate),
        and the answers still owed to its resent copies are not taken for the next one's."""
        if v.interval_pending is None:
            todo = [mid for mid in _TELEMETRY if mid not in v.intervals_acked]
            if not todo:
                return
            v.interval_pending = todo[0]
        elif now - v.intervals_sent_wall_s < INTERVAL_RETRY_S:
            return
        v.intervals_sent_wall_s = now
        v.interval_sends += 1
        self._long(v, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, v.interval_pending,
                   1e6 / self.args.rate)

    def engage(self, now: float) -> None:
        """--engage: DO_SET_MODE GUIDED to each flown aircraft, resent each second until it
        answers or reports GUIDED (one lost datagram must not leave it in its old mode for
        the whole flight). Then it is left alone: a later mode change is the pilot's or a
        failsafe's, reported, never fought."""
        for aid in self.controlled:
            v = self.vehicles.get(aid)
            if v is None or v.engage_settled or now - v.engage_sent_wall_s < INTERVAL_RETRY_S:
                continue
            v.engage_sent_wall_s = now
            v.engage_requests += 1
            self._long(v, mavlink.MAV_CMD_DO_SET_MODE,
                       mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavlink.PLANE_MODE_GUIDED)

    # ------------------------------------------------------------------ control
    def _advance_leader(self, time_s: float) -> None:
        # the same outer-loop steps the simulator takes, so both references agree exactly
        target = int(round(time_s / self.outer_dt_s))
        while self.leader_steps < target:
            self.leader.advance(self.outer_dt_s)
            self.leader_steps += 1

    def _apply_radio_faults(self, time_s: float) -> None:
        for _, _, f in self._faults.due(time_s):
            if f.type == "agent_removed":
                self.link.remove(f.agent)  # as the simulator's radio after a loss
            else:
                # radio_silent and radio_lossy; the GPS and engine faults happen aboard
                self.link.apply_fault(f.agent, f.type, self._faults.open_windows(f.agent, f.type))

    def step(self, time_s: float, live: list[_Vehicle]) -> None:
        # this step's time from here on: a formation change it applies is its event (stamped
        # at the step before, 1.9 s for a change at 2.0 s that the simulator logs at 2.0)
        self._last_time_s = time_s
        self._advance_leader(time_s)
        self._apply_radio_faults(time_s)
        for _, text in self.geometry.apply_changes(time_s):
            self._say(f"t={time_s:.1f} s: {text}", "formation_change")
        ref = self.leader.state()
        main_pts, alt_pts = self.geometry.points(ref)
        # the formation points' exact velocities, as the simulator hands them to controllers
        main_vel, alt_vel = self.geometry.point_velocities(ref)
        m = self.sc.formation.margins
        all_main = tuple(main_pts[a] for a in self.ids)
        all_alt = tuple(alt_pts[a] for a in self.ids)
        own: dict[int, tuple] = {}
        now_ns = time.monotonic_ns()
        local = self.args.clock == "local"
        # On the vehicle clock, the samples of the step's time, though newer ones may have
        # come while fly was descheduled (a vehicle's stamps may jitter about the step grid:
        # a sample is the step's up to half a step after it); on ours, the newest, carried
        # forward below.
        until_s = math.inf if local else time_s + 0.5 * self.dt_s
        samples = {v.sysid: v.sample_at(until_s) for v in live}
        for v in live:
            g = samples[v.sysid].gpi
            n, e, _ = geodetic_to_ned(self.origin, g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)
            rel_alt_m = g.relative_alt * 1e-3
            vel = (g.vx * 0.01, g.vy * 0.01, g.vz * 0.01)
            if local:
                # on our own clock a sample is as old as the radio made it: carry it forward
                # to now on its own velocity (the vehicle clock needs none: the step's time is
                # the sample's)
                age = self._sample_age_s(v, now_ns)
                v.age_sum_s += age
                v.age_n += 1
                n, e = n + vel[0] * age, e + vel[1] * age
                rel_alt_m -= vel[2] * age
            own[v.sysid] = ((n, e, -rel_alt_m), rel_alt_m, vel)
        # A new sample goes on the air at the scenario's radio_hz, as the simulator's agents
        # broadcast theirs (at the first step with a new sample from each slot of the 1 /
        # radio_hz grid on: the control rate, which the telemetry follows, may be faster):
        # what the inter-agent radio carries, the same GLOBAL_POSITION_INT fields. Its time
        # is on the step's clock: the sample's own on the vehicle clock; on ours, the step's,
        # to which its position was carried (time_boot_ms counts from the autopilot's
        # power-on, and controllers extrapolate a neighbour by time_s - sent_time_s).
        positions = {aid: o[0] for aid, o in own.items()}
        radio_hz = self.sc.rates.radio_hz
        # samples come stamped with the vehicle's own times, which jitter by milliseconds about
        # the grid: a slot is reached up to half a step (or radio period) early
        early_s = 0.5 * min(self.dt_s, 1.0 / radio_hz)
        for o in live:
            s = samples[o.sysid]
            if s.time_s != o.on_air_gpi_time_s and time_s + early_s >= o.next_on_air_s:
                o.on_air_gpi_time_s = s.time_s
                o.next_on_air_s = (math.floor((time_s + early_s) * radio_hz) + 1) / radio_hz
                self.link.broadcast(time_s, o.sysid, RadioMessage(
                    sender_id=o.sysid, sent_time_s=time_s if local else s.time_s,
                    position_ned_m=own[o.sysid][0], heading_rad=_neighbour_heading_rad(s),
                    velocity_ned_mps=own[o.sysid][2]), positions)
        self.link.deliver(time_s)
        stale_s = self.sc.radio.stale_after_s
        # states, estimates, commands, targets, values, whether it heard another aircraft
        logged: tuple[dict, ...] = ({}, {}, {}, {}, {}, {})
        live_ids = {v.sysid for v in live}
        for v in live:
            aid = v.sysid
            if aid not in self.controllers:
                continue  # another companion flies it; here it is a neighbour only
            pos, alt_m, vel = own[aid]
            s = samples[aid]
            est = Estimate(position_ned_m=pos, heading_rad=s.yaw_rad,
                           airspeed_mps=s.airspeed_mps, altitude_m=alt_m, velocity_ned_mps=vel)
            neighbours = self.link.radios[aid].radio.neighbours(time_s, stale_s)
            tg = FormationTargets(main_pts[aid], alt_pts[aid], all_main, all_alt,
                                  m.eps_d_m, m.eps_p_m, m.eps_r_m, m.eps_c_m,
                                  main_velocity_ned_mps=main_vel[aid],
                                  alt_velocity_ned_mps=alt_vel[aid])
            inp = ControllerInput(time_s, self.dt_s, aid, est, ref, tg, neighbours)
            ctl = self.controllers[aid]
            try:
                if not v.started:
                    ctl.reset(inp)
                    v.started = True
                out = ctl.step(inp)
            except ControllerFailure as exc:
                # A python controller raised (or broke the protocol) mid-flight: a traceback
                # here ended fly with no summary and the aircraft on their last targets.
                # Nothing more is sent for this step (the aircraft whose controllers ran
                # before it have their targets); the flight ends as for a bad command, and the
                # aircraft's failsafe takes over.
                if exc.details:
                    print(exc.details, end="", file=sys.stderr)
                self.bad_command = exc.message
                self._log_step(time_s, logged, ref)  # those commanded before it in the step
                return
            cmd = out.commands
            active = out.internals.get("decpomdp_active", 0.0) > 0.5
            if active != self.decpomdp_active.get(aid, False):
                # the simulator cannot see this controller's internals: say it here
                self._say(f"t={time_s:.1f} s: agent {aid} Dec-POMDP avoidance "
                          f"{'engaged' if active else 'released'}",
                          "decpomdp_engaged" if active else "decpomdp_released")
                if active:
                    self.decpomdp_takeovers += 1
            self.decpomdp_active[aid] = active
            lim = self.limits[aid]
            clipped = lim.clip(cmd)  # a user controller's is clipped already: no change
            speed, omega, altitude = (clipped.airspeed_mps, clipped.turn_rate_rps,
                                      clipped.altitude_m)
            if not all(map(math.isfinite, (speed, omega, altitude))):
                # An inline min/max turned a NaN turn rate into the full right turn (and sent
                # it: a valid heading), where the simulator loses the aircraft at the command
                # (the clip lets a NaN through): nothing is sent for it, the flight ends and
                # the aircraft's failsafe takes over.
                kind = "python controller" if aid in self.python_ids else "controller"
                self.bad_command = (f"agent {aid}'s {kind} commanded {cmd} at "
                                    f"{time_s:.2f} s: not sent")
                self._log_step(time_s, logged, ref)
                return
            # param2 travels as float32: 359.99999 would arrive as 360.0, which ArduPlane
            # rejects ([0, 360) only); 1e-4 deg resolution is far below what a plane can hold
            target_rad = wrap_2pi(s.yaw_rad + omega * HEADING_LEAD_S)
            heading_deg = round(math.degrees(target_rad), 4) % 360.0
            accel_mps2 = max(s.airspeed_mps, lim.airspeed_min_mps) * abs(omega)
            v.targets = (speed, heading_deg, accel_mps2, altitude)
            self._send_targets(v)
            self.commands_sent += 3
            if self.log is not None:
                for record, value in zip(logged, (
                        _telemetry_state(s, time_s, self.origin), est, clipped, tg,
                        {**out.internals, "target_heading_deg": heading_deg,
                         "target_accel_mps2": accel_mps2},
                        any(m.sender_id in live_ids for m in neighbours))):
                    record[aid] = value
        self._log_step(time_s, logged, ref)
        self.steps += 1
        self.targets_wall_s = time.monotonic()

    def _log_step(self, time_s: float, logged: tuple[dict, ...], ref) -> None:
        if self.log is not None and logged[0]:
            self.log.step(time_s, *logged, ref)

    def _say(self, text: str, name: str, level: str = "info") -> None:
        """A line on stderr, and an event of the flight's log at the last step's time."""
        print(text, file=sys.stderr)
        if self.log is not None:
            self.log.event(self._last_time_s, level, name, text)

    def _open_log(self) -> None:
        if self.args.log is None:
            return
        from formation.mavlink.flightlog import CompanionLog
        from formation.provenance import policy_paths

        policies = policy_paths(self.sc, self.controllers)
        self.log = CompanionLog(self.args.log, self.loaded, sorted(self.controllers),
                                self.origin, self.airframes, policies, rate_hz=self.args.rate,
                                clock=self.args.clock, live=self.live,
                                mavlink=self.args.mavlink,
                                source_system=self.args.source_system)
        if self.live is not None:
            from formation.live import layout_hint, live_url

            print(f"formation fly: live on {live_url(self.live)} (in Foxglove: Open "
                  f"connection, Foxglove WebSocket; {layout_hint(a.id for a in self.sc.agents)})",
                  file=sys.stderr, flush=True)

    def _send_targets(self, v: _Vehicle) -> None:
        speed, heading_deg, accel_mps2, altitude = v.targets
        mav = self.mav[v.link]
        v.commands_to += 3
        mav.command_int_send(v.sysid, 1, mavlink.MAV_FRAME_GLOBAL,
                             mavlink.MAV_CMD_GUIDED_CHANGE_SPEED, 0, 0,
                             mavlink.SPEED_TYPE_AIRSPEED, speed, 0.0, 0.0, 0, 0, 0.0)
        mav.command_int_send(v.sysid, 1, mavlink.MAV_FRAME_GLOBAL,
                             mavlink.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 0,
                             mavlink.HEADING_TYPE_HEADING, heading_deg, accel_mps2, 0.0,
                             0, 0, 0.0)
        mav.command_int_send(v.sysid, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0, 0, 0.0, 0.0, 0.0,
                             0.0, 0, 0, altitude)

    def resend_targets(self, live: list[_Vehicle]) -> None:
        """The last step's targets again, to every flown aircraft: on the vehicle clock fly
        steps only when the aircraft's time moves, and the simulator holds t = 0 until every
        aircraft has accepted a target, so one refused at t = 0 (not yet in GUIDED) would
        leave each waiting for the other."""
        for v in live:
            if v.sysid in self.controllers and v.targets is not None:
                self._send_targets(v)
                self.targets_resent += 3
        self.targets_wall_s = time.monotonic()

    # ------------------------------------------------------------------ main loop
    def run(self, stop) -> int:
        args = self.args
        duration_s = self.sc.duration_s
        wall0 = time.monotonic()
        next_hb = wall0
        # 1. wait for every aircraft's telemetry
        while True:
            now = time.monotonic()
            if now >= next_hb:
                self.heartbeat()
                next_hb = now + HEARTBEAT_PERIOD_S
            for v in self.vehicles.values():
                self.request_streams(v, now)
            if all(a in self.vehicles and self.vehicles[a].ready() for a in self.controlled):
                break
            if stop.signal_name is not None:
                return self._finish("interrupted", EXIT_INTERRUPTED)
            if self.same_id_reason is not None:
                return self._finish(self.same_id_reason, EXIT_FLIGHT_FAILED)
            if now - wall0 > args.wait:
                missing = [a for a in self.controlled if a not in self.vehicles or
                           not self.vehicles[a].ready()]
                return self._finish(f"no telemetry from aircraft {missing} within {args.wait} s",
                                    EXIT_FLIGHT_FAILED)
            self.poll(0.05)
        if args.engage:
            self.engage(time.monotonic())
        self._open_log()
        # 2. fly
        k = 0
        if args.clock == "vehicle":
            # joining a flight in progress (e.g. after a failsafe): start at the vehicles'
            # present, not at t = 0 with the reference where it was at take-off
            newest = max(v.gpi_time_s for v in self.vehicles.values())
            k = max(0, int(math.ceil(newest / self.dt_s - 1e-6)))
        local0 = time.monotonic()
        step_due_since: float | None = None
        while True:
            now = time.monotonic()
            if stop.signal_name is not None:
                return self._finish(f"interrupted by {stop.signal_name}", EXIT_INTERRUPTED)
            if now >= next_hb:
                self.heartbeat()
                next_hb = now + HEARTBEAT_PERIOD_S
            if self.same_id_reason is not None:
                return self._finish(self.same_id_reason, EXIT_FLIGHT_FAILED)
            if self.clock_went_back is not None:
                sid, before, after = self.clock_went_back
                return self._finish(f"aircraft {sid}'s clock went back from {before:.1f} to "
                                    f"{after:.1f} s (a restarted simulator or autopilot): "
                                    "start fly again", EXIT_FLIGHT_FAILED)
            live = [v for v in self.vehicles.values() if now - v.heard_wall_s < args.link_timeout]
            for v in live:
                self.request_streams(v, now)
            if args.engage:
                self.engage(now)
            flown = [self.vehicles[a] for a in self.controlled if a in self.vehicles]
            if flown and all(v.sim_ended for v in flown):
                # The simulator ended before this flight did (a --duration given to run
                # only): say so, rather than wait for silence and call it a lost link.
                return self._finish_with_simulator(flown, duration_s)
            if not live:
                return self._finish(f"every aircraft silent for {args.link_timeout} s",
                                    EXIT_FLIGHT_FAILED)
            t_k = k * self.dt_s
            if t_k > duration_s - 0.5 * self.dt_s:
                return self._finish("completed", EXIT_OK)
            if args.clock == "local":
                due = now - local0 >= t_k
                wait_s = max(0.0, local0 + t_k - now)
            else:
                eps = 0.5e-3
                newest = max(v.gpi_time_s for v in live)
                # an aircraft whose position stopped (lost: its heartbeat goes on) must not
                # make every step wait for a sample that will never come
                flying = [v for v in live if v.gpi_time_s >= newest - STALE_SAMPLE_S]
                fresh = [v.gpi_time_s >= t_k - eps and v.attitude_time_s >= t_k - eps
                         for v in flying]
                if any(fresh) and step_due_since is None:
                    step_due_since = now
                late = step_due_since is not None and now - step_due_since > STEP_WAIT_WALL_S
                due = all(fresh) or late
                if newest >= t_k + self.dt_s - eps and not all(fresh):
                    due = True  # a vehicle is behind (lost samples): do not hold the rest
                # The aircraft's time stands still: a sample stamped as the one before came
                # STEP_WAIT_WALL_S after the last targets. Not merely no fresh sample yet: at
                # --rate 0.5 they come 2 s apart, and the targets went out three times a step
                still = any(v.gpi_repeat_wall_s - self.targets_wall_s > STEP_WAIT_WALL_S
                            for v in flying)
                if not due and not any(fresh) and self.steps and still:
                    self.resend_targets(live)
                wait_s = 0.02
            if due and args.clock == "vehicle" and all(fresh):
                # descheduled past several steps: fly the newest one every aircraft has sent
                # the samples of, not the first (whose targets would be stale on arrival)
                ready_s = min(min(v.gpi_time_s, v.attitude_time_s) for v in flying)
                ready_k = int(math.floor(ready_s / self.dt_s + 1e-6))
                if ready_k > k:
                    self.skipped_steps += ready_k - k
                    k = ready_k
                    t_k = k * self.dt_s
                    if t_k > duration_s - 0.5 * self.dt_s:
                        return self._finish("completed", EXIT_OK)
            if due:
                # command only aircraft whose position is current (a lost one's stops)
                if args.clock == "vehicle":
                    use = [v for v in live if v.gpi_time_s >= t_k - 2.0 * self.dt_s] or live
                else:
                    use = [v for v in live if now - v.gpi_wall_s <= STALE_SAMPLE_S] or live
                self.step(t_k, use)
                if self.bad_command is not None:
                    return self._finish(self.bad_command, EXIT_FLIGHT_FAILED)
                step_due_since = None
                k += 1
                if args.clock == "vehicle":
                    # skip steps whose samples never came (the vehicles ran ahead of us)
                    newest = max(v.gpi_time_s for v in live)
                    latest = int(math.floor(newest / self.dt_s + 1e-6))
                else:
                    # after a stall (a loaded companion), the step due now, not a burst of
                    # stale ones whose targets would all reach the radio at once
                    latest = int(math.floor((time.monotonic() - local0) / self.dt_s + 1e-6))
                if latest > k:
                    self.skipped_steps += latest - k
                    k = latest
                continue
            self.poll(min(wait_s, max(0.0, next_hb - now)) if wait_s > 0 else 0.0)

    def _finish_with_simulator(self, flown: list[_Vehicle], duration_s: float) -> int:
        status, time_s = next((v.sim_status for v in flown if v.sim_status), ("unknown", 0.0))
        code = EXIT_OK if status == "completed" else EXIT_FLIGHT_FAILED
        if status == "completed" and time_s >= duration_s - 0.5 * self.dt_s:
            return self._finish("completed", code)
        return self._finish(f"the simulator ended with status {status} at {time_s:.2f} s, "
                            f"before this flight's {duration_s:g} s (give run and fly the same "
                            "--duration)" if status == "completed" else
                            f"the simulator ended with status {status} at {time_s:.2f} s", code)

    def _finish(self, reason: str, code: int) -> int:
        self.stop_reason = reason
        # a last poll collects the acks of the final step
        self.poll(0.05)
        # The guided targets' answers only: the acks of SET_MESSAGE_INTERVAL and DO_SET_MODE
        # made "900 guided commands, 909 accepted" (they stay in "acks", by command).
        guided = [(r, n) for (c, r), n in self.acks.items() if c in GUIDED_COMMANDS]
        accepted = sum(n for r, n in guided if r == mavlink.MAV_RESULT_ACCEPTED)
        rejected = sum(n for r, n in guided if r != mavlink.MAV_RESULT_ACCEPTED)
        rates = {}
        for aid, v in sorted(self.vehicles.items()):
            span = max(1e-9, v.heard_wall_s - (v.first_wall_s or v.heard_wall_s))
            rates[str(aid)] = {k: round(n / span, 2) for k, n in sorted(v.counts.items())}
        summary = {"status": reason, "control_steps": self.steps,
                   "commands_sent": self.commands_sent, "acks_accepted": accepted,
                   "acks_rejected": rejected,
                   "acks": {f"{c}:{r}": n for (c, r), n in sorted(self.acks.items())},
                   "rx_errors": self.rx_errors, "telemetry_rates_hz_wall": rates,
                   "decpomdp_takeovers": self.decpomdp_takeovers,
                   "radio": {"sent": self.link.sent, "dropped": self.link.dropped,
                             "delivered": {str(a): {str(o): n for o, n in
                                                    sorted(c.delivered.items())}
                                           for a, c in sorted(self.link.radios.items())}},
                   "skipped_steps": self.skipped_steps,
                   "targets_resent": self.targets_resent,
                   "engage_requests": {str(a): v.engage_requests
                                       for a, v in sorted(self.vehicles.items())
                                       if v.engage_requests},
                   "left_guided": {str(a): v.left_guided for a, v in sorted(self.vehicles.items())
                                   if v.left_guided},
                   "rate_hz": self.args.rate, "clock": self.args.clock,
                   "agents": self.controlled,
                   "sample_age_ms": {str(a): round(1000.0 * v.age_sum_s / v.age_n, 2)
                                     for a, v in sorted(self.vehicles.items()) if v.age_n},
                   "timesync_rtt_ms": {str(a): round(v.best_rtt_ns * 1e-6, 3)
                                       for a, v in sorted(self.vehicles.items())
                                       if v.clock_offset_ns is not None}}
        unwritable = None
        if self.args.summary is not None:
            try:
                self.args.summary.parent.mkdir(parents=True, exist_ok=True)
                self.args.summary.write_text(json.dumps(summary, indent=2) + "\n")
            except OSError as exc:
                unwritable = exc
        log_failed = None
        if self.log is not None:
            if code != EXIT_OK:
                self.log.event(self._last_time_s, "error", "fly_ended", reason)
            try:
                self.log.close(status=reason, summary=summary)
            except LogWriterError as exc:   # the file stopped taking chunks: a full disk
                log_failed = exc
        resent = f" (and {self.targets_resent} resent)" if self.targets_resent else ""
        print(f"{self.sc.name}: fly {reason}; {self.steps} control steps, "
              f"{self.commands_sent} guided commands{resent}, {accepted} accepted, "
              f"{rejected} rejected")
        if self.log is not None and log_failed is None:
            print(f"log: {self.log.path}")
        for t in self.transports:
            t.close()
        if log_failed is not None:
            partial = self.log.partial
            raise LogWriterError(f"{log_failed}; the flight went on unlogged: the log up to "
                                 f"the failure is {partial} (formation repair {partial})")
        if unwritable is not None:
            raise ConfigError(f"cannot write the summary: {unwritable.strerror or unwritable}",
                              source=str(self.args.summary), field="--summary")
        return code


def _telemetry_state(v: _Sample, time_s: float, origin):
    """The aircraft's state as its own telemetry reports it (its autopilot's estimate: the
    log's true_* fields in a flight, formation.mavlink.flightlog.STATE_SOURCE)."""
    g = v.gpi
    lat, lon = g.lat * 1e-7, g.lon * 1e-7
    n, e, _ = geodetic_to_ned(origin, lat, lon, g.alt * 1e-3)
    alt_m = g.relative_alt * 1e-3
    # the heading in (-pi, pi], as a simulated run logs it: in [0, 2 pi) an aircraft flying
    # north plotted 359.6 deg beside the reference's -0.4, jumping 0 <-> 360 on every wobble
    return AgentState(time_s=time_s, position_ned_m=(n, e, -alt_m),
                      velocity_ned_mps=(g.vx * 0.01, g.vy * 0.01, g.vz * 0.01),
                      roll_rad=v.roll_rad, pitch_rad=v.pitch_rad, heading_rad=wrap_pi(v.yaw_rad),
                      airspeed_mps=v.airspeed_mps,
                      turn_rate_rps=heading_rate_from_body_rates(v.roll_rad, v.pitch_rad,
                                                                 v.pitchspeed_rps,
                                                                 v.yawspeed_rps),
                      sideslip_rad=math.nan, altitude_m=alt_m, latitude_deg=lat,
                      longitude_deg=lon, throttle=v.throttle)


def _statustext_level(severity: int) -> str:
    """The /events level of a STATUSTEXT's MAV_SEVERITY: at INFO, every one, a warning or an
    autopilot's CRITICAL was hidden from a Log panel showing warnings and worse."""
    if severity <= mavlink.MAV_SEVERITY_ERROR:  # EMERGENCY, ALERT, CRITICAL, ERROR
        return "error"
    if severity == mavlink.MAV_SEVERITY_WARNING:
        return "warning"
    return "debug" if severity == mavlink.MAV_SEVERITY_DEBUG else "info"  # NOTICE, INFO


def _mode_name(custom_mode: int) -> str:
    entry = mavlink.enums["PLANE_MODE"].get(custom_mode)
    return entry.name.removeprefix("PLANE_MODE_") if entry is not None else str(custom_mode)


def _peer_text(peer) -> str:
    if isinstance(peer, tuple) and len(peer) == 2:
        return f"{peer[0]}:{peer[1]}"
    return "the TCP peer" if peer == "server" else str(peer)


def _neighbour_heading_rad(v: _Sample) -> float:
    # GLOBAL_POSITION_INT.hdg is UINT16_MAX when the autopilot does not know it
    hdg = v.gpi.hdg
    return math.radians(hdg / 100.0) if hdg != 65535 else v.yaw_rad


class _Sink:
    """pymavlink writes each packed message here; it goes straight to the socket."""

    def __init__(self, transport) -> None:
        self.transport = transport

    def write(self, data: bytes) -> None:
        self.transport.send(bytes(data))


def execute(args: argparse.Namespace) -> int:
    from formation.control.plugin import close_controllers

    flight = _Flight(args)  # bad input raises ConfigError here, before anything is sent
    stop = StopFlag()
    with signals_to_flag(stop):
        try:
            return flight.run(stop)
        finally:
            # Whatever the ending, as the simulator does; a close() that raised is told and
            # changes nothing: the flight has happened (the aircraft's failsafe has it now)
            def failed(failure) -> None:
                if failure.details:
                    print(failure.details, end="", file=sys.stderr)
                print(f"formation fly: {failure.message}", file=sys.stderr)

            close_controllers(flight.controllers, failed)
