"""The checks every command makes of a file it is about to write, before it starts work.

One place, so that each command refuses the same paths with the same words: a path that
names a folder, a device or a pipe (as root, ``run --out /dev/null`` replaced the system's
``/dev/null`` with a regular file), a path under a file, or one of the command's own inputs
(``run --out aircraft/ranger_ex/gains.yaml`` turned the airframe's gains into an MCAP log).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from formation.errors import ConfigError


def folder_path(text: str) -> Path:
    """An output folder option's value (argparse ``type=``). An empty one is refused: Path("")
    is ".", so ``--out "$OUT"`` with OUT unset wrote a sweep's table or a plot's figures into
    whatever folder the command ran in."""
    if text == "":
        import argparse

        raise argparse.ArgumentTypeError("an empty path: name a folder (. for this one)")
    return Path(text)


def check_output_file(path: Path, option: str | None,
                      inputs: Iterable[tuple[Path, str]] = ()) -> None:
    """ConfigError (bad input, naming ``path`` and ``option``) unless ``path`` can take a
    regular file written by this command. ``inputs``: (path, what) of the files the command
    reads, none of which it may replace."""
    try:
        _check(path, option, inputs)
    except OSError as exc:  # e.g. a name too long: stat() itself fails
        raise ConfigError(f"cannot use: {exc.strerror or exc}", source=str(path),
                          field=option) from None


def _check(path: Path, option: str | None, inputs: Iterable[tuple[Path, str]]) -> None:
    if str(path) == "" or path.name in ("", ".", "..") or path.is_dir():
        raise ConfigError("is a directory, not a file", source=str(path), field=option)
    if path.exists() and not path.is_file():
        raise ConfigError("exists and is not a regular file (a device or a pipe): refusing "
                          "to replace it", source=str(path), field=option)
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"{parent} is not a directory", source=str(path),
                                  field=option)
            break
    for source, what in inputs:
        if same_file(path, source):
            raise ConfigError(f"is {what}: refusing to overwrite it", source=str(path),
                              field=option)


def same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file (through links and ``..`` too)."""
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.abspath(a) == os.path.abspath(b)


def airframe_inputs(airframes: Iterable) -> list[tuple[Path, str]]:
    """(path, what) of every file the airframes' flights read (see
    :func:`formation.provenance.airframe_files`)."""
    from formation.provenance import airframe_files

    found = []
    for airframe in airframes:
        found += [(p, f"a file of the {airframe.name} airframe") for p in airframe_files(airframe)]
    return found
