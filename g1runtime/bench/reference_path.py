"""The earlier loop's numbers: one new array per operation (the baseline `g1bench` measures).

Not reachable from any command line: it exists to be measured against (`g1bench`, `BEFORE`)
and to check `LeanPath` bit for bit (tests/test_hot_path.py sends a recorded state sequence
through both and compares the LowCmd_ bytes). A tick here builds the observation from a
`Proprioception`, calls the ONNX session with a feed dict and encodes the command from arrays.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from firmware_msgs import g1_joints as gj
from firmware_msgs.codec import LowCmdEncoder
from g1runtime.policy import LoadedPolicy
from g1runtime.policy.observations import ObservationBuilder, Proprioception
from g1runtime.runtime.hot_path import HotPath, LeanPath, PathCommon, term_context
from g1runtime.runtime.intake import StateIntake
from g1runtime.runtime.safety import ClampReport, SafetyConfig, bound_gains, clamp_targets


class ReferencePath(PathCommon):
    """The earlier loop's numbers, one new array per operation (the baseline)."""

    name: ClassVar[str] = "reference"
    in_place_intake: ClassVar[bool] = False

    def __init__(self, policy: LoadedPolicy, safety: SafetyConfig, intake: StateIntake):
        super().__init__(policy, safety, intake)
        self._obs = ObservationBuilder(self.spec.terms, term_context(policy))
        self._encoder = LowCmdEncoder()
        self.last_action = np.zeros(self.spec.n_actions, dtype=np.float32)
        self.command = np.zeros(3)
        self._blend_from = np.zeros(gj.NUM_JOINTS)
        self._hold_to = self.spec.default_q_motor
        self._pending = self.zeros
        self._gains = (self.zeros, self.zeros)

    def set_command(self, command: np.ndarray) -> None:
        self.command = command

    def enter_ramp(self, q_measured: np.ndarray) -> None:
        self._blend_from = q_measured.astype(np.float64)
        self.q_target = self._blend_from.copy()

    def enter_hold(self, target: np.ndarray, *, after_policy: bool) -> None:
        self._blend_from = self.hold_start(after_policy=after_policy).copy()
        self._hold_to = np.array(target, dtype=np.float64)

    def enter_policy(self) -> None:
        self._obs.reset()
        self.last_action[:] = 0.0
        self._mean_live = False

    def observe(self) -> np.ndarray:
        m, torso = self.intake.measured, self.intake.torso
        if m is None:
            raise ValueError("observe: no state has been taken yet")
        torso_quat, torso_gyro = torso if torso is not None else (None, None)
        proprio = Proprioception(
            q=m.q,
            dq=m.dq,
            pelvis_quat=m.pelvis_quat,
            pelvis_gyro=m.pelvis_gyro,
            torso_quat=torso_quat,
            torso_gyro=torso_gyro,
        )
        return self._obs.build(proprio, self.last_action, self.command)

    def infer(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.actor(obs)

    def policy_targets(self, action: np.ndarray, blend: float) -> None:
        spec = self.spec
        self.track_target_mean()
        self.last_action[:] = action
        self._pending, self._gains = spec.motor_targets(action, blend), (spec.kp_motor, spec.kd_motor)

    def ramp_targets(self, progress: float) -> None:
        spec, passive = self.spec, self.safety.passive_kd
        self._pending = self._blend_from + progress * (spec.default_q_motor - self._blend_from)
        self._gains = (progress * spec.kp_motor, passive + progress * (spec.kd_motor - passive))

    def hold_targets(self, progress: float) -> None:
        spec = self.spec
        self._pending = self._blend_from + progress * (self._hold_to - self._blend_from)
        self._gains = (spec.kp_motor, spec.kd_motor)

    def clamp(self, q_measured: np.ndarray) -> ClampReport:
        spec = self.spec
        kp, kd = bound_gains(*self._gains, spec.kp_motor, np.maximum(spec.kd_motor, self.safety.passive_kd))
        target, report = clamp_targets(
            self._pending, q_measured=q_measured, q_previous_target=self.q_target, kp=kp, bounds=self.bounds
        )
        self.q_target, self.kp, self.kd = target, kp, kd
        return report

    def rehearse(self, q_measured: np.ndarray) -> None:
        """The earlier loop had no rehearsal (see `LeanPath.rehearse`)."""

    def encode(self, mode_machine: int) -> bytes:
        return self._encoder.encode(
            q=self.q_target, dq=self.zeros, tau=self.zeros, kp=self.kp, kd=self.kd, mode=1, mode_machine=mode_machine
        )


HOT_PATHS: dict[str, type[HotPath]] = {"lean": LeanPath, "reference": ReferencePath}
"""The implementations `g1bench` compares, by the name its output prints."""
