"""The command's standard streams, whose reader may leave before the command has ended.

``formation sweep ... 2>&1 | head -1`` closes the pipe after one line. Python ignores SIGPIPE,
so the next write raises BrokenPipeError wherever it happens to be: a progress line in the
middle of a sweep abandoned its runs, wrote no table and exited 0. The lines only tell of the
work; the files (logs, summaries, tables, policies) are its product, and the exit code says
how the work went. So a stream whose reader has left is pointed at /dev/null and the command
goes on.
"""

from __future__ import annotations

import os
import sys
from typing import Any, TextIO


def point_at_devnull(stream: TextIO) -> None:
    """Point ``stream``'s file descriptor at /dev/null: what it still buffers, and whatever is
    written to it later, goes nowhere instead of failing again (at exit, too)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, stream.fileno())
        finally:
            os.close(devnull)
    except (OSError, ValueError, AttributeError):   # no descriptor to point anywhere
        pass


class ReaderSafeStream:
    """A text stream whose writes and flushes outlive their reader (see the module)."""

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream

    @property
    def wrapped(self) -> TextIO:
        return self._stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            point_at_devnull(self._stream)
            return len(text)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            point_at_devnull(self._stream)
            try:   # the buffer now drains into /dev/null
                self._stream.flush()
            except OSError:
                pass

    def __getattr__(self, name: str) -> Any:   # fileno, isatty, encoding, buffer, ...
        return getattr(self._stream, name)


def guard_standard_streams() -> None:
    """Make ``sys.stdout`` and ``sys.stderr`` reader-safe for the rest of the process."""
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is not None and not isinstance(stream, ReaderSafeStream):
            setattr(sys, name, ReaderSafeStream(stream))
