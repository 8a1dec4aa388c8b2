"""The flight log written by a child process, so MCAP encoding is off the simulation's path.

Encoding a tick for Foxglove (protobuf packing, the SDK's MCAP writer, zstd) costs about as
much as the whole outer loop; the tick loop cannot go on before JSBSim releases the GIL (it
never does), so a writer thread would only move that cost. A child process takes it off:
:class:`ProcessFlightLog` has the calls of :class:`formation.log.FlightLog` that the
orchestrator makes, packs the numbers of each call into one record of doubles, and once per
simulated second pickles the batch down a pipe. The child (``python -m
formation.logproc``) rebuilds the records and makes the very same ``FlightLog`` calls in the
same order, so the file is byte-for-byte the one an in-process writer gives (tested).

Lifetime and failure: the child ignores SIGINT and SIGTERM (a Ctrl-C reaches the whole
process group; the parent ends the run and closes the log itself) and finishes the file when
its input ends, so a simulation killed with SIGKILL still leaves a complete, indexed log of
everything it had sent (at most the last simulated second is lost). A child that fails is
reported when the parent closes the log: :class:`LogWriterError`, with the child's last
line. The pipe is enlarged to 1 MB, so the tick loop's writes return at once while the
child starts up.
"""

from __future__ import annotations

import math
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import tempfile
from array import array
from pathlib import Path
from typing import Any, Mapping, Sequence

try:
    import fcntl  # Linux: the pipe can be enlarged
except ImportError:  # pragma: no cover - other systems keep their default pipe size
    fcntl = None

from formation.errors import ConfigError, LogWriterError  # noqa: F401  (re-exported)
from formation.interfaces import (AgentState, Commands, Estimate, FormationTargets,
                                  GeodeticOrigin, ReferenceState)

_FRAME = struct.Struct("<Q")
_PIPE_BYTES = 1 << 20
_SEND_EVERY_SIM_S = 1.0

# Record kinds: _TICK and _SIDE start the packed records of a batch, the others are the
# first item of a side record.
_AGENT, _REFERENCE, _GLOBAL, _SCENE, _EVENT, _KEYS, _SIDE, _TICK, _FLEET_KEYS = range(9)


# Flat layouts of the interface records: their fields in declaration order, vectors
# unpacked. FormationTargets travels as what the log draws of it (its points and margins),
# not the fleet's point lists.
def _flat_state(s: AgentState) -> tuple:
    p, v = s.position_ned_m, s.velocity_ned_mps
    return (s.time_s, p[0], p[1], p[2], v[0], v[1], v[2], s.roll_rad, s.pitch_rad,
            s.heading_rad, s.airspeed_mps, s.turn_rate_rps, s.sideslip_rad, s.altitude_m,
            s.latitude_deg, s.longitude_deg, s.throttle)


def _state(r, i: int) -> AgentState:
    return AgentState(r[i], (r[i + 1], r[i + 2], r[i + 3]), (r[i + 4], r[i + 5], r[i + 6]),
                      *r[i + 7:i + 17])


def _flat_est(e: Estimate) -> tuple:
    p, v = e.position_ned_m, e.velocity_ned_mps
    return (p[0], p[1], p[2], e.heading_rad, e.airspeed_mps, e.altitude_m, v[0], v[1], v[2])


def _est(r, i: int) -> Estimate:
    return Estimate((r[i], r[i + 1], r[i + 2]), r[i + 3], r[i + 4], r[i + 5],
                    (r[i + 6], r[i + 7], r[i + 8]))


def _flat_cmd(c: Commands) -> tuple:
    return (c.airspeed_mps, c.turn_rate_rps, c.altitude_m)


def _flat_targets(t: FormationTargets) -> tuple:
    m, a = t.main_ned_m, t.alt_ned_m
    return (m[0], m[1], m[2], a[0], a[1], a[2], t.eps_d_m, t.eps_p_m, t.eps_r_m, t.eps_c_m)


def _targets(r, i: int) -> FormationTargets:
    return FormationTargets((r[i], r[i + 1], r[i + 2]), (r[i + 3], r[i + 4], r[i + 5]),
                            (), (), *r[i + 6:i + 10])


def _flat_ref(f: ReferenceState) -> tuple:
    p = f.position_ned_m
    return (f.time_s, p[0], p[1], p[2], f.heading_rad, f.speed_mps, f.turn_rate_rps,
            f.altitude_m)


def _ref(r, i: int) -> ReferenceState:
    return ReferenceState(r[i], (r[i + 1], r[i + 2], r[i + 3]), *r[i + 4:i + 8])


_N_STATE, _N_EST, _N_CMD, _N_TARGETS = 17, 9, 3, 10
_SIDE_PACK = struct.Struct("<2d").pack


class ProcessFlightLog:
    """Parent side: the orchestrator's ``FlightLog`` calls, written by a child process.

    Takes FlightLog's keyword arguments; ``flush_interval_s`` (wall-clock chunks) is not
    offered: the child's chunks end on simulated time, as the orchestrator asks anyway.
    ``stall_timeout_s``: a child that takes no data for this long while the pipe is full is
    stuck; it is killed and the flight goes on unlogged (reported at close).
    ``close_timeout_s``: how long close waits for the child to finish the file.
    """

    def __init__(self, path: Path, *, start_time_ns: int, agent_ids: Sequence[int],
                 origin: GeodeticOrigin, metadata: Mapping[str, str],
                 flush_interval_sim_s: float | None = 1.0, overwrite: bool = False,
                 stall_timeout_s: float = 60.0, close_timeout_s: float = 120.0,
                 **options: Any) -> None:
        self.path = Path(path)
        self._stall_timeout_s = stall_timeout_s
        self._close_timeout_s = close_timeout_s
        # The checks FlightLog makes on opening, here, so bad paths fail before the flight.
        if self.path.exists() and not overwrite:
            raise ConfigError("log file exists (pass overwrite to replace it)",
                              source=str(self.path))
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "ab"):
                pass
        except OSError as exc:
            raise ConfigError(f"cannot open log for writing: {exc}", source=str(self.path)) from exc
        header = dict(path=str(self.path), start_time_ns=int(start_time_ns),
                      agent_ids=[int(a) for a in agent_ids],
                      origin=(origin.latitude_deg, origin.longitude_deg, origin.altitude_msl_m),
                      metadata={str(k): str(v) for k, v in metadata.items()},
                      flush_interval_sim_s=flush_interval_sim_s, options=options)
        env = dict(os.environ)
        # The child must import this very package, installed or not.
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                    else "")
        # The child's messages go to a file, not a pipe: a pipe nobody reads until the end
        # would stall a child that wrote more than its buffer, and then this process too.
        self._stderr = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "formation.logproc"], stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL, stderr=self._stderr, env=env, close_fds=True)
        try:
            # Room for the child's start-up (~50 ms, a few batches) and any hiccup, so the
            # tick loop's writes do not wait.
            fcntl.fcntl(self._proc.stdin.fileno(), fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        except (OSError, AttributeError):  # not Linux, or above pipe-max-size: still works
            pass
        self._fd = self._proc.stdin.fileno()
        try:
            os.set_blocking(self._fd, False)  # a full pipe is waited for with a limit (_send)
        except OSError:  # pragma: no cover - where pipes cannot be non-blocking: plain writes
            pass
        self._failed: str | None = None
        self._stuck = False
        self._send(header)
        # The batch: the per-tick records as packed doubles (one struct.pack per record, 0.6
        # us; pickling the same numbers as floats cost ~5 us a tick, unpickling them three
        # times that in the child, and array.extend from a tuple 1.6 us a record), the rare
        # records in a list that the numbers refer to by index.
        self._chunks: list[bytes] = []
        self._side: list = []
        self._keys: dict[int, tuple[str, ...]] = {}  # agent -> its values' keys, as last sent
        self._fleet_keys: tuple[str, ...] | None = None
        self._tick_struct: dict[int, Any] = {}  # record length -> pack
        self._next_send_s = _SEND_EVERY_SIM_S
        self._closed = False

    # ---------------------------------------------------------------- transport
    def _send(self, obj: Any) -> None:
        """One frame down the pipe, from the tick loop itself: a batch is a few tens of kB
        and the pipe holds 1 MB, so the write returns at once unless the child is a second
        of data behind (then waiting is the right back-pressure). A writer thread was tried:
        it waits up to the 5 ms switch interval for the GIL before every write and fell
        behind the tick loop."""
        if self._failed is not None:
            return
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        view = memoryview(_FRAME.pack(len(data)) + data)
        try:
            while view:
                try:
                    view = view[os.write(self._fd, view):]
                except BlockingIOError:
                    # The pipe is full: the child is a whole megabyte behind. Wait for it,
                    # but a child that takes no data for this long is stuck, and the flight
                    # goes on without its log rather than hang.
                    _, ready, _ = select.select([], [self._fd], [], self._stall_timeout_s)
                    if not ready:
                        self._failed = f"took no data for {self._stall_timeout_s:g} s"
                        self._stuck = True
                        self._proc.kill()
                        return
        except OSError as exc:  # BrokenPipeError: the child has gone
            self._failed = f"stopped taking data: {exc}"

    def _batch(self) -> None:
        if self._chunks:
            self._send((b"".join(self._chunks), self._side))
            self._chunks = []
            self._side = []

    def _aside(self, record: tuple) -> None:
        self._chunks.append(_SIDE_PACK(_SIDE, len(self._side)))
        self._side.append(record)

    def _maybe_send(self, time_s: float) -> None:
        """Send the batch at the first log time of every simulated second."""
        if time_s >= self._next_send_s:
            self._next_send_s = (math.floor(time_s / _SEND_EVERY_SIM_S + 1e-9) + 1) \
                * _SEND_EVERY_SIM_S
            self._batch()

    # ---------------------------------------------------------------- FlightLog calls
    # The orchestrator logs through log_tick (packed, the hot path); the single calls, for
    # other callers, travel as plain records beside the numbers.
    def log_agent(self, time_s: float, agent_id: int, state: AgentState, estimate: Estimate,
                  commands: Commands, targets: FormationTargets,
                  values: Mapping[str, float]) -> None:
        self._aside((_AGENT, time_s, agent_id, _flat_state(state), _flat_est(estimate),
                     _flat_cmd(commands), _flat_targets(targets), dict(values)))

    def log_tick(self, time_s: float, agent_ids: Sequence[int],
                 states: Mapping[int, AgentState], estimates: Mapping[int, Estimate],
                 commands: Mapping[int, Commands], targets: Mapping[int, FormationTargets],
                 values: Mapping[int, Mapping[str, float]], reference: ReferenceState,
                 fleet_values: Mapping[str, float] | None = None, scene: bool = False,
                 heard: Mapping[int, bool] | None = None) -> None:
        """:meth:`FlightLog.log_tick` as one record: every aircraft, the reference, the
        fleet values and who hears anyone (the scene and the fleet's global state are
        computed by the child from the same aircraft records)."""
        ids = list(agent_ids)
        n_fleet = -1.0
        if fleet_values is not None:
            fkeys = tuple(fleet_values)
            if fkeys != self._fleet_keys:
                self._fleet_keys = fkeys
                self._aside((_FLEET_KEYS, fkeys))
            n_fleet = len(fkeys)
        with_heard = fleet_values is not None and heard is not None
        flat = [_TICK, time_s, len(ids), 1.0 if scene else 0.0, n_fleet,
                1.0 if with_heard else 0.0]
        extend = flat.extend
        for aid in ids:
            vals = values[aid]
            keys = tuple(vals)
            if keys != self._keys.get(aid):
                self._keys[aid] = keys
                self._aside((_KEYS, aid, keys))
            flat.append(aid)
            extend(_flat_state(states[aid]))
            extend(_flat_est(estimates[aid]))
            extend(_flat_cmd(commands[aid]))
            extend(_flat_targets(targets[aid]))
            extend(vals.values())
        extend(_flat_ref(reference))
        if fleet_values is not None:
            extend(fleet_values.values())
            if with_heard:
                extend([1.0 if heard[aid] else 0.0 for aid in ids])
        n = len(flat)
        pack = self._tick_struct.get(n)
        if pack is None:
            pack = self._tick_struct[n] = struct.Struct(f"<{n}d").pack
        self._chunks.append(pack(*flat))
        self._maybe_send(time_s)

    def log_reference(self, time_s: float, ref: ReferenceState) -> None:
        self._aside((_REFERENCE, time_s, _flat_ref(ref)))
        self._maybe_send(time_s)

    def log_global(self, time_s: float, values: Mapping[str, float]) -> None:
        self._aside((_GLOBAL, time_s, dict(values)))

    def log_scene(self, time_s: float, states: Mapping[int, AgentState],
                  targets: Mapping[int, FormationTargets], reference: ReferenceState,
                  final: bool = False) -> None:
        self._aside((_SCENE, time_s, {a: _flat_state(s) for a, s in states.items()},
                     {a: _flat_targets(t) for a, t in targets.items()}, _flat_ref(reference),
                     final))

    def log_event(self, time_s: float, level: str, name: str, message: str) -> None:
        self._aside((_EVENT, time_s, level, name, message))

    def close(self, *, status: str, summary: Mapping[str, Any]) -> None:
        """Send what is left and the close, wait for the child; raises LogWriterError if
        it failed. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._batch()
        self._send(("close", str(status), dict(summary)))
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        try:
            # What is left to write is at most the pipe's 1 MB and a batch: well under a
            # second of work. A child still busy after this long is stuck: never hang on it.
            rc = _wait_exit(self._proc, self._close_timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
            self._failed = f"did not finish within {self._close_timeout_s:g} s"
            self._stuck = True
            rc = -1
        self._stderr.seek(0)
        err = self._stderr.read().decode("utf-8", "replace")
        self._stderr.close()
        if rc != 0 or self._failed is not None:
            lines = err.strip().splitlines()
            # the child's own last word first (why it stopped), then what this side saw
            last = (lines[-1].removeprefix("error: ") if lines and not self._stuck
                    else (self._failed or f"exit code {rc}"))
            raise LogWriterError(f"{self.path}: log writer failed: {last}")

    @property
    def closed(self) -> bool:
        return self._closed


def _wait_exit(proc: subprocess.Popen, timeout_s: float) -> int:
    """``proc.wait(timeout)`` that returns as soon as the child exits: Popen.wait with a
    timeout polls with doubling sleeps, which overslept the child's last ~8 ms of work by as
    much again at the end of every run. A pidfd (Linux >= 5.3) wakes exactly on exit."""
    try:
        fd = os.pidfd_open(proc.pid)
    except (AttributeError, OSError):  # other systems, or the child already reaped
        return proc.wait(timeout=timeout_s)
    try:
        if not select.select([fd], [], [], timeout_s)[0]:
            raise subprocess.TimeoutExpired(proc.args, timeout_s)
    finally:
        os.close(fd)
    return proc.wait()


# ------------------------------------------------------------------------- child side

def _read_exact(stream, n: int) -> bytes | None:
    chunks = []
    while n:
        b = stream.read(n)
        if not b:
            return None
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


def _frames(stream):
    while True:
        head = _read_exact(stream, _FRAME.size)
        if head is None:
            return
        body = _read_exact(stream, _FRAME.unpack(head)[0])
        if body is None:
            return
        yield pickle.loads(body)


def _replay(log, batch: tuple[bytes, list], keys: dict[int, tuple[str, ...]]) -> None:
    nums = array("d")
    nums.frombytes(batch[0])
    side = batch[1]
    i, n = 0, len(nums)
    while i < n:
        kind = nums[i]
        if kind == _TICK:
            i = _replay_tick(log, nums, i, keys)
        else:  # _SIDE
            rec = side[int(nums[i + 1])]
            i += 2
            what = rec[0]
            if what == _AGENT:
                _, t, aid, st, est, cmd, tg, values = rec
                log.log_agent(t, aid, _state(st, 0), _est(est, 0), Commands(*cmd),
                              _targets(tg, 0), values)
            elif what == _REFERENCE:
                log.log_reference(rec[1], _ref(rec[2], 0))
            elif what == _KEYS:
                keys[rec[1]] = rec[2]
            elif what == _FLEET_KEYS:
                keys[_FLEET] = rec[1]
            elif what == _GLOBAL:
                log.log_global(rec[1], rec[2])
            elif what == _SCENE:
                _, t, sts, tgs, ref, final = rec
                log.log_scene(t, {a: _state(x, 0) for a, x in sts.items()},
                              {a: _targets(x, 0) for a, x in tgs.items()}, _ref(ref, 0), final)
            elif what == _EVENT:
                log.log_event(*rec[1:])


_FLEET = -1  # key under which the fleet values' names are kept (agent ids are >= 0)


def _replay_tick(log, nums, i: int, keys: dict) -> int:
    """Replay one ``log_tick`` record starting at ``i``; return the index after it."""
    t = nums[i + 1]
    n_agents = int(nums[i + 2])
    scene = nums[i + 3] > 0.5
    n_fleet = int(nums[i + 4])
    with_heard = nums[i + 5] > 0.5
    i += 6
    ids, states, estimates, commands, targets, values = [], {}, {}, {}, {}, {}
    for _ in range(n_agents):
        aid = int(nums[i])
        names = keys[aid]
        end = i + 1 + _N_STATE + _N_EST + _N_CMD + _N_TARGETS + len(names)
        r = nums[i + 1:end].tolist()
        i = end
        ids.append(aid)
        states[aid] = _state(r, 0)
        e = _N_STATE
        estimates[aid] = _est(r, e)
        c = e + _N_EST
        commands[aid] = Commands(*r[c:c + _N_CMD])
        j = c + _N_CMD
        targets[aid] = _targets(r, j)
        values[aid] = dict(zip(names, r[j + _N_TARGETS:]))
    ref = _ref(nums[i:i + 8].tolist(), 0)
    i += 8
    fleet = heard = None
    if n_fleet >= 0:
        fleet = dict(zip(keys[_FLEET], nums[i:i + n_fleet].tolist()))
        i += n_fleet
        if with_heard:
            heard = {aid: nums[i + k] > 0.5 for k, aid in enumerate(ids)}
            i += n_agents
    log.log_tick(t, ids, states, estimates, commands, targets, values, ref, fleet, scene,
                 heard)
    return i


def _child() -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    stream = sys.stdin.buffer
    frames = _frames(stream)
    header = next(frames, None)
    if header is None:
        return 0
    from formation.log import FlightLog

    log = FlightLog(Path(header["path"]), start_time_ns=header["start_time_ns"],
                    agent_ids=header["agent_ids"], origin=GeodeticOrigin(*header["origin"]),
                    metadata=header["metadata"], flush_interval_s=None,
                    flush_interval_sim_s=header["flush_interval_sim_s"], overwrite=True,
                    **header["options"])
    keys: dict[int, tuple[str, ...]] = {}
    for msg in frames:
        if msg[0] == "close":  # a batch starts with its numbers (bytes), never this str
            log.close(status=msg[1], summary=msg[2])
            return 0
        _replay(log, msg, keys)
        if log.failure is not None:
            # the file cannot take more (a full disk): the parent hears of it at its next
            # send, flies on unlogged, and says where the log up to here is
            print(f"error: {log.failure}", file=sys.stderr)
            return 1
    # Input ended without a close: the simulation died. Keep everything it sent.
    log.close(status="incomplete", summary={"status": "incomplete",
                                            "reason": "the simulation process ended "
                                                      "without closing its log"})
    return 0


if __name__ == "__main__":
    try:
        code = _child()
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except Exception as exc:  # noqa: BLE001 - the parent reports the last line, one line
        # (a traceback's last line alone named nothing, and the interpreter's teardown after
        # it ended in a panic of the SDK's native writer)
        print(f"error: {type(exc).__name__}: {' '.join(str(exc).split())}", file=sys.stderr)
        code = 1
    # The file is closed and on disk: skip the interpreter's teardown (tens of ms of module
    # and native-library clean-up that the simulation would otherwise wait for at close).
    sys.stderr.flush()
    os._exit(code)
