"""Shared test helpers: the repository layout and a way to run the real CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
def _shared() -> Path:
    """The project's read-only shared/ folder: CI lays a copy beside the clone."""
    for candidate in (os.environ.get("FORMATION_SHARED"), REPO.parent / "shared",
                      Path("/work/shared")):
        if candidate and (Path(candidate) / "dpomdp").is_dir():
            return Path(candidate)
    return REPO.parent / "shared"


SHARED = _shared()
DPOMDP_DIR = SHARED / "dpomdp"


def run_cli(args: list[str], *, cwd: Path | None = None, timeout: float = 600,
            env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m formation ARGS`` in a fresh interpreter, as a user would."""
    full_env = dict(os.environ)
    full_env["PYTHONPATH"] = str(REPO) + os.pathsep + full_env.get("PYTHONPATH", "")
    if env:
        full_env.update(env)
    return subprocess.run([sys.executable, "-m", "formation", *args], cwd=cwd or REPO,
                          capture_output=True, text=True, timeout=timeout, env=full_env)


def popen_cli_unread(args: list[str], *, cwd: Path | None = None) -> subprocess.Popen:
    """``python -m formation ARGS`` whose stdout and stderr readers have left before its
    first line (``formation ... 2>&1 | head -0``): both pipes closed at once."""
    full_env = dict(os.environ)
    full_env["PYTHONPATH"] = str(REPO) + os.pathsep + full_env.get("PYTHONPATH", "")
    proc = subprocess.Popen([sys.executable, "-m", "formation", *args], cwd=cwd or REPO,
                            env=full_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    proc.stderr.close()
    return proc


@pytest.fixture
def repo() -> Path:
    return REPO


def drawn_figures(log: Path, out: Path) -> list:
    """The five figures of ``log`` as ``formation plot`` draws them, still open (the caller
    closes them with matplotlib.pyplot.close)."""
    import matplotlib.pyplot as plt

    from formation.plot import make_figures, read_flight

    figures, close = [], plt.close
    plt.close = figures.append  # keep each drawn figure to look at it
    try:
        make_figures(read_flight(log), out)
    finally:
        plt.close = close
    return figures
