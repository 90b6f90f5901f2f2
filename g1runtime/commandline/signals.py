"""SIGTERM as Ctrl-C, for the commands and tools that do not own a robot session.

Python turns SIGINT into KeyboardInterrupt but lets SIGTERM kill the process on the spot, skipping
every `finally` and `with` that would stop a child. `terminate_as_interrupt()` makes SIGTERM
behave like Ctrl-C. A command running a `ControlLoop` uses `g1runtime.runtime.stop_signals`
instead: there each signal is an operator's stop request.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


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
