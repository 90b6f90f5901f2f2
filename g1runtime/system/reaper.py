"""A watchdog that ends a process's descendants when that process dies, for children we do not start.

`spawn` makes our own children end with us. Some processes come from a library that starts its own
(a local Ray: GCS and raylet die with the driver by PR_SET_PDEATHSIG, but the agents the raylet
started are orphaned when it is SIGKILLed, and wait out a 60 s GCS timeout before they exit). For
those, `start_reaper()` spawns this module as a child that outlives us by one step: every
`period_s` it records the descendants its parent started after it (pid and start time, so a reused
pid is never touched), and when its lifeline reaches EOF — the parent is gone, however it ended,
or `stop_reaper` released it — it SIGKILLs every recorded process still alive and exits. Anything
started and lost within one period is missed; the raylet's workers end by themselves with it.

    python -m g1runtime.system.reaper PARENT_PID [PERIOD_S]
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from pathlib import Path

from g1runtime.system.process import Child, spawn, watch_lifeline

PERIOD_S = 0.2


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (/proc/PID/stat field 22), None if gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[19]
    except (OSError, IndexError):
        return None


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        for task in Path(f"/proc/{todo.pop()}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


def reap(seen: dict[int, str]) -> list[int]:
    """SIGKILL each recorded process that still runs with the start time it was seen with; their pids."""
    killed = []
    for pid, started in seen.items():
        if _start_time(pid) == started:
            try:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            except OSError:
                pass
    return killed


def start_reaper(period_s: float = PERIOD_S) -> Child:
    """Watch this process's descendants from a child that reaps them when we are gone."""
    return spawn(
        [sys.executable, "-m", "g1runtime.system.reaper", str(os.getpid()), str(period_s)], die_with_parent=False
    )


def stop_reaper(reaper: Child, timeout_s: float = 5.0) -> None:
    """Release the reaper (it reaps what is left, normally nothing) and wait for it."""
    reaper.release_lifeline()
    try:
        reaper.wait(timeout=timeout_s)
    except Exception:  # noqa: BLE001 - a reaper that hangs is killed, never waited for forever
        reaper.kill()
        reaper.wait()


def main(argv: list[str]) -> int:
    parent, period_s = int(argv[0]), float(argv[1]) if len(argv) > 1 else PERIOD_S
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C reaches the parent; its stop path releases us
    logging.basicConfig(level=logging.ERROR)  # the lifeline's EOF is this process's normal end, not news
    parent_gone = threading.Event()
    if not watch_lifeline(on_eof=parent_gone.set, grace_s=10.0):
        print("g1runtime.system.reaper: start it with start_reaper() (no lifeline)", file=sys.stderr)
        return 2
    before = set(_descendants(parent))  # what the parent had started already is not ours to end
    seen: dict[int, str] = {}
    while not parent_gone.wait(period_s):
        for pid in _descendants(parent):
            if pid not in before and pid not in seen and (started := _start_time(pid)) is not None:
                seen[pid] = started
    reap(seen)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
