"""Real-time aids for the control thread, each measured by `g1bench hotpath` before it was kept.

- `sleep_until`: sleep to shortly before a deadline, then spin the rest on the clock, yielding
  the GIL on every turn (`time.sleep(0)`), so the deadline is met to a few µs instead of the
  kernel's wake-up latency (~50–100 µs here, more under load) while receive threads still run.
- `apply`: CPU affinity (`os.sched_setaffinity`), SCHED_FIFO (`os.sched_setscheduler`; needs root
  or CAP_SYS_NICE, e.g. `sudo setcap cap_sys_nice+ep $(readlink -f .venv/bin/python)` or an
  `rtprio` line in /etc/security/limits.conf) and the garbage collector frozen after start-up
  (`gc.freeze()`: the objects of the set-up — models, sessions, modules — leave the collector's
  generations, so a collection during the run scans only what the run itself made).
  Everything is off by default; what cannot be applied is logged and the loop still runs.
- `StallMonitor`: a background thread that sleeps 1 ms at a time and records how much later it
  wakes than asked. Overshoots beyond `stall_s` are the *machine's* stalls (a VM freezing its
  cores, another process holding them); reported apart, they tell a reader the VM from the code.

On the G1's own computer: pin the loop to one core that the DDS receive threads do not use
(`cpus`), give it SCHED_FIFO above them, and keep `spin_s` at a fraction of a millisecond.
"""

from __future__ import annotations

import gc
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class RealtimeConfig:
    """How the control thread is scheduled (all off by default)."""

    spin_s: float = 0.0
    """Spin (yielding the GIL) this long before each deadline instead of sleeping through it; 0: sleep."""
    rehearse_s: float = 0.0
    """Run the tick's heavy steps once, results discarded, this long before each state window opens,
    so the tick itself finds its code and data in cache; 0: no rehearsal."""
    cpus: tuple[int, ...] | None = None
    """Pin the control thread to these CPU indices; None leaves the affinity as it is."""
    fifo_priority: int | None = None
    """SCHED_FIFO priority 1..99 of the control thread; None keeps the default scheduler."""
    freeze_gc: bool = False
    """`gc.freeze()` once the loop has started, so collections skip the set-up's objects."""

    def __post_init__(self):
        if not 0.0 <= self.spin_s <= 0.005:
            raise ValueError(f"spin_s {self.spin_s} must be in [0, 5 ms]: longer spins only burn a core")
        if not 0.0 <= self.rehearse_s <= 0.010:
            raise ValueError(f"rehearse_s {self.rehearse_s} must be in [0, 10 ms] (a warm-up just before the tick)")
        if self.cpus is not None:
            if not self.cpus or any(not isinstance(c, int) or c < 0 for c in self.cpus):
                raise ValueError(f"cpus {self.cpus!r} must be a non-empty tuple of CPU indices (e.g. (1,))")
            available = sorted(os.sched_getaffinity(0))
            if not set(self.cpus) <= set(available):
                raise ValueError(f"cpus {self.cpus} are not all available to this process; available: {available}")
        if self.fifo_priority is not None and not 1 <= self.fifo_priority <= 99:
            raise ValueError(f"fifo_priority {self.fifo_priority} must be in 1..99 (SCHED_FIFO)")


def sleep_until(
    deadline: float,
    *,
    spin_s: float,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> None:
    """Return at `deadline` (on `clock`): sleep until `spin_s` before it, then spin.

    Each spin turn calls `sleep(0)`, which releases the GIL, so other Python threads are not
    held off while the control thread waits.
    """
    remaining = deadline - clock()
    if remaining > spin_s:
        sleep(remaining - spin_s)
    while clock() < deadline:
        sleep(0.0)


def apply(config: RealtimeConfig) -> list[str]:
    """Apply `config` to the calling thread; returns what was applied (warnings for what was not)."""
    done = []
    if config.cpus is not None:
        try:
            os.sched_setaffinity(0, config.cpus)
            done.append(f"pinned to CPUs {list(config.cpus)}")
        except OSError as exc:
            log.warning("could not pin the control thread to CPUs %s (%s); it runs unpinned", config.cpus, exc)
    if config.fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.fifo_priority))
            done.append(f"SCHED_FIFO priority {config.fifo_priority}")
        except (AttributeError, OSError) as exc:
            log.warning(
                "could not set SCHED_FIFO priority %d (%s); run as root or grant CAP_SYS_NICE "
                "(see g1runtime/system/rt.py); the loop runs at the default priority",
                config.fifo_priority,
                exc,
            )
    if config.freeze_gc:
        gc.collect()
        gc.freeze()
        done.append(f"gc frozen ({gc.get_freeze_count()} objects)")
    for line in done:
        log.info("real time: %s", line)
    return done


class StallMonitor:
    """Measures the machine's stalls from a background thread: use as a context manager.

    The thread asks for `tick_s` sleeps and records each overshoot; `summary()` gives the
    share of wall time lost in overshoots beyond `stall_s`, their count and the largest one.
    It costs ~1 wake-up per `tick_s` (≈1% of a core at 1 ms).
    """

    def __init__(
        self,
        *,
        tick_s: float = 0.001,
        stall_s: float = 0.020,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.tick_s, self.stall_s = tick_s, stall_s
        self._clock, self._sleep = clock, sleep
        self._stalls: list[float] = []
        self._overshoots = np.zeros(1 << 16)
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stall monitor", daemon=True)
        self._t0 = self._t1 = 0.0

    def __enter__(self) -> StallMonitor:
        self._t0 = self._clock()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._t1 = self._clock()

    def _run(self) -> None:
        ring = self._overshoots
        while not self._stop.is_set():
            t = self._clock()
            self._sleep(self.tick_s)
            over = self._clock() - t - self.tick_s
            ring[self._n % len(ring)] = over
            self._n += 1
            if over > self.stall_s:
                self._stalls.append(over)

    def summary(self) -> dict:
        """Stall share (%), count, largest (ms), and the p50/p99 wake-up overshoot (µs) of the monitor."""
        wall = (self._t1 or self._clock()) - self._t0
        over = self._overshoots[: min(self._n, len(self._overshoots))] * 1e6
        return {
            "wall_s": round(wall, 2),
            "stall_share_pct": round(100.0 * sum(self._stalls) / wall, 2) if wall > 0 else None,
            "stalls": len(self._stalls),
            "largest_stall_ms": round(max(self._stalls) * 1e3, 1) if self._stalls else 0.0,
            "threshold_ms": round(self.stall_s * 1e3, 1),
            "wakeup_overshoot_us": {
                "p50": round(float(np.percentile(over, 50)), 1) if over.size else None,
                "p99": round(float(np.percentile(over, 99)), 1) if over.size else None,
            },
        }
