"""Zenoh transport on real zenoh over tcp/127.0.0.1: exposure and bad input (the shared contract:
tests/test_transport_contract.py)."""

from __future__ import annotations

import json

import pytest

from g1runtime.transport import Role, TransportError
from g1runtime.transport.zenoh import DEFAULT_ENDPOINT, ZenohConfig, open_zenoh, session_config
from tests.support.loopback import free_port, wait_for


def listening_addresses(port: int) -> set[str]:
    """Local addresses of TCP sockets in LISTEN state on `port` (from /proc/net/tcp{,6})."""
    found = set()
    for path in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(path).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, state = fields[1], fields[3]
            addr, port_hex = local.split(":")
            if state == "0A" and int(port_hex, 16) == port:
                found.add(addr)
    return found


def test_defaults_expose_nothing_beyond_loopback():
    robot, ctrl = ZenohConfig().endpoints(Role.ROBOT), ZenohConfig().endpoints(Role.CONTROLLER)
    assert robot == ((), (DEFAULT_ENDPOINT,)) and DEFAULT_ENDPOINT.startswith("tcp/127.0.0.1:")
    assert ctrl == ((DEFAULT_ENDPOINT,), ())
    cfg = session_config(ZenohConfig(), Role.ROBOT)
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == [DEFAULT_ENDPOINT]


def test_listening_socket_is_bound_to_loopback_only():
    port = free_port()
    with open_zenoh(Role.ROBOT, listen=[f"tcp/127.0.0.1:{port}"]):
        addresses = wait_for(lambda: listening_addresses(port), 5.0, "the listening socket")
    assert addresses == {"0100007F"}  # 127.0.0.1 in /proc/net/tcp's little-endian hex


@pytest.mark.parametrize(
    "bad, why",
    [
        ("127.0.0.1:7447", "no '<protocol>/' part"),
        ("tcp/127.0.0.1", "missing ':<port>'"),
        ("tcp/127.0.0.1:99999", "port '99999' is not a number"),
        ("tpc/127.0.0.1:7447", "unknown protocol 'tpc'"),
        ("tcp/300.0.0.1:7447", "'300.0.0.1' is not an IPv4 address"),
    ],
)
def test_endpoint_that_does_not_parse_is_named_with_the_expected_form(bad, why):
    expected = r"expected <protocol>/<host>:<port>, e\.g\. tcp/127\.0\.0\.1:7447"
    with pytest.raises(
        TransportError,
        match=rf"zenoh endpoint '{bad}' does not parse: .*"
        rf"{expected}",
    ) as info:
        open_zenoh(Role.CONTROLLER, connect=[bad])
    assert why in str(info.value)


def test_bad_mode_and_prefix_are_clear_errors():
    with pytest.raises(TransportError, match=r"zenoh mode 'router': expected one of peer, client"):
        open_zenoh(Role.CONTROLLER, mode="router")
    with pytest.raises(TransportError, match=r"key_prefix 'g1/\*\*'"):
        open_zenoh(Role.CONTROLLER, key_prefix="g1/**")
