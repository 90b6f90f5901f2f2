"""SIGINT and SIGTERM as an orderly stop, for the tools and CLIs that do not own a robot session.

Python turns SIGINT into KeyboardInterrupt but lets SIGTERM kill the process on the spot, skipping
every `finally` and `with` that would stop a child. `terminate_as_interrupt()` makes SIGTERM
behave like Ctrl-C. `loop_stop_signals(events)` is for a tool running a `ControlLoop`: the first
signal asks the loop for damping and an exit (the loop ends after its damping window, whatever
state it is in), a second one interrupts at once.
"""

from __future__ import annotations

import contextlib
import queue
import signal
import threading
from typing import Iterator


def _on_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _raise_interrupt(signum, _frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt (as SIGINT does)."""
    if not _on_main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def loop_stop_signals(events: queue.SimpleQueue) -> Iterator[None]:
    """Within the block, SIGINT/SIGTERM put (ESTOP, name) and (EXIT, name) on a loop's `events`;
    a second signal raises KeyboardInterrupt (the loop damps once more on its way out)."""
    from g1runtime.runtime.state_machine import Event

    if not _on_main_thread():
        yield
        return
    count = {"n": 0}

    def on_signal(signum, frame) -> None:
        count["n"] += 1
        if count["n"] > 1:
            _raise_interrupt(signum, frame)
        name = signal.Signals(signum).name
        events.put((Event.ESTOP, name))
        events.put((Event.EXIT, name))

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
