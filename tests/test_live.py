"""``formation run --live``: a real Foxglove WebSocket client (the ``websockets`` package
speaking the SDK's ``foxglove.sdk.v1`` protocol) subscribes while the flight flies. Every
message it receives is one the MCAP log holds, byte for byte at the same log time (the log
read back with the mcap reader), and decodes against the schema the server advertised
(google.protobuf, from the advertised FileDescriptorSet). Bad --live input is one line, exit
2, nothing written."""

from __future__ import annotations

import base64
import json
import math
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO, SCENARIOS, run_cli

SCENARIO = SCENARIOS / "sine_pid.yaml"
TOPICS = ("/uav1/state", "/uav2/tf", "/scene", "/events")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _connect(url: str, proc: subprocess.Popen, deadline_s: float = 60.0):
    import websockets.sync.client as client

    deadline = time.monotonic() + deadline_s
    while True:
        try:
            return client.connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=5)
        except OSError:   # not listening yet: the simulator is still trimming its aircraft
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the live server never came up"
            time.sleep(0.05)


def _message_class(channel: dict):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def _logged(path: Path) -> dict[str, set[tuple[int, bytes]]]:
    from mcap.reader import make_reader

    out: dict[str, set[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, set()).add((message.log_time, message.data))
    return out


def test_a_foxglove_client_sees_the_flight_as_it_is_logged(tmp_path: Path) -> None:
    from websockets.exceptions import ConnectionClosed

    port = _free_port()
    out = tmp_path / "live.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # 6 s of flight paced at 3x: 2 s of wall time to connect and watch
    proc = subprocess.Popen([sys.executable, "-m", "formation", "run", str(SCENARIO),
                             "--duration", "6", "--live", f"127.0.0.1:{port}", "--realtime",
                             "3", "--no-progress", "--out", str(out)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    channels: dict[str, dict] = {}
    received: dict[str, list[tuple[int, bytes]]] = {t: [] for t in TOPICS}
    try:
        ws = _connect(f"ws://127.0.0.1:{port}", proc)
        with ws:
            while not all(t in channels for t in TOPICS):
                message = ws.recv(timeout=30)
                if isinstance(message, str) and json.loads(message)["op"] == "advertise":
                    channels.update((c["topic"], c) for c in json.loads(message)["channels"])
            by_id = {}
            for sub_id, topic in enumerate(TOPICS, start=1):
                by_id[sub_id] = topic
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": channels[t]["id"]} for i, t in by_id.items()]}))
            try:
                while True:   # until the run ends and its server closes the connection
                    message = ws.recv(timeout=60)
                    if isinstance(message, bytes) and message[0] == 0x01:  # message data
                        sub_id, log_time_ns = struct.unpack_from("<IQ", message, 1)
                        received[by_id[sub_id]].append((log_time_ns, message[13:]))
            except ConnectionClosed:
                pass
    finally:
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert f"live on ws://127.0.0.1:{port}" in stderr
    # the layout by a path that exists (it said "foxglove/layout.json", relative to nothing)
    assert f"layout {REPO / 'foxglove' / 'layout.json'})" in stderr, stderr
    logged = _logged(out)
    for topic in ("/uav1/state", "/uav2/tf", "/scene"):
        items = received[topic]
        assert len(items) >= 10, (topic, len(items))
        assert [t for t, _ in items] == sorted(t for t, _ in items), topic  # in time order
        missing = [t for t, data in items if (t, data) not in logged[topic]]
        assert not missing, (topic, len(missing), len(items))
    # events heard are the log's (the last, the log's close, may be cut off by the server's
    # stop: under load it was)
    assert all(data in {d for _, d in logged["/events"]} for _, data in received["/events"])
    state = _message_class(channels["/uav1/state"]).FromString(received["/uav1/state"][-1][1])
    assert 0.0 < state.time_s <= 6.0 and math.isfinite(state.true_north_m)
    assert state.time_s == pytest.approx(received["/uav1/state"][-1][0] / 1e9
                                         - _start_s(out), abs=1e-6)


def _start_s(log: Path) -> float:
    """The log's time base (the scenario's start_time_utc), in s since the epoch."""
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        first = next(make_reader(f).iter_messages(topics=["/uav1/state"]))
    return first[2].log_time / 1e9   # its first state is at t = 0 s


def test_the_log_is_the_one_written_without_live(tmp_path: Path) -> None:
    live, plain = tmp_path / "live.mcap", tmp_path / "plain.mcap"
    proc = run_cli(["run", str(SCENARIO), "--duration", "1", "--live", "0", "--realtime",
                    "20", "--no-progress", "--out", str(live)])
    assert proc.returncode == 0, proc.stderr
    proc = run_cli(["run", str(SCENARIO), "--duration", "1", "--log-writer", "inline",
                    "--no-progress", "--out", str(plain)])
    assert proc.returncode == 0, proc.stderr
    assert live.read_bytes() == plain.read_bytes()


@pytest.mark.parametrize("live, extra, expected", [
    ("99999", [], "--live: '99999' is not [HOST:]PORT (a port 0-65535)"),
    ("here:", [], "--live: 'here:' is not [HOST:]PORT"),
    ("8765", ["--no-log"], "--live: streams the log as it is written: leave out --no-log"),
    ("TAKEN", [], "cannot listen on 127.0.0.1:"),
    ("::1", [], "--live: '::1' is not [HOST:]PORT: an IPv6 host goes in brackets"),
    ("::1:8765", [], "an IPv6 host goes in brackets, [::1]:PORT"),
    ("0", ["--log-writer", "process"],
     "--live: writes the log inline, as it streams it: leave out --log-writer process"),
])
def test_bad_live_input_is_one_line_exit_2_nothing_written(tmp_path, live, extra,
                                                           expected) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        if live == "TAKEN":
            live = str(taken.getsockname()[1])
        out = tmp_path / "logs" / "x.mcap"
        proc = run_cli(["run", str(SCENARIO), "--duration", "1", "--live", live, *extra,
                        "--out", str(out)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in proc.stderr, lines
    assert not (tmp_path / "logs").exists()


def test_the_layout_hint_of_another_fleet_is_the_command_that_writes_its_layout() -> None:
    """The shipped layout is for agents 1-3; for another fleet (or an installed package, which
    has no foxglove/ folder) the hint is the command that writes one."""
    from formation.live import layout_hint

    assert layout_hint([1, 2, 3, 4, 5]) == \
        "layout: python -m formation.layout 1 2 3 4 5 > layout.json"
    assert layout_hint([1, 2, 3]) == f"layout {REPO / 'foxglove' / 'layout.json'}"

