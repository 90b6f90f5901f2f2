"""Evaluation conditions: "nominal" (the scene as built, clean sensors) or "paper" (the paper's
random-command evaluation keeps the training-time disturbances, Sec. IV).

"paper" gives each rollout, from its seed: a Table III scene (chair, sole friction, torso CoM;
g1runtime.train.sims.randomized_model), velocity pushes on the pelvis every 2–5 s, and the actor's
observation noise with a per-rollout joint-encoder bias. The ranges are the trainer's own
(g1runtime.sim.randomization: DomainRandomizationConfig, NoiseConfig), so training and evaluation
cannot drift apart.

Where the noise goes. The runtime builds its observation from LowState_, so the noise is put on
what the mirror publishes — joint positions (+ bias), joint velocities, both IMUs' gyros and
orientations (a small tilt of ± the gravity amplitude, so projected gravity moves by about that)
— never on the physics or the ground truth the evaluator scores. It also reaches the mirror's
motor-power integral (CoT), which the random-command protocol does not report.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from g1runtime.sim.physics import SeatedG1Sim

CONDITIONS = ("nominal", "paper")


class DisturbedSim(SeatedG1Sim):
    """A SeatedG1Sim with the paper's pushes and sensor noise (see the module docstring)."""

    def __init__(self, model: mujoco.MjModel, *, seed: int, dr, noise) -> None:
        self._dr, self._noise = dr, noise
        self._rng = np.random.default_rng([seed, 0xE7])
        self._next_push_s = math.inf
        self.encoder_bias = np.zeros(29)
        self.pushes = 0
        super().__init__(model)

    def reset(self, *args, **kwargs) -> None:
        self.encoder_bias = self._rng.uniform(-self._dr.encoder_bias_rad, self._dr.encoder_bias_rad, 29)
        super().reset(*args, **kwargs)
        self._next_push_s = self.time_s + self._rng.uniform(*self._dr.push_interval_s)
        self._perturb_sensors()

    def _write_command(self) -> None:
        # The drivers close their loop on the same biased encoders: τ = kp(q* − (q + bias)) + …
        super()._write_command()
        self._ctrl -= self.driver.active.kp * self.encoder_bias

    def step(self, n_substeps: int = 1) -> None:
        if self.time_s >= self._next_push_s:
            amp = np.concatenate([self._dr.push_lin_vel_mps, self._dr.push_ang_vel_radps])
            self.data.qvel[self.index.robot_dof] += self._rng.uniform(-1.0, 1.0, 6) * amp
            self._next_push_s = self.time_s + self._rng.uniform(*self._dr.push_interval_s)
            self.pushes += 1
        super().step(n_substeps)
        self._perturb_sensors()

    def _perturb_sensors(self) -> None:
        sd, ix, rng, n = self.data.sensordata, self.index, self._rng, self._noise
        sd[ix.joint_pos_sensor] += self.encoder_bias + rng.uniform(-n.joint_pos_rad, n.joint_pos_rad, 29)
        sd[ix.joint_vel_sensor] += rng.uniform(-n.joint_vel_radps, n.joint_vel_radps, 29)
        for gyro, quat in ((ix.pelvis_imu_gyro, ix.pelvis_imu_quat), (ix.torso_imu_gyro, ix.torso_imu_quat)):
            sd[gyro] += rng.uniform(-n.ang_vel_radps, n.ang_vel_radps, 3)
            tilt = np.empty(4)
            mujoco.mju_euler2Quat(tilt, np.append(rng.uniform(-n.gravity, n.gravity, 2), 0.0), "xyz")
            out = np.empty(4)
            mujoco.mju_mulQuat(out, sd[quat], tilt)
            sd[quat] = out


def build_sim(conditions: str, *, seed: int, randomize_chair: bool, joint_friction_nm: float = 0.0) -> SeatedG1Sim:
    """The simulator a rollout runs on. `randomize_chair` alone draws only the chair (nominal
    sensors); "paper" draws the whole Table III scene and disturbs it; `joint_friction_nm` > 0 puts
    that Coulomb friction on every robot joint."""
    from g1runtime.sim.chair import ChairConfig, with_randomization
    from g1runtime.sim.model import SceneConfig, with_chair

    if conditions not in CONDITIONS:
        raise ValueError(f"conditions={conditions!r}; expected one of {CONDITIONS}")
    if conditions == "paper":
        from g1runtime.sim.randomization import DomainRandomizationConfig, NoiseConfig, randomized_model

        # A fixed friction is the DR draw over (f, f): drawn last, so the Table III draws are unchanged.
        friction = (joint_friction_nm, joint_friction_nm)
        dr = DomainRandomizationConfig(enabled=True, joint_friction_nm=friction)
        noise = NoiseConfig(enabled=True)
        model = randomized_model(dr, np.random.default_rng([seed, 0xD0]))
        return DisturbedSim(model, seed=seed, dr=dr, noise=noise)
    cfg = SceneConfig(joint_friction_nm=joint_friction_nm)
    if randomize_chair:
        cfg = with_chair(cfg, with_randomization(ChairConfig(), np.random.default_rng(seed)))
    return SeatedG1Sim.from_config(cfg)
