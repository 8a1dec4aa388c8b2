"""MCAP flight log: every channel Foxglove needs to replay a formation flight, nothing else.

Encoding (chosen by measurement, see ``benchmarks/bench_log.py`` and ``docs/foxglove.md``):
protobuf throughout, written by ``foxglove-sdk``'s Rust MCAP writer. Foxglove's own types
(FrameTransform, LocationFix, SceneUpdate) are packed by ``formation.foxglove_pb`` against the
SDK's official ``foxglove.*`` schemas (the SDK's message classes cost more in Python object
construction than all the rest); the rare foxglove.Log events use the SDK classes. Numeric
state channels are flat messages of ``double`` fields with a schema generated here. JSON was
3-5x slower per message (float ``repr`` dominates) and would not fit the budget at 50 Hz.

Frames: the simulation is NED/FRD; Foxglove assumes ENU world and FLU body, so every pose
is converted here (``formation.frames``) and nowhere else. The world frame is ``world``
(ENU about the scenario's origin), each aircraft is ``uav{id}``, the virtual leader is
``reference``.

Time: log time = publish time = header timestamp = ``start_time_ns + round(time_s * 1e9)``.
No wall-clock time and no random id enters the file, so the same inputs and the same flush
schedule give a byte-identical file. Wall time is used for one thing only: deciding when to
end a chunk so that a killed run loses at most ``flush_interval_s`` of data.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from formation import foxglove_pb as pb
from formation.control.observer import global_state
from formation.errors import ConfigError, LogWriterError
from formation.foxglove_pb import DoubleRecord, field_name
from formation.foxglove_pb import double_message_descriptor  # noqa: F401  (re-exported)
from formation.frames import euler_ned_frd_to_quat_enu_flu, wrap_2pi
from formation.interfaces import (
    AgentState,
    Commands,
    Estimate,
    FormationTargets,
    GeodeticOrigin,
    ReferenceState,
)
from formation.palette import agent_rgba

WORLD_FRAME = "world"
# /trails keeps this many points an aircraft (one a trail segment: the last ~5 min at 1 s),
# so a long flight's trail message stays a few kB
TRAIL_HISTORY_POINTS = 300
REFERENCE_FRAME = "reference"
STATE_PACKAGE = "formation"
# /scene and /uavN/fix at most this often: a 3D view, a map and a GPS receiver's fixes need no
# more (scenario.rate_warnings says when log ticks space them unevenly)
SCENE_PERIOD_S = 0.1
FIX_PERIOD_S = 0.1

# foxglove.Log levels by name (LogLevel members are looked up lazily: the SDK is imported late).
_LEVELS = {"debug": "Debug", "info": "Info", "warning": "Warning", "warn": "Warning",
           "error": "Error", "fatal": "Fatal"}


def frame_id(agent_id: int) -> str:
    return f"uav{agent_id}"


# --------------------------------------------------------------------------------------
# The log
# --------------------------------------------------------------------------------------

_AGENT_FIELDS: tuple[str, ...] = (
    "time_s",
    "true_north_m", "true_east_m", "true_down_m", "true_altitude_m",
    "est_north_m", "est_east_m", "est_down_m", "est_altitude_m",
    "velocity_north_mps", "velocity_east_mps", "velocity_down_mps", "ground_speed_mps",
    "airspeed_mps", "est_airspeed_mps",
    "heading_rad", "heading_deg", "est_heading_rad", "roll_rad", "pitch_rad", "sideslip_rad",
    "turn_rate_rps", "throttle",
    "cmd_airspeed_mps", "cmd_turn_rate_rps", "cmd_altitude_m",
    "target_north_m", "target_east_m", "target_down_m",
    # From the TRUE position (a controller's own error, from its estimate, comes in `values`).
    "true_formation_error_m", "true_formation_error_horizontal_m", "true_alt_target_distance_m",
    "gps_error_m",
)


def run_metadata(scenario, agent_ids: Sequence[int], *, outer_loop_hz: float) -> dict[str, str]:
    """The ``run`` metadata a simulated run's log and a flight's (``formation fly --log``)
    share: what was flown and by which aircraft, ``agent_ids`` (a subset of ``scenario``'s,
    in the log's order) with each one's airframe and controller type at the same position;
    ``outer_loop_hz`` is the rate the controllers were stepped at. Each caller adds only what
    is its own (a run its integration rate; a flight its mode, state source and clock), then
    the provenance (:func:`formation.provenance.run_provenance`); :class:`FlightLog` adds the
    time base, origin and frames."""
    m = scenario.formation.margins
    spec = {a.id: a for a in scenario.agents}
    flown = [spec[int(a)] for a in agent_ids]
    hz = float(outer_loop_hz)
    return {"scenario": scenario.name, "seed": str(scenario.seed),
            "duration_s": repr(scenario.duration_s),
            "eps_d_m": repr(m.eps_d_m), "eps_p_m": repr(m.eps_p_m),
            "eps_r_m": repr(m.eps_r_m), "eps_c_m": repr(m.eps_c_m),
            "agents": ",".join(str(a.id) for a in flown),
            "airframes": ",".join(a.airframe for a in flown),
            "controllers": ",".join(a.controller.type for a in flown),
            # an integer rate as the scenario spells it (100), so a run's bytes stay as they were
            "outer_loop_hz": str(int(hz)) if hz.is_integer() else repr(hz)}


def agent_values_limit() -> int:
    """How many values (a controller's internals) a ``/uavN/state`` message holds beside its
    own fields."""
    return pb.MAX_DOUBLE_FIELDS - len(_AGENT_FIELDS)


_REFERENCE_FIELDS: tuple[str, ...] = (
    "time_s", "north_m", "east_m", "down_m", "altitude_m",
    "heading_rad", "heading_deg", "speed_mps", "turn_rate_rps",
)


@dataclass
class _ValueChannel:
    """A numeric channel whose trailing fields come from a caller's ``values`` mapping."""

    channel: Any
    record: DoubleRecord
    fixed_count: int
    value_keys: tuple[str, ...]  # caller's keys, in field order after the fixed fields
    nan_tail: list[float]



def _fleet_state(agent_ids: Sequence[int], states: Mapping[int, AgentState],
                 targets: Mapping[int, FormationTargets], reference: ReferenceState,
                 heard: Mapping[int, bool]) -> int:
    ids = list(agent_ids)
    return global_state(
        true_positions={a: states[a].position_ned_m for a in ids},
        main_points={a: targets[a].main_ned_m for a in ids},
        alt_points={a: targets[a].alt_ned_m for a in ids},
        # every agent's targets carry the fleet's margins (eps_d, eps_p, eps_r, eps_c)
        reference_ned_m=reference.position_ned_m, margins=targets[ids[0]],
        heard={a: heard[a] for a in ids})


class FlightLog:
    """Writer of one flight's MCAP file. Not thread-safe; one instance per file.

    ``flush_interval_s`` (wall time) bounds what a killed run loses: after that long, the
    current chunk is ended and handed to the OS. ``None`` ends chunks by size only
    (``chunk_size_bytes``), which makes the file's bytes a function of the inputs alone.
    ``flush_interval_sim_s`` ends a chunk at every multiple of that much SIMULATED time
    instead (or as well): deterministic, and crash-safe in proportion to the real-time factor
    (at 20x real time, 20 simulated seconds is one wall second).
    ``scene_period_s`` decimates ``log_scene`` and ``fix_period_s`` the ``/uavN/fix``
    messages (a 3D view or a map needs no more than ~10 Hz; 0 logs every call);
    ``trail_segment_s`` is how often each aircraft's trail history (``/trails``, one line
    strip per aircraft through a point every segment, the last ``TRAIL_HISTORY_POINTS``) is
    published, the stretch since then being drawn in every ``/scene`` update. Every message
    is whole, so after a seek, when Foxglove's 3D panel keeps only the latest message of each
    topic, the latest of both still draw the whole trail; ``model_scale``
    enlarges the aircraft models so a 2 m airframe stays visible at formation scale.
    ``wall_clock`` exists so tests can drive the flush schedule.
    """

    def __init__(self, path: Path, *, start_time_ns: int, agent_ids: Sequence[int],
                 origin: GeodeticOrigin, metadata: Mapping[str, str],
                 flush_interval_s: float | None = 1.0,
                 flush_interval_sim_s: float | None = None,
                 overwrite: bool = False,
                 scene_period_s: float = SCENE_PERIOD_S,
                 fix_period_s: float = FIX_PERIOD_S,
                 trail_segment_s: float | None = 1.0,
                 model_scale: float = 4.0,
                 chunk_size_bytes: int = 1024 * 1024,
                 attachments: Sequence[tuple[str, str, bytes]] = (),
                 wall_clock: Callable[[], float] = time.monotonic,
                 live: tuple[str, int] | None = None) -> None:
        import foxglove  # heavy native module; imported here so `formation --help` stays fast
        from foxglove import messages
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._fg = foxglove
        self._msgs = messages
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise ConfigError("log file exists (pass overwrite to replace it)",
                              source=str(self.path))
        if flush_interval_s is not None and flush_interval_s <= 0:
            raise ValueError("flush_interval_s must be > 0 or None")
        if flush_interval_sim_s is not None and flush_interval_sim_s <= 0:
            raise ValueError("flush_interval_sim_s must be > 0 or None")
        self._flush_interval_sim_s = flush_interval_sim_s
        self._next_sim_flush_s = flush_interval_sim_s if flush_interval_sim_s else math.inf
        self.start_time_ns = int(start_time_ns)
        self.agent_ids = tuple(int(a) for a in agent_ids)
        self.origin = origin
        self._flush_interval_s = flush_interval_s
        self._clock = wall_clock
        self._last_flush_wall_s = wall_clock()
        self._scene_period_s = scene_period_s
        self._fix_period_s = fix_period_s
        self._next_fix_time_s = {a: -math.inf for a in self.agent_ids}
        self._next_scene_time_s = -math.inf
        self._trail_segment_s = trail_segment_s
        self._closed = False
        self.failure: str | None = None   # why the file stopped taking chunks (a full disk)
        self._failure_told = False
        self._last_time_s = 0.0
        self.flush_count = 0
        self.message_count = 0
        # Timestamp fields of the current tick, shared by every message logged at that time.
        self._ts_ns = -1
        self._ts1 = self._ts6 = b""
        self._ts_fields = pb.TimestampFields()

        # Own context per file: channels of two open logs never mix (and no global state).
        self._ctx = foxglove.Context()
        self._server = None
        if live is not None:
            # A Foxglove WebSocket server on the log's own context: every message written to
            # the file goes to the connected Foxglove apps as well, the same bytes on the same
            # topics, so the shipped layout shows the flight as it flies. Started before the
            # file is made, so a port that cannot be had leaves nothing written.
            host, port = live
            try:
                self._server = foxglove.start_server(name="formation", host=host, port=port,
                                                     context=self._ctx)
            except Exception as exc:  # the SDK raises RuntimeError for a taken port
                raise ConfigError(f"cannot serve Foxglove on {host}:{port}: {exc}",
                                  field="--live") from None
        options = MCAPWriteOptions(
            compression=MCAPCompression.Zstd,
            chunk_size=chunk_size_bytes,
            # Compress in the calling thread: the machine is shared, and a worker thread would
            # only move the cost, not remove it.
            compression_threads=0,
        )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._writer = foxglove.open_mcap(str(self.path), allow_overwrite=overwrite,
                                              context=self._ctx, writer_options=options)
        except Exception as exc:  # the SDK raises plain RuntimeError/OSError variants
            if self._server is not None:
                self._server.stop()
            raise ConfigError(f"cannot open log for writing: {exc}",
                              source=str(self.path)) from exc

        m = messages
        self._colour = {a: agent_rgba(i) for i, a in enumerate(self.agent_ids)}
        self._tf = {a: self._channel(f"/{frame_id(a)}/tf", m.FrameTransform.get_schema())
                    for a in self.agent_ids}
        self._tf_enc = {a: pb.FrameTransformEncoder(WORLD_FRAME, frame_id(a))
                        for a in self.agent_ids}
        self._fix = {a: self._channel(f"/{frame_id(a)}/fix", m.LocationFix.get_schema())
                     for a in self.agent_ids}
        self._fix_enc = {a: pb.LocationFixEncoder(frame_id(a), self._colour[a])
                         for a in self.agent_ids}
        self._agent_state: dict[int, _ValueChannel] = {}
        # schema name -> its fields: one name, one definition in a file
        self._schema_fields: dict[str, tuple[str, ...]] = {}
        self._ref_tf = self._channel("/reference/tf", m.FrameTransform.get_schema())
        self._ref_tf_enc = pb.FrameTransformEncoder(WORLD_FRAME, REFERENCE_FRAME)
        self._ref_record = DoubleRecord(f"{STATE_PACKAGE}.ReferenceState", _REFERENCE_FIELDS)
        self._ref_state = self._record_channel("/reference/state", self._ref_record)
        self._fleet: _ValueChannel | None = None
        self._scene = self._channel("/scene", m.SceneUpdate.get_schema())
        self._events = foxglove.channels.LogChannel("/events", context=self._ctx)
        self._warned_keys: set[tuple[str, str]] = set()
        self._eps_written = False
        self._aircraft_body = {a: _aircraft_body(frame_id(a), self._colour[a], model_scale)
                               for a in self.agent_ids}
        self._reference_body = (pb.entity_head(REFERENCE_FRAME, "reference", True)
                                + pb.arrow((0.0, 0.0, 0.0), 6.0, 0.6, 2.0, 1.5,
                                           (0.2, 0.2, 0.2, 1.0)))
        self._target_head = {a: pb.entity_head(WORLD_FRAME, f"target/{frame_id(a)}", False)
                             for a in self.agent_ids}
        self._target_spheres: dict[tuple[int, float], pb.SphereEncoder] = {}
        self._alt_spheres = {a: pb.SphereEncoder(2.0, self._colour[a][:3] + (0.8,))
                             for a in self.agent_ids}
        self._trail_enc = {a: pb.LineStripEncoder(2.0, self._colour[a]) for a in self.agent_ids}
        self._trails = self._channel("/trails", m.SceneUpdate.get_schema())
        self._trail_entity = {a: pb.entity_head(WORLD_FRAME, f"trail/{frame_id(a)}", False)
                              for a in self.agent_ids}
        self._recent_entity = {a: pb.entity_head(WORLD_FRAME, f"trail/{frame_id(a)}/recent",
                                                 False) for a in self.agent_ids}
        self._in_scene: set[int] = set()
        # per aircraft: the history's points (one a segment) and the stretch drawn since
        self._trail_history: dict[int, list[bytes]] = {a: [] for a in self.agent_ids}
        self._trail_recent: dict[int, list[bytes]] = {a: [] for a in self.agent_ids}
        self._next_trail_s = -math.inf

        run_meta = {str(k): str(v) for k, v in metadata.items()}
        run_meta.update({
            "start_time_ns": str(self.start_time_ns),
            "agent_ids": ",".join(str(a) for a in self.agent_ids),
            "origin_latitude_deg": repr(origin.latitude_deg),
            "origin_longitude_deg": repr(origin.longitude_deg),
            "origin_altitude_msl_m": repr(origin.altitude_msl_m),
            "world_frame": f"{WORLD_FRAME} (ENU about the origin, metres)",
            "body_frame": "uav{id} (FLU)",
        })
        self._writer.write_metadata("run", run_meta)
        for name, media_type, data in attachments:
            # stamped with the log's start, not the wall clock: same inputs, same bytes
            self._writer.attach(log_time=self.start_time_ns, create_time=self.start_time_ns,
                                name=name, media_type=media_type, data=bytes(data))

    # ---------------------------------------------------------------- internals

    def _channel(self, topic: str, schema: Any) -> Any:
        # Context._create_channel instead of foxglove.Channel: the latter also registers the
        # channel in a module-level dict that would keep every closed log alive.
        return self._ctx._create_channel(topic, message_encoding="protobuf", schema=schema)

    def _record_channel(self, topic: str, record: DoubleRecord) -> Any:
        return self._channel(topic, self._fg.Schema(name=record.name, encoding="protobuf",
                                                    data=record.schema_data))

    def _value_channel(self, topic: str, schema_name: str, fixed: Sequence[str],
                       values: Mapping[str, float]) -> _ValueChannel:
        keys = tuple(values)
        names: list[str] = []
        taken = set(fixed)
        for k in keys:
            name = field_name(k)
            # A value named like a built-in field (or two keys that sanitize alike) is kept
            # under a prefixed name rather than refused: a log must never stop a flight.
            while name in taken:
                name = "value_" + name
            taken.add(name)
            names.append(name)
        fields = tuple(fixed) + tuple(names)
        # Aircraft flying different controllers log different internals: Foxglove keys the
        # message definitions it offers in Plot paths by schema name, so two definitions under
        # one name hid one channel's fields there. The second gets a name of its own.
        base, n = schema_name, 1
        while self._schema_fields.setdefault(schema_name, fields) != fields:
            n += 1
            schema_name = f"{base}{n}"
        record = DoubleRecord(schema_name, fields)
        return _ValueChannel(self._record_channel(topic, record), record, len(fixed), keys,
                             [math.nan] * len(keys))

    def _tail(self, vc: _ValueChannel, topic: str, time_s: float,
              values: Mapping[str, float]) -> list[float]:
        keys = vc.value_keys
        if len(values) == len(keys):
            try:  # fast path: same keys as the first call (dict order may differ)
                return [values[k] for k in keys]
            except KeyError:
                pass
        tail = list(vc.nan_tail)  # a key missing from this call is logged as NaN
        for i, k in enumerate(keys):
            if k in values:
                tail[i] = values[k]
        for k in values:
            if k not in keys and (topic, k) not in self._warned_keys:
                # The channel's schema was fixed by its first message; say so once, in the log.
                self._warned_keys.add((topic, k))
                self.log_event(time_s, "warning", "log.unknown_value",
                               f"{topic}: value '{k}' not in the first message; not logged")
        return tail

    def _time(self, time_s: float) -> int:
        """Log time of ``time_s``; refreshes the tick's cached timestamp fields."""
        ns = self.start_time_ns + round(time_s * 1e9)
        if time_s >= self._next_sim_flush_s:
            # Before the first message at or after the mark: a boundary fixed by sim time.
            self.flush()
            step = self._flush_interval_sim_s
            self._next_sim_flush_s = (math.floor(time_s / step + 1e-9) + 1) * step - 1e-9
        if ns != self._ts_ns:
            self._ts_ns = ns
            self._ts1, self._ts6 = self._ts_fields.fields(ns)
            if time_s > self._last_time_s:
                self._last_time_s = time_s
        return ns

    def _maybe_flush(self) -> None:
        if self._flush_interval_s is None:
            return
        now = self._clock()
        if now - self._last_flush_wall_s >= self._flush_interval_s:
            self.flush()
            self._last_flush_wall_s = now

    def flush(self) -> None:
        """End the current chunk and hand it to the OS (survives SIGKILL, not power loss)."""
        if not self._closed:
            try:
                self._writer.flush()
            except RuntimeError as exc:  # the SDK's error for a write the file system refused
                self._fail(exc)
                return
            self.flush_count += 1

    def _failure_error(self) -> LogWriterError:
        self._failure_told = True   # raised by one close(); a later one does nothing
        return LogWriterError(f"{self.path}: log writer failed: {self.failure}")

    def _fail(self, exc: BaseException) -> None:
        """The file took no more: stop logging (every later call a no-op, as after close)
        and keep why; close() raises it. The chunks written so far are on disk."""
        self.failure = write_failure(exc, self.path)
        self._closed = True
        try:
            self._writer.close()   # releases the file; the SDK refuses the rest anyway
        except RuntimeError:
            pass
        if self._server is not None:
            self._server.stop()
            self._server = None

    # ---------------------------------------------------------------- public API

    def log_agent(self, time_s: float, agent_id: int, state: AgentState, estimate: Estimate,
                  commands: Commands, targets: FormationTargets,
                  values: Mapping[str, float]) -> None:
        """/uav{id}/tf, /uav{id}/fix and /uav{id}/state at ``time_s``."""
        if self._closed:
            return
        tf_channel = self._tf.get(agent_id)
        if tf_channel is None:
            raise ValueError(f"agent {agent_id} is not one of this log's agents {self.agent_ids}")
        ns = self._time(time_s)
        pos = state.position_ned_m
        heading = state.heading_rad
        qx, qy, qz, qw = euler_ned_frd_to_quat_enu_flu(state.roll_rad, state.pitch_rad, heading)
        # ENU translation = (east, north, up)
        tf_channel.log(self._tf_enc[agent_id].encode(
            self._ts1, pos[1], pos[0], -pos[2], qx, qy, qz, qw), ns)
        heading_deg = math.degrees(heading)
        if time_s >= self._next_fix_time_s[agent_id]:
            if self._fix_period_s > 0:  # next slot on a fixed grid, as for the scene
                self._next_fix_time_s[agent_id] = (
                    math.floor(time_s / self._fix_period_s + 1e-9) + 1) * self._fix_period_s - 1e-9
            self._fix[agent_id].log(self._fix_enc[agent_id].encode(
                self._ts6, state.latitude_deg, state.longitude_deg,
                self.origin.altitude_msl_m + state.altitude_m,
                wrap_2pi(heading)), ns)  # LocationFix.heading: radians clockwise from north
            self.message_count += 1

        if not self._eps_written:
            # The formation's margins, for plots (eps_p line) and readers of the file alone.
            self._eps_written = True
            self._writer.write_metadata("formation", {
                "eps_d_m": repr(float(targets.eps_d_m)), "eps_p_m": repr(float(targets.eps_p_m)),
                "eps_r_m": repr(float(targets.eps_r_m)), "eps_c_m": repr(float(targets.eps_c_m))})

        vc = self._agent_state.get(agent_id)
        if vc is None:
            vc = self._value_channel(f"/{frame_id(agent_id)}/state",
                                     f"{STATE_PACKAGE}.AgentState", _AGENT_FIELDS, values)
            self._agent_state[agent_id] = vc
        v = state.velocity_ned_mps
        est = estimate.position_ned_m
        tgt = targets.main_ned_m
        dn, de, dd = pos[0] - tgt[0], pos[1] - tgt[1], pos[2] - tgt[2]
        err_h = math.hypot(dn, de)
        row = [
            time_s,
            pos[0], pos[1], pos[2], state.altitude_m,
            est[0], est[1], est[2], estimate.altitude_m,
            v[0], v[1], v[2], math.hypot(v[0], v[1]),
            state.airspeed_mps, estimate.airspeed_mps,
            heading, heading_deg, estimate.heading_rad,
            state.roll_rad, state.pitch_rad, state.sideslip_rad,
            state.turn_rate_rps, state.throttle,
            commands.airspeed_mps, commands.turn_rate_rps, commands.altitude_m,
            tgt[0], tgt[1], tgt[2],
            math.sqrt(err_h * err_h + dd * dd), err_h,
            math.dist(pos, targets.alt_ned_m),
            math.dist(pos, est),
        ]
        row += self._tail(vc, f"/{frame_id(agent_id)}/state", time_s, values)
        vc.channel.log(vc.record.encode(row), ns)
        self.message_count += 2
        self._maybe_flush()

    def log_tick(self, time_s: float, agent_ids: Sequence[int],
                 states: Mapping[int, AgentState], estimates: Mapping[int, Estimate],
                 commands: Mapping[int, Commands], targets: Mapping[int, FormationTargets],
                 values: Mapping[int, Mapping[str, float]], reference: ReferenceState,
                 fleet_values: Mapping[str, float] | None = None, scene: bool = False,
                 heard: Mapping[int, bool] | None = None) -> None:
        """One log tick of the orchestrator: :meth:`log_agent` for each of ``agent_ids``,
        :meth:`log_reference`, then :meth:`log_global` with ``fleet_values`` if given and
        :meth:`log_scene` of these agents if ``scene``, in that order (one call, so a writer
        in another process can take the whole tick as one record).

        ``heard`` (with ``fleet_values``): whether each agent decoded any other recently; the
        fleet values then also get ``global_state``, the omniscient observer's Dec-POMDP state
        of these agents (their true positions, formation points and margins, the reference).
        It is computed here, where the log is written, because only the log needs it (in a
        writer process it then costs the flight nothing)."""
        for aid in agent_ids:
            self.log_agent(time_s, aid, states[aid], estimates[aid], commands[aid],
                           targets[aid], values[aid])
        self.log_reference(time_s, reference)
        if fleet_values is not None:
            if heard is not None and agent_ids:
                fleet_values = dict(fleet_values)
                fleet_values["global_state"] = float(_fleet_state(agent_ids, states, targets,
                                                                  reference, heard))
            self.log_global(time_s, fleet_values)
        if scene:
            self.log_scene(time_s, states, targets, reference)

    def log_reference(self, time_s: float, ref: ReferenceState) -> None:
        """/reference/tf (heading only: the virtual leader has no roll or pitch) and
        /reference/state."""
        if self._closed:
            return
        ns = self._time(time_s)
        p = ref.position_ned_m
        qx, qy, qz, qw = euler_ned_frd_to_quat_enu_flu(0.0, 0.0, ref.heading_rad)
        self._ref_tf.log(self._ref_tf_enc.encode(self._ts1, p[1], p[0], -p[2], qx, qy, qz, qw),
                         ns)
        self._ref_state.log(self._ref_record.encode((
            time_s, p[0], p[1], p[2], ref.altitude_m, ref.heading_rad,
            math.degrees(ref.heading_rad), ref.speed_mps, ref.turn_rate_rps)), ns)
        self.message_count += 2
        self._maybe_flush()

    def log_global(self, time_s: float, values: Mapping[str, float]) -> None:
        """/fleet/state: one field per key of ``values`` (fixed by the first call)."""
        if self._closed:
            return
        ns = self._time(time_s)
        if self._fleet is None:
            self._fleet = self._value_channel("/fleet/state", f"{STATE_PACKAGE}.FleetState",
                                              ("time_s",), values)
        row = [time_s] + self._tail(self._fleet, "/fleet/state", time_s, values)
        self._fleet.channel.log(self._fleet.record.encode(row), ns)
        self.message_count += 1
        self._maybe_flush()

    def log_event(self, time_s: float, level: str, name: str, message: str) -> None:
        """/events (foxglove.Log): level is debug, info, warning, error or fatal."""
        if self._closed:
            return
        lvl = _LEVELS.get(level.lower())
        if lvl is None:
            raise ValueError(f"unknown log level {level!r} (one of {sorted(_LEVELS)})")
        ns = self._time(time_s)
        m = self._msgs
        self._events.log(m.Log(timestamp=m.Timestamp(sec=ns // 1_000_000_000,
                                                     nsec=ns % 1_000_000_000),
                               level=getattr(m.LogLevel, lvl), message=message, name=name),
                         log_time=ns)
        self.message_count += 1
        self._maybe_flush()

    def log_scene(self, time_s: float, states: Mapping[int, AgentState],
                  targets: Mapping[int, FormationTargets], reference: ReferenceState,
                  final: bool = False) -> None:
        """/scene: aircraft models (in their own frames), formation points (spheres: main
        target sized by eps_d, alternative target small), the reference arrow and trails.
        Entities keep their ids, so each update replaces the last; an aircraft missing from
        ``states`` (lost) is deleted. Decimated to ``scene_period_s``.

        ``final``: the scene of the run's end, written whatever the decimation says and with
        ``/trails`` beside it. Foxglove shows the last scene of a log until a seek, so a run
        ended by a loss needs one after the loss: without it the lost aircraft flew on in
        the formation there, frozen where the scene before the loss had drawn it."""
        if self._closed or (time_s < self._next_scene_time_s and not final):
            return
        if self._scene_period_s > 0:
            # Next slot on a fixed grid (not time_s + period) so decimation never drifts.
            self._next_scene_time_s = (math.floor(time_s / self._scene_period_s + 1e-9) + 1) \
                * self._scene_period_s - 1e-9
        ns = self._time(time_s)
        ts = self._ts1
        parts = []
        for agent_id in self._in_scene - set(states):
            name = frame_id(agent_id)
            parts.append(pb.deletion(ts, f"aircraft/{name}"))
            parts.append(pb.deletion(ts, f"target/{name}"))
            parts.append(pb.deletion(ts, f"trail/{name}/recent"))
            # a lost aircraft's trail ends where it was last seen, in the history it keeps
            recent = self._trail_recent[agent_id]
            if recent:
                self._trail_history[agent_id].append(recent[-1])
                recent.clear()
        self._in_scene = set(states)
        publish = False
        if self._trail_segment_s and (time_s >= self._next_trail_s or final):
            publish = True
            self._next_trail_s = (math.floor(time_s / self._trail_segment_s + 1e-9) + 1) \
                * self._trail_segment_s - 1e-9
        for agent_id, state in states.items():
            parts.append(pb.scene_entity(ts, self._aircraft_body[agent_id]))
            tg = targets.get(agent_id)
            if tg is not None:
                # Main target drawn as the eps_d ball (the "close enough" region).
                diameter = 2.0 * tg.eps_d_m if tg.eps_d_m > 0 else 2.0
                main_enc = self._target_spheres.get((agent_id, diameter))
                if main_enc is None:
                    main_enc = self._target_spheres[(agent_id, diameter)] = pb.SphereEncoder(
                        diameter, self._colour[agent_id][:3] + (0.3,))
                mn, ma = tg.main_ned_m, tg.alt_ned_m
                parts.append(pb.scene_entity(ts, self._target_head[agent_id]
                                             + main_enc.encode(mn[1], mn[0], -mn[2])
                                             + self._alt_spheres[agent_id].encode(
                                                 ma[1], ma[0], -ma[2])))
            if self._trail_segment_s:
                parts.append(self._recent_trail(ts, agent_id, state, publish))
        parts.append(pb.scene_entity(ts, self._reference_body))
        self._scene.log(b"".join(parts), ns)
        self.message_count += 1
        if publish:
            self._trails.log(b"".join(
                pb.scene_entity(ts, self._trail_entity[a] + self._trail_enc[a].encode(h))
                for a, h in self._trail_history.items() if len(h) >= 2), ns)
            self.message_count += 1
        self._maybe_flush()

    def _recent_trail(self, ts: bytes, agent_id: int, state: AgentState,
                      publish: bool) -> bytes:
        """The trail since the history's last point, as one entity of ``/scene`` (a fixed
        id: each update replaces the last). At a publish, this point joins the history and
        the recent stretch starts again from it, so the two lines always meet."""
        p = state.position_ned_m
        point = pb.point3_field(p[1], p[0], -p[2])
        recent = self._trail_recent[agent_id]
        recent.append(point)
        if publish:
            history = self._trail_history[agent_id]
            history.append(point)
            del history[:-TRAIL_HISTORY_POINTS]
            recent[:] = [point]
        return pb.scene_entity(ts, self._recent_entity[agent_id]
                               + self._trail_enc[agent_id].encode(recent))

    def close(self, *, status: str, summary: Mapping[str, Any]) -> None:
        """Final event, ``summary`` metadata record, indexed summary section. Idempotent.

        Safe to call from the orchestrator's signal handling path: after it, every log_*
        call is a no-op, so a tick interrupted half-way cannot write into a closed file.
        """
        if self._closed:
            if self.failure is not None and not self._failure_told:
                raise self._failure_error()
            return
        level = "info" if status in ("ok", "completed", "success") else "warning"
        self.log_event(self._last_time_s, level, "log.close", f"status={status}")
        meta = {"status": str(status)}
        for k, v in summary.items():
            meta[str(k)] = v if isinstance(v, str) else json.dumps(v, sort_keys=True,
                                                                      default=str)
        try:
            self._writer.write_metadata("summary", meta)
            self._closed = True
            self._writer.close()
        except RuntimeError as exc:  # the last chunk or the summary section refused
            self._fail(exc)
            raise self._failure_error() from None
        if self._server is not None:   # the apps keep what they were shown
            self._server.stop()
            self._server = None
        # Drop the channels so the context (and its sink) can be freed.
        self._tf.clear()
        self._fix.clear()
        self._agent_state.clear()

    def __enter__(self) -> "FlightLog":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close(status="completed" if exc_type is None else f"error: {exc_type.__name__}",
                   summary={})

    @property
    def closed(self) -> bool:
        return self._closed


def write_failure(exc: BaseException, path: Path) -> str:
    """One line for an MCAP write the file system refused. The SDK's error names no cause
    ("I/O error from writing, or reading a compression stream"), so a chunk's worth of bytes
    is written to a temporary file beside ``path`` (then removed) to learn it: "No space left
    on device" on a full disk. If that write succeeds, the space left is given instead."""
    import tempfile

    text = " ".join(str(exc).split()) or type(exc).__name__
    folder = path.parent
    try:
        with tempfile.TemporaryFile(dir=folder) as probe:
            probe.write(bytes(_PROBE_BYTES))
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as probe_exc:
        return f"{text}: {probe_exc.strerror or probe_exc} (in {folder})"
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return text
    return f"{text} ({free} bytes free in {folder})"


_PROBE_BYTES = 1024 * 1024  # a chunk of the default size


def _aircraft_body(name: str, rgba: Sequence[float], scale: float) -> bytes:
    """SceneEntity body of a simple aircraft in its own frame (FLU: +x nose, +z up):
    fuselage, 2 m wing, tailplane and fin as cubes, and an arrow along the nose."""
    k = scale

    def c(x: float, z: float, sx: float, sy: float, sz: float) -> bytes:
        return pb.cube((x * k, 0.0, z * k), (sx * k, sy * k, sz * k), rgba)

    return (pb.entity_head(name, f"aircraft/{name}", True)
            + c(0.0, 0.0, 1.3, 0.15, 0.15)      # fuselage
            + c(0.15, 0.05, 0.25, 2.0, 0.03)    # wing
            + c(-0.55, 0.05, 0.15, 0.6, 0.03)   # tailplane
            + c(-0.55, 0.18, 0.15, 0.03, 0.25)  # fin
            + pb.arrow((0.65 * k, 0.0, 0.0), 0.8 * k, 0.05 * k, 0.3 * k, 0.15 * k, rgba))
