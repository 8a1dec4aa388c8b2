"""Endpoints that cannot be opened leave no socket behind (real sockets on loopback)."""

from __future__ import annotations

import gc
import warnings

import pytest

from conftest import SCENARIOS
from mavlink_support import LOOPBACK, free_udp_port
from formation.errors import ConfigError
from formation.mavlink.transport import Transport, parse_endpoint


def _unclosed_sockets(action) -> list[str]:
    """Run ``action`` (which must raise ConfigError) and return the ResourceWarnings of the
    sockets it let go of unclosed."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        with pytest.raises(ConfigError):
            action()
        gc.collect()   # the traceback held the leaked socket; let it be collected here
    return [str(w.message) for w in caught if issubclass(w.category, ResourceWarning)
            and "socket" in str(w.message)]


@pytest.mark.parametrize("scheme", ["udpin", "tcpin"])
def test_a_port_in_use_leaves_no_socket_open(scheme):
    endpoint = parse_endpoint(f"{scheme}:{LOOPBACK}:{free_udp_port()}")
    held = Transport(endpoint)
    try:   # (SO_REUSEADDR on tcpin does not let a second listener bind a listening port)
        leaked = _unclosed_sockets(lambda: Transport(endpoint))
    finally:
        held.close()
    assert leaked == []


def test_run_closes_its_mavlink_endpoint_when_the_vehicles_one_cannot_open():
    from formation.commands.run import apply_overrides
    from formation.mavlink.telemetry import build_live
    from formation.scenario import load_scenario

    loaded = apply_overrides(load_scenario(SCENARIOS / "sine_pid.yaml"), seed=None,
                             duration_s=1.0)
    port = free_udp_port()
    # the same port twice: the second bind fails after the first socket is open
    leaked = _unclosed_sockets(lambda: build_live(
        loaded, mavlink_endpoints=[f"udpin:{LOOPBACK}:{port}"],
        vehicles_endpoint=f"udpin:{LOOPBACK}:{port}", realtime_factor=1.0))
    assert leaked == []
