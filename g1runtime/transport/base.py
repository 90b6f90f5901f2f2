"""The one seam between the control loop and whatever is on the other end of the wire.

A transport moves *framed CDR bytes* (exactly what Unitree's SDK puts on DDS, see
`firmware_msgs.codec`) under topic names, with latest-value semantics: the control loop asks for
the newest sample, never drains a queue. Both sides of the wire use the same interface — the
controller side (g1run) publishes `rt/lowcmd` and reads `rt/lowstate`, the robot side (the real
G1, or the MuJoCo mirror) does the reverse — so the mirror is a drop-in robot and nothing in the
loop knows which one it talks to.

Implementations: `dds` (CycloneDDS 0.10.x, the robot's own), `zenoh` (same payloads under key
expressions named like the topics), `inproc` (one process; lockstep simulation and unit tests).
Another transport is one new module implementing `Transport`.
"""

from __future__ import annotations

import enum
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from firmware_msgs import unitree_hg as hg
from firmware_msgs.codec import CODECS
from firmware_msgs.sim_truth import Truth_

_log = logging.getLogger(__name__)


class Topic(str, enum.Enum):
    """Topic names as the G1 uses them (`../shared/facts/unitree_dds.md` §1.2)."""

    LOWCMD = "rt/lowcmd"
    LOWSTATE = "rt/lowstate"
    SECONDARY_IMU = "rt/secondary_imu"
    """Torso IMU (IMUState_)."""
    BMS = "rt/lf/bmsstate"
    """Battery management state (BmsState_), low rate."""
    SIM_TRUTH = "sim/truth"
    """The mirror's ground truth (g1sim Truth_): evaluation and telemetry only, never the loop."""


TOPIC_TYPES: dict[Topic, type] = {
    Topic.LOWCMD: hg.LowCmd_,
    Topic.LOWSTATE: hg.LowState_,
    Topic.SECONDARY_IMU: hg.IMUState_,
    Topic.BMS: hg.BmsState_,
    Topic.SIM_TRUTH: Truth_,
}


class Role(enum.Enum):
    """Which side of the wire an endpoint is: decides what it publishes and what it reads."""

    CONTROLLER = "controller"
    """g1run: publishes rt/lowcmd; reads rt/lowstate, rt/secondary_imu, BMS."""
    ROBOT = "robot"
    """The G1 or its mirror: publishes state, IMU and BMS; reads rt/lowcmd."""
    MONITOR = "monitor"
    """Read-only observer (power logger, telemetry): reads state, IMU and BMS, publishes nothing."""
    SUPERVISOR = "supervisor"
    """g1run's controller-death supervisor: a rt/lowcmd writer that stays silent until it takes
    over; reads nothing (the loop's heartbeat carries the live mode_machine)."""
    TAP = "tap"
    """A wire tap on the commands (tests, tools): reads rt/lowcmd, publishes nothing — unlike a
    robot-side endpoint, it is no writer of the state topics, which have one source each."""


PUBLISHES: dict[Role, tuple[Topic, ...]] = {
    Role.CONTROLLER: (Topic.LOWCMD,),
    Role.ROBOT: (Topic.LOWSTATE, Topic.SECONDARY_IMU, Topic.BMS, Topic.SIM_TRUTH),
    Role.MONITOR: (),
    Role.SUPERVISOR: (Topic.LOWCMD,),
    Role.TAP: (),
}
SUBSCRIBES: dict[Role, tuple[Topic, ...]] = {
    Role.CONTROLLER: (Topic.LOWSTATE, Topic.SECONDARY_IMU, Topic.BMS),
    Role.ROBOT: (Topic.LOWCMD,),
    Role.MONITOR: (Topic.LOWSTATE, Topic.SECONDARY_IMU, Topic.BMS, Topic.SIM_TRUTH),
    Role.SUPERVISOR: (),
    Role.TAP: (Topic.LOWCMD,),
}


@dataclass(frozen=True, slots=True)
class Sample:
    """One received sample."""

    data: bytes
    """Framed CDR bytes (4-byte encapsulation header + body), as sent."""
    t_recv_ns: int
    """`time.monotonic_ns()` when the transport received it."""
    seq: int
    """Number of samples received on this topic by this endpoint so far (1 for the first)."""


class TransportError(RuntimeError):
    """A transport could not be created or used (bad interface, domain, endpoint, closed…)."""


TAG_RE = re.compile(r"^[A-Za-z0-9_.:-]{0,64}$")
"""What an endpoint's tag may hold (it travels in DDS user data and in zenoh key chunks)."""


def check_tag(tag: str) -> str:
    """`tag` if usable as an endpoint tag; ValueError naming it otherwise."""
    if not isinstance(tag, str) or not TAG_RE.match(tag):
        raise ValueError(
            f"endpoint tag {tag!r}: expected up to 64 of A-Z a-z 0-9 _ . : - (e.g. 'g1run-1234-ab12cd:loop')"
        )
    return tag


@dataclass(frozen=True, slots=True)
class WriterInfo:
    """Another endpoint's writer on a topic, as discovery reports it (for the single-writer rule)."""

    writer_id: str
    """DDS: the writer's GUID; zenoh: the writing session's id; inproc: the endpoint's name."""
    participant: str
    """DDS: the participant's GUID; zenoh: the session id; inproc: the endpoint's name."""
    tag: str = ""
    """What the writer says it is: the `tag` a g1runtime endpoint was opened with; "" for others."""
    host: str = ""
    """Host name, when the other side tells it (CycloneDDS and g1runtime endpoints do)."""
    pid: int | None = None
    """Process id, when the other side tells it."""
    process: str = ""
    """Process name, when the other side tells it."""

    def describe(self) -> str:
        """One line for a log or an error: who writes."""
        who = f"'{self.tag}'" if self.tag else "an unknown writer"
        where = ", ".join(
            x
            for x in (
                f"pid {self.pid}" if self.pid is not None else "",
                f"process {self.process}" if self.process else "",
                f"host {self.host}" if self.host else "",
            )
            if x
        )
        return f"{who} ({where + ', ' if where else ''}participant {self.participant})"


@runtime_checkable
class Transport(Protocol):
    """An endpoint on the wire. Use as a context manager; `close()` is idempotent."""

    role: Role
    supports_rpc: bool
    """Whether Unitree RPC (the motion switcher) can run on this transport: DDS only, on its participant."""

    def publish(self, topic: Topic, data: bytes) -> None:
        """Send framed bytes on a topic this role publishes. Never blocks on a slow reader."""
        ...

    def latest(self, topic: Topic) -> Sample | None:
        """Newest sample on a subscribed topic, or None if none arrived yet (not an error)."""
        ...

    def wait_newer(self, topic: Topic, seq: int, timeout_s: float) -> Sample | None:
        """Block until a sample with `.seq > seq` arrives on `topic`; None on timeout."""
        ...

    def add_listener(self, topic: Topic, callback: Callable[[Sample], None]) -> None:
        """Call `callback(sample)` on every sample of `topic` (from the transport's thread).

        For loggers. The callback must be quick and must not raise; control code uses `latest`.
        """
        ...

    def writers(self, topic: Topic) -> tuple[WriterInfo, ...]:
        """The other endpoints that write `topic`, as discovery knows them now (this one excluded).

        Cheap (a cached tuple, replaced when discovery changes), so a loop may call it every
        tick. A writer that just appeared shows up after discovery (milliseconds on a LAN).
        """
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Transport: ...

    def __exit__(self, *exc) -> None: ...


# --------------------------------------------------------------------------------------------------
# Shared machinery of the implementations: the latest-value slot and the endpoint skeleton.
# Every transport only adds "how bytes leave" (`_send`) and "how it shuts down" (`_shutdown`);
# received bytes go through `LatestSlot.put`, so keep-last-1, seq counting, `wait_newer` and the
# listener fan-out behave identically on dds, zenoh and inproc.

FRAMED_SIZE: dict[Topic, int] = {t: CODECS[cls].layout.framed_size for t, cls in TOPIC_TYPES.items()}
"""Framed size (header + XCDR1 body, before DDS pads to 4) of each topic's sample, in bytes."""


def as_topic(topic: Topic | str) -> Topic:
    """`Topic` of a topic or its name; ValueError naming the known topics otherwise."""
    try:
        return Topic(topic)
    except ValueError:
        known = ", ".join(t.value for t in Topic)
        raise ValueError(f"unknown topic {topic!r}; known topics: {known}") from None


class LatestSlot:
    """Keep-last-1 store of one topic's newest sample, with a sequence count and a wake-up.

    Written by one receive thread (or, for inproc, the publisher's thread), read by anyone.
    `latest()` takes no lock: replacing `_sample` is one atomic reference store, and a `Sample`
    is immutable, so a reader sees either the old or the new sample, never a torn one.
    """

    __slots__ = ("topic", "_cond", "_sample", "_seq", "_listeners", "_closed", "_errors")

    def __init__(self, topic: Topic):
        self.topic = topic
        self._cond = threading.Condition(threading.Lock())
        self._sample: Sample | None = None
        self._seq = 0
        self._listeners: tuple[Callable[[Sample], None], ...] = ()
        self._closed = False
        self._errors = 0

    def put(self, data: bytes, t_recv_ns: int) -> Sample:
        """Store a received sample (replacing the previous one), wake waiters, call listeners."""
        with self._cond:
            self._seq += 1
            sample = Sample(data=data, t_recv_ns=t_recv_ns, seq=self._seq)
            self._sample = sample
            self._cond.notify_all()
        for callback in self._listeners:
            try:
                callback(sample)
            except Exception:  # a logger's bug must not kill the receive thread
                self._errors += 1
                if self._errors == 1 or self._errors % 1000 == 0:
                    _log.exception(
                        "listener %r on %s raised (%d times so far); it must not raise",
                        callback,
                        self.topic.value,
                        self._errors,
                    )
        return sample

    def latest(self) -> Sample | None:
        return self._sample

    def wait_newer(self, seq: int, timeout_s: float) -> Sample | None:
        """Newest sample once its seq exceeds `seq`; None on timeout; TransportError if closed."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while True:
                sample = self._sample
                if sample is not None and sample.seq > seq:
                    return sample
                if self._closed:
                    raise TransportError(f"{self.topic.value}: transport closed while waiting")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def add_listener(self, callback: Callable[[Sample], None]) -> None:
        if not callable(callback):
            raise TypeError(f"listener for {self.topic.value} must be callable, got {callback!r}")
        with self._cond:
            self._listeners = (*self._listeners, callback)  # copy-on-write: put() iterates lock-free

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class EndpointBase:
    """Skeleton of a `Transport`: role checks, size checks, the slots, idempotent close.

    Publishing a topic the role does not publish, or bytes of the wrong size for the topic, is a
    ValueError (a programming error, caught before anything reaches the wire). After `close()`,
    `publish` and `wait_newer` raise TransportError (waiters are woken); `latest` still returns
    the last sample received.

    Subclasses implement `_send(topic, data)` (data already checked and padded as needed) and
    `_shutdown()` (release the wire resources; called once, never while holding a slot lock), and
    feed received bytes to `self._slots[topic].put(...)`.
    """

    supports_rpc = False
    """Unitree RPC needs a DDS participant; only the DDS transport has one."""

    def __init__(self, role: Role, *, name: str, tag: str = ""):
        if not isinstance(role, Role):
            raise TypeError(f"role must be a Role ({', '.join(r.name for r in Role)}), got {role!r}")
        self.role = role
        self.name = name
        self.tag = check_tag(tag)
        """What this endpoint's writers say they are (see `WriterInfo.tag`)."""
        self._publishes = frozenset(PUBLISHES[role])
        self._slots: dict[Topic, LatestSlot] = {t: LatestSlot(t) for t in SUBSCRIBES[role]}
        self._closed = False
        self._close_lock = threading.Lock()

    # -- Transport ---------------------------------------------------------------------------
    def publish(self, topic: Topic, data: bytes) -> None:
        if self._closed:
            name = getattr(topic, "value", topic)
            raise TransportError(f"{self.name}: publish on {name} after close")
        if topic not in self._publishes:
            topic = as_topic(topic)
            if topic not in self._publishes:
                raise ValueError(self._role_error("publish", topic, self._publishes))
        size = len(data)
        expected = FRAMED_SIZE[topic]
        if size != expected and size != (expected + 3) & ~3:
            raise ValueError(
                f"{self.name}: {topic.value} carries framed {TOPIC_TYPES[topic].__name__} of "
                f"{expected} bytes, got {size}; encode it with firmware_msgs.codec"
            )
        self._send(topic, data)

    def latest(self, topic: Topic) -> Sample | None:
        return self._slot(topic).latest()

    def wait_newer(self, topic: Topic, seq: int, timeout_s: float) -> Sample | None:
        return self._slot(topic).wait_newer(seq, timeout_s)

    def add_listener(self, topic: Topic, callback: Callable[[Sample], None]) -> None:
        self._slot(topic).add_listener(callback)

    def writers(self, topic: Topic) -> tuple[WriterInfo, ...]:
        return self._writers(as_topic(topic))

    def close(self) -> None:
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._shutdown()
        finally:
            for slot in self._slots.values():
                slot.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"<{type(self).__name__} {self.name} role={self.role.value} {state}>"

    # -- for subclasses ----------------------------------------------------------------------
    def _send(self, topic: Topic, data: bytes) -> None:
        raise NotImplementedError

    def _shutdown(self) -> None:
        raise NotImplementedError

    def _writers(self, topic: Topic) -> tuple[WriterInfo, ...]:
        raise NotImplementedError

    def _slot(self, topic: Topic) -> LatestSlot:
        slot = self._slots.get(topic)
        if slot is None:
            topic = as_topic(topic)
            slot = self._slots.get(topic)
            if slot is None:
                raise ValueError(self._role_error("read", topic, tuple(self._slots)))
        return slot

    def _role_error(self, verb: str, topic: Topic, allowed) -> str:
        names = ", ".join(t.value for t in allowed) or "nothing"
        return f"{self.name}: role {self.role.value} does not {verb} {topic.value}; it can {verb}: {names}"
