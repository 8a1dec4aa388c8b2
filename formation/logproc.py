"""The flight log written by a child process, so MCAP encoding is off the simulation's path.

Encoding a tick for Foxglove (protobuf packing, the SDK's MCAP writer, zstd) costs about as
much as the whole outer loop; the tick loop cannot go on before JSBSim releases the GIL (it
never does), so a writer thread would only move that cost. A child process takes it off:
:class:`ProcessFlightLog` has the calls of :class:`formation.log.FlightLog` that the
orchestrator makes, copies their arguments into plain tuples (one ``attrgetter`` per record),
and once per simulated second pickles the batch down a pipe. The child (``python -m
formation.logproc``) rebuilds the records and makes the very same ``FlightLog`` calls in the
same order, so the file is byte-for-byte the one an in-process writer gives (tested).

Lifetime and failure: the child ignores SIGINT and SIGTERM (a Ctrl-C reaches the whole
process group; the parent ends the run and closes the log itself) and finishes the file when
its input ends, so a simulation killed with SIGKILL still leaves a complete, indexed log of
everything it had sent (at most the last simulated second is lost). A child that fails is
reported when the parent next writes or closes: :class:`LogWriterError`, with the child's
message. A writer thread in the parent does the pipe writes, so a child still importing its
libraries never stalls the tick loop.
"""

from __future__ import annotations

import math
import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
from operator import attrgetter
from pathlib import Path
from typing import Any, Mapping, Sequence

from formation.errors import ConfigError, FormationError
from formation.interfaces import (AgentState, Commands, Estimate, FormationTargets,
                                  GeodeticOrigin, ReferenceState)

_FRAME = struct.Struct("<Q")
_SEND_EVERY_SIM_S = 1.0

# Record kinds, first element of every tuple in a batch.
_AGENT, _REFERENCE, _GLOBAL, _SCENE, _EVENT = range(5)


def _fields(cls) -> tuple[str, ...]:
    return tuple(cls.__dataclass_fields__)


_STATE_F = _fields(AgentState)
_EST_F = _fields(Estimate)
_CMD_F = _fields(Commands)
_TG_F = _fields(FormationTargets)
_REF_F = _fields(ReferenceState)
_state_t = attrgetter(*_STATE_F)
_est_t = attrgetter(*_EST_F)
_cmd_t = attrgetter(*_CMD_F)
_tg_t = attrgetter(*_TG_F)
_ref_t = attrgetter(*_REF_F)


class LogWriterError(FormationError, OSError):
    """The log-writer process failed; the message is the child's."""

    exit_code = 1


class ProcessFlightLog:
    """Parent side: the orchestrator's ``FlightLog`` calls, written by a child process.

    Takes FlightLog's keyword arguments; ``flush_interval_s`` (wall-clock chunks) is not
    offered: the child's chunks end on simulated time, as the orchestrator asks anyway.
    """

    def __init__(self, path: Path, *, start_time_ns: int, agent_ids: Sequence[int],
                 origin: GeodeticOrigin, metadata: Mapping[str, str],
                 flush_interval_sim_s: float | None = 1.0, overwrite: bool = False,
                 **options: Any) -> None:
        self.path = Path(path)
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
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "formation.logproc"], stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, close_fds=True,
            start_new_session=False)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._failed: str | None = None
        self._writer = threading.Thread(target=self._pump, name="formation-log-pipe",
                                        daemon=True)
        self._writer.start()
        self._send(header)
        self._buf: list = []
        self._next_send_s = _SEND_EVERY_SIM_S
        self._closed = False

    # ---------------------------------------------------------------- transport
    def _pump(self) -> None:
        """Writer thread: frames to the child's stdin (os.write releases the GIL)."""
        out = self._proc.stdin
        while True:
            data = self._queue.get()
            if data is None:
                break
            if self._failed is not None:
                continue
            try:
                out.write(data)
                out.flush()
            except (BrokenPipeError, OSError) as exc:
                self._failed = f"log writer stopped: {exc}"
        try:
            out.close()
        except OSError:
            pass

    def _send(self, obj: Any) -> None:
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        self._queue.put(_FRAME.pack(len(data)) + data)

    def _batch(self) -> None:
        if self._buf:
            self._send(self._buf)
            self._buf = []

    # ---------------------------------------------------------------- FlightLog calls
    def log_agent(self, time_s: float, agent_id: int, state: AgentState, estimate: Estimate,
                  commands: Commands, targets: FormationTargets,
                  values: Mapping[str, float]) -> None:
        self._buf.append((_AGENT, time_s, agent_id, _state_t(state), _est_t(estimate),
                          _cmd_t(commands), _tg_t(targets), dict(values)))

    def log_reference(self, time_s: float, ref: ReferenceState) -> None:
        self._buf.append((_REFERENCE, time_s, _ref_t(ref)))
        if time_s >= self._next_send_s:
            self._next_send_s = (math.floor(time_s / _SEND_EVERY_SIM_S + 1e-9) + 1) \
                * _SEND_EVERY_SIM_S
            self._batch()

    def log_global(self, time_s: float, values: Mapping[str, float]) -> None:
        self._buf.append((_GLOBAL, time_s, dict(values)))

    def log_scene(self, time_s: float, states: Mapping[int, AgentState],
                  targets: Mapping[int, FormationTargets], reference: ReferenceState) -> None:
        self._buf.append((_SCENE, time_s, {a: _state_t(s) for a, s in states.items()},
                          {a: _tg_t(t) for a, t in targets.items()}, _ref_t(reference)))

    def log_event(self, time_s: float, level: str, name: str, message: str) -> None:
        self._buf.append((_EVENT, time_s, level, name, message))

    def close(self, *, status: str, summary: Mapping[str, Any]) -> None:
        """Send what is left and the close, wait for the child; raises LogWriterError if
        it failed. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._batch()
        self._send(("close", str(status), dict(summary)))
        self._queue.put(None)
        self._writer.join()
        err = self._proc.stderr.read().decode("utf-8", "replace")
        rc = self._proc.wait()
        if rc != 0 or self._failed is not None:
            last = (err.strip().splitlines() or [self._failed or f"exit code {rc}"])[-1]
            raise LogWriterError(f"{self.path}: log writer failed: {last}")

    @property
    def closed(self) -> bool:
        return self._closed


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


def _replay(log, batch: list) -> None:
    for rec in batch:
        kind = rec[0]
        if kind == _AGENT:
            _, t, aid, st, est, cmd, tg, values = rec
            log.log_agent(t, aid, AgentState(*st), Estimate(*est), Commands(*cmd),
                          FormationTargets(*tg), values)
        elif kind == _REFERENCE:
            log.log_reference(rec[1], ReferenceState(*rec[2]))
        elif kind == _GLOBAL:
            log.log_global(rec[1], rec[2])
        elif kind == _SCENE:
            _, t, sts, tgs, ref = rec
            log.log_scene(t, {a: AgentState(*s) for a, s in sts.items()},
                          {a: FormationTargets(*x) for a, x in tgs.items()},
                          ReferenceState(*ref))
        elif kind == _EVENT:
            log.log_event(*rec[1:])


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
    for msg in frames:
        if isinstance(msg, tuple) and msg[0] == "close":
            log.close(status=msg[1], summary=msg[2])
            return 0
        _replay(log, msg)
    # Input ended without a close: the simulation died. Keep everything it sent.
    log.close(status="incomplete", summary={"status": "incomplete",
                                            "reason": "the simulation process ended "
                                                      "without closing its log"})
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(_child())
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2)
