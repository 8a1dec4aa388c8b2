"""SIGINT/SIGTERM: one place that installs handlers for them over a block and restores the
previous ones, used to hold them over a block that must not be cut off halfway
(:func:`held_signals`), to turn them into a flag that a loop polls (:func:`signals_to_flag`) and
to let them interrupt a call that may block (:func:`signals_interrupt`)."""

from __future__ import annotations

import signal
from contextlib import contextmanager
from typing import Callable, Iterator

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def _installed(handler: Callable) -> Iterator[dict]:
    """``handler`` for SIGINT and SIGTERM over the block, the previous handlers after it; yields
    them. Outside the main thread signals are not ours to handle, and nothing is installed."""
    previous = {}
    for sig in _STOP_SIGNALS:
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread
            pass
    try:
        yield previous
    finally:
        for sig, old in previous.items():
            signal.signal(sig, signal.SIG_DFL if old is None else old)  # None: set in C


class StopFlag:
    """The handler :func:`signals_to_flag` installs: the name of the last signal caught."""

    def __init__(self) -> None:
        self.signal_name: str | None = None

    def __call__(self, signum, _frame) -> None:
        self.signal_name = signal.Signals(signum).name

    def is_set(self) -> bool:
        return self.signal_name is not None


class StopThenInterrupt(StopFlag):
    """A :class:`StopFlag` for a long computation that polls it now and then (``formation
    solve``): the first signal asks it to stop at its next check and keep what it has; a
    second one, when that is too long in coming, raises KeyboardInterrupt where the program is,
    as a Ctrl-C does by default."""

    def __call__(self, signum, frame) -> None:
        if self.is_set():
            raise KeyboardInterrupt
        super().__call__(signum, frame)


class SignalHold:
    """The handler :func:`held_signals` installs: what it caught, in order. A run that begins
    inside the block finds it as the previous handler and takes a signal caught before it
    began as its own stop (:func:`signals_to_flag`)."""

    def __init__(self) -> None:
        self.caught: list[int] = []

    def __call__(self, signum, _frame) -> None:
        self.caught.append(signum)


@contextmanager
def held_signals(*, drop: bool = False) -> Iterator[None]:
    """SIGINT/SIGTERM wait until the block ends, then take effect as they would have; with
    ``drop`` (the command is already ending as interrupted) they have had theirs and are
    dropped.

    Used where a signal landing halfway did harm: a run and the steps that put its outputs in
    place (one arriving after the run's own handlers were gone, before its log was renamed,
    left a ``.partial`` file; a sweep's parent SIGTERMs its workers right after a Ctrl-C), and
    Ray's shutdown (cut off by a second Ctrl-C, it left Ray's agents running). Outside the
    main thread signals are not ours to handle, and nothing is held."""
    hold = SignalHold()
    try:
        with _installed(hold):
            yield
    finally:
        if not drop:
            for sig in dict.fromkeys(hold.caught):
                signal.raise_signal(sig)


@contextmanager
def signals_to_flag(flag: StopFlag) -> Iterator[None]:
    """SIGINT/SIGTERM set ``flag`` over the block, so that a loop ends cleanly where it polls
    it instead of being killed mid-write. A signal that :func:`held_signals` caught before the
    block began (a run started inside a hold) is taken as the flag's own."""
    with _installed(flag) as previous:
        for hold in previous.values():
            if isinstance(hold, SignalHold) and hold.caught:
                flag(hold.caught[-1], None)
                hold.caught.clear()
        yield


def _interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


@contextmanager
def signals_interrupt() -> Iterator[None]:
    """SIGINT/SIGTERM raise KeyboardInterrupt over the block, as a Ctrl-C does by default:
    for a call of the user's that may block (a controller's ``close()`` joining a thread that
    never ends) where a flag would be polled by nobody. Outside the main thread nothing is
    installed."""
    with _installed(_interrupt):
        yield


def sigterm_unclaimed(handler: object) -> bool:
    """Whether a SIGTERM ``handler`` is no caller's own: the default (the process ends on the
    spot) or :func:`sigterm_as_ctrl_c`'s, which the command line sets for every command. A
    block that handles SIGTERM itself (a sweep's worker pool) may then take it over."""
    return handler is signal.SIG_DFL or handler is _interrupt


@contextmanager
def sigterm_as_ctrl_c() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt over the block, as SIGINT does by default: the command
    line's setting, so that a SIGTERM before a run's handlers are installed (loading,
    trimming) or after they are gone ends the command as ``interrupted``, exit 130, as one
    during the run does, not silently with 143. A SIGTERM the parent had this process ignore
    stays ignored; outside the main thread nothing is installed."""
    previous = None
    try:
        if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            previous = signal.signal(signal.SIGTERM, _interrupt)
    except ValueError:  # not the main thread
        pass
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
