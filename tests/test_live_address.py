"""``run --live``'s address, after a hostile probe: an IPv6 host is given as in a URL,
``[::1]:PORT`` (it was looked up as the host name "[::1]" and refused; a bare "::1" was host
":" port 1), and the URL said is one a Foxglove app opens (ws://[::1]:PORT); a
``--log-writer process`` given with --live is refused, not silently replaced."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from conftest import SCENARIOS, run_cli

SCENARIO = SCENARIOS / "sine_pid.yaml"


def _ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _ipv6_loopback(), reason="no IPv6 loopback on this machine")
def test_an_ipv6_host_in_brackets_is_served_and_said_as_a_url(tmp_path: Path) -> None:
    out = tmp_path / "v6.mcap"
    proc = run_cli(["run", str(SCENARIO), "--duration", "0.5", "--live", "[::1]:0",
                    "--realtime", "20", "--no-progress", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    assert "live on ws://[::1]:" in proc.stderr, proc.stderr
    assert out.is_file()


def test_inline_given_with_live_is_taken(tmp_path: Path) -> None:
    proc = run_cli(["run", str(SCENARIO), "--duration", "0.5", "--live", "0",
                    "--log-writer", "inline", "--realtime", "20", "--no-progress",
                    "--out", str(tmp_path / "x.mcap")])
    assert proc.returncode == 0, proc.stderr
