"""Absolute-deadline scheduling for the control loop (no drift, no catch-up bursts).

Deadline k is `t0 + k·period` on a monotonic clock. A tick that starts more than one period late
skips the deadlines it missed — they are counted, never executed in a burst — so one stall of the
machine (this VM freezes ~150 ms every ~9 s) costs missed ticks, not a volley of commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class DeadlineSchedule:
    """Deadlines t0 + k·period; `advance(now)` moves to the next one not yet past."""

    period_s: float
    t0: float
    index: int = 0
    missed: int = 0

    @property
    def deadline(self) -> float:
        return self.t0 + self.index * self.period_s

    def advance(self, now: float) -> int:
        """Step to the next deadline; if `now` is already past it, skip to the first one after `now`.

        Returns how many deadlines were skipped (also added to `missed`).
        """
        self.index += 1
        if now < self.deadline:
            return 0
        first_future = math.floor((now - self.t0) / self.period_s) + 1
        skipped = first_future - self.index
        self.index = first_future
        self.missed += skipped
        return skipped


class Stats:
    """Durations (seconds) in a fixed-size ring: percentiles over the last `capacity` samples,
    max and count over all. Constant memory, so a day-long run does not grow."""

    def __init__(self, capacity: int = 1 << 17):
        self._ring = np.empty(capacity)
        self._n = 0
        self._max = 0.0
        self.last = 0.0

    def add(self, seconds: float) -> None:
        self._ring[self._n % len(self._ring)] = seconds
        self._n += 1
        self.last = seconds
        self._max = max(self._max, abs(seconds))

    def __len__(self) -> int:
        return self._n

    def summary_us(self, keys=("p50", "p99", "max")) -> dict[str, float | None]:
        if not self._n:
            return {k: None for k in keys}
        arr = np.abs(self._ring[: min(self._n, len(self._ring))]) * 1e6
        table = {
            "p50": np.percentile(arr, 50),
            "p99": np.percentile(arr, 99),
            "max": self._max * 1e6,
            "mean": arr.mean(),
        }
        return {k: round(float(table[k]), 1) for k in keys}
