"""A controller of the user's own: ``agents[].controller: {type: python, factory: ..., options}``.

A lab comparing its outer loop with the seed's flies it here on the same airframes, sensors,
radio, faults and log, and then on the aircraft with ``formation fly``, which builds
controllers exactly as the simulator does. The scenario names a factory:

- ``FILE.py:NAME``: a Python file, relative to the scenario's folder (as policy paths are);
- ``MODULE:NAME``: an importable module (``package.module:NAME``).

``NAME`` is called once per agent as ``NAME(context, **options)`` with a
:class:`ControllerContext` and the scenario's ``options`` mapping, and returns an object with
the :class:`~formation.interfaces.Controller` methods ``reset(ControllerInput)`` and
``step(ControllerInput) -> ControllerOutput``, and optionally ``close()``: called once when
the flight ends, whatever the ending, to release what the controller holds (a serial port, a
socket, a thread). A class whose ``__init__`` takes ``(context, **options)`` is such a
factory. Whatever cannot be built (no such file or name, an
import that raises, an option the factory does not take, an object without ``step``) is bad
input, named in one line by the scenario's file, line and field.

Determinism is the controller's to keep: a controller that draws random numbers seeds its
generator from ``context.seed`` and ``context.agent_id`` (for instance
``numpy.random.default_rng([context.seed, context.agent_id])``), so a run's seed decides its
draws as it decides the simulator's own.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import importlib
import importlib.util
import numbers
import os
import re
import site
import sys
import sysconfig
import threading
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Collection, Iterator, Mapping

import numpy as np

from formation.control.folderimport import folder_builtins, plain_names
from formation.errors import ConfigError, ControllerFailure, ControllerOutputError
from formation.inputfile import InputFileError, check_input
from formation.interfaces import (Commands, ControllerInput, ControllerOutput, FlightLimits,
                                  PIDGains)


@dataclass(frozen=True)
class ControllerContext:
    """What a user controller's factory is told about the agent it is built for.

    ``agent_ids``: the fleet in scenario order; ``limits``: what the airframe can be commanded
    to do (the simulator clips a user controller's commands to these, as ``formation fly``
    does what it sends);
    ``gains_speed`` / ``gains_turn``: the airframe's PID gains file, for controllers that
    start from them; ``outer_dt_s``: the outer-loop step [s], which ``ControllerInput.dt_s``
    also carries; ``seed``: the run's seed; ``scenario_dir``: the scenario's folder, for the
    controller's own files."""

    agent_id: int
    agent_ids: tuple[int, ...]
    limits: FlightLimits
    gains_speed: PIDGains
    gains_turn: PIDGains
    outer_dt_s: float
    seed: int
    scenario_dir: Path


def factory_file(factory: str, base_dir: Path) -> Path | None:
    """The Python file a ``FILE.py:NAME`` factory names, resolved against the scenario's
    folder; None for a ``MODULE:NAME`` factory."""
    target, _, _ = factory.rpartition(":")
    if not target.endswith(".py"):
        return None
    path = Path(target)
    return path if path.is_absolute() else Path(base_dir) / path


def load_factory(factory: str, base_dir: Path, *, field: str) -> Callable[..., Any]:
    """The callable a scenario's ``factory`` names; ConfigError (on ``field``) otherwise."""
    target, sep, name = factory.rpartition(":")
    if not sep or not target or not name.isidentifier():
        raise ConfigError(f"{factory!r}: expected FILE.py:NAME or MODULE:NAME", field=field)
    path = factory_file(factory, base_dir)
    try:
        if path is not None:
            module = _load_file(path, field)
        else:
            module = importlib.import_module(target)
    except ConfigError:
        raise
    except ModuleNotFoundError as exc:
        # the module named itself, or a package on its path: not a module it imports
        if path is None and exc.name and (target == exc.name
                                          or target.startswith(exc.name + ".")):
            raise ConfigError(f"no module {target!r} to import (a file is named FILE.py:NAME, "
                              f"relative to the scenario's folder)", field=field) from None
        raise ConfigError(_raised(f"importing {target}", exc), field=field) from None
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # the user's module failed to import: its error, on one line
        # (a sys.exit() in it, a SystemExit, ended the command silently, with its code)
        raise ConfigError(_raised(f"importing {target}", exc), field=field) from None
    obj = getattr(module, name, None)
    if obj is None:
        raise ConfigError(f"{target} has no {name!r}", field=field)
    if not callable(obj):
        raise ConfigError(f"{target}:{name} is a {type(obj).__name__}, not a class or function",
                          field=field)
    return obj


def _load_file(path: Path, field: str):
    if not path.exists():
        raise ConfigError(f"no controller file {str(path)!r}", field=field)
    try:
        check_input(path)  # a pipe or a device: its import would wait or read for ever
    except InputFileError as exc:
        raise ConfigError(f"controller file {str(path)!r} {exc.reason}", field=field) from None
    resolved = path.resolve()
    # One module per file and content: the same file builds every agent's controller from one
    # import, and an edited file (a tuning loop) is imported afresh, not served from the cache.
    # The path is in the key too: two copies of one file in two folders are two modules, each
    # with its own __file__ (a controller reading the data beside it read the first folder's).
    source = resolved.read_bytes()
    key = hashlib.sha256(os.fsencode(resolved) + b"\0")
    key.update(source)
    digest = key.hexdigest()[:16]
    # A dot in the stem (pursuit_v1.2.py) made the name a submodule of a package that does not
    # exist: pickle, which imports an object's module by name, failed on the file's classes.
    stem = re.sub(r"\W", "_", resolved.stem)
    module_name = f"formation_user_controller_{stem}_{digest}"
    module = sys.modules.get(module_name)
    if module is not None:
        return module
    spec = importlib.util.spec_from_file_location(module_name, resolved)
    if spec is None or spec.loader is None:
        raise ConfigError(f"cannot import {str(path)!r} as Python", field=field)
    module = importlib.util.module_from_spec(spec)
    # registered before it runs, as an import does: dataclasses and pickling look it up there
    sys.modules[module_name] = module
    try:
        # The bytes hashed are the code run: the loader's exec_module would run
        # __pycache__/STEM.pyc, which it trusts while the file's size and mtime in whole
        # seconds match, so an edit of a gain within the second flew the old code under the
        # new file's hash and attachment.
        code = compile(source, str(resolved), "exec", dont_inherit=True)
        # A lab's controller in several files imports its own modules beside it by name
        # (`import helpers`, importlib.import_module('helpers')), each folder its own
        # (folderimport, plain_names): those need no path. The folder leads the import path
        # while the file runs for a module beside it that is not a .py file (an extension
        # module built in place, a sourceless .pyc), which folderimport does not resolve and
        # an extension module could not be imported under the folder's name for it.
        module.__dict__["__builtins__"] = folder_builtins(resolved.parent)
        folder = str(resolved.parent)
        sys.path.insert(0, folder)
        try:
            with plain_names(resolved.parent):
                exec(code, module.__dict__)
        finally:
            sys.path.remove(folder)
    except BaseException:
        del sys.modules[module_name]
        raise
    return module


def build_user_controller(factory: str, options: Mapping[str, Any], context: ControllerContext,
                          *, field_prefix: str = ""):
    """Agent ``context.agent_id``'s controller from the scenario's factory and options."""
    fn = load_factory(factory, context.scenario_dir, field=f"{field_prefix}factory")
    try:
        # A copy of its own: a factory consuming a list option (pop) emptied the scenario's, so
        # the log's scenario.json lied and a sweep (which builds every grid point to check it)
        # flew the list's rest in each run
        controller = fn(context, **copy.deepcopy(dict(options)))
    except ConfigError as exc:  # a factory that checks its options the project's way
        raise ConfigError(exc.message, field=f"{field_prefix}options") from None
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # most often a TypeError: an option the factory does not take
        raise ConfigError(_raised(f"{factory}(context, **options)", exc),
                          field=f"{field_prefix}options") from None
    if isinstance(controller, type):
        # its reset and step are functions, so it passed for a controller and the first tick
        # raised "reset() missing 1 required positional argument"
        raise ConfigError(f"{factory} returned the class {controller.__name__}, not an instance "
                          f"of it (a factory returns {controller.__name__}(...))",
                          field=f"{field_prefix}factory")
    missing = [m for m in ("reset", "step") if not callable(getattr(controller, m, None))]
    if missing:
        raise ConfigError(f"{factory} returned a {type(controller).__name__}, which has no "
                          f"{' or '.join(missing)} method (formation.interfaces.Controller)",
                          field=f"{field_prefix}factory")
    return controller


def _own_copy(inp: ControllerInput) -> ControllerInput:
    """``inp`` with records and a list of neighbours of its own (their fields are numbers and
    tuples: a shallow copy is whole). The simulator's records are shared: the radio hands out
    one list until a packet changes it (a controller that popped the nearest of two each tick
    left none), the reference is every agent's and the log's, the estimate and the targets
    are what the log records, and the neighbours' messages are what the radio keeps. A
    controller that filtered its estimate in place (``inp.own.position_ned_m = ...``) or
    zeroed the reference's speed changed the log, and what the agents after it were given."""
    return dataclasses.replace(
        inp, own=dataclasses.replace(inp.own), reference=dataclasses.replace(inp.reference),
        targets=dataclasses.replace(inp.targets),
        neighbours=[dataclasses.replace(m) for m in inp.neighbours])


def _raised(what: str, exc: BaseException) -> str:
    return f"{what} raised {type(exc).__name__}: {_message(exc)}"


def _message(exc: BaseException) -> str:
    """``str(exc)``, or Python's own words when the user's ``__str__`` raises: that second
    exception left the simulator's traceback, and the log as .partial, in place of the
    controller's failure."""
    try:
        return str(exc)
    except Exception:  # noqa: BLE001 - whatever the user's __str__ raised
        return "<exception str() failed>"


class UserController:
    """A user controller as the simulator and ``formation fly`` run it: every output checked
    against the protocol, its commands clipped to the airframe's limits (as an autopilot holds
    them), and whatever it raises turned into the flight's failure. The project's controllers,
    which clip their own, are not wrapped, so their tick has no step of this. ``inner`` is the
    user's object.

    ``where``: (source, line, field) of the scenario's ``factory``. A first output that breaks
    the protocol is bad input named there (:class:`ControllerOutputError`); a later one, or an
    exception from ``reset`` or ``step``, is :class:`ControllerFailure`: the flight fails there
    (status ``controller_failed``) and keeps its log, where the traceback goes. :meth:`close`
    calls the user's ``close()``, if it has one, once."""

    __slots__ = ("inner", "agent_id", "limits", "where", "_checked", "_closed")

    def __init__(self, inner, agent_id: int, limits: FlightLimits,
                 where: tuple[str | None, int | None, str | None]) -> None:
        self.inner = inner
        self.agent_id = agent_id
        self.limits = limits
        self.where = where
        self._checked = False
        self._closed = False

    # A Ctrl-C is the run's to handle (interrupted); anything else the user's code raises is
    # its failure: a sys.exit() there (SystemExit) ended the command silently, with exit 0 and
    # the log left as .partial, and a GeneratorExit with the simulator's traceback.
    def reset(self, initial: ControllerInput) -> None:
        try:
            self.inner.reset(_own_copy(initial))
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            raise self._raised(initial.time_s, exc) from exc

    def step(self, inp: ControllerInput) -> ControllerOutput:
        try:
            out = self.inner.step(_own_copy(inp))
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            raise self._raised(inp.time_s, exc) from exc
        # every output: one that broke the protocol later (None on some branch of the user's
        # code) was an AttributeError or a struct.error deep in the tick, or in the log
        # writer's process, with a traceback and the log left as .partial
        problem = output_problem(out)
        if problem is None:
            # As the doubles the simulator flies and logs: an int past a double's range passed
            # for a number and then failed in JSBSim's setter or the log writer's packing.
            out, problem = _as_doubles(out)
        if problem is None and not self._checked:
            problem = _too_many_values(out.internals)
        if problem is not None:
            if not self._checked:
                source, line, field = self.where
                raise ControllerOutputError(
                    f"agent {self.agent_id}'s controller returned {problem}", source=source,
                    line=line, field=field)
            raise ControllerFailure(
                f"agent {self.agent_id}'s python controller returned {problem} at "
                f"t={inp.time_s:.2f} s", agent_id=self.agent_id, time_s=inp.time_s)
        self._checked = True
        # a NaN passes the clip, so the loss it causes can name it
        return ControllerOutput(self.limits.clip(out.commands), out.internals)

    def close(self) -> ControllerFailure | None:
        """The user's ``close()``, once (a later call does nothing), if the object has one;
        what it raised, as the failure a step's would be (its line, the traceback), or None.
        The flight has happened by then: the caller records the failure and ends as it was
        going to. A KeyboardInterrupt in it (a Ctrl-C at a close() that blocks) is returned
        too, so the other controllers are still closed and the log still written."""
        if self._closed:
            return None
        self._closed = True
        close = getattr(self.inner, "close", None)
        if not callable(close):
            return None
        try:
            close()
        except BaseException as exc:  # noqa: BLE001 - whatever it raised is its failure
            what, at, details = self._located(exc)
            return ControllerFailure(
                f"agent {self.agent_id}'s python controller's close() raised {what}{at}",
                agent_id=self.agent_id, details=details)
        return None

    def _raised(self, time_s: float, exc: BaseException) -> ControllerFailure:
        what, at, details = self._located(exc)
        return ControllerFailure(
            f"agent {self.agent_id}'s python controller raised {what}{at}, t={time_s:.2f} s",
            agent_id=self.agent_id, time_s=time_s, details=details)

    def _located(self, exc: BaseException) -> tuple[str, str, str]:
        """What ``exc`` is, where in the user's code (`` at FILE:LINE in NAME``, or empty) and
        the traceback the log keeps."""
        tb = exc.__traceback__.tb_next if exc.__traceback__ is not None else None  # not ours
        frames = traceback.extract_tb(tb)
        # Where in the user's code: the innermost frame in the folder of the module that
        # defines the controller's class, else the innermost that is no library's (numpy's, the
        # standard library's, this package's), else the innermost.
        code_dir = _code_dir(self.inner)
        real = [f.filename if f.filename.startswith("<") else os.path.realpath(f.filename)
                for f in frames]
        own = ([f for f, r in zip(frames, real) if code_dir and r.startswith(code_dir)]
               or [f for f, r in zip(frames, real) if not _library_file(r)] or frames)
        at = (f" at {_shown_path(own[-1].filename, code_dir)}:{own[-1].lineno} in "
              f"{own[-1].name}" if own else "")
        message = _message(exc)
        what = f"{type(exc).__name__}: {message}" if message else type(exc).__name__
        # The log keeps the traceback, so its paths are named as the file's own folder or
        # its import path names them, not where the lab's checkout happens to be: the same
        # scenario flown in two folders gave two logs, and shared logs showed home folders.
        shown = traceback.StackSummary.from_list(
            [traceback.FrameSummary(_shown_path(f.filename, code_dir), f.lineno, f.name,
                                    line=f.line) for f in frames])
        details = ("Traceback (most recent call last):\n" + "".join(shown.format())
                   + "".join(traceback.format_exception_only(type(exc), exc)))
        return what, at, details


def close_controllers(controllers: Mapping[int, Any], on_failure: Callable[
        [ControllerFailure], None] = lambda failure: None) -> None:
    """Each user controller's :meth:`UserController.close` (the project's controllers hold
    nothing to release), in agent order, ``on_failure`` told of each that raised. SIGINT and
    SIGTERM interrupt a close() meanwhile: a flag that the finished tick loop no longer polls
    would leave a close() that blocks (joining a thread that never ends) unending."""
    from formation.signals import signals_interrupt

    for aid in sorted(controllers):
        controller = controllers[aid]
        if not isinstance(controller, UserController):
            continue
        try:
            with signals_interrupt():
                failure = controller.close()
        except KeyboardInterrupt:  # landed outside the user's close(), in ours around it
            failure = ControllerFailure(
                f"agent {aid}'s python controller's close() was interrupted", agent_id=aid)
        if failure is not None:
            on_failure(failure)


@contextmanager
def closed_if_raises(controllers: Mapping[int, Any]) -> Iterator[Mapping[int, Any]]:
    """A block that builds ``controllers`` (filling the mapping as it goes): if it raises,
    whatever it has built by then is closed (:func:`close_controllers`) before the exception
    leaves. The one owner of a build's controllers: a close called by hand on each way out of
    it missed some (a later agent's bad options, a port in use, a split-mode outer loop that
    could not be set up), and what the factories opened stayed open. A close() that raises
    meanwhile is dropped: the build's own error is the one to tell."""
    try:
        yield controllers
    except BaseException:
        close_controllers(controllers)
        raise


# How long, in all, a command waits at its end for the threads that its (user) controllers
# started and did not stop: a close() that signals its thread to stop may return before the
# thread has; one that never does must not keep the command from ending.
LINGERING_THREADS_WAIT_S = 2.0


def lingering_threads(before: Collection[threading.Thread], *,
                      wait_s: float = LINGERING_THREADS_WAIT_S) -> list[threading.Thread]:
    """Non-daemon threads alive now that were not in ``before``, after waiting up to
    ``wait_s`` in all for them to end (a Ctrl-C ends the wait). Python's exit joins every
    non-daemon thread, so one of these would keep the process from ever ending."""
    known = set(before)
    deadline = time.monotonic() + wait_s
    current = threading.current_thread()
    try:
        for thread in threading.enumerate():
            if thread in known or thread is current or thread.daemon:
                continue
            thread.join(max(0.0, deadline - time.monotonic()))
    except KeyboardInterrupt:
        pass
    return [t for t in threading.enumerate()
            if t not in known and t is not current and not t.daemon and t.is_alive()]


def say_lingering_threads(before: Collection[threading.Thread], who: str, after: str) -> bool:
    """Whether threads started since ``before`` (a python controller's, left running after its
    close()) are still there after :func:`lingering_threads`' wait; if so, says which on stderr
    as ``who`` ("formation run:"), still running that long after ``after``."""
    threads = lingering_threads(before)
    if threads:
        print(f"{who} not waiting for thread(s) {threads_text(threads)}, still running "
              f"{LINGERING_THREADS_WAIT_S:g} s after {after} (a python controller's close() "
              f"should stop the threads it started)", file=sys.stderr)
    return bool(threads)


def exit_leaving_threads(code: int) -> None:
    """Ends the process with ``code`` now, without joining its threads."""
    # Python's own exit joins every non-daemon thread, so a thread that never ends would
    # keep the process from ever exiting: os._exit skips that join (and atexit hooks). Every
    # file is closed by now (the run's log, its summary); only the standard streams are
    # buffered. Making the threads daemons instead is not possible once they have started.
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def threads_text(threads: Collection[threading.Thread]) -> str:
    """The threads by name and the line of code each is at now (its innermost frame outside
    the standard library), for the line that says they are left running."""
    frames = sys._current_frames()
    parts = []
    for thread in threads:
        where = ""
        frame = frames.get(thread.ident)
        if frame is not None:
            stack = traceback.extract_stack(frame)
            own = [f for f in stack if not _library_file(
                f.filename if f.filename.startswith("<") else os.path.realpath(f.filename))]
            f = (own or stack)[-1] if stack else None
            if f is not None:
                where = f" at {_shown_path(f.filename, None)}:{f.lineno} in {f.name}"
        parts.append(f"{thread.name!r}{where}")
    return ", ".join(parts)


def _code_dir(controller: Any) -> str | None:
    """The folder (real path, with a trailing separator) of the module that defines the
    controller's class: the user's own code and the modules beside it."""
    module = sys.modules.get(type(controller).__module__)
    file = getattr(module, "__file__", None)
    return os.path.join(os.path.dirname(os.path.realpath(file)), "") if file else None


def _shown_path(filename: str, code_dir: str | None) -> str:
    """``filename`` relative to the user's code folder, else to the import path entry that
    holds it (``json/decoder.py``, ``formation/frames.py``), else its name alone."""
    if filename.startswith("<"):
        return filename
    path = os.path.realpath(filename)
    if code_dir and path.startswith(code_dir):
        return os.path.relpath(path, code_dir)
    roots = [os.path.join(os.path.realpath(p), "") for p in sys.path if p]
    holding = [r for r in roots if path.startswith(r)]
    return os.path.relpath(path, max(holding, key=len)) if holding else os.path.basename(path)


def _library_file(real_path: str) -> bool:
    return real_path.startswith(_library_dirs()) or real_path.startswith("<")


@functools.lru_cache(maxsize=1)
def _library_dirs() -> tuple[str, ...]:
    """The standard library, installed packages (a distribution's dist-packages and the user
    site too, which sysconfig's purelib does not name), and this package (a controller calling
    the project's PID is located at its own line, not the PID's); real paths, so a symlinked
    checkout or import path is matched."""
    paths = [sysconfig.get_paths()[k] for k in ("stdlib", "platstdlib", "purelib", "platlib")]
    try:
        paths += site.getsitepackages() + [site.getusersitepackages()]
    except AttributeError:  # pragma: no cover - a virtualenv's old site module
        pass
    paths.append(str(Path(__file__).resolve().parents[1]))
    return tuple(sorted({os.path.join(os.path.realpath(p), "") for p in paths if p}))


def _as_doubles(out: ControllerOutput) -> tuple[ControllerOutput, str | None]:
    """``out`` with every number a float (a copy: the user's objects are left alone), or the
    problem with a number no double holds."""
    c = out.commands
    try:
        commands = Commands(float(c.airspeed_mps), float(c.turn_rate_rps), float(c.altitude_m))
    except (OverflowError, ValueError) as exc:
        return out, f"commands with a number no double holds ({exc})"
    internals = {}
    for k, v in out.internals.items():
        try:
            internals[k] = float(v)
        except (OverflowError, ValueError) as exc:
            return out, f"internals with a number no double holds ({_shown(k)}: {exc})"
    return ControllerOutput(commands, internals), None


def _too_many_values(internals: Mapping[str, float]) -> str | None:
    from formation.log import agent_values_limit

    limit = agent_values_limit()
    if len(internals) > limit:
        return (f"{len(internals)} internals: the log's state message holds at most {limit} "
                f"beside its own fields")
    return None


def output_problem(out: Any) -> str | None:
    """What makes ``out`` no ControllerOutput of numbers the simulator can fly and log."""
    if not isinstance(out, ControllerOutput):
        return f"a {type(out).__name__}, not a formation.interfaces.ControllerOutput"
    if not isinstance(out.commands, Commands):
        return f"commands as a {type(out.commands).__name__}, not a Commands"
    c = out.commands
    bad = [f"{name}={_shown(x)}" for name, x in (("airspeed_mps", c.airspeed_mps),
                                                  ("turn_rate_rps", c.turn_rate_rps),
                                                  ("altitude_m", c.altitude_m))
           if not isinstance(x, _NUMBERS)]
    if bad:
        return f"commands that are not all numbers ({', '.join(bad)})"
    if not isinstance(out.internals, Mapping):
        return f"internals as a {type(out.internals).__name__}, not a mapping of numbers"
    bad = [f"{_shown(k)}: {_shown(v)}" for k, v in out.internals.items()
           if not (isinstance(k, str) and isinstance(v, _NUMBERS))]
    if bad:
        return f"internals that are not name: number ({', '.join(bad[:3])})"
    return None


# what a controller may return for a number: Python's and numpy's real scalars (numpy's
# booleans are not numbers.Real, Python's are)
_NUMBERS = (numbers.Real, np.bool_)


def _shown(value: Any) -> str:
    """A value in a message the log keeps: a plain value's repr, else its type's name. An
    object's repr may hold its memory address (and a user module's name the hash of its path),
    so the same run logged different bytes every time."""
    if isinstance(value, (str, bytes, bool, int, float, type(None))):
        text = repr(value)
        return text if len(text) <= 40 else text[:37] + "..."
    return f"a {type(value).__name__}"
