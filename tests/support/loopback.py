"""Loopback test plumbing: unique DDS domains, free ports, and waiting that tolerates VM stalls."""

from __future__ import annotations

import random
import socket
import time

_domains = iter(random.sample(range(1, 100), 99))
"""Below the range a g1run or g1bench that starts its own mirror picks from (100 and up): never the same."""


def wait_for(predicate, timeout_s: float = 15.0, what: str = "condition"):
    """Poll `predicate` until truthy (generous: the VM stalls ~150 ms every ~9 s)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.005)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def publish_until(wire, topic, data, predicate, what, timeout_s: float = 15.0):
    """Publish `data` repeatedly until `predicate()` holds (discovery, dropped samples)."""
    def step():
        wire.publish(topic, data)
        return predicate()
    return wait_for(step, timeout_s, what)


def fresh_domain() -> int:
    """A DDS domain id in 1..99 not used before in this test session (0 is the robot's)."""
    return next(_domains)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# A config written like the one Unitree's SDK generates for a named interface (without its
# tracing side effect): the interface only, default multicast, no peers.
SDK_STYLE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<CycloneDDS><Domain Id="any"><General><Interfaces>
  <NetworkInterface name="lo" priority="default" multicast="default"/>
</Interfaces></General></Domain></CycloneDDS>"""
