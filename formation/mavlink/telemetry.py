"""Live MAVLink for a running simulation: a TickObserver (formation.orchestrator.TickObserver).

Each link (one endpoint: ``--mavlink`` for a ground station, ``--vehicles`` for split mode)
carries every aircraft as its own MAVLink system (see formation.mavlink.vehicle). Per tick,
after the orchestrator has logged it:

1. drain the link's socket (bounded: at most ``MAX_DATAGRAMS_PER_TICK`` reads and
   ``MAX_MESSAGES_PER_TICK`` handled messages; the kernel drops what a flood adds beyond),
   parse each peer's bytes with that peer's own parser, hand each message to the vehicle it
   targets;
2. queue each vehicle's telemetry due at this simulated time, and STATUSTEXT for what
   changed (Dec-POMDP take-over/release, GUIDED <-> LOITER, events);
3. send everything of the tick in as few datagrams as fit ``DATAGRAM_MAX_BYTES``, capped at
   ``TX_MAX_BYTES_PER_TICK`` so a request flood cannot turn into a reply flood.

Nothing here blocks except the optional start gate of split mode: at t = 0 the simulator
waits (up to ``start_wait_s`` of wall time, resending the t = 0 telemetry) until every
guided aircraft has an accepted target, so the outer loop flies the run from its first
second and not after its own start-up delay.
"""

from __future__ import annotations

import sys
import time
from typing import Iterable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from formation.mavlink.fly import SIM_ENDED_TEXT
from formation.mavlink.transport import Transport
from formation.mavlink.vehicle import MODE_NAMES, GuidedController, GuidedTargets, SimVehicle

# At 100 ticks/s these allow 1600 datagrams and 3200 messages per second per link, ten times
# what a companion needs (9 COMMAND_INT per control step), while a flood costs a tick a few
# milliseconds at most (measured: 64 datagrams of replies-producing requests took 50-70 ms).
MAX_DATAGRAMS_PER_TICK = 16
MAX_MESSAGES_PER_TICK = 32
DATAGRAM_MAX_BYTES = 1400  # under a 1500-byte Ethernet MTU: real links fragment nothing
TX_MAX_BYTES_PER_TICK = 32 * 1024
MAX_PEERS = 32
START_GATE_POLL_S = 0.05
START_GATE_ANNOUNCE_S = 1.0  # wall seconds without targets before saying so
DEFAULT_VEHICLES_WAIT_S = 30.0  # wall seconds for the first guided targets at t = 0
REALTIME_FACTOR_MIN, REALTIME_FACTOR_MAX = 0.001, 1000.0


class _Link:
    def __init__(self, transport: Transport, vehicles: dict[int, SimVehicle]) -> None:
        self.transport = transport
        self.vehicles = vehicles
        self._parsers: dict[object, mavlink.MAVLink] = {}
        self.rx_messages = 0
        self.rx_errors = 0
        self.tx_capped = 0
        self.rx_dropped = 0  # decoded but over the per-tick budget

    def _parser(self, peer) -> mavlink.MAVLink:
        p = self._parsers.get(peer)
        if p is None:
            if len(self._parsers) >= MAX_PEERS:  # many source ports (a flood): forget the oldest
                self._parsers.pop(next(iter(self._parsers)))
            p = mavlink.MAVLink(None)
            p.robust_parsing = True  # bad bytes are skipped, not raised
            self._parsers[peer] = p
        return p

    def poll(self, time_s: float) -> None:
        budget = MAX_MESSAGES_PER_TICK
        for peer, data in self.transport.receive(MAX_DATAGRAMS_PER_TICK):
            parser = self._parser(peer)
            try:
                messages = parser.parse_buffer(data) or []
            except Exception:  # pymavlink raises bare MAVError/struct errors on hostile bytes
                self.rx_errors += 1
                self._parsers.pop(peer, None)
                continue
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    self.rx_errors += 1
                    continue
                if budget <= 0:
                    self.rx_dropped += 1
                    continue
                budget -= 1
                self.rx_messages += 1
                self._route(msg, time_s)
        for v in self.vehicles.values():
            v.comm_errors = self.rx_errors

    def _route(self, msg, time_s: float) -> None:
        if msg.get_srcSystem() in self.vehicles:
            return  # our own traffic echoed back, or someone spoofing an aircraft
        target = getattr(msg, "target_system", None)
        if target is None:
            if msg.get_type() != "TIMESYNC":
                return  # HEARTBEAT and other broadcasts from a GCS need no answer
            targets = list(self.vehicles.values())
        elif target == 0:
            targets = list(self.vehicles.values())
        else:
            v = self.vehicles.get(target)
            targets = [v] if v is not None else []
        for v in targets:
            try:
                v.handle(msg, time_s)
            except Exception:
                # A message we could not answer (a field pymavlink cannot pack back, say):
                # hostile input must cost one reply, never the flight.
                self.rx_errors += 1

    def flush(self) -> None:
        budget = TX_MAX_BYTES_PER_TICK
        datagram = bytearray()
        for v in self.vehicles.values():
            for packet in v.take():
                if len(packet) > budget:
                    self.tx_capped += 1
                    continue
                budget -= len(packet)
                if len(datagram) + len(packet) > DATAGRAM_MAX_BYTES:
                    self.transport.send(bytes(datagram))
                    datagram.clear()
                datagram += packet
        if datagram:
            self.transport.send(bytes(datagram))


class MavlinkTelemetry:
    """The simulator's MAVLink side, for one or more links (satisfies TickObserver)."""

    def __init__(self, transports: Iterable[Transport], *, agent_limits: dict, origin,
                 start_time_unix_us: int, outer_dt_s: float,
                 guided: dict[int, GuidedTargets] | None = None,
                 start_wait_s: float = 0.0,
                 link_agents: Iterable[Iterable[int] | None] | None = None) -> None:
        """``link_agents[i]``: the agents transport i carries (None or absent: all of them)."""
        self.guided = guided or {}
        transports = list(transports)
        carried = list(link_agents) if link_agents is not None else []
        carried += [None] * (len(transports) - len(carried))
        self.links = [
            _Link(t, {aid: SimVehicle(aid, origin=origin, limits=lim,
                                      start_time_unix_us=start_time_unix_us,
                                      guided=self.guided.get(aid), outer_dt_s=outer_dt_s)
                      for aid, lim in agent_limits.items()
                      if ids is None or aid in set(ids)})
            for t, ids in zip(transports, carried)]
        self.start_wait_s = start_wait_s
        self._decpomdp_active: dict[int, bool] = {}
        # agent -> the gps_dropout faults open on it: one nested in another must not give the
        # fix back at its end while the sensor, which keeps the open windows, dead-reckons on
        self._dropouts_open: dict[int, set[int]] = {}
        self._mode_seen = {aid: 0 for aid in self.guided}
        self._last_time_s = 0.0

    # ------------------------------------------------------------------ observer
    def on_tick(self, snap) -> None:
        t = snap.time_s
        self._last_time_s = t
        for g in self.guided.values():
            g.now_s = t
        for link in self.links:
            link.poll(t)
        self._status_changes(snap)
        for link in self.links:
            for aid, v in link.vehicles.items():
                v.tick(t, snap.states.get(aid), snap.estimates.get(aid))
            link.flush()
        if snap.tick == 0 and self.start_wait_s > 0.0 and self.guided:
            self._start_gate(snap)

    def on_event(self, event) -> None:
        """A :class:`formation.orchestrator.RunEvent`: STATUSTEXT to its aircraft (``agent``),
        or to every aircraft for the run's own events."""
        name, level, message, agent = event.name, event.level, event.message, event.agent
        if name in ("controller_traceback", "controller_close_traceback"):
            return  # lines of a user's code for the log; the GCS has the failure's own line
        if name in ("fault_gps_dropout_start", "fault_gps_dropout_end") and agent is not None:
            open_now = self._dropouts_open.setdefault(agent, set())
            if name.endswith("_start"):
                open_now.add(event.fault)
            else:
                open_now.discard(event.fault)
        for link in self.links:
            for aid, v in link.vehicles.items():
                if agent is not None and aid != agent:
                    continue
                if name == "aircraft_lost":
                    v.lost = True
                elif name in ("fault_gps_dropout_start", "fault_gps_dropout_end"):
                    v.gps_ok = not self._dropouts_open[agent]
                v.statustext(level, message)
            if name == "aircraft_lost":  # the last heartbeat says so at once
                for aid, v in link.vehicles.items():
                    if aid == agent:
                        v.send_message(mavlink.MAVLINK_MSG_ID_HEARTBEAT)
            link.flush()

    def close(self) -> None:
        for link in self.links:
            for v in link.vehicles.values():
                v.statustext("info", SIM_ENDED_TEXT)   # formation fly ends with it
            link.flush()
            link.transport.close()

    # ------------------------------------------------------------------ helpers
    def _status_changes(self, snap) -> None:
        texts: list[tuple[int, str, str]] = []
        for aid, out in snap.outputs.items():
            active = out.internals.get("decpomdp_active", 0.0) > 0.5
            if active != self._decpomdp_active.get(aid, False):
                texts.append((aid, "notice", "Dec-POMDP avoidance engaged" if active
                              else "Dec-POMDP released: PID tracking"))
            self._decpomdp_active[aid] = active
        for aid, g in self.guided.items():
            while self._mode_seen[aid] < len(g.mode_changes):
                when, mode, why = g.mode_changes[self._mode_seen[aid]]
                self._mode_seen[aid] += 1
                level = "warning" if mode == mavlink.PLANE_MODE_LOITER else "notice"
                texts.append((aid, level, f"Mode {MODE_NAMES.get(mode, mode)}: {why}"))
        for aid, level, text in texts:
            for link in self.links:
                v = link.vehicles.get(aid)
                if v is not None:
                    v.statustext(level, text)

    def _start_gate(self, snap) -> None:
        wall0 = time.monotonic()
        deadline = wall0 + self.start_wait_s
        announced = False
        while time.monotonic() < deadline:
            if not self._untargeted(snap):
                break
            if snap.stop_requested():  # Ctrl-C while waiting: the run ends, not the wait
                break
            if not announced and time.monotonic() - wall0 >= START_GATE_ANNOUNCE_S:
                # else the run just stands still, for 30 s by default, with no word why (not
                # at once: a companion already listening needs a few polls to answer)
                announced = True
                print(f"formation run: waiting up to {self.start_wait_s:g} s for guided "
                      f"targets from aircraft {self._untargeted(snap)} (formation fly)",
                      file=sys.stderr, flush=True)
            time.sleep(START_GATE_POLL_S)
            for link in self.links:
                link.poll(snap.time_s)
                for aid, v in link.vehicles.items():
                    v.tick(snap.time_s, snap.states.get(aid), snap.estimates.get(aid),
                           force=True)
                link.flush()
        else:
            if self._untargeted(snap):
                print(f"formation run: no guided target from aircraft {self._untargeted(snap)} "
                      f"within --vehicles-wait {self.start_wait_s:g} s: flying on without "
                      "them (they hold their course, then LOITER)", file=sys.stderr, flush=True)

    def _untargeted(self, snap) -> list[int]:
        return [aid for aid, g in self.guided.items()
                if aid in snap.states and not g.ever_targeted]


def guided_factory(guided: dict[int, GuidedTargets]):
    """``controller_factory`` for Simulation: every agent flies its GuidedTargets."""
    def factory(agent_id: int, _scenario_controller) -> GuidedController:
        return GuidedController(guided[agent_id])
    return factory


def build_live(loaded, *, mavlink_endpoints: list[str] | None,
               vehicles_endpoint: str | list[str] | None,
               realtime_factor: float | None,
               vehicles_wait_s: float | None = None):
    """What ``formation run``'s --mavlink/--vehicles/--realtime ask for:
    (observers, controller_factory or None). Bad input raises ConfigError before any socket
    is opened.

    ``vehicles_endpoint``: one endpoint carries every aircraft (told apart by system id);
    as many endpoints as agents carry one aircraft each, in scenario order (one radio per
    aircraft, as in the lab)."""
    import math

    from formation.airframe import load_airframe
    from formation.errors import ConfigError
    from formation.interfaces import GeodeticOrigin
    from formation.mavlink.pacing import RealtimePacer
    from formation.mavlink.transport import open_transports, parse_endpoint

    sc = loaded.scenario
    gcs = [parse_endpoint(e, option="--mavlink") for e in (mavlink_endpoints or [])]
    if isinstance(vehicles_endpoint, str):
        vehicles_endpoint = [vehicles_endpoint]
    vehs = [parse_endpoint(e, option="--vehicles") for e in (vehicles_endpoint or [])]
    ids = [a.id for a in sc.agents]
    if len(vehs) > 1 and len(vehs) != len(ids):
        raise ConfigError(f"give one endpoint for the whole fleet or one per agent "
                          f"({len(ids)}), not {len(vehs)}", field="--vehicles")
    veh = vehs[0] if vehs else None
    # 1e-300 passed "> 0" and overflowed time.sleep with a traceback
    if realtime_factor is not None and not (math.isfinite(realtime_factor) and
                                            REALTIME_FACTOR_MIN <= realtime_factor
                                            <= REALTIME_FACTOR_MAX):
        raise ConfigError(f"factor must be in [{REALTIME_FACTOR_MIN:g}, "
                          f"{REALTIME_FACTOR_MAX:g}], got {realtime_factor}",
                          field="--realtime")
    if vehicles_wait_s is not None and not veh:
        # it was accepted, and ignored, without --vehicles (even when negative)
        raise ConfigError("only with --vehicles (the wait is for their first targets)",
                          field="--vehicles-wait")
    if vehicles_wait_s is None:
        vehicles_wait_s = DEFAULT_VEHICLES_WAIT_S
    if not (math.isfinite(vehicles_wait_s) and vehicles_wait_s >= 0.0):
        raise ConfigError(f"must be >= 0 s, got {vehicles_wait_s}",
                          field="--vehicles-wait")
    if veh is not None and realtime_factor is None:
        # the outer loop runs on wall time in another process: unpaced, the simulator would
        # fly the whole scenario before the first target arrived
        raise ConfigError("needs --realtime (the outer loop runs on wall time)",
                          field="--vehicles")
    outer_dt_s = 1.0 / sc.rates.outer_loop_hz
    observers: list = []
    factory = None
    if gcs or veh:
        limits = {a.id: load_airframe(a.airframe).gains.limits for a in sc.agents}
        origin = GeodeticOrigin(sc.origin.latitude_deg, sc.origin.longitude_deg,
                                sc.origin.altitude_msl_m)
        guided = None
        if veh is not None:
            guided = {aid: GuidedTargets(lim, origin.altitude_msl_m) for aid, lim in limits.items()}
            factory = guided_factory(guided)
        transports = open_transports([(e, "--mavlink") for e in gcs]
                                     + [(e, "--vehicles") for e in vehs])
        carried: list = [None] * len(gcs)
        for i in range(len(vehs)):
            carried.append(None if len(vehs) == 1 else [ids[i]])
        observers.append(MavlinkTelemetry(
            transports, agent_limits=limits, origin=origin,
            start_time_unix_us=sc.start_time_ns // 1000, outer_dt_s=outer_dt_s,
            guided=guided, start_wait_s=vehicles_wait_s if veh is not None else 0.0,
            link_agents=carried))
    if realtime_factor is not None:
        observers.append(RealtimePacer(realtime_factor, outer_dt_s))  # last: after sending
    return observers, factory
