"""SIGINT and SIGTERM for a command running a `ControlLoop` (g1run, tools/soak.py): each press is an
operator's stop request, escalating — settle, cut, end now, interrupt (`loop_stop_handler`).
"""

from __future__ import annotations

import contextlib
import queue
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Protocol

from g1runtime.runtime.state_machine import Event


class StoppableLoop(Protocol):
    """What the stop signals reach: a `ControlLoop`'s event queue and its abort."""

    events: queue.SimpleQueue

    def abort(self, reason: str) -> None: ...


def loop_stop_handler(get_loop: Callable[[], StoppableLoop | None]) -> Callable[[int, object], None]:
    """A SIGINT/SIGTERM handler that stops a robot the way an operator means each press:

    1. an orderly stop: a driven robot settles (the policy brings the chair to rest at a zero
       command), holds, damps and the run ends — the same path as the duration and remote B;
    2. a cut: damping now (the settle is abandoned), and the run ends after its damping window;
    3. end now, after `final_damping_s` of damping (the loop is not getting there);
    4. KeyboardInterrupt (the loop itself is stuck; damping is still attempted on the way out).
    Before a loop exists (pre-flight) the first signal is a KeyboardInterrupt: nothing was sent.
    """
    count = {"n": 0}

    def on_signal(signum: int, frame: object) -> None:
        count["n"] += 1
        n, name = count["n"], signal.Signals(signum).name
        loop = get_loop()
        if loop is None or n > 3:
            raise KeyboardInterrupt(name)
        if n == 1:
            loop.events.put((Event.EXIT, name))
        elif n == 2:
            loop.events.put((Event.ESTOP, f"{name} again: cut"))
            loop.events.put((Event.EXIT, name))
        else:
            loop.abort(f"{name} three times")

    return on_signal


@contextlib.contextmanager
def loop_stop_signals(get_loop: Callable[[], StoppableLoop | None]) -> Iterator[None]:
    """Within the block, SIGINT/SIGTERM stop the loop `get_loop()` returns (`loop_stop_handler`)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handler = loop_stop_handler(get_loop)
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, previous_handler in previous.items():
            signal.signal(s, previous_handler)
