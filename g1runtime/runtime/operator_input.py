"""What the people around the robot asked for this tick: remote buttons (edges), keys and signals
(the loop's event queue), the end of `--duration`, `--autostart` — as state-machine events.

START and ENGAGE need an armed remote e-stop when there is one; a START in DAMPING asks to re-arm,
which is refused while the run is ending or before the state has been healthy for `rearm_s`.
"""

from __future__ import annotations

import logging
import queue

from firmware_msgs.remote import Key, KeyEdges, RemoteState
from g1runtime.runtime.estop import EstopSource
from g1runtime.runtime.fault_monitor import FaultMonitor
from g1runtime.runtime.loop_types import LoopConfig
from g1runtime.runtime.state_machine import Event, State, StateMachine

log = logging.getLogger(__name__)

REMOTE_EVENTS: dict[Key, Event] = {
    Key.START: Event.START,
    Key.A: Event.ENGAGE,
    Key.B: Event.DISENGAGE,
    Key.SELECT: Event.ESTOP,
}
"""Unitree remote buttons (edge-triggered): start ramps in, A engages, B settles and holds (B again
while settling: damping), select damps at once."""


class OperatorInput:
    """Turns this tick's operator inputs into state-machine events (one per run)."""

    def __init__(
        self,
        config: LoopConfig,
        sm: StateMachine,
        monitor: FaultMonitor,
        estop: EstopSource | None,
        *,
        control_period_s: float,
    ):
        self._config, self._sm, self._monitor, self._estop = config, sm, monitor, estop
        self._period_s = control_period_s
        self.events: queue.SimpleQueue[tuple[Event, str]] = queue.SimpleQueue()
        """Thread-safe: keyboard threads and signal handlers put (event, reason) here."""
        self._edges = KeyEdges()
        self._remote_seen: RemoteState | None = None
        self._start_refused_logged = False
        self._hold_since: float | None = None

    def take(self, t: float, remote: RemoteState, fresh: bool) -> tuple[tuple[str, str], ...]:
        """Apply this tick's inputs; returns the queued events taken (value, reason) for the record."""
        if fresh and remote is not self._remote_seen:  # the intake decodes the remote only when its bytes change
            self._remote_seen = remote
            for key in Key(self._edges.update(remote.keys)):
                if key in REMOTE_EVENTS:
                    self._operator(REMOTE_EVENTS[key], t, f"remote {key.name}")
        taken: tuple[tuple[str, str], ...] = ()
        while not self.events.empty():  # the control thread is the only consumer: not empty means get succeeds
            event, reason = self.events.get_nowait()
            self._operator(event, t, reason)
            taken += ((event.value, reason),)
        cfg, sm = self._config, self._sm
        if cfg.duration_s is not None and t >= cfg.duration_s and not sm.exit_requested:
            sm.handle(Event.EXIT, t, f"duration {cfg.duration_s:g} s reached")
        if cfg.autostart and not self._monitor.faults:  # autostart ends at the first fault: it never re-arms
            if sm.state is State.PASSIVE and not sm.exit_requested and self._start_allowed(Event.START):
                sm.handle(Event.START, t, "autostart")
            if sm.state is State.HOLD and not sm.exit_requested:
                self._hold_since = self._hold_since if self._hold_since is not None else t
                if t - self._hold_since >= cfg.autostart_hold_s and self._start_allowed(Event.ENGAGE):
                    sm.handle(Event.ENGAGE, t, "autostart")
            else:
                self._hold_since = None
        return taken

    def _start_allowed(self, event: Event) -> bool:
        """START and ENGAGE need an armed remote e-stop, when there is one."""
        estop = self._estop
        if estop is None or event not in (Event.START, Event.ENGAGE) or estop.beats > 0:
            return True
        if not self._start_refused_logged:
            log.warning("%s refused: no keep-alive yet from the remote e-stop on %s", event.value, estop.name)
            self._start_refused_logged = True
        return False

    def _operator(self, event: Event, t: float, reason: str) -> None:
        """An event from a person (remote, keys, signals): a START in DAMPING asks to re-arm."""
        if not self._start_allowed(event):
            return
        if event is Event.START and self._sm.state is State.DAMPING:
            self._rearm(t, reason)
            return
        self._sm.handle(event, t, reason)

    def _rearm(self, t: float, reason: str) -> None:
        monitor = self._monitor
        if self._sm.exit_requested:
            log.warning("re-arm (%s) refused: the run is ending", reason)
        elif not monitor.rearm_ready:
            log.warning(
                "re-arm (%s) refused: fresh, plausible state without a fault for %.2f s, %.2f s needed",
                reason,
                monitor.healthy_ticks * self._period_s,
                monitor.rearm_ticks * self._period_s,
            )
        else:
            self._sm.rearm(t, f"re-armed by the operator ({reason})")
