"""One controller at a time on rt/lowcmd, like a lease (Spot's SDK allows one owner of the motors).

Two writers on rt/lowcmd take turns sample by sample: the robot follows whichever spoke last, and
damping from one is undone by the other. So g1run refuses to start while anyone else writes
rt/lowcmd, and a writer that appears mid-run is a fault (DAMPING, a loud message naming it).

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


def refuse_if_another_writer(transport: Transport, session: WriterSession, *, opened_at: float,
                             settle_s: float) -> None:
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
            f"nothing was sent")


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
            self._complaint = (f"ANOTHER WRITER ON {Topic.LOWCMD.value}: {describe(foreign)} — two controllers "
                               f"fight over the motors; damping; stop the other writer")
            log.critical("%s", self._complaint)
        else:
            if self._complaint is not None:
                log.warning("the other writer on %s is gone (the run stays damped)", Topic.LOWCMD.value)
            self._complaint = None
        return self._complaint
