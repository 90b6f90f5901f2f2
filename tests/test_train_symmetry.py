"""Left/right mirror of observations and actions (SY)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("rsl_rl")

import torch
from tensordict import TensorDict

from firmware_msgs.g1_joints import JOINT_INDEX
from g1runtime.train import symmetry as sym
from g1runtime.train.config import EnvConfig, NoiseConfig
from g1runtime.train.contract import ACTOR_WIDTH, load_contract
from g1runtime.train.env import SeatedLocomotionEnv
from g1runtime.train.layout import PRIVILEGED_LAYOUT


@pytest.fixture(scope="module")
def spec():
    return load_contract(EnvConfig().spec_path)[0]


def test_tables_are_involutions(spec):
    actor = sym.mirror_table(sym.actor_layout(spec.terms, spec.n_actions), spec.joint_index)
    critic = sym.mirror_table(sym.actor_layout(spec.terms, spec.n_actions) + PRIVILEGED_LAYOUT, spec.joint_index)
    joints = sym.joint_mirror(spec.joint_index)
    assert actor[0].size == ACTOR_WIDTH
    for table in (actor, critic, joints):
        assert sym.is_involution(table)
        x = np.random.default_rng(0).normal(size=(5, table[0].size))
        np.testing.assert_allclose(sym.mirror(sym.mirror(x, table), table), x)


def test_actor_layout_rules(spec):
    table = sym.mirror_table(sym.actor_layout(spec.terms, spec.n_actions), spec.joint_index)
    obs = np.zeros(ACTOR_WIDTH)
    obs[0:3] = (0.1, 0.2, 0.3)  # torso angular velocity (axial)
    obs[3:6] = (0.05, 0.02, -0.99)  # projected gravity (polar)
    obs[6 + JOINT_INDEX["left_hip_roll_joint"]] = 0.2
    obs[6 + JOINT_INDEX["left_knee_joint"]] = 0.3
    obs[93:96] = (0.3, 0.2, 0.4)  # command
    m = sym.mirror(obs, table)
    np.testing.assert_allclose(m[0:3], (-0.1, 0.2, -0.3))
    np.testing.assert_allclose(m[3:6], (0.05, -0.02, -0.99))
    assert m[6 + JOINT_INDEX["right_hip_roll_joint"]] == pytest.approx(-0.2)
    assert m[6 + JOINT_INDEX["right_knee_joint"]] == pytest.approx(0.3)
    assert m[6 + JOINT_INDEX["left_knee_joint"]] == 0.0
    np.testing.assert_allclose(m[93:96], (0.3, -0.2, -0.4))


def test_seated_default_is_its_own_mirror_image(spec):
    perm, sign = sym.joint_mirror(spec.joint_index)
    np.testing.assert_allclose(spec.default_q[perm] * sign, spec.default_q)
    # The env's state at a noise-free reset (robot and chair are left/right symmetric).
    cfg = dataclasses.replace(
        EnvConfig(), noise=NoiseConfig(enabled=False), reset_joint_noise_rad=0.0, random_initial_episode_time=False
    )
    env = SeatedLocomotionEnv(cfg, num_envs=1, num_threads=1, seed=0)
    try:
        env.command[:] = 0.0
        env._obs = env._observe(env._snapshot())
        obs = env.get_observations()
        for group in ("actor", "critic"):
            x = obs[group].numpy()[0]
            np.testing.assert_allclose(sym.mirror(x, env.mirror_tables_np[group]), x, atol=5e-3)
    finally:
        env.close()


def test_augment_doubles_the_batch_with_mirror_images(spec):
    class FakeEnv:
        pass

    env = FakeEnv()
    actor = sym.mirror_table(sym.actor_layout(spec.terms, spec.n_actions), spec.joint_index)
    joints = sym.joint_mirror(spec.joint_index)
    env.mirror_tables = {
        "actor": tuple(map(torch.as_tensor, actor)),
        "actions": (torch.as_tensor(joints[0]), torch.as_tensor(joints[1], dtype=torch.float32)),
    }
    x = torch.randn(4, ACTOR_WIDTH)
    a = torch.randn(4, 29)
    obs, act = sym.augment(env, TensorDict({"actor": x}, batch_size=[4]), a)
    assert obs.batch_size[0] == 8 and act.shape == (8, 29)
    assert torch.equal(obs["actor"][:4], x)
    np.testing.assert_allclose(obs["actor"][4:].numpy(), sym.mirror(x.numpy(), actor), atol=1e-6)
    np.testing.assert_allclose(act[4:].numpy(), sym.mirror(a.numpy(), joints), atol=1e-6)
