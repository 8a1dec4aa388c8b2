"""Helpers for the MAVLink tests: free loopback ports, the CLI as subprocesses, tlog reading."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

from pymavlink import mavutil

from conftest import REPO

LOOPBACK = "127.0.0.1"


def free_udp_port() -> int:
    # The kernel picks a port nobody holds; closing it leaves a tiny race another test
    # could win, which on loopback in one test session is acceptable.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def cli_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def formation_popen(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "formation", *args], cwd=REPO, env=cli_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def fly_argv() -> list[str]:
    return [sys.executable, "-m", "formation", "fly"]


def fly_popen(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(fly_argv() + args, cwd=REPO, env=cli_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def heard(conn, proc: subprocess.Popen, timeout_s: float) -> Iterator:
    """Every decodable message ``conn`` receives, until ``proc`` has exited and the link has
    gone quiet, or ``timeout_s`` of wall time have passed (a ground station's listening loop)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.2)
        if m is None:
            if proc.poll() is not None:
                return
            continue
        if m.get_type() != "BAD_DATA":
            yield m


def ground_station_hears(run_args: list[str], timeout_s: float = 60.0) -> tuple[int, str, list]:
    """``formation run RUN_ARGS`` with its telemetry sent (``--mavlink``) to a ground station
    listening on loopback: (its exit code, its stderr, every message the station heard)."""
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:{port}", source_system=255)
    sim = formation_popen(["run", *run_args, "--mavlink", f"udpout:{LOOPBACK}:{port}"])
    try:
        msgs = list(heard(gcs, sim, timeout_s))
        rc = sim.wait(timeout=30)
    finally:
        if sim.poll() is None:
            sim.kill()
        gcs.close()
    return rc, sim.stderr.read(), msgs


def read_tlog(path: Path) -> list:
    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            return out
        if m.get_type() != "BAD_DATA":
            out.append(m)
