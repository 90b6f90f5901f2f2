"""In-process transport: the same `Transport` interface with synchronous delivery.

For lockstep simulation and deterministic tests: `publish` stores the bytes in the subscribers'
slots and runs their listeners *before it returns*, in the publisher's thread, so a test or a
lockstep simulator knows that after `publish` the other side has the sample. No threads, no
sockets, no timing.

    bus = InprocBus()
    ctrl, robot = bus.endpoint(Role.CONTROLLER), bus.endpoint(Role.ROBOT)
    ctrl.publish(Topic.LOWCMD, cmd_bytes)
    robot.latest(Topic.LOWCMD).data == cmd_bytes
"""

from __future__ import annotations

import os
import socket
import threading
import time

from g1runtime.transport.base import EndpointBase, Role, Topic, WriterInfo


class InprocBus:
    """The shared medium of in-process endpoints: a sample published on one endpoint reaches
    every other open endpoint of the bus that subscribes to that topic."""

    def __init__(self, *, clock_ns=time.monotonic_ns):
        """`clock_ns` stamps `Sample.t_recv_ns`; pass a fake clock for deterministic tests."""
        self._clock_ns = clock_ns
        self._host = socket.gethostname()
        self._lock = threading.Lock()
        self._subscribers: dict[Topic, tuple[InprocEndpoint, ...]] = {t: () for t in Topic}
        self._publishers: dict[Topic, tuple[InprocEndpoint, ...]] = {t: () for t in Topic}
        self._count = 0

    def endpoint(self, role: Role, *, tag: str = "") -> InprocEndpoint:
        """A new endpoint of `role` on this bus (close it, or use it with `with`); `tag` is what
        its writers say they are (`Transport.writers`)."""
        with self._lock:
            self._count += 1
            ep = InprocEndpoint(self, role, name=f"inproc#{self._count}", tag=tag)
            for topic in ep._slots:
                self._subscribers[topic] = (*self._subscribers[topic], ep)
            for topic in ep._publishes:
                self._publishers[topic] = (*self._publishers[topic], ep)
        return ep

    def _writers(self, asking: InprocEndpoint, topic: Topic) -> tuple[WriterInfo, ...]:
        return tuple(
            WriterInfo(writer_id=ep.name, participant=ep.name, tag=ep.tag, host=self._host, pid=os.getpid())
            for ep in self._publishers[topic]
            if ep is not asking
        )

    def _deliver(self, sender: InprocEndpoint, topic: Topic, data: bytes) -> None:
        t_ns = self._clock_ns()
        for ep in self._subscribers[topic]:  # a tuple snapshot: endpoints may close concurrently
            if ep is not sender and not ep._closed:
                ep._slots[topic].put(data, t_ns)

    def _remove(self, ep: InprocEndpoint) -> None:
        with self._lock:
            for topic in ep._slots:
                self._subscribers[topic] = tuple(e for e in self._subscribers[topic] if e is not ep)
            for topic in ep._publishes:
                self._publishers[topic] = tuple(e for e in self._publishers[topic] if e is not ep)


class InprocEndpoint(EndpointBase):
    """One side of an `InprocBus`; implements `Transport`."""

    def __init__(self, bus: InprocBus, role: Role, *, name: str, tag: str = ""):
        super().__init__(role, name=name, tag=tag)
        self._bus = bus

    def _send(self, topic: Topic, data: bytes) -> None:
        # bytes are immutable; anything else is copied so a caller reusing its buffer cannot
        # change a sample that a subscriber already holds.
        self._bus._deliver(self, topic, data if type(data) is bytes else bytes(data))

    def _shutdown(self) -> None:
        self._bus._remove(self)

    def _writers(self, topic: Topic) -> tuple[WriterInfo, ...]:
        return self._bus._writers(self, topic)
