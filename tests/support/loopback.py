"""Loopback test plumbing: unique DDS domains, free ports, and waiting that tolerates VM stalls."""

from __future__ import annotations

import socket
import time
from pathlib import Path

from g1runtime.transport.dds_domains import TEST_DOMAINS, private_domain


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
    """A free DDS domain id in TEST_DOMAINS, claimed until the suite ends: no other test, run or program on
    this machine is on it (g1runtime.transport.dds_domains), and no later test of this session gets it."""
    return private_domain(*TEST_DOMAINS)


def unused_display() -> str:
    """An X display name (":N") no X server on this machine has: no lock file, no socket file and nothing
    listening on its abstract socket (where Xvfb and Xorg listen on Linux)."""
    for n in range(90, 1000):
        if Path(f"/tmp/.X{n}-lock").exists() or Path(f"/tmp/.X11-unix/X{n}").exists():
            continue
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
            try:
                probe.connect(f"\0/tmp/.X11-unix/X{n}")
            except OSError:
                return f":{n}"
    raise RuntimeError("every X display :90..:999 is in use")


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
