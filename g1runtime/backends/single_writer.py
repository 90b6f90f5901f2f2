"""One writer per topic: one controller on rt/lowcmd (a lease, as Spot's SDK allows one owner of the
motors) and one source for each of the robot's state topics.

Two writers on rt/lowcmd take turns sample by sample: the robot follows whichever spoke last, and
damping from one is undone by the other. So g1run refuses to start while anyone else writes
rt/lowcmd, and a writer that appears mid-run is a fault (DAMPING, a loud message naming it).

The state has one source too, the robot (or the mirror). A second writer of rt/lowstate with a
valid CRC and a robot tick one ahead — a process re-publishing the robot's state with a changed
knee angle, say — passes every check on a sample: only its existence gives it away. So the state
topics (`STATE_TOPICS`) must have one writer each at start (refused otherwise, naming them), that
writer is the source for the run, and any other writer appearing is a fault (`StateSourceGuard`).

"Anyone else" is decided by the endpoint tag (`Transport.writers`): every endpoint of one g1run
session carries `<session token>:<part>` (`WriterSession`), the control loop's and the supervisor's
alike, so our own supervisor — a writer from the start, silent until it takes over — is ours.
Any other writer, tagged or not (Unitree's SDK and firmware tag nothing), is foreign.
"""

from __future__ import annotations

import logging
import os
import secrets
import time
from dataclasses import dataclass

from g1runtime.transport import Topic, Transport, WriterInfo

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class WriterSession:
    """The identity all writers of one g1run session share."""

    token: str
    """`g1run-<pid>-<random>`: unique per session, readable in a log."""

    @classmethod
    def new(cls) -> WriterSession:
        return cls(token=f"g1run-{os.getpid()}-{secrets.token_hex(3)}")

    def tag(self, part: str) -> str:
        """The endpoint tag of one part of the session ("loop", "supervisor", "monitor")."""
        return f"{self.token}:{part}"

    def ours(self, writer: WriterInfo) -> bool:
        return writer.tag.startswith(self.token + ":")

    def foreign(self, writers: tuple[WriterInfo, ...]) -> tuple[WriterInfo, ...]:
        return tuple(w for w in writers if not self.ours(w))


def describe(writers: tuple[WriterInfo, ...]) -> str:
    return "; ".join(w.describe() for w in writers)


def refuse_if_another_writer(
    transport: Transport, session: WriterSession, *, opened_at: float, settle_s: float
) -> None:
    """RuntimeError naming them if another participant writes rt/lowcmd.

    Discovery needs a moment after our endpoint exists: wait until `settle_s` after `opened_at`
    (monotonic), then look. A writer discovered later is caught by `ForeignWriterGuard`.
    """
    time.sleep(max(0.0, opened_at + settle_s - time.monotonic()))
    foreign = session.foreign(transport.writers(Topic.LOWCMD))
    if foreign:
        raise RuntimeError(
            f"another participant writes {Topic.LOWCMD.value}: {describe(foreign)}; two controllers "
            f"would fight over the motors — stop it (or pick another --domain) and start again; "
            f"nothing was sent"
        )


class ForeignWriterGuard:
    """Loop guard (`g1runtime.runtime.guards`): a foreign rt/lowcmd writer → fault → DAMPING.

    `writers()` is a cached tuple, so a tick costs one comparison; the tuple is only scanned when
    discovery changed it.
    """

    kind = "foreign_writer"

    def __init__(self, transport: Transport, session: WriterSession):
        self._transport = transport
        self._session = session
        self._seen: tuple[WriterInfo, ...] | None = None
        self._complaint: str | None = None

    def check(self) -> str | None:
        writers = self._transport.writers(Topic.LOWCMD)
        if writers is self._seen or writers == self._seen:
            return self._complaint
        self._seen = writers
        foreign = self._session.foreign(writers)
        if foreign:
            self._complaint = (
                f"ANOTHER WRITER ON {Topic.LOWCMD.value}: {describe(foreign)} — two controllers "
                f"fight over the motors; damping; stop the other writer"
            )
            log.critical("%s", self._complaint)
        else:
            if self._complaint is not None:
                log.warning("the other writer on %s is gone (the run stays damped)", Topic.LOWCMD.value)
            self._complaint = None
        return self._complaint


STATE_TOPICS = (Topic.LOWSTATE, Topic.SECONDARY_IMU, Topic.BMS)
"""The robot's state topics: one source each."""

Sources = dict[Topic, tuple[WriterInfo, ...]]
"""The writers of each state topic (empty: none yet)."""


def state_sources(transport: Transport, session: WriterSession, topics: tuple[Topic, ...] = STATE_TOPICS) -> Sources:
    """The one writer of each state topic now (discovery must have settled); RuntimeError naming them
    where a topic has more than one."""
    sources = {topic: session.foreign(transport.writers(topic)) for topic in topics}
    crowded = {topic: writers for topic, writers in sources.items() if len(writers) > 1}
    if crowded:
        what = "; ".join(f"{topic.value}: {describe(writers)}" for topic, writers in crowded.items())
        raise RuntimeError(
            f"more than one participant writes the robot's state ({what}): the loop could not tell the robot's "
            "state from a copy; stop the other writer (or pick another --domain) and start again; nothing was sent"
        )
    return sources


class StateSourceGuard:
    """Loop guard: a writer of a state topic other than its source at start → fault → DAMPING.

    A topic with no writer at start takes the first one that appears as its source. Like
    `ForeignWriterGuard`, a tick compares cached tuples and scans only when discovery changed them.
    """

    kind = "second_state_source"

    def __init__(self, transport: Transport, session: WriterSession, sources: Sources):
        self._transport, self._session = transport, session
        self._sources = {topic: {w.writer_id for w in writers} for topic, writers in sources.items()}
        self._seen: dict[Topic, tuple[WriterInfo, ...] | None] = dict.fromkeys(sources)
        self._complaints: dict[Topic, str] = {}

    def check(self) -> str | None:
        for topic in self._sources:
            writers = self._transport.writers(topic)
            if writers is self._seen[topic] or writers == self._seen[topic]:
                continue
            self._seen[topic] = writers
            self._judge(topic, self._session.foreign(writers))
        return next(iter(self._complaints.values()), None)

    def _judge(self, topic: Topic, writers: tuple[WriterInfo, ...]) -> None:
        source = self._sources[topic]
        if not source and len(writers) == 1:
            source.add(writers[0].writer_id)
            log.info("%s: its source is %s", topic.value, writers[0].describe())
        others = tuple(w for w in writers if w.writer_id not in source)
        if others:
            complaint = (
                f"ANOTHER SOURCE OF {topic.value}: {describe(others)} beside the one the run started with — "
                "a state that cannot be trusted; stop the other writer"
            )
            if topic not in self._complaints:
                log.critical("%s", complaint)
            self._complaints[topic] = complaint
        elif self._complaints.pop(topic, None) is not None:
            log.warning("the other source of %s is gone (the run stays damped)", topic.value)
