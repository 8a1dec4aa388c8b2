"""Execution backends for jobs made of many independent runs (``sweep``, ``tune --auto``).

One call, :func:`run_jobs`, maps a picklable top-level function over picklable jobs and
returns the results in job order, whatever the order they finished in, so a sweep's table
does not depend on the backend or on scheduling. Two backends:

* ``local``: worker processes of our own, each fed one job at a time through its own pipe.
  Workers are started with ``spawn``, never ``fork``: a JSBSim instance (and its C++
  statics) must be created inside the worker, not inherited half-built from a parent that
  may already have flown something. Workers are started once per :class:`Runner` and
  reused by its batches. Not ``concurrent.futures.ProcessPoolExecutor``: when one of its
  workers dies it fails every unfinished job (the whole pool is "broken"), and it queues
  jobs ahead of the workers, so after an interrupt a worker can still pick one up and fly
  it. Here the parent knows which job each worker holds: a worker that dies (killed, out
  of memory, crashed in JSBSim) costs exactly that job, as a lost Ray task does, and a new
  worker takes over the rest; nothing is handed out that is not about to run.
* ``ray``: Ray tasks, on a cluster at ``address`` or a local instance Ray starts. Ray is an
  optional dependency (``pip install formation[ray]``); asking for it without it installed,
  or at an address nothing answers on, is a ConfigError raised before any job runs.

A job that raises inside a worker, or whose worker dies, does not end the batch: it becomes
a :class:`JobFailure` in that job's slot (kind ``exception`` or ``worker_lost``, the same on
both backends), and the caller decides what a failed job means.

Interrupts: inside a Runner, SIGTERM is turned into KeyboardInterrupt, so it ends a job
command as Ctrl-C does (exit 130 through the CLI); signals within ``INTERRUPT_BURST_S`` of
the first are the same interrupt (``timeout`` signals the command, then its process group).
Either way the Runner hands out nothing more, asks every local worker to stop (SIGTERM: a
run in progress ends at its next tick with its log closed, see ``orchestrator``), kills those
still there after ``STOP_GRACE_S``, and waits for them, so no worker outlives the command;
pending Ray tasks are cancelled. A parent killed outright (SIGKILL) takes its local workers
with it (Linux): a worker that flew its run on would write that run's log while a
``--resume`` of the sweep, free to start once the parent's claim was gone, wrote the same.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from formation.errors import ConfigError
from formation.signals import held_signals

BACKENDS = ("local", "ray")
# How long the reachability probe of a Ray address waits: Ray's own connect retries for
# about a minute before failing, which looks like a hang from the command line.
RAY_PROBE_TIMEOUT_S = 3.0
RAY_DEFAULT_PORT = 6379
RAY_CLIENT_DEFAULT_PORT = 10001
# How long stopped workers get to end their runs (an interrupted run closes and indexes its
# log, which takes well under a second) before they are killed.
STOP_GRACE_S = 10.0


@dataclass(frozen=True)
class JobFailure:
    """What came back instead of a result: the exception, as one line of text."""

    kind: str      # "exception" (raised by the job) or "worker_lost" (the worker died)
    message: str


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during :meth:`Runner.map`: a KeyboardInterrupt that carries what
    was finished by then, so a long batch stopped halfway still leaves its results.

    ``results`` is in job order, ``None`` where a job had not finished (runs in flight
    when the stop came are abandoned, not waited for)."""

    def __init__(self, results: list[Any]) -> None:
        super().__init__("interrupted")
        self.results = results


@dataclass(frozen=True)
class BackendSpec:
    name: str = "local"           # "local" or "ray"
    workers: int | None = None    # local: processes (default: all cores); ray: CPUs of a local start
    address: str | None = None    # ray only: cluster address ("host:port", "ray://host:port", "auto")


def add_arguments(parser, *, default_workers_help: str = "all cores") -> None:
    """The backend options shared by every job command."""
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="where runs execute: local process pool (default) or Ray")
    parser.add_argument("--address", metavar="ADDR",
                        help="Ray cluster address (host:port, ray://host:port or auto); "
                             "default: start a local Ray instance")
    parser.add_argument("--workers", type=int, metavar="K",
                        help=f"parallel runs (default: {default_workers_help}); with Ray, the "
                             "CPUs of the local instance it starts (a cluster at --address "
                             "uses its own)")


def spec_from_args(args) -> BackendSpec:
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise ConfigError("--workers must be at least 1", field="workers")
    address = getattr(args, "address", None)
    if address and args.backend != "ray":
        raise ConfigError("--address needs --backend ray", field="address")
    return BackendSpec(args.backend, workers, address)


def check_backend(spec: BackendSpec) -> None:
    """Everything that can be checked before a job runs: Ray importable, address answering."""
    if spec.name == "local":
        return
    if spec.name != "ray":
        raise ConfigError(f"unknown backend {spec.name!r} (known: {', '.join(BACKENDS)})",
                          field="backend")
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install 'formation[ray]'",
                          field="backend") from None
    if spec.address and spec.address != "auto":
        if "://" in spec.address and not spec.address.startswith("ray://"):
            # `ray start` prints http://HOST:8265 for job submission: not what ray.init joins
            raise ConfigError(f"Ray address {spec.address}: give the cluster's address "
                              "(HOST:6379, or ray://HOST:10001 for Ray Client), not a "
                              "dashboard URL", field="address")
        host, port = _split_address(spec.address)
        try:
            with socket.create_connection((host, port), timeout=RAY_PROBE_TIMEOUT_S) as sock:
                grpc = _speaks_http2(sock)
        except OSError as exc:
            raise ConfigError(f"Ray address {spec.address} is unreachable "
                              f"({exc.strerror or exc})", field="address") from None
        # Something else on that port (the dashboard, a web server, Redis): Ray's connect
        # then retries for minutes, printing warnings, instead of failing.
        if not grpc and os.environ.get("RAY_USE_TLS", "0").lower() not in ("1", "true"):
            raise ConfigError(f"Ray address {spec.address} answers, but not as a Ray cluster "
                              "(no gRPC there: the head's port is the one `ray start --head` "
                              "prints, 6379 by default)", field="address")


def _speaks_http2(sock: socket.socket) -> bool:
    """Whether the server answers an HTTP/2 client preface with a SETTINGS frame, as Ray's
    gRPC servers (the GCS, the Ray Client server) do."""
    try:
        sock.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes(3) + b"\x04" + bytes(5))
        head = b""
        while len(head) < 9:
            chunk = sock.recv(9 - len(head))
            if not chunk:
                break
            head += chunk
    except OSError:   # a timeout included: a server that says nothing is not one of Ray's
        return False
    return len(head) == 9 and head[3] == 0x04


def _split_address(address: str) -> tuple[str, int]:
    client = address.startswith("ray://")
    rest = address[len("ray://"):] if client else address
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        host, port_text = rest, ""
    try:
        port = int(port_text) if port_text else (
            RAY_CLIENT_DEFAULT_PORT if client else RAY_DEFAULT_PORT)
    except ValueError:
        raise ConfigError(f"Ray address {address!r}: port must be a number",
                          field="address") from None
    if not host:
        raise ConfigError(f"Ray address {address!r} has no host", field="address")
    return host.strip("[]"), port


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def _guarded(fn: Callable[[Any], Any], job: Any) -> Any:
    """Run one job; an exception becomes a JobFailure instead of ending the batch."""
    try:
        return fn(job)
    except Exception as exc:  # noqa: BLE001 - any failure of one run is that run's result
        return JobFailure("exception", _one_line(exc))


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], spec: BackendSpec, *,
             progress: Callable[[int, int], None] | None = None,
             on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
    """``[fn(job) for job in jobs]`` on the backend, in job order; failures as JobFailure.

    ``fn`` must be a module-level function (it is pickled by reference). ``on_result(index,
    result)`` and then ``progress(done, total)`` are called in this process as each job
    finishes (a sweep journals its rows there, so a killed sweep loses only the runs in
    flight).
    """
    with Runner(spec) as runner:
        return runner.map(fn, jobs, progress=progress, on_result=on_result)


class Runner:
    """A backend kept open across several batches (an optimiser's generations), so worker
    processes, their imports, or a Ray instance start once. Use as a context manager."""

    def __init__(self, spec: BackendSpec) -> None:
        check_backend(spec)
        self.spec = spec
        self.workers = spec.workers or default_workers()
        self._local: list[_Worker] = []
        self._ray = None
        self._ray_started_here = False
        self._previous: dict[int, Any] = {}  # the handlers this Runner replaced

    def __enter__(self) -> "Runner":
        try:
            before = signal.getsignal(signal.SIGTERM)
        except ValueError:
            before = None
        if self.spec.name == "ray":
            self._start_ray()   # ray.init replaces the SIGTERM handler with its own exit(1)
        self._signals_as_interrupt(before)
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.close(interrupted=exc[0] is not None)
        finally:
            self._restore_signals()

    def close(self, *, interrupted: bool = False) -> None:
        if self._local:
            self._end_workers(interrupted=interrupted)
        if self._ray is not None and self._ray_started_here:
            # Ray's shutdown takes a second or more, just when a second Ctrl-C comes ("it
            # did not stop, press again"): cut off halfway, it left Ray's agents running
            # with no parent, and the KeyboardInterrupt out of here replaced the batch's
            # BatchInterrupted, so a sweep wrote no table. Signals wait until it is done.
            with held_signals(drop=interrupted):
                self._ray.shutdown()
        self._ray = None

    def map(self, fn: Callable[[Any], Any], jobs: Sequence[Any], *,
            progress: Callable[[int, int], None] | None = None,
            on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
        if not jobs:
            return []

        def job_done(i: int, result: Any, done: int) -> None:
            if on_result is not None:
                on_result(i, result)
            if progress is not None:
                progress(done, len(jobs))

        if self.spec.name == "ray":
            return self._map_ray(fn, jobs, job_done)
        return self._map_local(fn, jobs, job_done)

    # -------------------------------------------------------------- signals
    def _signals_as_interrupt(self, before: Any) -> None:
        # Left to its default, SIGTERM would end this process on the spot (exit 143) and
        # leave the workers flying; as KeyboardInterrupt it goes through the same cleanup
        # as Ctrl-C. A handler the caller installed is theirs: left alone (one that a Ray
        # start of ours put there is not the caller's).
        # Both go through one _Interrupts, which takes a burst for one interrupt: timeout(1)
        # signals the command and then its whole process group, and that second SIGINT,
        # microseconds later, landed in the cleanup as a "press again": the workers were
        # killed with their logs unclosed and the table of the finished runs was lost.
        from formation.signals import sigterm_unclaimed

        interrupts = _Interrupts()
        try:
            if sigterm_unclaimed(before):
                signal.signal(signal.SIGTERM, interrupts)
                self._previous[signal.SIGTERM] = before
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                signal.signal(signal.SIGINT, interrupts)
                self._previous[signal.SIGINT] = signal.default_int_handler
        except ValueError:  # not the main thread: signals are not ours to handle
            return

    def _restore_signals(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    # -------------------------------------------------------------- local workers
    def _map_local(self, fn, jobs, job_done) -> list[Any]:
        results: list[Any] = [None] * len(jobs)
        todo = deque(range(len(jobs)))
        done = 0

        def finish(i: int, result: Any) -> None:
            nonlocal done
            results[i] = result
            done += 1
            job_done(i, result, done)

        try:
            while todo or any(w.job is not None for w in self._local):
                while todo:
                    worker = self._idle_worker()
                    if worker is None:
                        break
                    i = todo.popleft()
                    try:
                        message = pickle.dumps((fn, jobs[i]))
                    except Exception as exc:  # noqa: BLE001 - an unpicklable job fails alone
                        finish(i, JobFailure("exception", _one_line(exc)))
                        continue
                    fresh = worker.jobs_done == 0
                    if not worker.give(i, message):
                        self._discard(worker)
                        if fresh:   # a worker that cannot even start: the job is lost
                            finish(i, JobFailure("worker_lost", "the worker process died "
                                                 f"before it took this job ({worker.death()})"))
                        else:       # died while idle: not this job's doing
                            todo.appendleft(i)
                busy = [w for w in self._local if w.job is not None]
                ready = set(multiprocessing.connection.wait(
                    [w.conn for w in busy] + [w.process.sentinel for w in busy]))
                for worker in busy:
                    if worker.conn in ready or worker.process.sentinel in ready:
                        i, result = worker.collect()
                        if result is _LOST or worker.process.sentinel in ready:
                            self._discard(worker)   # dead: a new one takes the next job
                        if result is _LOST:
                            result = JobFailure("worker_lost", "the worker process died "
                                                f"while running this job ({worker.death()})")
                        finish(i, result)
        except BaseException as exc:
            # Ctrl-C, SIGTERM (see __enter__) or a failing callback: the workers'
            # runs are abandoned, so end them now rather than let them fly on unobserved.
            with _second_interrupt_cuts_grace_only(exc):
                self._end_workers(interrupted=True)
            if isinstance(exc, KeyboardInterrupt):
                raise BatchInterrupted(results) from None
            raise
        return results

    def _idle_worker(self) -> _Worker | None:
        for worker in self._local:
            if worker.job is None:
                return worker
        if len(self._local) < self.workers:   # one per job handed out: never more than jobs
            worker = _Worker(_mp_context())
            self._local.append(worker)   # before it starts: a stop must find it
            worker.start()
            return worker
        return None

    def _discard(self, worker: _Worker) -> None:
        self._local.remove(worker)
        worker.conn.close()
        worker.process.join(STOP_GRACE_S)
        if worker.process.exitcode is None:   # its pipe broke but it lives on: a stray
            worker.process.kill()
            worker.process.join()

    def _end_workers(self, *, interrupted: bool) -> None:
        workers, self._local = self._local, []
        started = [w for w in workers if w.process.pid is not None]
        for worker in started:
            if interrupted:
                worker.process.terminate()
            else:
                worker.give(None, b"")
            worker.conn.close()
        deadline = time.monotonic() + STOP_GRACE_S
        try:
            for worker in started:
                worker.process.join(max(0.0, deadline - time.monotonic()))
        finally:  # also on a second Ctrl-C: no more grace, but no orphans either
            for worker in started:
                if worker.process.exitcode is None:
                    worker.process.kill()
                    worker.process.join()

    # -------------------------------------------------------------- ray
    def _start_ray(self) -> None:
        import ray

        self._ray = ray
        if ray.is_initialized():  # a caller (or a test) already chose the cluster
            return
        kwargs: dict[str, Any] = {"runtime_env": _ray_runtime_env(), "log_to_driver": False,
                                  "include_dashboard": False, "configure_logging": False}
        if self.spec.address:
            kwargs["address"] = self.spec.address
        else:
            # "local": a new instance of our own, even if RAY_ADDRESS or a (possibly stale)
            # /tmp/ray/ray_current_cluster names another cluster; --address joins one
            kwargs["address"] = "local"
            kwargs["num_cpus"] = self.workers
        try:
            ray.init(**kwargs)
        except Exception as exc:  # noqa: BLE001 - Ray raises many types for "cannot connect"
            where = f" at {self.spec.address}" if self.spec.address else ""
            raise ConfigError(f"cannot start or join Ray{where}: "
                              f"{type(exc).__name__}: {exc}", field="address") from None
        self._ray_started_here = True

    def _map_ray(self, fn, jobs, job_done) -> list[Any]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=0)(_guarded)
        refs = [remote.remote(fn, job) for job in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(jobs)
        pending = list(refs)
        done = 0
        try:
            while pending:
                finished, pending = ray.wait(pending, num_returns=1)
                for ref in finished:
                    i = index[ref]
                    try:
                        results[i] = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - worker died, task cancelled
                        results[i] = JobFailure("worker_lost", _one_line(exc)[:300])
                    done += 1
                    job_done(i, results[i], done)
        except BaseException as exc:
            # On a cluster at --address the tasks would outlive this driver. Not force:
            # a running task gets KeyboardInterrupt, which ends a run with its log closed.
            with _second_interrupt_cuts_grace_only(exc):
                for ref in pending:
                    with contextlib.suppress(Exception):  # already finished, or Ray going down
                        ray.cancel(ref)
            if isinstance(exc, KeyboardInterrupt):
                raise BatchInterrupted(results) from None
            raise
        return results


@contextlib.contextmanager
def _second_interrupt_cuts_grace_only(first: BaseException):
    """Cleanup after an interrupt: a second Ctrl-C there (the usual "it did not stop, press
    again") ends the cleanup early, but the batch still ends as the first one did, with the
    results in hand. It came out as a bare KeyboardInterrupt, and a sweep lost the table of
    every run that had finished."""
    try:
        yield
    except KeyboardInterrupt:
        if not isinstance(first, KeyboardInterrupt):
            raise


# Signals closer together than this are one interrupt (a tool's burst); a person pressing
# Ctrl-C again is slower.
INTERRUPT_BURST_S = 0.5


class _Interrupts:
    """SIGINT/SIGTERM handler: KeyboardInterrupt, once per burst of signals."""

    def __init__(self) -> None:
        self._last_s = -math.inf

    def __call__(self, _signum, _frame) -> None:
        now = time.monotonic()
        if now - self._last_s < INTERRUPT_BURST_S:
            return
        self._last_s = now
        raise KeyboardInterrupt


_LOST = object()   # what collect() gives for a job whose worker died before answering


class _Worker:
    """One worker process and the parent's end of its pipe; holds at most one job."""

    def __init__(self, ctx) -> None:
        self.conn, self._child_conn = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_worker_main, args=(self._child_conn, os.getpid()),
                                   name="formation-worker")
        self.job: int | None = None
        self.jobs_done = 0

    def start(self) -> None:
        try:
            self.process.start()
        finally:
            # Only the child may hold its end: then the death of either side is an EOF
            # to the other (a worker whose parent died stops once its current job ends).
            self._child_conn.close()

    def give(self, index: int | None, message: bytes) -> bool:
        self.job = index
        try:
            self.conn.send_bytes(message)
        except OSError:  # BrokenPipeError: it is gone
            return False
        return True

    def collect(self) -> tuple[int, Any]:
        """The held job's index and result, or _LOST if the worker died without one."""
        index, self.job = self.job, None
        self.jobs_done += 1
        try:
            if self.conn.poll():   # a result sent just before dying still counts
                return index, pickle.loads(self.conn.recv_bytes())
        except (EOFError, OSError):
            pass
        except Exception as exc:  # noqa: BLE001 - e.g. a result class the parent lacks
            return index, JobFailure("exception", f"result could not be read: {_one_line(exc)}")
        return index, _LOST

    def death(self) -> str:
        code = self.process.exitcode
        if code is None:
            return "it closed its pipe"
        if code >= 0:
            return f"exit code {code}"
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        why = {"SIGKILL": ": out of memory, or killed",
               "SIGSEGV": ": crashed, e.g. in JSBSim", "SIGABRT": ": crashed, e.g. in JSBSim",
               "SIGBUS": ": crashed, e.g. in JSBSim"}.get(name, "")
        return f"{name}{why}"


def _worker_main(conn, parent_pid: int) -> None:
    """A worker's loop: one pickled (fn, job) in, one pickled result out, until told to
    stop (an empty message) or its parent is gone."""
    if not _end_with_parent(parent_pid):
        return
    # Ctrl-C reaches the whole process group; the parent decides what it means (and
    # SIGTERMs the workers), so an idle worker must not die of it with a traceback. A run
    # in progress still hears it: the orchestrator installs its own handler while flying.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # it writes to the sweep's own stdout and stderr (a lab controller's prints, warnings),
    # whose reader may leave: that must not fail its runs (formation.streams)
    from formation.streams import guard_standard_streams

    guard_standard_streams()
    before = threading.enumerate()
    _serve(conn)
    from formation.control.plugin import exit_leaving_threads, say_lingering_threads

    # multiprocessing's exit joins every non-daemon thread, so a python controller's thread
    # that never ends kept the worker alive until the parent killed it, a stop grace later;
    # its results are sent, its logs closed: nothing is lost by leaving now
    if say_lingering_threads(before, f"formation sweep: worker {os.getpid()}", "its last run"):
        exit_leaving_threads(0)


_PR_SET_PDEATHSIG = 1   # prctl(2)


def _end_with_parent(parent_pid: int) -> bool:
    """Have the kernel SIGKILL this worker when its parent dies (Linux; elsewhere the worker
    stops at its next job, as it always did). False if the parent is gone already.

    Not a stop after the current run: with no parent its result has nowhere to go, the run
    is flown again by a ``--resume``, and its log, written meanwhile under the same name,
    raced the resumed run's (a resume's row came out ``error``, FileNotFoundError renaming
    the log). The run's log writer, a child of the worker, still finishes that log."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    return os.getppid() == parent_pid


def _serve(conn) -> None:
    while True:
        try:
            message = conn.recv_bytes()
        except (EOFError, OSError):
            return
        if not message:
            return
        try:
            fn, job = pickle.loads(message)
        except Exception as exc:  # noqa: BLE001 - e.g. the job's module not importable here
            result: Any = JobFailure("exception", _one_line(exc))
        else:
            result = _guarded(fn, job)
        try:
            payload = pickle.dumps(result)
        except Exception as exc:  # noqa: BLE001 - the result, not the run, is the problem
            payload = pickle.dumps(JobFailure("exception",
                                              f"result not picklable: {_one_line(exc)}"))
        try:
            conn.send_bytes(payload)
        except OSError:  # the parent stopped listening (interrupted): nothing to report to
            return


def _mp_context():
    # spawn, not forkserver: a forkserver keeps the environment of the moment it started, so
    # a later FORMATION_AIRCRAFT_PATH would not reach the workers; and not fork (see above).
    return multiprocessing.get_context("spawn")


def _ray_runtime_env() -> dict:
    """What a Ray worker needs to import this package and find the same airframes."""
    env_vars = {}
    package_parent = str(Path(__file__).resolve().parents[1])
    # Run from a source tree (not installed): workers need the tree on their path. On a
    # remote cluster this assumes the same path exists there (a shared filesystem).
    if Path(package_parent).name not in ("site-packages", "dist-packages"):
        env_vars["PYTHONPATH"] = os.pathsep.join(
            [package_parent] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    aircraft = os.environ.get("FORMATION_AIRCRAFT_PATH")
    if aircraft:   # absolute: a cluster's workers do not run in this working directory
        env_vars["FORMATION_AIRCRAFT_PATH"] = str(Path(aircraft).expanduser().resolve())
    return {"env_vars": env_vars} if env_vars else {}


class StderrProgress:
    """``label: done/total`` on stderr; rewritten in place on a terminal, else every line."""

    def __init__(self, label: str, *, enabled: bool = True) -> None:
        self.label = label
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        text = f"{self.label}: {done}/{total} done, {elapsed:.1f} s"
        if self.tty:
            sys.stderr.write("\r" + text + ("\n" if done == total else ""))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()
