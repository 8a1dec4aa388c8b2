"""formation.signals: the one place that installs SIGINT/SIGTERM handlers over a block.

Real signals sent to this process; each test puts its own recording handler in place first, so
a failure cannot leave the test session's handlers changed."""

from __future__ import annotations

import os
import signal
from contextlib import contextmanager
from typing import Iterator

import pytest

from formation.signals import StopFlag, held_signals, signals_to_flag


@contextmanager
def _recording() -> Iterator[list[int]]:
    """A handler for both signals that records them, and the session's handlers after."""
    got: list[int] = []
    previous = {sig: signal.signal(sig, lambda s, _f: got.append(s))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield got
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def test_held_signals_take_effect_after_the_block_even_when_it_raises() -> None:
    with _recording() as got:
        outer = signal.getsignal(signal.SIGTERM)
        with pytest.raises(ValueError), held_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGINT)
            assert got == []  # held while the block runs
            raise ValueError("the block failed")
        assert got == [signal.SIGTERM, signal.SIGINT]
        assert signal.getsignal(signal.SIGTERM) is outer


def test_held_signals_dropped_when_asked() -> None:
    with _recording() as got:
        with held_signals(drop=True):
            os.kill(os.getpid(), signal.SIGINT)
        assert got == []


def test_signals_to_flag_sets_the_flag_and_restores_the_handlers() -> None:
    with _recording() as got:
        outer = signal.getsignal(signal.SIGINT)
        flag = StopFlag()
        with signals_to_flag(flag):
            assert not flag.is_set()
            os.kill(os.getpid(), signal.SIGTERM)
            assert flag.signal_name == "SIGTERM"
        assert got == [] and signal.getsignal(signal.SIGINT) is outer


def test_a_signal_held_before_the_flag_block_is_the_flag_s_and_not_raised_again() -> None:
    with _recording() as got:
        flag = StopFlag()
        with held_signals():
            os.kill(os.getpid(), signal.SIGINT)
            with signals_to_flag(flag):
                assert flag.signal_name == "SIGINT"
        assert got == []  # taken by the flag, so the hold's end has nothing to raise
