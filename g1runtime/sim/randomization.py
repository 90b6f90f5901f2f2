"""The paper's Table III randomisation of the scene, and the actor's observation noise: ranges and draws.

With the simulator, not the trainer: training draws them for every env, and evaluation under the
paper's conditions (`g1eval --conditions paper`) draws the same from a rollout's seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.sim.chair import ChairConfig, with_randomization
from g1runtime.sim.model import SceneConfig, SceneIndex, build_model, with_chair


@dataclass(frozen=True, kw_only=True)
class NoiseConfig:
    """Uniform additive noise on the actor observation only (paper Table III; the critic sees it clean)."""

    enabled: bool = True
    """Corrupt the actor observation."""
    ang_vel_radps: float = 0.2
    """±, torso gyro (not in the paper's table; mjlab's G1 value)."""
    gravity: float = 0.05
    """±, projected gravity (paper)."""
    joint_pos_rad: float = 0.01
    """±, joint positions (paper)."""
    joint_vel_radps: float = 1.5
    """±, joint velocities (paper)."""


@dataclass(frozen=True, kw_only=True)
class DomainRandomizationConfig:
    """Model randomization drawn at environment startup and pushes every few seconds (paper Table III)."""

    enabled: bool = False
    """Everything below applies only when enabled."""
    push_interval_s: tuple[float, float] = (2.0, 5.0)
    """A velocity disturbance every U(lo, hi) s."""
    push_lin_vel_mps: tuple[float, float, float] = (0.2, 0.2, 0.1)
    """±, added to the pelvis linear velocity x, y, z."""
    push_ang_vel_radps: tuple[float, float, float] = (0.2, 0.2, 0.3)
    """±, added to the pelvis angular velocity roll, pitch, yaw."""
    foot_friction: tuple[float, float] = (0.3, 1.2)
    """Sole sliding friction U(lo, hi)."""
    encoder_bias_rad: float = 0.015
    """± per joint: the encoders read q + bias (the PD law then holds q_target − bias)."""
    torso_com_offset_m: tuple[float, float, float] = (0.025, 0.025, 0.03)
    """± shift of the torso's centre of mass."""
    chair: bool = True
    """Chair DR of g1runtime.sim.chair.with_randomization (CoM, height, casters, frictions, dampings)."""
    joint_friction_nm: tuple[float, float] = (0.0, 0.0)
    """Coulomb friction per robot joint U(lo, hi) N·m (not in Table III; drawn only when hi > 0, so
    the draws of a run without it are unchanged). The drives have gear friction; a policy trained
    without any stalls under unitree_mujoco's 0.2 N·m at small commands."""

    def __post_init__(self) -> None:
        lo, hi = self.joint_friction_nm
        if not 0.0 <= lo <= hi <= 5.0:
            raise ValueError(f"joint_friction_nm={self.joint_friction_nm}; expected 0 <= lo <= hi <= 5 N·m")


def randomized_model(dr: DomainRandomizationConfig, rng: np.random.Generator) -> mujoco.MjModel:
    """One scene with Table III's model parameters drawn from `rng`: the chair (if `dr.chair`), the
    soles' friction and the torso's CoM, then the joints' friction (the encoder bias is a reading
    error, drawn by the caller)."""
    chair = with_randomization(ChairConfig(), rng) if dr.chair else ChairConfig()
    model = build_model(with_chair(SceneConfig(), chair), with_keyframes=False)
    ix = SceneIndex.from_model(model)
    lo, hi = dr.foot_friction
    model.geom_friction[ix.sole_geoms, 0] = rng.uniform(lo, hi)
    model.body_ipos[ix.torso_body] += rng.uniform(-1, 1, 3) * np.asarray(dr.torso_com_offset_m)
    lo, hi = dr.joint_friction_nm
    if hi > 0.0:
        model.dof_frictionloss[ix.joint_dof] = rng.uniform(lo, hi, len(JOINT_NAMES))
    return model
