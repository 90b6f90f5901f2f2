"""The numbers of a control tick: observation → action → targets and gains → safety clamps → LowCmd_.

The loop decides *what* a tick does (state machine, faults, which targets); a hot path computes
it. `LeanPath` is the one the runtime runs: every buffer allocated once, the observation written
in place into the ONNX input (`ObservationWriter` over the intake's live views), ONNX Runtime
with bound input and output, targets and clamps computed with `out=`, constant gains and their
effort reach precomputed, the command kept as a C image (`LowCmdBuffer`); the targets and the
clamps are one call each into the C kernels (`native.kernel`; without the build the same steps
run in numpy). It exists because a tick that runs right after the core woke from an 18 ms sleep
pays for every Python call and every touched cache line several times over (`g1bench hotpath`).

The straightforward numpy of the earlier loop (a new array per operation) lives in
`g1runtime.bench.reference_path`: `g1bench` measures against it and tests/test_hot_path.py
replays a recorded state sequence through both and compares the LowCmd_ bytes. Each result is
written with the operation the reference uses (same operands, same dtype, same order), which is
why they agree to the bit and not merely to a tolerance.
"""

from __future__ import annotations

from typing import ClassVar, Protocol

import numpy as np

from firmware_msgs import g1_joints as gj
from firmware_msgs.codec import LowCmdBuffer
from g1runtime.policy import LoadedPolicy
from g1runtime.policy.observations import ObservationWriter, TermContext
from g1runtime.runtime.intake import StateIntake
from g1runtime.runtime.native import kernel as _kernel
from g1runtime.runtime.safety import ClampReport, SafetyConfig, TargetBounds, bound_gains


class HotPath(Protocol):
    """What the loop asks of a tick's numbers (`LeanPath`; the bench's reference path too)."""

    name: ClassVar[str]
    in_place_intake: ClassVar[bool]
    """Whether it reads the intake's live arrays (the intake must then be built in place)."""
    q_target: np.ndarray
    command: np.ndarray
    """(3,) the velocity command the observation holds."""
    kp: np.ndarray
    kd: np.ndarray
    passive_kd: np.ndarray
    damping_kd: np.ndarray

    def __init__(self, policy: LoadedPolicy, safety: SafetyConfig, intake: StateIntake) -> None: ...
    def constant_frame(self, kd: np.ndarray) -> None: ...
    def set_command(self, command: np.ndarray) -> None: ...
    def enter_ramp(self, q_measured: np.ndarray) -> None: ...
    def enter_hold(self, target: np.ndarray, *, after_policy: bool) -> None: ...
    def enter_policy(self) -> None: ...
    def observe(self) -> np.ndarray: ...
    def infer(self, obs: np.ndarray) -> np.ndarray: ...
    def policy_targets(self, action: np.ndarray, blend: float) -> None: ...
    def ramp_targets(self, progress: float) -> None: ...
    def hold_targets(self, progress: float) -> None: ...
    def clamp(self, q_measured: np.ndarray) -> ClampReport: ...
    def rehearse(self, q_measured: np.ndarray) -> None: ...
    def encode(self, mode_machine: int) -> bytes: ...


def term_context(policy: LoadedPolicy) -> TermContext:
    spec = policy.spec
    return TermContext(
        joint_index=spec.joint_index,
        default_q=spec.default_q,
        ang_vel_source=spec.ang_vel_source,
        gravity_source=spec.gravity_source,
    )


HOLD_FROM_MEAN_S = 0.2
"""A hold after the policy blends from the average of the policy's targets (an EMA with this time
constant), not from its last target. A gait's targets swing: the DR actors tap at a zero command,
their hip targets ±0.6 rad at ~2.5 Hz while the hips stay put, so the last target is one extreme of
that swing, and holding it kicks the legs. Measured in the mirror (`g1eval --protocol stops`,
stage H's candidate): from the last target the kick rolled the waist 22° sideways in the exit hold
and damping slumped the torso to the waist's limits (41°, pelvis 8°); from the 0.2 s mean, torso
≤ 15.4°, pelvis ≤ 2.3°, leaning back on the backrest as `seated.onnx` does. 0.2 s passes 30 % of a
2.5 Hz swing and keeps the targets' steady part (what holds the waist against gravity)."""


def constant(values: np.ndarray) -> np.ndarray:
    values.setflags(write=False)
    return values


class PathCommon:
    """What both paths hold: the spec's constants and the current command frame."""

    def __init__(self, policy: LoadedPolicy, safety: SafetyConfig, intake: StateIntake):
        spec = self.spec = policy.spec
        self.policy, self.safety, self.intake = policy, safety, intake
        self.bounds = TargetBounds.of(safety, spec.control_period_s)
        n = gj.NUM_JOINTS
        self.zeros = constant(np.zeros(n))
        self.passive_kd = constant(np.full(n, safety.passive_kd))
        self.damping_kd = constant(np.full(n, safety.damping_kd))
        self.q_target: np.ndarray = self.zeros
        """(29,) float64 rad, motor order: the safe target of the latest tick."""
        self.kp: np.ndarray = self.zeros
        self.kd: np.ndarray = self.passive_kd
        self.target_mean = np.zeros(n)
        """(29,) the EMA of the safe targets while the policy drives (`HOLD_FROM_MEAN_S`)."""
        self._mean_alpha = 1.0 - float(np.exp(-spec.control_period_s / HOLD_FROM_MEAN_S))
        self._mean_step = np.zeros(n)
        self._mean_live = False

    def constant_frame(self, kd: np.ndarray) -> None:
        """PASSIVE, DAMPING, EXIT: q = kp = 0 and a constant kd (nothing measured reaches the wire)."""
        self.q_target, self.kp, self.kd = self.zeros, self.zeros, kd

    def track_target_mean(self) -> None:
        """Each policy tick, before its targets: fold the previous tick's safe target into the mean
        (the first policy tick starts it there: the pose the policy took over from)."""
        if not self._mean_live:
            np.copyto(self.target_mean, self.q_target)
            self._mean_live = True
            return
        np.subtract(self.q_target, self.target_mean, out=self._mean_step)
        np.multiply(self._mean_step, self._mean_alpha, out=self._mean_step)
        np.add(self.target_mean, self._mean_step, out=self.target_mean)

    def hold_start(self, *, after_policy: bool) -> np.ndarray:
        """Where a hold blends from: right after policy ticks the mean of their targets, else (after the
        ramp, or a hold entered afresh) the current target."""
        return self.target_mean if after_policy and self._mean_live else self.q_target


class LeanPath(PathCommon):
    """The same numbers with every buffer allocated once (see the module docstring).

    Needs an in-place intake: the observation is bound to its live arrays.
    """

    name: ClassVar[str] = "lean"
    in_place_intake: ClassVar[bool] = True

    def __init__(self, policy: LoadedPolicy, safety: SafetyConfig, intake: StateIntake, *, native: bool = True):
        super().__init__(policy, safety, intake)
        self._kernel = _kernel if native else None
        self.native = self._kernel is not None
        """Targets and clamps by the C kernels (else numpy; the same numbers, tests/test_native.py)."""
        spec, n = self.spec, gj.NUM_JOINTS
        self._bound = policy.actor.bind()
        self.last_action = np.zeros(spec.n_actions, dtype=np.float32)
        self.command = np.zeros(3)
        self._writer = ObservationWriter(
            spec.terms,
            term_context(policy),
            sources=intake.in_place_sources(),
            last_action=self.last_action,
            command=self.command,
            out=self._bound.obs,
        )
        self._cmd = LowCmdBuffer(n)
        # Constants of the spec, computed once with the reference's own operations.
        self._kd_max = constant(np.maximum(spec.kd_motor, safety.passive_kd))
        self._kd_span = constant(spec.kd_motor - safety.passive_kd)
        kp_hold, kd_hold = bound_gains(spec.kp_motor, spec.kd_motor, spec.kp_motor, self._kd_max)
        self._kp_hold, self._kd_hold = constant(kp_hold), constant(kd_hold)
        self._reach_hold = constant(gj.EFFORT_LIMIT_NM / np.maximum(kp_hold, 1e-6))
        self._default_policy = constant(spec.default_q_motor[spec.joint_index])
        # Scratch, (29,) float64 unless noted.
        self._blend_from, self._span, self._pending = np.zeros(n), np.zeros(n), np.zeros(n)
        self._kp_ramp, self._kd_ramp, self._reach_ramp = np.zeros(n), np.zeros(n), np.zeros(n)
        self._lo, self._hi, self._effort, self._stepped = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self._changed = np.zeros(n, dtype=bool)
        self._targets = (np.zeros(n), np.zeros(n))
        """Ping-pong: a tick's clamps read the previous target from one and write the other."""
        self._delta = np.zeros(spec.n_actions)
        self._gains = (self._kp_hold, self._kd_hold, self._reach_hold)

    def set_command(self, command: np.ndarray) -> None:
        self.command[...] = command

    def _next_target(self) -> np.ndarray:
        return self._targets[1] if self.q_target is self._targets[0] else self._targets[0]

    def enter_ramp(self, q_measured: np.ndarray) -> None:
        np.copyto(self._blend_from, q_measured)
        target = self._next_target()
        np.copyto(target, self._blend_from)
        self.q_target = target
        np.subtract(self.spec.default_q_motor, self._blend_from, out=self._span)

    def enter_hold(self, target: np.ndarray, *, after_policy: bool) -> None:
        """Blend to `target` (29,), the seated default or the exit posture, from `hold_start`."""
        np.copyto(self._blend_from, self.hold_start(after_policy=after_policy))
        np.subtract(target, self._blend_from, out=self._span)

    def enter_policy(self) -> None:
        self._writer.reset()
        self.last_action[:] = 0.0
        self._mean_live = False

    def observe(self) -> np.ndarray:
        return self._writer.write()

    def infer(self, obs: np.ndarray) -> np.ndarray:
        return self._bound.run()  # `obs` is the bound input itself

    def policy_targets(self, action: np.ndarray, blend: float) -> None:
        """`PolicySpec.motor_targets` in place (default + blend × scale × action at the joints)."""
        spec, delta = self.spec, self._delta
        self.track_target_mean()
        self.last_action[...] = action  # (`a[...] = b`: the same cast as np.copyto, a third of its cost)
        self._gains = (self._kp_hold, self._kd_hold, self._reach_hold)
        kernel = self._kernel
        if kernel is not None:
            kernel.policy_targets(
                self._pending,
                spec.default_q_motor,
                self._default_policy,
                spec.action_scale,
                blend,
                self.last_action,
                spec.joint_index,
            )
            return
        np.multiply(spec.action_scale, blend, out=delta)
        np.multiply(delta, action, out=delta)
        np.add(self._default_policy, delta, out=delta)
        self._pending[...] = spec.default_q_motor
        self._pending.put(spec.joint_index, delta)

    def _blend(self, progress: float) -> None:
        np.multiply(self._span, progress, out=self._pending)
        np.add(self._blend_from, self._pending, out=self._pending)

    def ramp_targets(self, progress: float) -> None:
        self._blend(progress)
        spec, kp, kd, reach = self.spec, self._kp_ramp, self._kd_ramp, self._reach_ramp
        np.multiply(spec.kp_motor, progress, out=kp)
        np.maximum(kp, 0.0, out=kp)
        np.minimum(kp, spec.kp_motor, out=kp)
        np.multiply(self._kd_span, progress, out=kd)
        np.add(kd, self.safety.passive_kd, out=kd)
        np.maximum(kd, 0.0, out=kd)
        np.minimum(kd, self._kd_max, out=kd)
        np.maximum(kp, 1e-6, out=reach)
        np.divide(gj.EFFORT_LIMIT_NM, reach, out=reach)
        self._gains = (kp, kd, reach)

    def hold_targets(self, progress: float) -> None:
        self._blend(progress)
        self._gains = (self._kp_hold, self._kd_hold, self._reach_hold)

    def rehearse(self, q_measured: np.ndarray) -> None:
        """The tick's numbers once more on the data in hand, with every result discarded.

        Run shortly before a real-time tick so that its code and data are in cache when the state
        arrives (`g1bench hotpath`: a tick after an 18 ms sleep costs several times a warm one).
        Changes nothing: the observation is computed but not stored, the action lands in the
        bound output (read only right after a real run), the clamps write the spare target
        buffer without adopting it, and the command re-encodes the current values.
        """
        self._writer.write(store=False)
        self._bound.run()
        self._clamp_into(self._next_target(), q_measured)
        self.encode(self.intake.mode_machine or 0)

    def clamp(self, q_measured: np.ndarray) -> ClampReport:
        """`safety.clamp_targets` in place: effort reach, then step, then joint limits."""
        target = self._next_target()
        report = self._clamp_into(target, q_measured)
        self.q_target, self.kp, self.kd = target, self._gains[0], self._gains[1]
        return report

    def _clamp_into(self, target: np.ndarray, q_measured: np.ndarray) -> ClampReport:
        reach = self._gains[2]
        kernel = self._kernel
        if kernel is not None:
            b = self.bounds
            return ClampReport(
                *kernel.clamp(
                    self._pending, q_measured, self.q_target, reach, b.max_step_rad, b.lower_rad, b.upper_rad, target
                )
            )
        lo, hi, effort, stepped, changed, b = (
            self._lo,
            self._hi,
            self._effort,
            self._stepped,
            self._changed,
            self.bounds,
        )
        previous = self.q_target
        np.subtract(q_measured, reach, out=lo)
        np.add(q_measured, reach, out=hi)
        np.minimum(np.maximum(self._pending, lo, out=effort), hi, out=effort)
        n_effort = np.count_nonzero(np.not_equal(effort, self._pending, out=changed))
        np.subtract(previous, b.max_step_rad, out=lo)
        np.add(previous, b.max_step_rad, out=hi)
        np.minimum(np.maximum(effort, lo, out=stepped), hi, out=stepped)
        n_step = np.count_nonzero(np.not_equal(stepped, effort, out=changed))
        np.minimum(np.maximum(stepped, b.lower_rad, out=target), b.upper_rad, out=target)
        n_limit = np.count_nonzero(np.not_equal(target, stepped, out=changed))
        return ClampReport(int(n_limit), int(n_effort), int(n_step))

    def encode(self, mode_machine: int) -> bytes:
        cmd = self._cmd
        cmd.q[...], cmd.kp[...], cmd.kd[...] = self.q_target, self.kp, self.kd
        return cmd.encode(mode_machine=mode_machine)
