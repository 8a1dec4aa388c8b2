"""MAVLink endpoints: ``udpin:H:P``, ``udpout:H:P``, ``tcp:H:P``, ``tcpin:H:P``.

The names follow MAVProxy/pymavlink so a command line reads the same on both sides:

- ``udpin``  bind HOST:PORT and answer every peer heard in the last ``PEER_TIMEOUT_S``
  (a ground station or companion computer that sends to us first);
- ``udpout`` send to HOST:PORT from an ephemeral port; replies come back on that port;
- ``tcp``    connect to HOST:PORT (reconnects every ``TCP_RETRY_S`` while the peer is away);
- ``tcpin``  listen on HOST:PORT and serve every client that connects.

Every socket is non-blocking. ``send`` never waits: a datagram the kernel will not take now
is dropped and counted, a TCP peer that stops reading has its backlog capped (whole writes
are dropped, never part of one, so the byte stream stays parseable). ``receive`` drains at
most ``MAX_READS_PER_POLL`` reads per call, so a flood costs the caller a bounded slice of
one tick, never a stall.
"""

from __future__ import annotations

import errno
import socket
import time
from dataclasses import dataclass

from formation.errors import ConfigError

SCHEMES = ("udpin", "udpout", "tcp", "tcpin")
PEER_TIMEOUT_S = 10.0
TCP_RETRY_S = 1.0
TCP_BACKLOG_MAX_BYTES = 64 * 1024
MAX_READS_PER_POLL = 256
_READ_BYTES = 65536
# Errors a non-blocking send/recv may report that mean "not now" or "nobody there", never
# a reason to stop the simulation: the peer may simply not be listening yet.
_TRANSIENT = (BlockingIOError, InterruptedError, ConnectionRefusedError, ConnectionResetError)


@dataclass(frozen=True)
class Endpoint:
    scheme: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_endpoint(text: str, *, option: str = "endpoint") -> Endpoint:
    """``SCHEME:HOST:PORT`` -> Endpoint; any mistake: a one-line ConfigError naming ``option``."""
    raw = str(text).strip()
    parts = raw.split(":")
    if len(parts) != 3:
        raise ConfigError(f"{raw!r} is not SCHEME:HOST:PORT (scheme one of {', '.join(SCHEMES)}, "
                          "e.g. udpout:127.0.0.1:14550)", field=option)
    scheme, host, port_text = (p.strip() for p in parts)
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        raise ConfigError(f"{raw!r}: unknown scheme {scheme!r} (use one of {', '.join(SCHEMES)})",
                          field=option)
    if not host:
        raise ConfigError(f"{raw!r}: empty host", field=option)
    try:
        port = int(port_text, 10)
    except ValueError:
        raise ConfigError(f"{raw!r}: port {port_text!r} is not a number", field=option) from None
    # 0 would let the kernel pick a port nobody on the other side knows
    if not 1 <= port <= 65535:
        raise ConfigError(f"{raw!r}: port {port} out of range 1..65535", field=option)
    return Endpoint(scheme, host, port)


def resolve(endpoint: Endpoint, *, option: str = "endpoint") -> tuple[str, int]:
    """IPv4 address of the endpoint's host (names are looked up once, at start-up)."""
    try:
        infos = socket.getaddrinfo(endpoint.host, endpoint.port, socket.AF_INET)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"{endpoint}: cannot resolve host {endpoint.host!r} ({exc})",
                          field=option) from None
    return infos[0][4][0], endpoint.port


def open_transports(endpoints: list[tuple[Endpoint, str]]) -> list[Transport]:
    """One Transport per (endpoint, option), in order. If one cannot be opened (a port in
    use, or given twice), those opened before it are closed before the ConfigError leaves:
    the caller has no list to close them from."""
    opened: list[Transport] = []
    try:
        for endpoint, option in endpoints:
            opened.append(Transport(endpoint, option=option))
    except BaseException:
        for t in opened:
            t.close()
        raise
    return opened


class Transport:
    """A non-blocking MAVLink byte pipe. ``receive`` yields (peer, bytes) pairs so the caller
    can keep one parser per peer (two senders' half-frames must never be spliced)."""

    def __init__(self, endpoint: Endpoint, *, option: str = "endpoint") -> None:
        self.endpoint = endpoint
        self.address = resolve(endpoint, option=option)
        self.tx_dropped = 0
        self.rx_bytes = 0
        self._peers: dict[object, float] = {}  # udpin: address -> last heard (monotonic)
        self._clients: dict[object, tuple[socket.socket, bytearray]] = {}  # tcp streams
        self._listener: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._next_connect_s = 0.0
        self.closed = False
        scheme = endpoint.scheme
        s: socket.socket | None = None
        try:
            if scheme in ("udpin", "udpout"):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setblocking(False)
                if scheme == "udpin":
                    # no SO_REUSEADDR: on Linux it would let a second simulator bind the same
                    # UDP port and silently take the companion's packets
                    s.bind(self.address)
                self._udp = s
            elif scheme == "tcpin":
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.setblocking(False)
                s.bind(self.address)
                s.listen(4)
                self._listener = s
            else:
                self._connect()
        except OSError as exc:
            if s is not None:   # a port in use: the socket that could not bind stays ours
                s.close()
            raise ConfigError(f"{endpoint}: {exc.strerror or exc}", field=option) from None

    # ------------------------------------------------------------------ tcp plumbing
    def _connect(self) -> None:
        self._next_connect_s = time.monotonic() + TCP_RETRY_S
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        err = s.connect_ex(self.address)
        if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            s.close()
            return
        self._clients["server"] = (s, bytearray())

    def _drop_client(self, key) -> None:
        s, _ = self._clients.pop(key)
        s.close()

    def fileno_list(self) -> list[int]:
        """Sockets to wait on with select() (the fly loop sleeps on these)."""
        socks = [self._udp, self._listener] + [c[0] for c in self._clients.values()]
        return [s.fileno() for s in socks if s is not None]

    # ------------------------------------------------------------------ I/O
    def send(self, data: bytes) -> None:
        if not data or self.closed:  # e.g. an event reported after the run closed us
            return
        if self._udp is not None:
            if self.endpoint.scheme == "udpout":
                targets = [self.address]
            else:
                now = time.monotonic()
                targets = [a for a, seen in self._peers.items() if now - seen < PEER_TIMEOUT_S]
            for addr in targets:
                try:
                    self._udp.sendto(data, addr)
                except OSError:
                    # not now (EAGAIN, ENOBUFS under a burst), nobody there (ECONNREFUSED),
                    # no route: the datagram is lost, as on a radio; the simulation flies on
                    self.tx_dropped += 1
            return
        if self.endpoint.scheme == "tcp" and "server" not in self._clients and \
                time.monotonic() >= self._next_connect_s:
            self._connect()
        for key in list(self._clients):
            s, backlog = self._clients[key]
            if len(backlog) + len(data) > TCP_BACKLOG_MAX_BYTES:
                self.tx_dropped += 1  # the peer stopped reading; whole write dropped
                continue
            backlog += data
            self._flush(key)

    def _flush(self, key) -> None:
        s, backlog = self._clients[key]
        try:
            n = s.send(backlog)
            del backlog[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop_client(key)

    def receive(self, max_reads: int = MAX_READS_PER_POLL) -> list[tuple[object, bytes]]:
        out: list[tuple[object, bytes]] = []
        if self.closed:
            return out
        if self._udp is not None:
            now = time.monotonic()
            for _ in range(max_reads):
                try:
                    data, addr = self._udp.recvfrom(_READ_BYTES)
                except _TRANSIENT:
                    break
                except OSError:
                    break
                if self.endpoint.scheme == "udpin":
                    self._peers[addr] = now
                self.rx_bytes += len(data)
                out.append((addr, data))
            return out
        if self._listener is not None:
            for _ in range(4):
                try:
                    s, addr = self._listener.accept()
                except (BlockingIOError, InterruptedError, OSError):
                    break
                s.setblocking(False)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._clients[addr] = (s, bytearray())
        elif "server" not in self._clients and time.monotonic() >= self._next_connect_s:
            self._connect()
        for key in list(self._clients):
            s, backlog = self._clients[key]
            if backlog:
                self._flush(key)
                if key not in self._clients:
                    continue
            for _ in range(max(1, max_reads // max(1, len(self._clients)))):
                try:
                    data = s.recv(_READ_BYTES)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop_client(key)
                    break
                if not data:  # orderly close
                    self._drop_client(key)
                    break
                self.rx_bytes += len(data)
                out.append((key, data))
        return out

    def close(self) -> None:
        self.closed = True
        for key in list(self._clients):
            self._drop_client(key)
        for s in (self._udp, self._listener):
            if s is not None:
                s.close()
        self._udp = self._listener = None
