"""Reading a file the user named: a scenario, a policy, a Dec-POMDP model.

Every reader goes through here so that what is not an input file gets a one-line reason
instead of a hang or the out-of-memory killer: a device (``/dev/zero`` read until memory ran
out), a named pipe nobody writes to (``open()`` waited for a writer for ever), or a file
larger than its kind can be. A pipe that is being written to is read as a file, so process
substitution (``formation run <(generate.py)``) keeps working.
"""

from __future__ import annotations

import fcntl
import os
import stat
from pathlib import Path


class InputFileError(ValueError):
    """Why ``path`` cannot be read as an input file; the caller names the file and raises
    its own error type (ConfigError, ModelError) with ``reason``."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _open(path: str | Path, *, pipes: bool) -> tuple[int, os.stat_result]:
    """An fd on ``path`` (blocking) and its stat; InputFileError for what is no file."""
    if str(path) == "":  # Path("") is the working folder: "is a directory", naming no file
        raise InputFileError("an empty path, not a file")
    try:
        # O_NONBLOCK: opening a named pipe for reading waits for a writer, for ever if none
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise InputFileError("file not found") from None
    except IsADirectoryError:
        raise InputFileError("is a directory, not a file") from None
    except OSError as exc:
        raise InputFileError(f"cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        mode = st.st_mode
        if stat.S_ISDIR(mode):
            raise InputFileError("is a directory, not a file")
        if stat.S_ISFIFO(mode) and pipes:
            fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        elif not stat.S_ISREG(mode):
            kind = ("a pipe" if stat.S_ISFIFO(mode) else
                    "a socket" if stat.S_ISSOCK(mode) else "a device")
            raise InputFileError(f"is {kind}, not a regular file")
    except BaseException:
        os.close(fd)
        raise
    return fd, st


def check_input(path: str | Path) -> None:
    """Raise InputFileError unless ``path`` is a regular file that can be opened (for a reader
    that opens it itself and seeks in it: numpy's ``.npz``)."""
    fd, _ = _open(path, pipes=False)
    os.close(fd)


def read_input(path: str | Path, max_bytes: int, *, what: str = "input file") -> bytes:
    """The bytes of ``path``, at most ``max_bytes`` (InputFileError beyond: ``what`` says what
    the file was to be)."""
    fd, st = _open(path, pipes=True)
    too_large = InputFileError(f"larger than {_size(max_bytes)}: not a {what}")
    if stat.S_ISREG(st.st_mode) and st.st_size > max_bytes:
        os.close(fd)
        raise too_large
    try:
        with os.fdopen(fd, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise InputFileError(f"cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise too_large
    if not data and stat.S_ISFIFO(st.st_mode):
        raise InputFileError("a pipe with nothing written to it, not a file")
    return data


def _size(n: int) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale and n % scale == 0:
            return f"{n // scale} {unit}"
    return f"{n} bytes"
