"""The G1's joint motor drivers, as the simulator sees them.

On the robot each motor driver closes its own PD loop at a high rate on the latest LowCmd_
entry: τ = τ_ff + kp·(q_des − q) + kd·(dq_des − dq), limited to the motor's effort, or no torque
when the motor is disabled (mode 0). The simulator therefore evaluates this law on every physics
step with the current q, dq (not once per command, which is what unitree_mujoco's Python bridge
does and which turns a 500 Hz command stream into a zero-order-held torque).

`MotorDriver` holds the latest *validated* command. A command with NaN/inf anywhere, a wrong
shape, a mode other than 0/1, negative or absurd gains, or a feed-forward torque above the
effort limit is rejected and counted, and the motors keep running on the last good command (the
start-up command is all motors disabled). CRC checks belong to the wire layer, not here.

Inside MuJoCo's step. The scene's actuators (model.py) are this law: τ = ctrl − kp·q − kd·dq
with an affine bias, clamped to ±effort limit by MuJoCo (actuator forcerange), so
`actuator_parameters` folds a command into ctrl = τ_ff + kp·q_des + kd·dq_des and the bias gains
(−kp, −kd), which `write_actuators` puts into a model and its data before each step call. MuJoCo then
evaluates the law on every physics step with that step's q, dq, and under `implicitfast` it
integrates the velocity term implicitly (the actuator's ∂τ/∂dq = −kd enters the step's mass
matrix), as mjlab's G1 actuators do. A disabled motor has kp = kd = ctrl = 0: no torque. No
Python runs per physics step.

Integration limits (measured, MuJoCo 4.1). While a motor is below its effort limit its damping
is implicit and stable for any kd. But MuJoCo drops the implicit ∂τ/∂dq of an actuator whose
force is clamped (forcerange or a joint's actuatorfrcrange alike), so a *saturated* damping
torque is explicit again: kd 8 on a wrist (kd·dt/a = 11) kicked to 5 rad/s then jumps between
+5 and −26 rad/s every step for good. So the explicit caps stay: kd ≤ 1.5·a/dt (a saturated step
then cannot overshoot into the other limit) and kp ≤ 0.8·a/dt² (the stiffness term is explicit
anyway), with a the joint armature, a lower bound of each joint's effective inertia in every
configuration (M ⪰ diag(a)). `integration_gain_caps` computes them and `MotorDriver` applies
gains capped to them (counted in `capped_count`; the command is accepted and reported
unchanged). mjlab's gains (kd·dt/a = 1.26, kp·dt²/a = 0.10) are below and run unchanged; a
damping-mode command (kp 0, kd 8) runs as kd ≈ 1.1 (wrists) … 7.5 (knees), which removes a
joint's velocity within about one step, as the real drivers' damping does. `explicit=True` on
SeatedG1Sim keeps the old path for the trainer benchmark's reference: `torque_into` in Python
before each physics step.

Thread safety: `submit` (a transport thread) builds the new coefficients first and swaps one
reference; the physics thread reads that reference once per step call (`active`). No locks.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from firmware_msgs.g1_joints import EFFORT_LIMIT_NM, KD_MJLAB, KP_MJLAB, NUM_JOINTS

logger = logging.getLogger(__name__)

MODE_DISABLED = 0
MODE_ENABLED = 1


def pd_torque(
    q: np.ndarray,
    dq: np.ndarray,
    q_des: np.ndarray,
    dq_des: np.ndarray,
    tau_ff: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    mode: np.ndarray,
    effort_limit_nm: np.ndarray,
) -> np.ndarray:
    """The motor driver law for all joints. All arguments (29,) (or broadcastable); returns (29,) N·m.

    τ = clip(τ_ff + kp(q_des − q) + kd(dq_des − dq), ±effort_limit) where mode == 1, else 0.
    """
    tau = np.asarray(tau_ff) + np.asarray(kp) * (np.asarray(q_des) - q) + np.asarray(kd) * (np.asarray(dq_des) - dq)
    tau = np.clip(tau, -np.asarray(effort_limit_nm), np.asarray(effort_limit_nm))
    return np.where(np.asarray(mode) == MODE_ENABLED, tau, 0.0)


MAX_DAMPING_STEP_RATIO = 1.5
"""Largest kd·dt/armature applied (explicit, or saturated, damping is unstable at 2)."""
MAX_STIFFNESS_STEP_RATIO = 0.8
"""Largest kp·dt²/armature applied (stable together with the damping cap: 0.8 < 4 − 2·1.5)."""


def integration_gain_caps(armature_kgm2: np.ndarray, timestep_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(kp_cap, kd_cap), each (29,), the largest gains a step of `timestep_s` integrates stably.

    kd_cap = 1.5·a/dt, kp_cap = 0.8·a/dt², with a the joint armature (a lower bound of the joint's
    effective inertia in every configuration).
    """
    a = np.asarray(armature_kgm2, dtype=np.float64)
    if a.shape != (NUM_JOINTS,) or np.any(a <= 0.0):
        raise ValueError(f"integration_gain_caps: expected {NUM_JOINTS} positive armatures, got {a!r}")
    if not timestep_s > 0.0:
        raise ValueError(f"integration_gain_caps: timestep_s={timestep_s}; expected > 0")
    return MAX_STIFFNESS_STEP_RATIO * a / timestep_s**2, MAX_DAMPING_STEP_RATIO * a / timestep_s


@dataclass(frozen=True, kw_only=True)
class CommandLimits:
    """What the simulated drivers accept; anything outside is rejected as a whole command."""

    max_kp: float = 500.0
    """Largest accepted position gain, N·m/rad (mjlab's largest is 99; Unitree stand-up scripts use ≤ 350)."""
    max_kd: float = 50.0
    """Largest accepted velocity gain, N·m·s/rad."""
    effort_limit_nm: tuple[float, ...] = field(default_factory=lambda: tuple(EFFORT_LIMIT_NM))
    """(29,) per-motor torque limit; also the largest accepted |τ_ff|."""

    def __post_init__(self) -> None:
        if not (self.max_kp > 0 and self.max_kd > 0 and math.isfinite(self.max_kp) and math.isfinite(self.max_kd)):
            raise ValueError(f"CommandLimits: max_kp={self.max_kp}, max_kd={self.max_kd}; expected finite and > 0")
        if len(self.effort_limit_nm) != NUM_JOINTS or not all(v > 0 for v in self.effort_limit_nm):
            raise ValueError(f"CommandLimits.effort_limit_nm: expected {NUM_JOINTS} positive values")


@dataclass(frozen=True, kw_only=True)
class MotorCommand:
    """One command for the 29 motors, motor order, each (29,) float64 (mode int)."""

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    tau_nm: np.ndarray
    """Feed-forward torque."""
    kp: np.ndarray
    """N·m/rad."""
    kd: np.ndarray
    """N·m·s/rad."""
    mode: np.ndarray
    """1 = enabled (PD + feed-forward), 0 = disabled (no torque)."""

    @classmethod
    def disabled(cls) -> MotorCommand:
        """Every motor off (what the drivers run before the first good command)."""
        zeros = np.zeros(NUM_JOINTS)
        return cls(
            q_rad=zeros, dq_rad_s=zeros, tau_nm=zeros, kp=zeros, kd=zeros, mode=np.zeros(NUM_JOINTS, dtype=np.int64)
        )

    @classmethod
    def hold(cls, q_rad: np.ndarray, *, kp: np.ndarray | None = None, kd: np.ndarray | None = None) -> MotorCommand:
        """PD hold of `q_rad` (29,) with mjlab's gains unless given; zero velocity and feed-forward."""
        zeros = np.zeros(NUM_JOINTS)
        return cls(
            q_rad=np.array(q_rad, dtype=float),
            dq_rad_s=zeros,
            tau_nm=zeros,
            kp=np.array(KP_MJLAB if kp is None else kp, dtype=float),
            kd=np.array(KD_MJLAB if kd is None else kd, dtype=float),
            mode=np.ones(NUM_JOINTS, dtype=np.int64),
        )


def command_violation(cmd: MotorCommand, limits: CommandLimits) -> str | None:
    """Why `cmd` must be rejected, or None if it is acceptable."""
    fields = {
        "q_rad": cmd.q_rad,
        "dq_rad_s": cmd.dq_rad_s,
        "tau_nm": cmd.tau_nm,
        "kp": cmd.kp,
        "kd": cmd.kd,
        "mode": cmd.mode,
    }
    arrays = {}
    for name, value in fields.items():
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            return f"{name} is not numeric"
        if arr.shape != (NUM_JOINTS,):
            return f"{name} has shape {arr.shape}, expected ({NUM_JOINTS},)"
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            return f"{name} is not finite at motor(s) {bad.tolist()}"
        arrays[name] = arr
    bad = np.flatnonzero((arrays["mode"] != MODE_DISABLED) & (arrays["mode"] != MODE_ENABLED))
    if bad.size:
        return f"mode must be 0 or 1, got {arrays['mode'][bad].tolist()} at motor(s) {bad.tolist()}"
    for name, upper in (("kp", limits.max_kp), ("kd", limits.max_kd)):
        bad = np.flatnonzero((arrays[name] < 0) | (arrays[name] > upper))
        if bad.size:
            return f"{name} outside [0, {upper}] at motor(s) {bad.tolist()}: {arrays[name][bad].tolist()}"
    limit = np.asarray(limits.effort_limit_nm)
    bad = np.flatnonzero(np.abs(arrays["tau_nm"]) > limit)
    if bad.size:
        return f"|tau_nm| above the effort limit at motor(s) {bad.tolist()}: {arrays['tau_nm'][bad].tolist()}"
    return None


@dataclass(frozen=True)
class _Coefficients:
    """The active command folded into τ = bias − kp·q − kd·dq (mode 0 motors have all zeros)."""

    command: MotorCommand
    bias: np.ndarray
    """feedforward + kp·q_des."""
    feedforward: np.ndarray
    """τ_ff + kd·dq_des (zero where disabled)."""
    kp: np.ndarray
    """Applied stiffness (capped, zero where disabled)."""
    kd: np.ndarray
    """Applied damping (capped, zero where disabled)."""
    capped: bool


class MotorDriver:
    """The 29 simulated motor drivers: latest good command in, joint torques out.

    `kp_cap`/`kd_cap` (29,) are the integration caps (see module docstring; SeatedG1Sim passes
    `integration_gain_caps` of its model); None = no cap. One driver per simulator: the explicit
    path uses a scratch buffer.
    """

    _LOG_EVERY_N = 500

    def __init__(
        self, limits: CommandLimits | None = None, *, kp_cap: np.ndarray | None = None, kd_cap: np.ndarray | None = None
    ) -> None:
        self.limits = limits or CommandLimits()
        self._upper = np.asarray(self.limits.effort_limit_nm, dtype=np.float64)
        self._lower = -self._upper
        self._kp_cap = np.full(NUM_JOINTS, np.inf) if kp_cap is None else np.array(kp_cap, dtype=np.float64)
        self._kd_cap = np.full(NUM_JOINTS, np.inf) if kd_cap is None else np.array(kd_cap, dtype=np.float64)
        if self._kp_cap.shape != (NUM_JOINTS,) or self._kd_cap.shape != (NUM_JOINTS,):
            raise ValueError(f"MotorDriver: kp_cap and kd_cap must have shape ({NUM_JOINTS},)")
        self._scratch = np.empty(NUM_JOINTS)
        self.accepted_count = 0
        self.rejected_count = 0
        self.capped_count = 0
        self.last_rejection: str | None = None
        self._active = self._fold(MotorCommand.disabled())

    def reset(self) -> None:
        """All motors disabled; counters cleared."""
        self._active = self._fold(MotorCommand.disabled())
        self.accepted_count = 0
        self.rejected_count = 0
        self.capped_count = 0
        self.last_rejection = None

    @property
    def applied_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kd) (29,) actually applied: capped, zero for disabled motors."""
        return self._active.kp.copy(), self._active.kd.copy()

    @property
    def command(self) -> MotorCommand:
        """The command the motors are running on."""
        return self._active.command

    def _reject(self, reason: str) -> bool:
        self.rejected_count += 1
        self.last_rejection = reason
        if self.rejected_count % self._LOG_EVERY_N == 1:
            logger.warning(
                "motor command rejected (%d so far): %s; keeping the last good command", self.rejected_count, reason
            )
        return False

    def submit(self, cmd: MotorCommand) -> bool:
        """Validate and adopt `cmd`. Returns False (and keeps the previous command) if rejected."""
        reason = command_violation(cmd, self.limits)
        if reason is not None:
            return self._reject(reason)
        active = self._fold(cmd)
        self._active = active
        self.accepted_count += 1
        if active.capped:
            self.capped_count += 1
            if self.capped_count % self._LOG_EVERY_N == 1:
                logger.info(
                    "motor gains above what a physics step integrates stably were capped "
                    "(%d commands so far); see g1runtime.sim.motors",
                    self.capped_count,
                )
        return True

    def _fold(self, cmd: MotorCommand) -> _Coefficients:
        copied = MotorCommand(
            q_rad=np.array(cmd.q_rad, dtype=np.float64),
            dq_rad_s=np.array(cmd.dq_rad_s, dtype=np.float64),
            tau_nm=np.array(cmd.tau_nm, dtype=np.float64),
            kp=np.array(cmd.kp, dtype=np.float64),
            kd=np.array(cmd.kd, dtype=np.float64),
            mode=np.array(cmd.mode, dtype=np.int64),
        )
        for arr in (copied.q_rad, copied.dq_rad_s, copied.tau_nm, copied.kp, copied.kd, copied.mode):
            arr.setflags(write=False)
        on = (copied.mode == MODE_ENABLED).astype(np.float64)
        kp = np.minimum(copied.kp, self._kp_cap) * on
        kd = np.minimum(copied.kd, self._kd_cap) * on
        capped = bool(np.any(((copied.kp > self._kp_cap) | (copied.kd > self._kd_cap)) & (on > 0)))
        feedforward = copied.tau_nm * on + kd * copied.dq_rad_s
        return _Coefficients(
            command=copied, bias=feedforward + kp * copied.q_rad, feedforward=feedforward, kp=kp, kd=kd, capped=capped
        )

    def set_position_targets(self, q_rad: np.ndarray) -> bool:
        """Replace only q_des of the running command (a policy's per-step update); ~10× cheaper than submit.

        Gains, modes, dq_des and τ_ff stay as last submitted (and validated). Rejected and
        counted like `submit` if `q_rad` is not (29,) or not finite.
        """
        q = np.array(q_rad, dtype=np.float64)
        if q.shape != (NUM_JOINTS,) or not np.isfinite(q).all():
            return self._reject(f"q_rad must be ({NUM_JOINTS},) and finite, got shape {q.shape}")
        q.setflags(write=False)
        active = self._active
        self._active = dataclasses.replace(
            active, command=dataclasses.replace(active.command, q_rad=q), bias=active.feedforward + active.kp * q
        )
        self.accepted_count += 1
        return True

    def torque_into(self, q: np.ndarray, dq: np.ndarray, out: np.ndarray) -> None:
        """Write the driver torques (29,) N·m for joint state q (rad), dq (rad/s) into `out`.

        The explicit reference path (five numpy calls, no allocation); equals `pd_torque` with the
        applied (capped) gains, up to rounding, and what the actuators compute for the same state.
        """
        active = self._active
        scratch = self._scratch
        np.multiply(active.kp, q, out=scratch)
        np.subtract(active.bias, scratch, out=scratch)
        np.multiply(active.kd, dq, out=out)
        np.subtract(scratch, out, out=scratch)
        np.clip(scratch, self._lower, self._upper, out=out)

    @property
    def active(self) -> _Coefficients:
        """The folded running command (a new object whenever the command changes)."""
        return self._active

    def torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """(29,) N·m driver torques for joint state q, dq (allocating convenience form)."""
        out = np.empty(NUM_JOINTS)
        self.torque_into(q, dq, out)
        return out


def write_actuators(active: _Coefficients, biasprm: np.ndarray, ctrl: np.ndarray) -> None:
    """Put the folded command into the scene's 29 actuators: `biasprm` (29, ≥3) rows of
    model.actuator_biasprm and `ctrl` (29,) of data.ctrl (views, motor order), so MuJoCo's
    actuator force is clip(ctrl − kp·q − kd·dq, ±effort) = the driver law."""
    biasprm[:, 0] = 0.0
    np.negative(active.kp, out=biasprm[:, 1])
    np.negative(active.kd, out=biasprm[:, 2])
    ctrl[:] = active.bias


def clear_actuator_gains(biasprm: np.ndarray) -> None:
    """Bias gains zero: the actuators become plain torque motors (ctrl = τ, clamped), for the explicit path."""
    biasprm[:, :3] = 0.0
