"""SIGINT and SIGTERM as an orderly stop, for the tools and CLIs that do not own a robot session.

Python turns SIGINT into KeyboardInterrupt but lets SIGTERM kill the process on the spot, skipping
every `finally` and `with` that would stop a child. `terminate_as_interrupt()` makes SIGTERM
behave like Ctrl-C. `loop_stop_signals(get_loop)` is for a command running a `ControlLoop` (g1run,
tools/soak.py): the first signal is an orderly stop (a driven robot settles first), the second a cut
to damping, the third ends at once (`loop_stop_handler`).
"""

from __future__ import annotations

import contextlib
import queue
import signal
import threading
from typing import Callable, Iterator, Protocol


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
    from g1runtime.runtime.state_machine import Event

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
    if not _on_main_thread():
        yield
        return
    handler = loop_stop_handler(get_loop)
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, previous_handler in previous.items():
            signal.signal(s, previous_handler)
