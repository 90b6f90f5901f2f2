"""From the command source to the command the policy sees: finite, within the policy's ranges.

Polled once per control tick. An unchanged command (the usual tick) is not clamped again; a
clamped one is counted every tick and logged once per change; a non-finite one becomes zero.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from firmware_msgs.remote import RemoteState
from g1runtime.policy.command_ranges import CommandRanges
from g1runtime.runtime.commands import CommandSource

log = logging.getLogger(__name__)


class CommandIntake:
    """What the source wants, as the command to apply (or None: the same as the last tick's)."""

    def __init__(self, source: CommandSource, ranges: CommandRanges):
        self.source, self._ranges = source, ranges
        self.clamped_ticks = 0
        """Ticks whose command was clamped to the ranges."""
        self._wanted: tuple[float, ...] = ()
        self._clamped = False

    def wanted(self, t: float, remote: RemoteState | None) -> np.ndarray:
        """(3,) what the source wants now, unclamped."""
        return np.asarray(self.source.command(t, remote), dtype=np.float64)

    def forget(self) -> None:
        """The next command is applied afresh (after a settle ramped its own)."""
        self._wanted = ()

    def apply(self, wanted: np.ndarray) -> np.ndarray | None:
        """The command to set (3,), or None when it is the last tick's (nothing to change)."""
        values = tuple(wanted.tolist())
        if values == self._wanted:
            self.clamped_ticks += self._clamped
            return None
        self._wanted = values
        if not all(map(math.isfinite, values)):
            return np.zeros(3)
        wanted_array = np.array(values)
        command = self._ranges.clamp(wanted_array)
        clamped = bool((command != wanted_array).any())
        if clamped:
            self.clamped_ticks += 1
            if not self._clamped:
                log.warning(
                    "command %s clamped to the policy's ranges: %s",
                    np.round(wanted, 3).tolist(),
                    np.round(command, 3).tolist(),
                )
        self._clamped = clamped
        return command
