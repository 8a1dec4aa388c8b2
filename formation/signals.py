"""Holding SIGINT/SIGTERM over a block that must not be cut off halfway."""

from __future__ import annotations

import signal
from contextlib import contextmanager
from typing import Iterator


class SignalHold:
    """The handler :func:`held_signals` installs: what it caught, in order. A run that begins
    inside the block finds it as the previous handler and takes a signal caught before it
    began as its own stop (``orchestrator._signals_to_flag``)."""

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
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, hold)
        except ValueError:  # not the main thread
            pass
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)  # None: set in C
        if not drop:
            for sig in dict.fromkeys(hold.caught):
                signal.raise_signal(sig)
