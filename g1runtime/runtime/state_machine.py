"""The runtime's state machine: when the policy may drive the robot, and how it gets in and out.

    PASSIVE ──start──▶ RAMP ──(ramp_s)──▶ HOLD ──engage──▶ POLICY
       │                 │                 ▲  │              │ disengage (B) / exit
       │                 │                 │  │              ▼
       │                 │                 └──┼── settled ── SETTLE
       │                 │                    │              │
       └──────── fault / e-stop / exit ───────┴──────────────┴──▶ DAMPING ──exit──▶ EXIT
                                           (from SETTLE: fault, e-stop or a second stop)

- PASSIVE: kp = 0, small kd; nothing moves. Waits for *start*.
- RAMP: from the *measured* posture to the seated default over `ramp_s`, gains ramped from zero
  with a smoothstep (no jump in target, velocity or gain).
- HOLD: the seated default at the spec's gains. Waits for *engage*.
- POLICY: the policy drives; its action is blended in over `blend_s`.
- SETTLE: an operator stop while the policy drives (remote B, the duration, Ctrl-C/SIGTERM, a stop
  on the command channel). The chair may be rolling: a stiff hold or damping would leave its
  momentum to tip the robot over its planted feet, and only the policy knows how to take it out
  with the legs. So the policy keeps driving while the loop ramps the command to zero and judges
  when the robot is at rest (`settle.py`); then `settled` → HOLD, blended out over `blend_s` (from the
  mean of the policy's recent targets, `hot_path.HOLD_FROM_MEAN_S`). A
  fault or an e-stop cuts to DAMPING at once; so does a second stop request during the settle.
- DAMPING: kp = 0, kd > 0, sent continuously until *exit*; entered on any fault or e-stop, and at
  the end of an orderly exit (… → HOLD toward the exit posture, `settle.exit_posture`; → DAMPING
  once that hold has lasted `stop_hold_s`: damping starts from a blended, back-leaning seated
  posture, never from wherever the legs were). An exit asked in HOLD enters a fresh HOLD for it.
- EXIT: after *exit* was requested and damping has been sent for at least `damping_exit_s`.

Re-arming (DAMPING → RAMP, `rearm`) is never automatic: the loop calls it only for an explicit
operator *start* (remote start, key r) once fresh, plausible state has flowed long enough, and
never after an exit was requested.

Events are edge-triggered by the caller (remote buttons, keys, signals, `--autostart`). The
machine is pure logic on a given time base; every transition is recorded with time and reason.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

log = logging.getLogger(__name__)


class State(str, enum.Enum):
    PASSIVE = "PASSIVE"
    RAMP = "RAMP"
    HOLD = "HOLD"
    POLICY = "POLICY"
    SETTLE = "SETTLE"
    DAMPING = "DAMPING"
    EXIT = "EXIT"


DRIVEN = (State.POLICY, State.SETTLE)
"""The states in which the policy computes the targets."""


class Event(str, enum.Enum):
    START = "start"
    """Begin the ramp to the seated default."""
    ENGAGE = "engage"
    """Hand over to the policy (from HOLD)."""
    DISENGAGE = "disengage"
    """Back from the policy to the seated default: settle, then HOLD (remote B). During a settle: a cut."""
    ESTOP = "estop"
    """Damping now (operator)."""
    FAULT = "fault"
    """Damping now (the runtime detected a fault)."""
    EXIT = "exit"
    """End the run: from POLICY settle first, then hold, damp and leave once damping was sent long enough."""


@dataclass(frozen=True, kw_only=True)
class StateMachineConfig:
    """Timings of the state machine."""

    ramp_s: float = 3.0
    """Duration of the ramp from the measured posture to the seated default."""
    blend_s: float = 0.5
    """Duration of the policy blend-in (and blend-out after a settle)."""
    stop_hold_s: float = 2.0
    """At the end of an orderly exit, hold the exit posture this long before damping (`settle.py`:
    in lockstep on Unitree's G1 the lean has taken the pelvis back within 1 s; 2 s is what the
    real-time runs against unitree_mujoco were measured with)."""
    damping_exit_s: float = 1.0
    """Damping is sent at least this long before EXIT."""

    def __post_init__(self):
        for name in ("ramp_s", "blend_s", "stop_hold_s", "damping_exit_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if self.ramp_s < 0.5:
            raise ValueError("ramp_s below 0.5 s would jerk the robot into posture")
        if self.stop_hold_s < self.blend_s:
            raise ValueError(
                f"stop_hold_s ({self.stop_hold_s}) must be >= blend_s ({self.blend_s}): damping at the "
                "end of a run starts from the blended exit posture"
            )


@dataclass(frozen=True, slots=True)
class Transition:
    t: float
    source: State
    target: State
    reason: str

    def as_dict(self) -> dict:
        return {"t": round(self.t, 4), "from": self.source.value, "to": self.target.value, "reason": self.reason}


def smoothstep(x: float) -> float:
    """0 → 1 with zero slope at both ends."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


class StateMachine:
    """Pure transition logic; the loop turns the state into motor commands."""

    def __init__(self, config: StateMachineConfig):
        self.config = config
        self.state = State.PASSIVE
        self.entered_at = 0.0
        self.transitions: list[Transition] = []
        self._exit_requested = False
        self._policy_since = 0.0
        self._first_policy_at: float | None = None
        self._blend_s = {State.RAMP: config.ramp_s, State.POLICY: config.blend_s, State.HOLD: config.blend_s}
        """How long each state's ramp or blend lasts (the config is frozen: built once, read every tick)."""

    def _go(self, target: State, t: float, reason: str) -> None:
        transition = Transition(t, self.state, target, reason)
        self.transitions.append(transition)
        log.info("%.3f s  %s -> %s  (%s)", t, self.state.value, target.value, reason)
        if target is State.POLICY:
            self._policy_since = t
            if self._first_policy_at is None:
                self._first_policy_at = t
        self.state, self.entered_at = target, t

    def progress(self, t: float) -> float:
        """Smoothstep progress of the current state's ramp or blend (1 when it has none); a settle
        carries on the policy's blend-in where a stop interrupted it."""
        if self.state is State.SETTLE:
            d, since = self.config.blend_s, self._policy_since
        else:
            d, since = self._blend_s.get(self.state, 0.0), self.entered_at
        return 1.0 if d <= 0 else smoothstep((t - since) / d)

    def handle(self, event: Event, t: float, reason: str = "") -> bool:
        """Apply an event; returns whether the state changed. Irrelevant events are ignored."""
        why = reason or event.value
        s = self.state
        if s is State.EXIT:
            return False
        if event in (Event.FAULT, Event.ESTOP):
            if s is not State.DAMPING:
                self._go(State.DAMPING, t, why)
                return True
            return False
        if event is Event.EXIT:
            asked_before, self._exit_requested = self._exit_requested, True
            if s is State.POLICY:
                self._go(State.SETTLE, t, why)
                return True
            if s in (State.PASSIVE, State.RAMP):
                self._go(State.DAMPING, t, why)
                return True
            if s is State.HOLD and not asked_before:
                # A hold that did not know the run ends (after B, or before engaging): a fresh one,
                # toward the exit posture, so damping never starts from the plain seated default.
                self._go(State.HOLD, t, f"{why}: the exit posture before damping")
                return True
            # SETTLE: the settle goes on, the run ends after it. A hold entered from it leads to damping
            # once it has lasted `stop_hold_s` (`update`): damping from the policy's last pose let the
            # robot fall backwards off the chair (measured: 114° after a settle from -0.5 m/s and an
            # exit 20 ms into the hold).
            return False
        if event is Event.DISENGAGE:
            if s is State.POLICY:
                self._go(State.SETTLE, t, why)
                return True
            if s is State.SETTLE:  # a second stop while settling: the operator wants it to stop now
                self._go(State.DAMPING, t, f"{why} during the settle: cut")
                return True
            return False
        if event is Event.START and s is State.PASSIVE:
            self._go(State.RAMP, t, why)
            return True
        if (
            event is Event.ENGAGE
            and s is State.HOLD
            and not self._exit_requested
            and t - self.entered_at >= self.config.blend_s
        ):
            self._go(State.POLICY, t, why)
            return True
        return False

    def settled(self, t: float, reason: str) -> bool:
        """SETTLE → HOLD: the loop judged the robot at rest (or the settle ran out of time)."""
        if self.state is not State.SETTLE:
            return False
        self._go(State.HOLD, t, reason)
        return True

    def rearm(self, t: float, reason: str) -> bool:
        """DAMPING → RAMP on the operator's word; refused once an exit was requested."""
        if self.state is not State.DAMPING or self._exit_requested:
            return False
        self._go(State.RAMP, t, reason)
        return True

    def force_exit(self, t: float, reason: str) -> None:
        """End now (the loop has sent its final damping itself): → DAMPING → EXIT."""
        self._exit_requested = True
        if self.state not in (State.DAMPING, State.EXIT):
            self._go(State.DAMPING, t, reason)
        if self.state is not State.EXIT:
            self._go(State.EXIT, t, reason)

    def policy_since(self) -> float | None:
        """When the policy first drove in this run (None: not yet): command schedules are timed from it."""
        return self._first_policy_at

    @property
    def exit_requested(self) -> bool:
        """The run is ending: no engage, no re-arm, and HOLD leads to DAMPING."""
        return self._exit_requested

    def update(self, t: float) -> bool:
        """Time-driven transitions; returns whether the state changed."""
        s, age = self.state, t - self.entered_at
        if s is State.RAMP and age >= self.config.ramp_s:
            self._go(State.HOLD, t, "ramp complete")
            return True
        if s is State.HOLD and self._exit_requested and age >= self.config.stop_hold_s:
            self._go(State.DAMPING, t, "orderly stop")
            return True
        if s is State.DAMPING and self._exit_requested and age >= self.config.damping_exit_s:
            self._go(State.EXIT, t, "exit")
            return True
        return False

    @property
    def finished(self) -> bool:
        return self.state is State.EXIT
