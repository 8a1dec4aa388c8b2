"""``run --live``'s address, after a hostile probe: an IPv6 host is given as in a URL,
``[::1]:PORT`` (it was looked up as the host name "[::1]" and refused; a bare "::1" was host
":" port 1), and the URL said is one a Foxglove app opens (ws://[::1]:PORT); a
``--log-writer process`` given with --live is refused, not silently replaced. check_listen
tries what the Foxglove SDK binds: every address of the host in turn, not only the first."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO, SCENARIOS, run_cli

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


@pytest.mark.parametrize("host", ["localhost", "127.0.0.1", "::1", "0.0.0.0",
                                  socket.gethostname()])
def test_a_port_the_sdk_serves_on_is_refused_and_free_after(host: str) -> None:
    import foxglove

    from formation.errors import ConfigError
    from formation.live import check_listen

    if ":" in host and not _ipv6_loopback():
        pytest.skip("no IPv6 loopback on this machine")
    server = foxglove.start_server(name="probe", host=host, port=0)
    port = server.port
    try:
        with pytest.raises(ConfigError, match="cannot listen"):
            check_listen((host, port))
    finally:
        server.stop()
    # the SDK's stop lets go of its listener on its own thread, a moment later
    deadline = time.monotonic() + 10.0
    while True:
        try:
            assert check_listen((host, port)) == (host, port)
            break
        except ConfigError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


# Run in a mount namespace of its own whose /etc/hosts gives localhost as ::1 then 127.0.0.1,
# as Debian's does (this machine's gives 127.0.0.1 only): the machine's file is left alone.
_TWO_ADDRESSES = """
import json, socket, foxglove
from formation.errors import ConfigError
from formation.live import check_listen

def served(port):
    try:
        foxglove.start_server(name="probe", host="localhost", port=port).stop()
        return True
    except Exception:
        return False

def checked(port):
    try:
        return check_listen(("localhost", port)) == ("localhost", port)
    except ConfigError:
        return False

order = [info[4][0] for info in socket.getaddrinfo("localhost", 0, type=socket.SOCK_STREAM)]
with socket.socket(socket.AF_INET6) as v6:
    v6.bind(("::1", 0))
    v6.listen()
    port = v6.getsockname()[1]
    one = {"check": checked(port)}
    with socket.socket(socket.AF_INET) as v4:
        v4.bind(("127.0.0.1", port))
        v4.listen()
        both = {"check": checked(port), "sdk": served(port)}
    # last: the SDK's stop lets go of its listener a moment later, not at once
    one["sdk"] = served(port)
print(json.dumps({"order": order, "v6_taken": one, "both_taken": both}))
"""


def test_a_port_taken_on_the_first_address_of_localhost_is_the_sdks_to_serve(
        tmp_path: Path) -> None:
    if not _ipv6_loopback():
        pytest.skip("no IPv6 loopback on this machine")
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        pytest.skip("needs root and unshare for a private /etc/hosts")
    hosts = tmp_path / "hosts"
    hosts.write_text("::1 localhost\n127.0.0.1 localhost\n")
    script = tmp_path / "probe.py"
    script.write_text(_TWO_ADDRESSES)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        ["unshare", "-m", "sh", "-c", 'mount --bind "$0" /etc/hosts || exit 77; exec "$1" "$2"',
         str(hosts), sys.executable, str(script)],
        capture_output=True, text=True, timeout=120, env=env)
    if proc.returncode == 77 or "unshare failed" in proc.stderr:
        pytest.skip(f"no private mount namespace here: {proc.stderr.strip()}")
    assert proc.returncode == 0, proc.stderr
    seen = json.loads(proc.stdout.splitlines()[-1])
    assert seen["order"] == ["::1", "127.0.0.1"], seen
    # ::1 taken: the SDK serves on 127.0.0.1, so the port is good (it was refused)
    assert seen["v6_taken"] == {"sdk": True, "check": True}, seen
    # both taken: neither can have it
    assert seen["both_taken"] == {"sdk": False, "check": False}, seen
