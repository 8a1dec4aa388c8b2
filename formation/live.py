"""``--live [HOST:]PORT`` of ``formation run`` and ``formation fly``: the address a Foxglove
WebSocket server of the flight's log listens on (formation.log.FlightLog's ``live``), read
and checked before anything is built or written, and the URL an app opens for it."""

from __future__ import annotations

from formation.errors import ConfigError


def live_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` of ``--live``: (host, port), host 127.0.0.1 if not given (only this
    machine: a lab network reaches it with ``0.0.0.0``)."""
    host, sep, port_text = text.rpartition(":")
    host = host if sep else "127.0.0.1"
    if host.startswith("[") and host.endswith("]"):  # an IPv6 address, as in a URL: [::1]
        host = host[1:-1]
    elif ":" in host:
        # unbracketed, "::1" split into host ":" and port 1, or "fe80::1:8765" was a guess
        raise ConfigError(f"{text!r} is not [HOST:]PORT: an IPv6 host goes in brackets, "
                          f"[::1]:PORT", field="--live")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535 or not host:
        raise ConfigError(f"{text!r} is not [HOST:]PORT (a port 0-65535)", field="--live")
    return host, port


def live_url(address: tuple[str, int]) -> str:
    """The ``ws://`` URL a Foxglove app opens for ``address`` (an IPv6 host in brackets)."""
    host, port = address
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"


def layout_hint(agent_ids) -> str:
    """Where the Foxglove layout for a log of ``agent_ids`` is: the repository's
    ``foxglove/layout.json`` (for agents 1-3) when the package runs from a checkout, else the
    command that writes one (an installed package has no foxglove/ folder: the path named
    nothing outside the repository)."""
    from pathlib import Path

    ids = [int(a) for a in agent_ids]
    shipped = Path(__file__).resolve().parents[1] / "foxglove" / "layout.json"
    if ids == [1, 2, 3] and shipped.is_file():
        return f"layout {shipped}"
    return f"layout: python -m formation.layout {' '.join(map(str, ids))} > layout.json"


def check_listen(address: tuple[str, int]) -> tuple[str, int]:
    """``address`` with port 0 made a free port, or bad input, before anything is built or
    written, if it cannot be listened on (a port in use, a host not of this machine).

    Tried as the Foxglove SDK's server binds it (``TcpListener::bind("HOST:PORT")``): each
    address the host resolves to, in getaddrinfo's order, SO_REUSEADDR set, the first that
    binds taken. Only the first was tried, so for a host of two addresses (``localhost`` as
    ::1 and 127.0.0.1, as most hosts files have it) a port taken on, or an address missing
    from, the first was refused though the SDK would have served on the second."""
    import socket

    host, port = address
    error: OSError | None = None
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        infos, error = [], exc
    for family, _, _, _, sockaddr in infos:
        try:
            with socket.socket(family, socket.SOCK_STREAM) as sock:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind(sockaddr)
                return host, sock.getsockname()[1]
        except OSError as exc:
            error = exc  # the SDK says the last address's error, when none binds
    raise ConfigError(f"cannot listen on {host}:{port}: "
                      f"{getattr(error, 'strerror', None) or error or 'no address'}",
                      field="--live")
