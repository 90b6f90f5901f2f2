"""The zero-command smoothness step (PpoConfig.still_mean_steps): on the stored rollout, the actor's
mean changes less from one zero-command step to the next, and only zero-command pairs count."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from g1runtime.train.config import EnvConfig, TrainConfig
from g1runtime.train.env import SeatedLocomotionEnv
from g1runtime.train.ppo import build_algorithm


@pytest.fixture(scope="module")
def env():
    e = SeatedLocomotionEnv(EnvConfig(), num_envs=4, num_threads=2, seed=0)
    yield e
    e.close()


def _algorithm(env, steps: int):
    base = TrainConfig()
    cfg = dataclasses.replace(
        base, num_envs=4, num_steps_per_env=8, ppo=dataclasses.replace(base.ppo, still_mean_steps=steps)
    )
    alg = build_algorithm(env, cfg)
    st = alg.storage
    obs = torch.randn(8, 4, st.observations["actor"].shape[-1], generator=torch.Generator().manual_seed(0))
    obs[:, :2, -3:] = 0.0  # envs 0 and 1 hold a zero command
    obs[:, 2:, -3:] = 0.5  # envs 2 and 3 move
    st.observations["actor"][:] = obs
    st.dones[:] = 0
    st.dones[3, 1] = 1  # env 1 is reset after step 3: (3, 4) is not a pair
    return alg


def test_only_zero_command_steps_of_one_episode_pair_up(env):
    alg = _algorithm(env, steps=1)
    now, after = alg.zero_command_pairs()
    assert len(now) == 7 + 6
    assert torch.all(now["actor"][:, -3:] == 0.0) and torch.all(after["actor"][:, -3:] == 0.0)
    alg.storage.observations["actor"][..., -1] = 0.2  # nobody holds a zero command
    assert alg.zero_command_pairs() is None and math.isnan(alg._still_mean_update())


def test_the_steps_shrink_the_means_change_where_asked_and_are_off_by_default(env):
    alg = _algorithm(env, steps=20)
    alg.learning_rate = 1e-3
    pairs = alg.zero_command_pairs()
    before = float(alg.still_mean_loss(pairs).detach())
    assert alg._still_mean_update() == pytest.approx(before)
    assert float(alg.still_mean_loss(pairs).detach()) < 0.5 * before
    off = _algorithm(env, steps=0)
    weights = [p.detach().clone() for p in off.actor.parameters()]
    assert math.isnan(off._still_mean_update())
    assert all(torch.equal(a, b) for a, b in zip(weights, off.actor.parameters()))
