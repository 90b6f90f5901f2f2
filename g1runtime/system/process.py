"""Child processes of the project's CLIs: started so they end with their parent, stopped cleanly."""

from __future__ import annotations

import signal
import subprocess


def stop_process(proc: subprocess.Popen, *, timeout_s: float) -> int:
    """SIGINT (a clean stop for our CLIs), then SIGKILL after `timeout_s`; returns the status."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()
