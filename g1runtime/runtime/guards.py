"""Guards: conditions outside the robot state that the control loop checks every control tick.

A guard is anything with a fault `kind` and a `check()` that returns None while all is well, or
one line saying what is wrong; the loop then records a fault of that kind and goes to DAMPING in
the same tick (see `ControlLoop(guards=...)`). `check()` runs on the control thread: it must be
cheap (a cached value compared, no I/O) and must not raise.
"""

from __future__ import annotations

from typing import Protocol


class Guard(Protocol):
    kind: str
    """The fault kind it raises (in the summary's faults and the log)."""

    def check(self) -> str | None:
        """None while all is well; else what is wrong (one line)."""
        ...
