"""`g1run` as a subprocess, and a wire tap for what it puts on rt/lowcmd (shared by the CLI tests)."""

from __future__ import annotations

import subprocess
import sys
import time

from g1runtime.transport import Role, Topic, open_transport
from tests.support.loopback import fresh_domain

PY = sys.executable


def g1run(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    """g1run in a subprocess; a mirror backend gets a fresh DDS domain of its own."""
    if "--backend" not in args or args[args.index("--backend") + 1] == "mujoco":
        if "--domain" not in args:
            args = (*args, "--domain", str(fresh_domain()))  # never reused: a leftover process cannot answer
    return subprocess.run([PY, "-m", "g1runtime.cli.run", *args], capture_output=True, text=True, timeout=timeout)


class LowCmdSpy:
    """A wire tap that records every LowCmd_ on the domain (no writer of the state topics)."""

    def __init__(self, domain: int):
        self.endpoint = open_transport("dds", Role.TAP, iface="lo", domain=domain)
        self.samples: list[tuple[float, bytes]] = []
        self.endpoint.add_listener(Topic.LOWCMD, lambda s: self.samples.append((time.monotonic(), s.data)))

    def close(self):
        self.endpoint.close()
