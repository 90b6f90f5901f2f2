"""Settle before the hold: bring a rolling chair to rest with the policy, then let the hold come.

An operator stop (remote B, the duration, Ctrl-C/SIGTERM, a stop on the command channel) may come
while the chair rolls. Freezing the legs (HOLD) or letting them go limp (DAMPING) leaves the
chair's momentum to the planted feet, which then act as a pivot and tip the robot backwards
(measured before this existed: 60° from 0.3 m/s forward). The policy at a zero command is the
only controller that knows how to take that momentum out, so the policy keeps driving while:

- the command ramps to zero at a bounded deceleration (per axis: `lin_decel_mps2`,
  `yaw_decel_radps2`), so the policy is asked for a stop it can do, not a step;
- the robot is judged *at rest* from what the runtime measures: every joint's |dq| and the pelvis
  gyro's |ω| under their limits for `rest_s`, counted from when the command reached zero. The
  runtime has no chair velocity, but a chair that rolls under a seated robot whose feet stay on
  the floor moves its legs, and a chair that stopped leaves them still;
- time is counted in control ticks the loop really ran (a stall of the machine is not time at
  rest), and the settle ends after `timeout_s` at the latest, at rest or not (then logged).

At the end of a run the hold before damping is the *exit posture*: the seated default with both
hip pitch targets raised by `exit_lean_rad` (less flexion), which, with the thighs on the seat, tips
the pelvis *back*. Why: on Unitree's G1 model (the robot's own pelvis mesh, in unitree_mujoco) a
pelvis tipped a little forward (hips 0.03 rad more flexed, as some drives leave them) keeps rolling
forward in a stiff hold at the seated default (+23° after 1.5 s), and damping from there folds the
robot forward over its knees (74°). With the 0.15 rad lean it holds at -7 to -9° (back) and damping
leaves it there (docs/unitree_mujoco.md has the table, `tools/unitree_mujoco_exit.py` measures it).
On the mirror's chair the lean tips the pelvis 3° back and damping ends at 0.2° either way.

Faults and e-stops never settle (DAMPING at once: the policy's inputs or outputs cannot be
trusted); see state_machine.py.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware_msgs import g1_joints as gj
from g1runtime.runtime.state_machine import State, Transition

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SettleConfig:
    """How an operator stop brings the robot to rest before the hold."""

    lin_decel_mps2: float = 1.0
    """Largest decrease of |vx| and |vy| in the command per second."""
    yaw_decel_radps2: float = 1.0
    """Largest decrease of |wz| in the command per second."""
    rest_joint_vel_radps: float = 0.6
    """At rest: every joint's |dq| at most this."""
    rest_gyro_radps: float = 0.3
    """At rest: the pelvis gyro's |ω| at most this."""
    rest_s: float = 0.6
    """At rest this long (in control ticks run), after the command reached zero, ends the settle."""
    timeout_s: float = 5.0
    """The settle ends after this long whatever the robot does (the hold comes, and it is logged)."""
    exit_lean_rad: float = 0.15
    """The exit posture's lean: added to both hip pitch targets of the hold before damping (less hip
    flexion: the pelvis tips back on the seat)."""

    def __post_init__(self) -> None:
        for name in ("lin_decel_mps2", "yaw_decel_radps2", "rest_joint_vel_radps", "rest_gyro_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SettleConfig.{name}={value}: expected a positive, finite number")
        if not 0.0 <= self.rest_s <= self.timeout_s <= 30.0:
            raise ValueError(
                f"SettleConfig: expected 0 <= rest_s ({self.rest_s}) <= timeout_s ({self.timeout_s}) <= 30 s"
            )
        if not (math.isfinite(self.exit_lean_rad) and 0.0 <= self.exit_lean_rad <= MAX_EXIT_LEAN_RAD):
            raise ValueError(
                f"SettleConfig.exit_lean_rad={self.exit_lean_rad}: expected 0 to {MAX_EXIT_LEAN_RAD} rad "
                "(the pelvis leans back on the seat; measured up to 0.2 rad)"
            )


MAX_EXIT_LEAN_RAD = 0.3
_HIP_PITCH = np.array([j.index for j in gj.G1_JOINTS if j.name.endswith("_hip_pitch_joint")])


def exit_posture(default_q_motor: np.ndarray, lean_rad: float) -> np.ndarray:
    """The hold before damping at the end of a run (29,): the seated default, both hips `lean_rad`
    less flexed, so the pelvis leans back on the seat (module docstring)."""
    q = np.array(default_q_motor, dtype=np.float64)
    q[_HIP_PITCH] += lean_rad
    return q


@dataclass(frozen=True, slots=True)
class SettleOutcome:
    """How a settle ended: `at_rest` (else it timed out) after `ticks` control ticks."""

    at_rest: bool
    ticks: int
    duration_s: float

    @property
    def reason(self) -> str:
        verdict = "at rest" if self.at_rest else "settle timed out, not at rest"
        return f"{verdict} after {self.duration_s:.2f} s"


class Settler:
    """One settle at a time: `begin(command)`, then `step(dq, gyro)` once per control tick."""

    def __init__(self, config: SettleConfig, control_period_s: float):
        self.config = config
        self._period_s = control_period_s
        step = np.array([config.lin_decel_mps2, config.lin_decel_mps2, config.yaw_decel_radps2]) * control_period_s
        self._step = step
        self._rest_ticks_needed = math.ceil(config.rest_s / control_period_s - 1e-9)
        self._timeout_ticks = math.ceil(config.timeout_s / control_period_s - 1e-9)
        self.command = np.zeros(3)
        """(3,) the command of the current settle tick."""
        self.active = False
        self._ticks = 0
        self._rest_ticks = 0

    def begin(self, command: np.ndarray) -> None:
        """Start a settle from the command in effect (3,)."""
        self.command = np.array(command, dtype=np.float64)
        self.active, self._ticks, self._rest_ticks = True, 0, 0

    def step(self, dq: np.ndarray, gyro: np.ndarray) -> SettleOutcome | None:
        """One control tick: ramp the command one step towards zero and judge the measured state
        (dq (29,) rad/s, pelvis gyro (3,) rad/s); the outcome once the settle is over, else None."""
        cfg = self.config
        self._ticks += 1
        was_zero = not self.command.any()
        self.command = np.sign(self.command) * np.maximum(np.abs(self.command) - self._step, 0.0)
        still = (
            float(np.max(np.abs(dq))) <= cfg.rest_joint_vel_radps and float(np.linalg.norm(gyro)) <= cfg.rest_gyro_radps
        )
        self._rest_ticks = self._rest_ticks + 1 if (was_zero and still) else 0
        if self._rest_ticks >= self._rest_ticks_needed:
            return self._end(at_rest=True)
        if self._ticks >= self._timeout_ticks:
            return self._end(at_rest=False)
        return None

    def abandon(self) -> int:
        """The settle was cut short (fault, e-stop, a second stop): how many ticks it ran."""
        self.active = False
        return self._ticks

    def _end(self, *, at_rest: bool) -> SettleOutcome:
        self.active = False
        return SettleOutcome(at_rest, self._ticks, self._ticks * self._period_s)


class StopLog:
    """Every stop of a driven robot, as the state machine takes it: a settle (how it ended, how
    long it took) or a cut to damping. `note` reads the new transitions; each call returns the stop
    entries that began or changed, for the tick's record."""

    def __init__(self, settler: Settler, control_period_s: float):
        self._settler, self._period_s = settler, control_period_s
        self.stops: list[dict] = []
        self._seen = 0

    def note(self, transitions: Sequence[Transition]) -> list[dict]:
        changed = []
        for tr in transitions[self._seen :]:
            if tr.source is State.POLICY and tr.target is State.SETTLE:
                self.stops.append({"t": round(tr.t, 4), "reason": tr.reason, "kind": "settle"})
                changed.append(self._update(outcome=None, settle_s=None))
                log.info("stop (%s): settling — the policy brings the chair to rest at a zero command", tr.reason)
            elif tr.source is State.SETTLE and tr.target is State.DAMPING:
                ticks = self._settler.abandon()
                changed.append(self._update(outcome=f"cut: {tr.reason}", settle_s=round(ticks * self._period_s, 3)))
            elif tr.source is State.POLICY and tr.target is State.DAMPING:
                self.stops.append({"t": round(tr.t, 4), "reason": tr.reason, "kind": "cut"})
                changed.append(self._update(outcome="damping", settle_s=0.0))
        self._seen = len(transitions)
        return changed

    def settled(self, outcome: SettleOutcome) -> dict:
        """The current settle ended (at rest or timed out); the entry as it stands now."""
        (log.info if outcome.at_rest else log.warning)("settle: %s", outcome.reason)
        return self._update(
            outcome="at rest" if outcome.at_rest else "timed out", settle_s=round(outcome.duration_s, 3)
        )

    def _update(self, **fields) -> dict:
        self.stops[-1].update(fields)
        return dict(self.stops[-1])
