"""Remote e-stop with a keep-alive (like Spot's E-Stop endpoint): silence means stop.

An operator's e-stop device (a laptop, a phone app, a hand-held button) publishes on a zenoh key
at a steady rate. Any payload is a keep-alive that also releases the stop; the payload `stop`
requests DAMPING at once. The loop (not this module) decides when the keep-alive has *lapsed*:
no new beat across as many control ticks as it really ran in `estop_timeout_s`, so a stall of the
loop's own machine never looks like a lapse. Until the first beat arrives the e-stop is not
armed and the loop refuses to start the ramp or engage the policy.

The session listens on loopback only by default (`tcp/127.0.0.1:7449`, scouting off);
an e-stop device connects to it (through an SSH tunnel or a router on the robot's network).
"""

from __future__ import annotations

import logging
import threading
from typing import Protocol

log = logging.getLogger(__name__)

DEFAULT_ESTOP_ENDPOINT = "tcp/127.0.0.1:7449"
STOP_PAYLOAD = b"stop"


class EstopSource(Protocol):
    """What the loop reads every control tick (thread-safe, never blocks)."""

    @property
    def beats(self) -> int:
        """How many keep-alives have arrived so far (0: not armed yet)."""
        ...

    @property
    def stop_requested(self) -> bool:
        """Whether the latest message asked for a stop."""
        ...

    @property
    def name(self) -> str:
        """For fault messages, e.g. the zenoh key."""
        ...


class Heartbeat:
    """The bookkeeping behind an `EstopSource`: call `beat(payload)` from any thread."""

    def __init__(self, name: str):
        self._name = name
        self._beats = 0
        self._stop = False
        self._lock = threading.Lock()

    def beat(self, payload: bytes = b"") -> None:
        stop = payload.strip().lower() == STOP_PAYLOAD
        with self._lock:
            self._beats += 1
            if stop and not self._stop:
                log.warning("remote e-stop on %s: stop requested", self._name)
            self._stop = stop

    @property
    def beats(self) -> int:
        return self._beats

    @property
    def stop_requested(self) -> bool:
        return self._stop

    @property
    def name(self) -> str:
        return self._name


class ZenohEstop(Heartbeat):
    """A `Heartbeat` fed by a zenoh subscriber on `key`, on a session of its own."""

    def __init__(self, key: str, *, listen: tuple[str, ...] = (DEFAULT_ESTOP_ENDPOINT,), connect: tuple[str, ...] = ()):
        super().__init__(f"zenoh key '{key}'")
        import zenoh

        from g1runtime.transport.base import Role
        from g1runtime.transport.zenoh import ZenohConfig, session_config

        config = ZenohConfig(mode="peer", connect=tuple(connect), listen=tuple(listen))
        self._session = zenoh.open(session_config(config, Role.MONITOR))
        self._sub = self._session.declare_subscriber(key, zenoh.handlers.Callback(self._on_sample, indirect=False))

    def _on_sample(self, sample) -> None:
        self.beat(bytes(sample.payload.to_bytes()))

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()
