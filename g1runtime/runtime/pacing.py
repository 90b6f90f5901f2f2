"""How the control loop meets time: real time on absolute deadlines, or lockstep with the mirror.

`ControlLoop` decides what one tick does; its `Pacer` decides *when* ticks run and what goes on the
wire between and after them:

- real time: re-send the latest command at `send_rate_hz` until the state window of the next
  control tick opens, rehearse the tick shortly before it (warm caches), spin the last fraction
  of a millisecond instead of sleeping, fire on the first fresh state inside the window (or at
  its end), count and skip missed deadlines (`cycle.DeadlineSchedule`), never burst;
- lockstep: publish, then wait for the state whose robot tick advanced (one command in flight);
- an abnormal end: `final_damping_s` of the constant damping frame, then EXIT.

What it uses of the loop is declared below (`Paced`), so the split is visible to the type checker.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Protocol

from firmware_msgs.codec import lowstate_tick
from g1runtime.policy.spec import PolicySpec
from g1runtime.runtime.cycle import DeadlineSchedule, Stats
from g1runtime.runtime.hot_path import HotPath
from g1runtime.runtime.intake import StateIntake
from g1runtime.runtime.state_machine import State, StateMachine
from g1runtime.system import rt
from g1runtime.transport.base import Topic, Transport

log = logging.getLogger(__name__)


class PacingConfig(Protocol):
    """The part of `LoopConfig` that pacing reads."""

    @property
    def send_rate_hz(self) -> float: ...
    @property
    def state_window_s(self) -> float: ...
    @property
    def lockstep(self) -> bool: ...
    @property
    def lockstep_timeout_s(self) -> float: ...
    @property
    def final_damping_s(self) -> float: ...
    @property
    def realtime(self) -> rt.RealtimeConfig: ...


class Paced(Protocol):
    """What pacing needs of the loop it times (`ControlLoop`)."""

    @property
    def config(self) -> PacingConfig: ...

    spec: PolicySpec
    transport: Transport
    intake: StateIntake
    sm: StateMachine
    _path: HotPath
    _frame: bytes | None
    _abort_reason: str | None
    _t_last: float

    @property
    def _running(self) -> bool: ...

    def _guarded_tick(self, t: float, fresh: bool, t_start: float) -> None: ...

    def _tick_failed(self, t: float, exc: Exception) -> None: ...

    def _encode(self) -> bytes: ...

    def _send(self) -> None: ...


class Pacer:
    """When a loop's ticks run (composed into `ControlLoop`), and its timing statistics."""

    def __init__(self, loop: Paced, *, clock: Callable[[], float], sleep: Callable[[float], None]):
        self._loop = loop
        self._clock, self._sleep = clock, sleep
        self.period_err = Stats()
        """Deviation of each real-time tick's start from one period after the last one."""
        self.rehearsals = 0
        self.duration_s = 0.0
        """Loop time the run lasted: wall time in real time, ticks × period in lockstep."""
        self._schedule: DeadlineSchedule | None = None
        self._last_tick_start: float | None = None
        self._t0 = 0.0

    @property
    def missed_deadlines(self) -> int:
        return self._schedule.missed if self._schedule is not None else 0

    def run(self) -> None:
        """Tick until the loop finishes (lockstep or real time); an abnormal end leaves the robot damped."""
        loop = self._loop
        try:
            if loop.config.lockstep:
                self._run_lockstep()
            else:
                rt.apply(loop.config.realtime)
                self._run_realtime()
        finally:
            self._finish()

    def _rehearse(self, t: float) -> None:
        """Warm-up shortly before a real-time tick: the tick's heavy steps on the data in hand,
        every result discarded (`LeanPath.rehearse`), so the tick itself runs with warm caches."""
        self.rehearsals += 1
        try:
            self._loop.intake.rehearse()
            if self._loop.intake.measured is not None:
                self._loop._path.rehearse(self._loop.intake.measured.q)
        except Exception as exc:  # as in a tick: recorded, damped, re-raised after the loop
            self._loop._tick_failed(t, exc)

    def _damping_frame(self) -> bytes | None:
        """The constant damping frame (kp 0, kd, q = dq = τ = 0) with the live mode_machine."""
        if self._loop.intake.mode_machine is None:
            return None
        self._loop._path.constant_frame(self._loop._path.damping_kd)
        return self._loop._encode()

    def _run_realtime(self) -> None:
        period = self._loop.spec.control_period_s
        send_period = 1.0 / self._loop.config.send_rate_hz
        window = self._loop.config.state_window_s
        self._t0 = self._clock()
        schedule = DeadlineSchedule(period, self._t0)
        self._schedule = schedule
        next_send = self._t0
        spin_s, rehearse_s = self._loop.config.realtime.spin_s, self._loop.config.realtime.rehearse_s
        while self._loop._running:
            deadline = schedule.deadline
            opens = deadline - window
            rehearse_at = opens - rehearse_s if rehearse_s > 0 else math.inf
            # Re-send the latest command until the state window of the next control tick opens;
            # rehearse the tick `rehearse_s` before it; spin the last `spin_s` instead of sleeping.
            while self._loop._abort_reason is None:
                now = self._clock()
                if now >= opens:
                    break
                if now >= rehearse_at:
                    self._rehearse(now - self._t0)
                    rehearse_at = math.inf
                    continue
                if now >= next_send:
                    self._loop._send()
                    next_send += send_period
                    if next_send < now:
                        next_send = now + send_period
                    continue
                wake = min(next_send, opens, rehearse_at)
                rt.sleep_until(wake, spin_s=spin_s if wake == opens else 0.0, clock=self._clock, sleep=self._sleep)
            if self._loop._abort_reason is not None:
                break
            # Fire on the first fresh state inside the window, or at its end.
            self._await_state(deadline + window, spin=spin_s > 0)
            t_start = time.perf_counter()
            now = self._clock()
            if self._last_tick_start is not None:
                self.period_err.add((now - self._last_tick_start) - period)
            self._last_tick_start = now
            fresh = self._loop.intake.take_state()
            self._loop._guarded_tick(now - self._t0, fresh, t_start)
            next_send = now + send_period
            schedule.advance(self._clock())
        self.duration_s = self._clock() - self._t0

    def _await_state(self, until: float, *, spin: bool) -> None:
        """Until a LowState_ newer than the one in hand arrives, or `until` (loop clock).

        `spin`: poll, yielding the GIL each turn (the receive thread runs), instead of blocking:
        the tick starts within µs of the arrival, not after the kernel's wake-up latency."""
        latest = self._loop.transport.latest(Topic.LOWSTATE)
        seq = latest.seq if latest is not None else 0
        if not spin:
            remaining = until - self._clock()
            if remaining > 0:
                self._loop.transport.wait_newer(Topic.LOWSTATE, seq, remaining)
            return
        while self._clock() < until:
            latest = self._loop.transport.latest(Topic.LOWSTATE)
            if latest is not None and latest.seq > seq:
                return
            self._sleep(0.0)

    def rehearse(self) -> None:
        """The real-time loop's warm-up before a tick (benchmarks; see `_rehearse`)."""
        self._rehearse(0.0)

    def resend(self) -> None:
        """Re-send the current command (what the real-time loop does between control ticks)."""
        self._loop._send()

    def _run_lockstep(self) -> None:
        period = self._loop.spec.control_period_s
        k = 0
        while self._loop._running:
            t_start = time.perf_counter()
            fresh = self._loop.intake.take_state()
            latest = self._loop.transport.latest(Topic.LOWSTATE)
            tick_used = lowstate_tick(latest.data) if latest is not None else -1
            self._loop._guarded_tick(k * period, fresh, t_start)
            k += 1
            if not self._loop._running:
                break
            if not self._await_answer(tick_used):
                log.error(
                    "lockstep: no state answered command %d within %.1f s", k, self._loop.config.lockstep_timeout_s
                )
        self.duration_s = k * period

    def _await_answer(self, tick_used: int) -> bool:
        """Wait for the state that answers the last command: one whose robot tick has advanced.

        A state that arrives but carries the old tick (a robot re-sending its initial state until
        it hears from us) is not an answer; taking it would put two commands in flight and a
        keep-last-1 reader on the robot side would drop one.
        """
        deadline = self._clock() + self._loop.config.lockstep_timeout_s
        seq = self._loop.intake.seen_state_seq
        while (remaining := deadline - self._clock()) > 0:
            sample = self._loop.transport.wait_newer(Topic.LOWSTATE, seq, remaining)
            if sample is None:
                return False
            if len(sample.data) < 20 or lowstate_tick(sample.data) != tick_used:
                return True
            seq = sample.seq
        return False

    def _finish(self) -> None:
        """An abnormal end (exception, abort, KeyboardInterrupt): leave the robot damped.

        Real time: the damping frame for `final_damping_s` at the send rate (a reader that drops
        samples still gets it), lockstep: once. Then the state machine records EXIT.
        """
        if self._loop.sm.state is State.EXIT:
            return
        reason = self._loop._abort_reason or "loop ended early"
        try:
            self._loop._frame = self._damping_frame()
            self._loop._send()
            if not self._loop.config.lockstep:
                send_period = 1.0 / self._loop.config.send_rate_hz
                end = self._clock() + self._loop.config.final_damping_s
                while (now := self._clock()) < end:
                    self._sleep(min(send_period, end - now))
                    self._loop._send()
        except Exception:  # the transport itself failed; nothing more can be sent
            log.exception("could not send damping")
        self._loop.sm.force_exit(self._loop._t_last, reason)
