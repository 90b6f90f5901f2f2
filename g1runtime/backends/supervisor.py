"""The controller-death supervisor: damps the robot when g1run's control loop dies or hangs.

The G1's motor drivers hold the last command they got: after `kill -9` of g1run during POLICY the
last stiff command (kp ~100) stays active. This small process, started by g1run for the session,
owns a writer on the same wire (same interface and domain, or zenoh) and watches a heartbeat from
the control loop; when the heartbeat stops it sends a finite damping LowCmd_ (kp 0, kd, q/dq/τ 0,
the live mode_machine, valid CRC) at 500 Hz for `damping_s`, then exits.

Design:
- **The heartbeat is a pipe** (the `spawn` lifeline, two bytes per control tick: a beat and the
  mode_machine of the CRC-valid state the loop used, so the supervisor reads nothing off the wire
  and costs nothing while it waits). A pipe, not a
  shared-memory counter, because the kernel closes it when g1run dies however it dies — `kill -9`,
  a segfault, the OOM killer — and the supervisor's blocking `select` returns at once with EOF:
  no polling interval, no timeout to tune, no false alarm when the machine stalls. A counter in
  shared memory can only be polled and cannot tell a dead writer from a slow one. A loop that is
  alive but stuck (a hang) is caught by the heartbeat's absence for `lapse_s`, counted in time the
  supervisor itself ran (a wake-up counts at most two slices, so a stall of the whole VM is not a
  lapse); it then kills g1run (SIGKILL) before damping: a hung loop is not trusted to resume, and
  one that did would re-send its last stiff command before its next tick handled any signal.
- **An orderly end stands it down**: the loop's EXIT tick writes 'q'; the pipe closing without a
  'q' means the controller is gone. Before the first heartbeat (nothing commanded yet) an EOF ends
  it quietly.
- **Its writer exists from the start** (so taking over needs no discovery: the robot has matched
  it for the whole session) and carries the session's tag (`single_writer.WriterSession`): the
  single-writer check recognises it as ours. It writes nothing until it takes over.
- It is started without PDEATHSIG (it must outlive g1run by its damping window) and always ends by
  itself: after damping, after a stand-down, or at EOF before arming.

This module is g1run's side; the process itself is `supervisor_process`.
"""

from __future__ import annotations

import json
import logging
import os
import select
import signal
import subprocess
import sys
from dataclasses import dataclass

from g1runtime.system.process import Child, spawn, stop_process

log = logging.getLogger(__name__)

SUPERVISOR_NICE = -10
"""Where allowed (root or CAP_SYS_NICE) the supervisor runs at a higher priority: it sleeps in
`select` all session, and on a loaded machine the first damping frame waits for the scheduler."""

BEAT, STAND_DOWN = b"b", b"q"
"""Heartbeat messages are two bytes: BEAT + the tick's mode_machine, once per control tick;
STAND_DOWN + 0 at the tick of an orderly EXIT."""


@dataclass(frozen=True, kw_only=True)
class SupervisorConfig:
    """How the supervisor watches the loop and damps."""

    enabled: bool = True
    """Start a supervisor for the session."""
    damping_s: float = 2.0
    """How long it sends damping after taking over."""
    lapse_s: float | None = 0.5
    """Heartbeat silence that counts as a hung loop; None: only the loop's death (lockstep)."""
    rate_hz: float = 500.0
    """Damping send rate (the robot's command rate)."""
    damping_kd: float = 8.0
    """kd of the damping frame (the loop's `SafetyConfig.damping_kd`)."""

    def __post_init__(self):
        if not 0.05 <= self.damping_s <= 30.0:
            raise ValueError(f"supervisor damping_s={self.damping_s}: expected 0.05..30 s")
        if self.lapse_s is not None and not 0.05 <= self.lapse_s <= 5.0:
            raise ValueError(f"supervisor lapse_s={self.lapse_s}: expected 0.05..5 s")
        if not 50.0 <= self.rate_hz <= 2000.0:
            raise ValueError(f"supervisor rate_hz={self.rate_hz}: expected 50..2000")
        if not 0.0 < self.damping_kd <= 20.0:
            raise ValueError(f"supervisor damping_kd={self.damping_kd}: expected (0, 20]")


class Supervisor:
    """g1run's handle on its supervisor: `beat` is a loop hook; `close` at the end of the session."""

    def __init__(self, proc: Child):
        if proc.lifeline_fd is None:
            raise ValueError("Supervisor needs a child started by spawn() (its lifeline is the heartbeat)")
        self.process = proc
        self._fd: int | None = proc.lifeline_fd
        os.set_blocking(proc.lifeline_fd, False)
        self._broken = False

    @classmethod
    def start(
        cls, *, transport: str, wire: dict, tag: str, config: SupervisorConfig, ready_timeout_s: float = 20.0
    ) -> Supervisor:
        """Start it and wait until its writer exists; RuntimeError if it does not come up."""
        cmd = [
            sys.executable,
            "-m",
            "g1runtime.backends.supervisor_process",
            "--transport",
            transport,
            "--wire",
            json.dumps(wire),
            "--tag",
            tag,
            "--damping-s",
            repr(config.damping_s),
            "--rate-hz",
            repr(config.rate_hz),
            "--kd",
            repr(config.damping_kd),
        ]
        if config.lapse_s is not None:
            cmd += ["--lapse-s", repr(config.lapse_s)]
        proc = spawn(cmd, die_with_parent=False, nice=SUPERVISOR_NICE, stdout=subprocess.PIPE, text=True)
        said = proc.stdout
        ready = select.select([said], [], [], ready_timeout_s)[0] if said is not None else []
        line = said.readline() if said is not None and ready else ""
        if line.strip() != "ready":
            stop_process(proc, timeout_s=2.0, sig=signal.SIGTERM)
            raise RuntimeError(
                f"the controller-death supervisor did not start (status {proc.poll()}, "
                f"said {line.strip()!r}); its log is above"
            )
        log.info("supervisor (pid %d) watching the control loop", proc.pid)
        return cls(proc)

    def beat(self, record) -> None:
        """Loop hook: one heartbeat per control tick; the EXIT tick stands the supervisor down."""
        if self._fd is None:
            return
        exiting = record.state == "EXIT"
        try:
            os.write(self._fd, STAND_DOWN + b"\0" if exiting else BEAT + bytes((record.mode_machine & 0xFF,)))
        except BlockingIOError:
            pass  # the pipe is full: the supervisor is behind, the beats already there say enough
        except OSError as exc:
            if not self._broken:
                self._broken = True
                log.error("the supervisor is gone (%s): nothing damps the robot if g1run dies", exc)
        if exiting:
            self.process.release_lifeline()
            self._fd = None

    def close(self) -> None:
        """Release the heartbeat. After a stand-down it exits at once; otherwise (the loop ended
        without an orderly EXIT) it takes over and damps for its window, then exits by itself."""
        self.process.release_lifeline()
        self._fd = None
        try:
            self.process.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            pass
