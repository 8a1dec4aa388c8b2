"""One run: build the world from a validated scenario, then tick it in a fixed phase order.

The orchestrator owns time. One clock, JSBSim's integration step; every other rate is an
integer divisor of it (checked by the scenario). Per outer-loop tick, always in this order:

  0. events      timed faults and formation changes due now
  1. sensors     true state of each aircraft -> its GPS estimate
  2. radio       broadcast estimates (radio ticks), deliver packets that are due
  3. controllers each agent: what it knows -> commands
  4. commands    written to each aircraft's inner-loop autopilot
  5. flight      every aircraft steps ``integration_hz / outer_loop_hz`` JSBSim steps
  6. metrics     separations, errors, join time (true positions at the tick's start)
  7. logging     log ticks: the tick's snapshot to MCAP

Health is checked after the flight phase; a lost aircraft ends the run with a status, or
leaves the formation when the scenario says the others fly on.
"""

from __future__ import annotations

import enum
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

from formation.errors import ConfigError, ControllerFailure, TrimError
from formation.frames import G_MPS2
from formation.interfaces import (Commands, ControllerInput, FormationTargets, GeodeticOrigin,
                                  InitialState)
from formation.metrics import RunMetrics, closest_pair, fault_effects
from formation.radio import AgentRadio, RadioLink
from formation.reference import FormationGeometry, VirtualLeader
from formation.scenario import FaultSchedule, LoadedScenario, Scenario, profile_bounds
from formation.sensors import GpsSensor
from formation.signals import StopFlag, signals_to_flag


ENGINE_OUT_DESCENT_M = 30.0
REMOVED_CAUSE = "removed by scenario"  # an agent_removed fault: no failure of the flight
LOG_FLUSH_SIM_S = 1.0
LOG_WRITERS = ("process", "inline")


class RunStatus(str, enum.Enum):
    COMPLETED = "completed"
    INTERRUPTED = "interrupted"
    AIRCRAFT_LOST = "aircraft_lost"
    # a user controller (type: python) raised, or broke the protocol after its first step
    CONTROLLER_FAILED = "controller_failed"


@dataclass
class RunResult:
    status: RunStatus
    summary: dict
    log_path: Path | None


@dataclass(slots=True)
class TickSnapshot:
    """What observers see of one tick (the states at its start, the commands computed)."""

    time_s: float
    tick: int
    states: dict
    estimates: dict
    outputs: dict
    reference: object
    targets: dict
    # True once SIGINT/SIGTERM asked the run to stop: an observer that waits on the wall
    # clock (the split-mode start gate, real-time pacing) must return instead of waiting on
    # (the run ends at the next tick's check).
    stop_requested: Callable[[], bool] = lambda: False


@dataclass(frozen=True, slots=True)
class RunEvent:
    """One event of a run: in the log's ``/events``, the summary's ``events`` and to every
    observer. ``agent`` and ``fault`` are fields, not words of ``message``, so a ground
    station routes an event to its aircraft without reading the English."""

    time_s: float
    level: str  # debug, info, warning, error
    name: str   # start, end, interrupted, aircraft_lost, fault_<type>_<start|end>, ...
    message: str
    agent: int | None = None  # the aircraft it concerns; None for the whole run
    fault: int | None = None  # index in the scenario's faults, for fault_* events

    def as_dict(self) -> dict:
        d = {"time_s": round(self.time_s, 6), "level": self.level, "name": self.name,
             "message": self.message, "agent": self.agent}
        if self.fault is not None:
            d["fault"] = self.fault
        return d


class TickObserver(Protocol):
    def on_tick(self, snap: TickSnapshot) -> None: ...

    def on_event(self, event: RunEvent) -> None: ...

    def close(self) -> None: ...


@dataclass
class _Agent:
    agent_id: int
    aircraft: object  # formation.fdm.Aircraft
    sensor: GpsSensor
    radio: AgentRadio
    controller: object  # formation.interfaces.Controller
    alive: bool = True
    lost_cause: str | None = None
    lost_time_s: float | None = None
    base_sigma_m: float = 0.0
    engine_failed: bool = False
    user_controller: bool = False  # type: python (formation.control.plugin.UserController)
    last_output: object | None = None
    extra: dict = field(default_factory=dict)


class Simulation:
    """Everything one run needs, built from a scenario; :meth:`run` flies it."""

    def __init__(self, loaded: LoadedScenario, *, log_path: Path | None,
                 progress: Callable[[float, float], None] | None = None,
                 observers: Sequence["TickObserver"] = (),
                 controller_factory: Callable[[int, object], object] | None = None,
                 log_writer: str = "process", trim_cache: object | None = None,
                 live: tuple[str, int] | None = None) -> None:
        """``observers`` see every tick after logging (live telemetry, pacing); each may
        also receive events. ``controller_factory(agent_id, scenario_controller)`` replaces
        an agent's controller (split mode: the outer loop runs in another process).
        ``log_writer`` "process" encodes the MCAP in a child process (``formation.logproc``:
        the same bytes, off the tick loop's path), "inline" in this one. ``trim_cache``
        (a :class:`formation.fdm.TrimCache`) skips the trim search for an aircraft that starts
        as one did before; the flight is the same. ``live`` (host, port): a Foxglove
        WebSocket server that the log's messages go to as well, as they are written (so the
        log is written inline)."""
        if log_writer not in LOG_WRITERS:
            raise ValueError(f"log_writer must be one of {LOG_WRITERS}, got {log_writer!r}")
        if live is not None and (log_writer != "inline" or log_path is None):
            raise ValueError("live streams the log as it is written: log_path and the inline "
                             "log writer")
        self.log_writer = log_writer
        self.live = live
        sc: Scenario = loaded.scenario
        self.scenario = sc
        self.loaded = loaded
        self.log_path = log_path
        self.progress = progress
        r = sc.rates
        self.outer_dt_s = 1.0 / r.outer_loop_hz
        self.steps_per_tick = r.integration_hz // r.outer_loop_hz
        self.radio_div = r.outer_loop_hz // r.radio_hz
        self.log_div = r.outer_loop_hz // r.log_hz
        # The scene (and the fleet's values) goes with the first log tick of each scene
        # period: "every (outer/scene)-th tick that is also a log tick" drew scene_hz 4 at log_hz
        # 10 at 2 Hz. (The log still draws /scene at most 10 Hz, FlightLog's scene_period_s:
        # each update carries the trail since its last segment, so its size grows with the
        # rate; at 10 kHz 12 s made a 13 GB log.)
        self._scene_hz = r.scene_hz
        self._outer_hz = r.outer_loop_hz
        self._scene_slot = -1
        self._scene_time_s = -math.inf  # the last /scene's time
        self.n_ticks = int(round(sc.duration_s * r.outer_loop_hz))
        self.origin = GeodeticOrigin(sc.origin.latitude_deg, sc.origin.longitude_deg,
                                     sc.origin.altitude_msl_m)
        self.leader = VirtualLeader(sc.reference)
        self.geometry = FormationGeometry(sc.formation)
        m = sc.formation.margins
        self.margins = m
        self._eps = (m.eps_d_m, m.eps_p_m, m.eps_r_m, m.eps_c_m)
        agent_ids = [a.id for a in sc.agents]
        self.agents: dict[int, _Agent] = {}
        radios = {}
        self.observers = list(observers)
        self.events: list[dict] = []
        self.log = None
        from formation.control.plugin import closed_if_raises

        # Every controller the build makes (the scenario's, also one split mode replaces) is
        # registered here as it is made: bad input further on (an agent that cannot start
        # where the file puts it, a later agent's options, a split-mode outer loop that could
        # not be set up) closes them all, as a flight's are at its end.
        with closed_if_raises({}) as built:
            self._build_agents(loaded, controller_factory, trim_cache, radios, built)
            self.link = RadioLink(radios, range_m=sc.radio_range_m,
                                  loss_probability=sc.radio.loss_probability,
                                  latency_s=sc.radio.latency_s, seed=sc.seed)
            self.metrics = RunMetrics(agent_ids, m.eps_d_m)
            self._faults = FaultSchedule(sc)
        self._ids = sorted(self.agents)
        self._alive = [self.agents[aid] for aid in self._ids]
        # the fleet's points in scenario order, as ControllerContext.agent_ids and `fly` list
        # them: sorted by id, a controller indexing them by its place in agent_ids was handed
        # another agent's point whenever the file lists ids out of order
        self._scenario_ids = agent_ids
        self._stale_after_s = sc.radio.stale_after_s
        self._stop_flag = StopFlag()

    def _build_agents(self, loaded: LoadedScenario, controller_factory, trim_cache,
                      radios: dict, built: dict) -> None:
        """Each agent; ``built`` is told of each controller as soon as it exists (the
        caller closes them all if the build fails)."""
        from formation.control.plugin import close_controllers

        for index, spec in enumerate(self.scenario.agents):
            airframe, controller = build_agent_controller(loaded, index)
            built[spec.id] = controller
            if controller_factory is not None:
                replaced, controller = controller, controller_factory(spec.id, controller)
                if replaced is not controller:
                    # split mode flies another process's outer loop: the scenario's own,
                    # built to check it, holds what its factory opened until closed
                    close_controllers({spec.id: replaced})
                    built[spec.id] = controller
            self._build_agent(loaded, index, airframe, controller, trim_cache, radios)

    def _build_agent(self, loaded: LoadedScenario, index: int, airframe, controller,
                     trim_cache, radios: dict) -> None:
        from formation.fdm import Aircraft

        sc, r = self.scenario, self.scenario.rates
        spec = sc.agents[index]
        aircraft = Aircraft(airframe, agent_id=spec.id, origin=self.origin,
                            integration_rate_hz=r.integration_hz,
                            seed=aircraft_seed(sc.seed, spec.id),
                            wind_ned_mps=sc.environment.wind_ned_mps,
                            turbulence_severity=sc.environment.turbulence.severity)
        init = spec.initial
        try:
            aircraft.initialise(InitialState(north_m=init.north_m, east_m=init.east_m,
                                             altitude_m=init.altitude_m,
                                             heading_rad=math.radians(init.heading_deg),
                                             airspeed_mps=init.airspeed_mps),
                                trim_cache=trim_cache)
        except TrimError as exc:
            raise loaded.doc.error(f"agent {spec.id} cannot start here: {exc}",
                                   ("agents", index, "initial")) from None
        sensor = GpsSensor(sc.sensors.gps, seed=sc.seed, agent_id=spec.id,
                           outer_dt_s=self.outer_dt_s)
        radio = AgentRadio(spec.id, self.origin)
        radios[spec.id] = radio
        self.agents[spec.id] = _Agent(spec.id, aircraft, sensor, radio, controller,
                                      base_sigma_m=sc.sensors.gps.sigma_m,
                                      user_controller=spec.controller.type == "python")

    # ------------------------------------------------------------------ run
    def run(self) -> RunResult:
        flag = self._stop_flag = StopFlag()
        wall0 = time.perf_counter()
        status = RunStatus.COMPLETED
        sc = self.scenario
        if self.log_path is not None:
            try:
                # Chunks end on simulated time, not wall time, so the same scenario and seed
                # give the same bytes; at real-time factors above 1 a kill still loses under a
                # wall second.
                from formation.provenance import policy_paths, run_provenance

                inputs, attachments = run_provenance(self.loaded, self.airframes(),
                                                     policy_paths(sc))
                common = dict(start_time_ns=sc.start_time_ns, agent_ids=list(self.agents),
                              origin=self.origin, metadata={**self._log_metadata(), **inputs},
                              overwrite=True, flush_interval_sim_s=LOG_FLUSH_SIM_S,
                              attachments=attachments)
                if self.log_writer == "process":
                    from formation.logproc import ProcessFlightLog

                    self.log = ProcessFlightLog(self.log_path, **common)
                else:
                    from formation.log import FlightLog

                    self.log = FlightLog(self.log_path, flush_interval_s=None, live=self.live,
                                         **common)
            except BaseException:
                # bad input at the log's opening (its live server's port taken since
                # run's check): never flown, the controllers are closed as after the build
                self.close_controllers()
                raise
        tick = 0
        self._scene_slot = -1
        self._scene_time_s = -math.inf  # the last /scene's time
        # The handlers stay until the log is closed: a second signal (a sweep's parent
        # SIGTERMs its workers right after the Ctrl-C that ended their runs) must not kill
        # the process while it writes the log's end, which left a .partial file.
        with signals_to_flag(flag):
            try:
                self._event(0.0, "info", "start", f"scenario {sc.name!r}, seed {sc.seed}, "
                                                  f"{len(self.agents)} aircraft")
                for tick in range(self.n_ticks):
                    if flag.signal_name is not None:
                        status = RunStatus.INTERRUPTED
                        self._event(tick * self.outer_dt_s, "warning", "interrupted",
                                    f"run interrupted by {flag.signal_name}")
                        break
                    if not self._tick(tick):
                        status = RunStatus.AIRCRAFT_LOST
                        tick += 1
                        break
                    if self.progress is not None and tick % 100 == 0:
                        self.progress(tick * self.outer_dt_s, sc.duration_s)
                else:
                    tick = self.n_ticks
            except KeyboardInterrupt:
                status = RunStatus.INTERRUPTED
            except ControllerFailure as exc:
                # The user's code failed, not the simulator: the flight up to that tick is
                # the record to debug it with (the tick it failed in was not flown).
                status = RunStatus.CONTROLLER_FAILED
                self._event(tick * self.outer_dt_s, "error", "controller_failed", exc.message,
                            agent=exc.agent_id)
                if exc.details:
                    self._event(tick * self.outer_dt_s, "debug", "controller_traceback",
                                exc.details, agent=exc.agent_id)
            except BaseException:
                # A bug must not also cost the record of the flight: close what is open.
                self.close_controllers(tick * self.outer_dt_s)
                for obs in self.observers:
                    obs.close()
                if self.log is not None:
                    from formation.errors import LogWriterError

                    try:
                        self.log.close(status="crashed", summary={"status": "crashed"})
                    except LogWriterError:
                        pass   # the bug is the error to report, not the log it cut short
                raise
            sim_time_s = tick * self.outer_dt_s
            # Whatever the ending, before the log closes, so a close() that raised is in it.
            self.close_controllers(sim_time_s)
            if self.log is not None and any(
                    a.lost_time_s is not None and a.lost_time_s > self._scene_time_s + 1e-9
                    for a in self.agents.values()):
                self._log_final_scene(sim_time_s)
            try:
                self._event(sim_time_s, "info" if status == RunStatus.COMPLETED else "error",
                            "end", f"status {status.value} at {sim_time_s:.2f} s")
            finally:
                for obs in self.observers:  # after the end event, so live clients hear it
                    obs.close()
            wall_s = time.perf_counter() - wall0
            summary = self._summary(status, sim_time_s, wall_s)
            result = RunResult(status, summary, self.log_path)
            if self.log is not None:
                from formation.logproc import LogWriterError

                try:
                    self.log.close(status=status.value, summary=_deterministic_part(summary))
                except LogWriterError as exc:
                    exc.result = result  # only the record failed: the caller keeps the figures
                    raise
        return result

    def airframes(self) -> dict[str, Any]:
        """The airframes the aircraft were built with, by name."""
        return {a.aircraft.airframe.name: a.aircraft.airframe for a in self.agents.values()}

    def close_controllers(self, time_s: float = 0.0) -> list[str]:
        """Each user controller's ``close()``, once (a later call does nothing): the flight has
        ended, or was never flown (``formation validate``). One that raised is a warning
        event (``controller_close_failed``; its traceback ``controller_close_traceback``)
        at ``time_s``, and does not change the run's status: the flight has happened.
        Returns those warnings' lines. The project's controllers hold nothing to close, and
        their runs log no event of it."""
        from formation.control.plugin import close_controllers

        lines = []

        def failed(failure) -> None:
            lines.append(failure.message)
            self._event(time_s, "warning", "controller_close_failed", failure.message,
                        agent=failure.agent_id)
            if failure.details:
                self._event(time_s, "debug", "controller_close_traceback", failure.details,
                            agent=failure.agent_id)

        close_controllers({aid: a.controller for aid, a in self.agents.items()}, failed)
        return lines

    def _tick(self, k: int) -> bool:
        t = k * self.outer_dt_s
        # 0. events
        removed = t + 1e-9 >= self._faults.next_time_s and self._apply_faults(t)
        geometry = self.geometry
        if geometry.has_changes_due(t):
            for agent, text in geometry.apply_changes(t):
                self._event(t, "info", "formation_change", text, agent=agent)
        alive = self._alive
        # 1. sensors
        states = {}
        estimates = {}
        true_pos = {}
        for a in alive:
            aid = a.agent_id
            st = a.aircraft.state()
            states[aid] = st
            true_pos[aid] = st.position_ned_m
            estimates[aid] = a.sensor.estimate(st)
        ref = self.leader.state()
        main_pts, alt_pts, main_vel, alt_vel = geometry.resolve(ref)
        # 2. radio
        link = self.link
        if k % self.radio_div == 0:
            for a in alive:
                aid = a.agent_id
                link.broadcast(t, aid, a.radio.encode(t, estimates[aid],
                                                      states[aid].velocity_ned_mps), true_pos)
        link.deliver(t)
        # 3. controllers, 4. commands
        eps_d, eps_p, eps_r, eps_c = self._eps
        ids = self._scenario_ids
        all_main = tuple([main_pts[aid] for aid in ids])
        all_alt = tuple([alt_pts[aid] for aid in ids])
        stale_s = self._stale_after_s
        dt = self.outer_dt_s
        targets = {}
        outputs = {}
        sent = {}  # what the inner loop was told (differs from the controller's after engine-out)
        active = {}
        for a in alive:
            aid = a.agent_id
            tg = FormationTargets(main_pts[aid], alt_pts[aid], all_main, all_alt,
                                  eps_d, eps_p, eps_r, eps_c, main_vel[aid], alt_vel[aid])
            targets[aid] = tg
            inp = ControllerInput(t, dt, aid, estimates[aid], ref, tg,
                                  a.radio.neighbours(t, stale_s))
            if k == 0:
                a.controller.reset(inp)
            out = a.controller.step(inp)
            outputs[aid] = out
            active[aid] = out.internals.get("decpomdp_active", 0.0) > 0.5
            cmd = out.commands
            if a.engine_failed:
                # Engine-out failsafe: with no thrust an altitude hold can only end in a
                # stall, so the inner loop is told to descend (at its climb-rate limit) and
                # glide on the airspeed that buys; the turn command still steers.
                cmd = Commands(cmd.airspeed_mps, cmd.turn_rate_rps,
                               states[aid].altitude_m - ENGINE_OUT_DESCENT_M)
            sent[aid] = cmd
            a.aircraft.set_commands(cmd)
        # 5. flight
        n = self.steps_per_tick
        for a in alive:
            a.aircraft.step(n)
        # 6. metrics (snapshot at the tick's start, matching the commands just computed)
        min_sep_m = self.metrics.update(t, true_pos, main_pts, active, ref.position_ned_m)
        # 7. logging
        if self.log is not None and k % self.log_div == 0:
            slot = k * self._scene_hz // self._outer_hz
            scene = slot > self._scene_slot
            if scene:
                self._scene_slot = slot
                self._scene_time_s = t
            # The fleet's values at the scene rate: the log adds the omniscient observer's
            # discrete state (plotted; 10 Hz resolves every change the 1 s Dec-POMDP decision
            # period can make), from who hears whom and what it logs anyway.
            fleet = heard = None
            if scene:
                # with fewer than two aircraft there is no separation: NaN, a gap in a plot
                fleet = {"min_separation_m": min_sep_m if not math.isinf(min_sep_m) else math.nan,
                         "agents_alive": float(len(true_pos))}
                heard = self._heard(ref.time_s, true_pos)
            self.log.log_tick(t, states.keys(), states, estimates, sent, targets,
                              {aid: out.internals for aid, out in outputs.items()}, ref,
                              fleet, scene, heard)
        for obs in self.observers:
            obs.on_tick(TickSnapshot(t, k, states, estimates, outputs, ref, targets,
                                     self._stop_flag.is_set))
        # health after the flight phase
        lost = removed
        for a in alive:
            cause = a.aircraft.health()
            if cause is not None:
                self._lose(a, t + dt, cause, commanded=sent.get(a.agent_id))
                lost = True
        self.leader.advance(dt)
        if lost:
            survivors = len(self._alive)
            if not self.scenario.termination.continue_on_aircraft_loss or survivors < 2:
                return False
        return True

    # ------------------------------------------------------------------ helpers
    def _log_final_scene(self, t: float) -> None:
        """The scene at the end of a run that lost an aircraft after its last scene (the loss
        ended it, or came in its last scene period): the aircraft still flying where the last
        steps left them, the lost ones deleted (their trails end where they were last drawn).
        The leader and the aircraft are at ``t`` already: the last tick advanced them."""
        states = {a.agent_id: a.aircraft.state() for a in self._alive}
        ref = self.leader.state()
        main_pts, alt_pts, main_vel, alt_vel = self.geometry.resolve(ref)
        eps = self._eps
        targets = {aid: FormationTargets(main_pts[aid], alt_pts[aid], (), (), *eps,
                                         main_vel[aid], alt_vel[aid]) for aid in states}
        # /fleet/state too, or its plot ends before the loss, agents_alive never dropping;
        # no global_state (NaN, a gap): the Dec-POMDP observer's state needs who heard whom
        closest, _, _ = closest_pair([s.position_ned_m for s in states.values()])
        self.log.log_global(t, {"min_separation_m": closest if closest < math.inf else math.nan,
                                "agents_alive": float(len(states))})
        self.log.log_scene(t, states, targets, ref, final=True)

    def _heard(self, t: float, alive_pos: dict) -> dict[int, bool]:
        """Whether each agent decoded any other agent still flying, recently enough to use."""
        stale_s = self._stale_after_s
        heard = {}
        for aid in alive_pos:
            heard[aid] = False
            for m in self.agents[aid].radio.neighbours(t, stale_s):
                if m.sender_id in alive_pos:
                    heard[aid] = True
                    break
        return heard

    def _lose(self, a: _Agent, t: float, cause: str, commanded: Commands | None = None) -> None:
        a.alive = False
        self._alive = [x for x in self._alive if x.alive]
        a.lost_cause = cause
        a.lost_time_s = t
        self.link.remove(a.agent_id)
        note = ""
        if a.user_controller and commanded is not None and not all(map(math.isfinite, (
                commanded.airspeed_mps, commanded.turn_rate_rps, commanded.altitude_m))):
            # A NaN command from a user controller (which the clip lets through) was "lost:
            # nan", read as the simulator's failure: the loss names the command that caused it.
            note = f" (its python controller commanded {commanded})"
        self._event(t, "error", "aircraft_lost", f"agent {a.agent_id} lost: {cause}{note}",
                    agent=a.agent_id)

    def _apply_faults(self, t: float) -> bool:
        """The fault events due by ``t``; True if one of them removed an aircraft."""
        removed = False
        for phase, index, f in self._faults.due(t):
            a = self.agents[f.agent]
            kind = f.type
            removed_now = False
            # overlapping windows: what is in force is what is open (see FaultSchedule)
            windows = self._faults.open_windows(f.agent, kind)
            if kind == "gps_degraded":
                # degraded: never better than the GPS the scenario gives, as radio_lossy
                # never makes a link better than radio.loss_probability
                a.sensor.sigma_m = max([a.base_sigma_m] + [w.sigma_m for w in windows])
            elif kind == "gps_dropout":
                a.sensor.set_dropout(max(w.dead_reckoning_error_mps for w in windows)
                                     if windows else None)
            elif kind == "engine_failure":
                a.aircraft.set_engine_running(False)
                a.engine_failed = True
            elif kind == "agent_removed":
                removed_now = a.alive
            else:
                self.link.apply_fault(f.agent, kind, windows)  # radio_silent, radio_lossy
            if a.alive:
                self._event(t, "warning", f"fault_{kind}_{phase}",
                            f"fault {index} ({kind}) {phase}s for agent {f.agent}",
                            agent=f.agent, fault=index)
            else:  # a fault on an aircraft already gone changes nothing: say so
                self._event(t, "info", f"fault_{kind}_{phase}",
                            f"fault {index} ({kind}) {phase}s for agent {f.agent}, "
                            f"already lost: no effect", agent=f.agent, fault=index)
            if removed_now:
                # after the fault's own event, so the log reads cause before consequence
                self._lose(a, t, REMOVED_CAUSE)
                removed = True  # a loss like any: the termination rules apply
        return removed

    def _event(self, t: float, level: str, name: str, message: str, *,
               agent: int | None = None, fault: int | None = None) -> None:
        event = RunEvent(t, level, name, message, agent, fault)
        self.events.append(event.as_dict())
        if self.log is not None:
            self.log.log_event(t, level, name, message)
        for obs in self.observers:
            obs.on_event(event)

    def _log_metadata(self) -> dict[str, str]:
        from formation.log import run_metadata

        sc = self.scenario
        return {**run_metadata(sc, list(self.agents), outer_loop_hz=sc.rates.outer_loop_hz),
                "integration_hz": str(sc.rates.integration_hz)}

    def _summary(self, status: RunStatus, sim_time_s: float, wall_s: float) -> dict:
        s = {"scenario": self.scenario.name, "seed": self.scenario.seed, "status": status.value,
             "sim_time_s": round(sim_time_s, 6), "wall_time_s": wall_s,
             "realtime_factor": sim_time_s / wall_s if wall_s > 0 else None}
        s.update(self.metrics.summary(lost={aid for aid, a in self.agents.items() if not a.alive}))
        for aid, a in self.agents.items():
            pa = s["per_agent"].setdefault(str(aid), {})
            pa["lost"] = None if a.alive else {"time_s": round(a.lost_time_s, 6),
                                               "cause": a.lost_cause}
            pa["radio_packets_received"] = a.radio.packets_received
        # With continue_on_aircraft_loss a crash left the status "completed" and the figures
        # over the survivors: a sweep's table showed nothing of it, and the set that crashed
        # looked the better. Aircraft the scenario removes are not counted.
        s["aircraft_lost"] = sum(1 for a in self.agents.values()
                                 if not a.alive and a.lost_cause != REMOVED_CAUSE)
        s["radio"] = {"sent": self.link.sent, "dropped": self.link.dropped}
        s["faults"] = fault_effects(self.metrics, list(self.scenario.faults))
        s["events"] = self.events
        return s


def controller_failure(summary: dict) -> tuple[str, str | None] | None:
    """A ``controller_failed`` run's one line and the user's traceback (None if it had none),
    from its summary's events; None for a run that did not end so."""
    events = {e["name"]: e["message"] for e in summary.get("events", ())}
    if "controller_failed" not in events:
        return None
    return events["controller_failed"], events.get("controller_traceback")


def controller_close_failures(summary: dict) -> list[str]:
    """The lines of a run's user controllers whose ``close()`` raised, from its summary's
    events."""
    return [e["message"] for e in summary.get("events", ())
            if e["name"] == "controller_close_failed"]


def build_agent_controller(loaded: LoadedScenario, index: int, *,
                           outer_dt_s: float | None = None,
                           airframes: dict[str, Any] | None = None):
    """Load agent ``index``'s airframe and build its controller; errors point into the file.

    ``outer_dt_s``: the step the controller will be stepped at, which a user controller's
    factory is told (default the scenario's outer loop; ``formation fly`` steps at its
    ``--rate``). ``airframes``: airframes already loaded, by name, added to here (a sweep
    checks every grid point's agents, and loading one, its gains.yaml parsed, was half of a
    point's check). A user controller comes wrapped in its
    :class:`~formation.control.plugin.UserController`."""
    from formation.airframe import load_airframe
    from formation.control.config import make_controller

    sc = loaded.scenario
    spec = sc.agents[index]
    airframe = airframes.get(spec.airframe) if airframes is not None else None
    if airframe is None:
        try:
            airframe = load_airframe(spec.airframe)
        except ConfigError as exc:
            if exc.source:
                raise
            raise loaded.doc.error(exc.message, ("agents", index, "airframe")) from None
        if airframes is not None:
            airframes[spec.airframe] = airframe
    gains = airframe.gains
    # A turn rate written in deg/s in the _rps field flew, the formation points whirling
    # round a reference no agent could follow
    low_rps, high_rps = profile_bounds(sc.reference.turn_rate_rps)
    fastest_rps = max(abs(low_rps), abs(high_rps))
    if fastest_rps > gains.limits.turn_rate_max_rps:
        hint = (f"; {fastest_rps:g} deg/s would be {math.radians(fastest_rps):.3g} rad/s"
                if math.radians(fastest_rps) <= gains.limits.turn_rate_max_rps else "")
        raise loaded.doc.error(
            f"the reference turns at up to {fastest_rps:g} rad/s, faster than agent "
            f"{spec.id}'s {spec.airframe} can ({gains.limits.turn_rate_max_rps:g} rad/s, its "
            f"limits.turn_rate_max_rps{hint})", ("reference", "turn_rate_rps"))
    # ... and a turn the autopilot cannot bank for: turn_rate_max_rps is the airframe's (bank
    # limit lifted), while the inner loop banks at most bank_max_rad, so a coordinated turn
    # holds at most g tan(bank_max) / V. A reference within the first but not the second at its
    # speed flew off its points with no word why.
    bank_max_rad = gains.inner_loop.get("bank_max_rad")
    need, fastest = _steepest_turn(sc, spec.id)
    if bank_max_rad is not None and 0.0 < bank_max_rad < math.pi / 2.0:
        if need is not None and need[0] > math.tan(bank_max_rad):
            _, t_s, v_mps, w_rps = need
            raise loaded.doc.error(
                f"the reference turns at {abs(w_rps):.3g} rad/s at t = {t_s:g} s with agent "
                f"{spec.id}'s point at {v_mps:.3g} m/s, which needs "
                f"{math.degrees(math.atan(need[0])):.3g} deg of bank; its {spec.airframe} "
                f"banks at most {math.degrees(bank_max_rad):.3g} deg (inner_loop.bank_max_rad "
                f"{bank_max_rad:g}): at most "
                f"{G_MPS2 * math.tan(bank_max_rad) / v_mps:.3g} rad/s at that speed",
                ("reference", "turn_rate_rps"))
    # ... and a speed in km/h: faster over the ground than the airframe flies, with the wind
    _, top_mps = profile_bounds(sc.reference.speed_mps)
    wind_mps = math.hypot(*sc.environment.wind_ned_mps)
    if top_mps > gains.limits.airspeed_max_mps + wind_mps:
        hint = (f"; {top_mps:g} km/h would be {top_mps / 3.6:.3g} m/s"
                if top_mps / 3.6 <= gains.limits.airspeed_max_mps + wind_mps else "")
        raise loaded.doc.error(
            f"the reference flies at up to {top_mps:g} m/s, faster than agent {spec.id}'s "
            f"{spec.airframe} can ({gains.limits.airspeed_max_mps:g} m/s, its "
            f"limits.airspeed_max_mps, + {wind_mps:g} m/s of wind{hint})",
            ("reference", "speed_mps"))
    # ... and a point on the outer side of a turn, which flies faster than the reference: 21
    # m/s turning at 0.2 rad/s puts a point 15 m aside at 24 m/s, past a 22 m/s airframe, and
    # only the reference's own speed was checked
    if fastest is not None and fastest[0] > gains.limits.airspeed_max_mps + wind_mps:
        v_mps, t_s, w_rps = fastest
        raise loaded.doc.error(
            f"the reference turns at {abs(w_rps):.3g} rad/s at t = {t_s:g} s, which moves agent "
            f"{spec.id}'s point at {v_mps:.3g} m/s, faster than its {spec.airframe} can "
            f"({gains.limits.airspeed_max_mps:g} m/s, its limits.airspeed_max_mps, + "
            f"{wind_mps:g} m/s of wind)", ("reference", "turn_rate_rps"))
    # ... and below the airframe's floor: every controller clips its altitude command up to
    # limits.altitude_min_m, so a reference under it flew at the floor, not at the height
    # written, without a word. A start below the floor is left alone: it is flown as written
    # (nothing clips a state), the aircraft climbing to its point as from any start off it.
    floor_m = gains.limits.altitude_min_m
    low_alt_m, _ = profile_bounds(sc.reference.altitude_m)
    if low_alt_m < floor_m:
        raise loaded.doc.error(
            f"the reference altitude goes down to {low_alt_m:g} m, below agent {spec.id}'s "
            f"{spec.airframe} floor ({floor_m:g} m, its limits.altitude_min_m), which its "
            f"controller would hold instead", ("reference", "altitude_m"))
    # ... and a formation point offset downwards below it: the reference above the floor, the
    # point the agent is told to fly under it, held at the floor just the same
    # (a decpomdp agent flies the reference's altitude whatever its offset says)
    lowest = None if spec.controller.type == "decpomdp" else _lowest_point(sc, spec.id)
    if lowest is not None and lowest[0] < floor_m:
        point_m, t_s, down_m, path = lowest
        raise loaded.doc.error(
            f"agent {spec.id}'s formation point, {down_m:g} m below the reference, goes down "
            f"to {point_m:.4g} m at t = {t_s:g} s, below its {spec.airframe} floor "
            f"({floor_m:g} m, its limits.altitude_min_m), which its controller would hold "
            f"instead", path)
    try:
        controller = make_controller(
            spec.controller, agent_id=spec.id, agent_ids=[a.id for a in sc.agents],
            gains_speed=gains.speed, gains_turn=gains.turn, limits=gains.limits,
            base_dir=loaded.base_dir, seed=sc.seed,
            outer_dt_s=outer_dt_s or 1.0 / sc.rates.outer_loop_hz)
    except ConfigError as exc:
        path = ("agents", index, "controller") + tuple(
            p for p in (exc.field or "").split(".") if p)
        where = f" ({exc.source})" if exc.source else ""
        raise loaded.doc.error(exc.message + where, path) from None
    if spec.controller.type == "python":
        from formation.control.plugin import UserController

        at = loaded.doc.error("", ("agents", index, "controller", "factory"))
        controller = UserController(controller, spec.id, gains.limits,
                                    (at.source, at.line, at.field))
    return airframe, controller


def slow_flight_warnings(loaded: LoadedScenario, airframes: dict[str, Any] | None = None,
                         tried: dict | None = None) -> list[str]:
    """One warning per airframe of the scenario that cannot fly level at its own
    ``limits.airspeed_min_mps`` at the highest altitude the reference or a start asks of it.
    Every controller clips its speed command down to that floor, so an airframe made heavier
    than the one its gains.yaml was copied from was told to fly below its stall speed: it
    sank 60 m and the run still said ``completed``. A trim there, on an instance of its own
    (the agents' are not disturbed), says whether it can; the answers are kept in ``tried``
    (a sweep's points share them). ``airframes``: loaded airframes by name, as for
    :func:`build_agent_controller`."""
    from formation.airframe import load_airframe
    from formation.fdm import Aircraft

    sc = loaded.scenario
    o = sc.origin
    origin = GeodeticOrigin(o.latitude_deg, o.longitude_deg, o.altitude_msl_m)
    _, reference_top_m = profile_bounds(sc.reference.altitude_m)
    tried = {} if tried is None else tried
    lines = []
    for name in dict.fromkeys(spec.airframe for spec in sc.agents):
        index = next(i for i, spec in enumerate(sc.agents) if spec.airframe == name)
        airframe = (airframes or {}).get(name) or load_airframe(name)
        slowest_mps = airframe.gains.limits.airspeed_min_mps
        altitude_m = max([reference_top_m + _highest_offset_up_m(sc, spec.id)
                          for spec in sc.agents if spec.airframe == name]
                         + [spec.initial.altitude_m for spec in sc.agents
                            if spec.airframe == name])
        key = (airframe.model_file, slowest_mps, altitude_m, origin, sc.rates.integration_hz)
        if key not in tried:
            aircraft = Aircraft(airframe, agent_id=sc.agents[index].id, origin=origin,
                                integration_rate_hz=sc.rates.integration_hz, seed=1)
            try:
                aircraft.initialise(InitialState(0.0, 0.0, altitude_m, 0.0, slowest_mps))
                tried[key] = None
            except TrimError as exc:
                why = re.search(r"MSL\): (.*?) \(after", str(exc))
                tried[key] = why.group(1) if why else str(exc)
        if tried[key] is not None:
            gains_file = airframe.directory / "gains.yaml"
            lines.append(str(loaded.doc.error(
                f"warning: {name} cannot fly level at its limits.airspeed_min_mps, "
                f"{slowest_mps:g} m/s ({gains_file}), {altitude_m:g} m above the origin "
                f"({tried[key]}): its controllers may command a speed at which it sinks; "
                f"`formation envelope {name}` gives its stall speed",
                ("agents", index, "airframe"))))
    return lines


def _highest_offset_up_m(sc: Scenario, agent_id: int) -> float:
    """How far above the reference agent ``agent_id``'s main or alternative point goes, over
    its offsets and timed changes (0 if never above): the third component is down in either
    formation frame."""
    offsets = [o for o in sc.formation.offsets if o.agent == agent_id]
    offsets += [c for c in sc.formation.changes if c.agent == agent_id]
    return max([0.0] + [-v[2] for o in offsets for v in (o.main_m, o.alt_m) if v is not None])


def _steepest_turn(sc: Scenario, agent_id: int
                   ) -> tuple[tuple[float, float, float, float] | None,
                              tuple[float, float, float] | None]:
    """The largest tan(bank) = V omega / g a coordinated turn of agent ``agent_id``'s point
    needs over the run, with its time (s), the point's speed (m/s) and the turn rate (rad/s);
    and the point's largest speed in a turn (m/s), with its time and turn rate; (None, None)
    if the reference never turns. An offset (forward f, right s) turning with the
    reference at omega moves at (v - omega s, omega f): its speed is taken with s on the outer
    side of the turn, whichever way it turns, and the largest over the agent's offsets (a
    ned-frame offset does not turn with it). Still air: a wind moves the bank needed up or
    down around the circle. Sampled at the outer-loop rate (at most 20,000 samples), so a
    sine's peak may fall between samples by a hair."""
    from formation.reference import make_profile

    speed, turn = make_profile(sc.reference.speed_mps), make_profile(sc.reference.turn_rate_rps)
    offsets_m = [(0.0, 0.0)]  # (forward, |right|)
    if sc.formation.frame == "reference":
        points = [p for o in sc.formation.offsets if o.agent == agent_id
                  for p in (o.main_m, o.alt_m) if p is not None]
        points += [p for c in sc.formation.changes if c.agent == agent_id
                   for p in (c.main_m, c.alt_m) if p is not None]
        # a forward offset's own speed across the track (omega f) was left out: 15 m ahead at
        # 0.3 rad/s is 4.5 m/s more than the check counted
        offsets_m = [(p[0], abs(p[1])) for p in points] or offsets_m
    n = max(1, min(20000, int(sc.duration_s * sc.rates.outer_loop_hz)))
    worst = fastest = None
    for k in range(n + 1):
        t = sc.duration_s * k / n
        w = turn(t)
        if w == 0.0:
            continue
        v_ref = speed(t)
        v = max(math.hypot(v_ref + abs(w) * side, w * fwd) for fwd, side in offsets_m)
        need = v * abs(w) / G_MPS2
        if worst is None or need > worst[0]:
            worst = (need, t, v, w)
        if fastest is None or v > fastest[0]:
            fastest = (v, t, w)
    return worst, fastest


def _lowest_point(sc: Scenario, agent_id: int) -> tuple[float, float, float, tuple] | None:
    """The lowest altitude (m) agent ``agent_id``'s main formation point takes over the run,
    with its time (s), how far below the reference it is (m) and the field path of the offset
    that puts it there; None if the agent has no point. The down component of an offset is
    down in both formation frames (the reference frame turns with the heading only). The
    alternative point is left out: the tracking controllers command the main point's altitude
    and only observe the alternative (a point no controller flies to is held at no floor).

    Taken at the ticks the run flies, as FormationGeometry applies the changes: each at the
    first tick at or after its time (1e-9 s early counts), all of a tick's at once, none after
    the last tick. Sampled at the times a change at 2.004 s and another at 2.006 s were, the
    first's point was refused though no tick ever flew it, and a change after the last tick
    (which the run warns never happens) was refused too. Every tick up to 20,000, else every
    few plus the ticks about each change and each breakpoint of the altitude profile, where a
    piecewise-linear or steps profile takes its lowest value over a span."""
    import bisect

    from formation.reference import make_profile
    from formation.scenario import (PiecewiseLinearProfile, SineProfile, StepsProfile,
                                    first_tick)

    hz = sc.rates.outer_loop_hz
    dt_s = 1.0 / hz  # the orchestrator's and the leader's clock: tick k is at k * dt_s
    n_ticks = int(round(sc.duration_s * hz))

    # (from tick, main down m, its path), in time order
    spans: list[tuple[int, float, tuple]] = [
        (0, off.main_m[2], ("formation", "offsets", i, "main_m"))
        for i, off in enumerate(sc.formation.offsets) if off.agent == agent_id]
    if not spans:
        return None
    # in FormationGeometry's order: by time, then as the file lists them (a stable sort)
    changes = sorted((c.at_s, j) for j, c in enumerate(sc.formation.changes)
                     if c.agent == agent_id)
    for at_s, j in changes:
        k = first_tick(at_s, hz)
        if k >= n_ticks:
            break  # never applied
        spans.append((k, sc.formation.changes[j].main_m[2],
                      ("formation", "changes", j, "main_m")))
    starts = [s[0] for s in spans]
    spec = sc.reference.altitude_m
    ticks = set(range(0, n_ticks, max(1, -(-n_ticks // 20000)))) | {n_ticks - 1}
    breaks = ([t for t, _ in spec.points] if isinstance(spec, PiecewiseLinearProfile) else
              [t for t, _ in spec.steps] if isinstance(spec, StepsProfile) else
              [spec.start_s] if isinstance(spec, SineProfile) else [])
    for k in starts + [first_tick(t, hz) for t in breaks]:
        ticks.update((k - 1, k, k + 1))
    altitude = make_profile(spec)
    lowest = None
    for k in sorted(t for t in ticks if 0 <= t < n_ticks):
        _, down, path = spans[bisect.bisect_right(starts, k) - 1]
        t = k * dt_s
        point = altitude(t) - down
        if lowest is None or point < lowest[0]:
            lowest = (point, t, down, path)
    return lowest


def aircraft_seed(seed: int, agent_id: int) -> int:
    # One per (seed, aircraft), so no two aircraft of any two runs feel the same gusts: 1009
    # and 7919 are coprime and ids differ by less than 1009 (MAX_AGENT_ID), so no two pairs
    # meet. Not reduced mod 2^31 - 1 for JSBSim's int seed (Aircraft does that for JSBSim):
    # the gusts' seeds then met, seeds 0 and 2^31 - 1 alike, agent 1 at seed s + 1168452458
    # as agent 2 at seed s.
    return seed * 1009 + agent_id * 7919


def _deterministic_part(summary: dict) -> dict:
    """The summary minus wall-clock figures, so the same seed gives the same log bytes."""
    return {k: v for k, v in summary.items() if k not in ("wall_time_s", "realtime_factor")}
