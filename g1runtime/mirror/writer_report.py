"""What the mirror hears on rt/lowcmd: how many writers, and who (the single-writer rule, seen
from the robot's side). A real G1 follows whoever spoke last; the mirror does the same, and says so.

Writers of one g1run session (its loop and its silent supervisor) carry one session token in
their tags (`g1runtime.backends.single_writer`), so they count as one controller; more than one
controller is logged as a warning.
"""

from __future__ import annotations

import logging

from g1runtime.transport import Topic, Transport, WriterInfo

log = logging.getLogger(__name__)


def controller_of(writer: WriterInfo) -> str:
    """The controller a writer belongs to: its session token, else its participant."""
    return writer.tag.partition(":")[0] if ":" in writer.tag else writer.participant


class WriterReport:
    """Polled by the mirror's loops (a cached tuple compared: cheap); logs every change."""

    def __init__(self, transport: Transport):
        self._transport = transport
        self._seen: tuple[WriterInfo, ...] = ()
        self.max_writers = 0
        """Most rt/lowcmd writers heard at once."""
        self.max_controllers = 0
        """Most distinct controllers heard at once (a g1run session is one)."""

    @property
    def writers(self) -> int:
        return len(self._seen)

    @property
    def controllers(self) -> int:
        return len({controller_of(w) for w in self._seen})

    def poll(self) -> None:
        writers = self._transport.writers(Topic.LOWCMD)
        if writers is self._seen or writers == self._seen:
            return
        self._seen = writers
        n, controllers = len(writers), self.controllers
        self.max_writers = max(self.max_writers, n)
        self.max_controllers = max(self.max_controllers, controllers)
        who = "; ".join(w.describe() for w in writers) or "none"
        if controllers > 1:
            log.warning(
                "%d writers on %s from %d controllers — their commands interleave: %s",
                n,
                Topic.LOWCMD.value,
                controllers,
                who,
            )
        else:
            log.info("%d writer(s) on %s: %s", n, Topic.LOWCMD.value, who)
