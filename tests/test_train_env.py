"""The training environment: shapes, no observation drift from the runtime's builder, terminations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("rsl_rl")

import torch

from g1runtime.policy.observations import ObservationBuilder, Proprioception, TermContext
from g1runtime.train.config import EnvConfig, NoiseConfig
from g1runtime.train.contract import ACTOR_WIDTH, noise_amplitudes
from g1runtime.train.env import PRIVILEGED_WIDTH, SeatedLocomotionEnv
from g1runtime.train.sims import ThreadedSims
from g1runtime.train.terminations import termination_flags

N_ENVS = 3


@pytest.fixture(scope="module", params=["batched", "reference"])
def clean_env(request):
    env = SeatedLocomotionEnv(
        dataclasses.replace(
            EnvConfig(), noise=NoiseConfig(enabled=False), random_initial_episode_time=False, stepping=request.param
        ),
        num_envs=N_ENVS,
        num_threads=2,
        seed=3,
    )
    yield env
    env.close()


def _synced_sims(env):
    """The reference path's per-env SeatedG1Sim instances (batched rows are compared with SeatedG1Sim in
    test_train_sims.py; the reading code after the buffers is the same for both paths)."""
    if not isinstance(env.sims, ThreadedSims):
        pytest.skip("batched stepping keeps envs as state rows; see test_train_sims.py")
    return env.sims.sims


def _random_actions(seed: int) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).normal(0, 0.3, (N_ENVS, 29)).astype(np.float32))


def test_step_and_reset_shapes(clean_env):
    env = clean_env
    obs = env.get_observations()
    assert obs["actor"].shape == (N_ENVS, ACTOR_WIDTH)
    assert obs["critic"].shape == (N_ENVS, ACTOR_WIDTH + PRIVILEGED_WIDTH)
    obs, reward, done, extras = env.step(_random_actions(0))
    assert obs["actor"].dtype == torch.float32 and obs["critic"].shape[1] == env.critic_width
    assert reward.shape == (N_ENVS,) and torch.isfinite(reward).all()
    assert done.shape == (N_ENVS,) and done.dtype == torch.bool
    assert extras["time_outs"].shape == (N_ENVS,)
    env._reset_envs(np.array([1]))
    assert env.episode_length[1] == 0 and np.all(env.last_action[1] == 0.0)


def test_returned_observations_are_fresh_tensors(clean_env):
    """rsl_rl stores the observation given to act(): the env must not overwrite it in place."""
    first = clean_env.get_observations()["actor"].clone()
    kept = clean_env.get_observations()["actor"]
    clean_env.step(_random_actions(1))
    assert torch.equal(kept, first)


def test_actor_observation_is_what_the_runtime_builder_makes(clean_env):
    """Same sensors → same 96 floats as g1runtime.policy.observations builds from each robot's LowState."""
    env = clean_env
    env.step(_random_actions(2))
    env.step(_random_actions(3))
    obs = env.get_observations()["actor"].numpy()
    spec = env.spec
    ctx = TermContext(
        joint_index=spec.joint_index,
        default_q=spec.default_q,
        ang_vel_source=spec.ang_vel_source,
        gravity_source=spec.gravity_source,
    )
    for i, sim in enumerate(_synced_sims(env)):
        st = sim.robot_state()
        builder = ObservationBuilder(spec.terms, ctx)
        proprio = Proprioception(
            q=st.q_rad,
            dq=st.dq_rad_s,
            pelvis_quat=st.pelvis_quat_wxyz,
            pelvis_gyro=st.pelvis_gyro_rad_s,
            torso_quat=st.torso_quat_wxyz,
            torso_gyro=st.torso_gyro_rad_s,
        )
        expected = builder.build(proprio, env.last_action[i], env.command[i].astype(np.float32))
        np.testing.assert_allclose(obs[i], expected, atol=1e-6)
        np.testing.assert_allclose(obs[i, 64:93], env.last_action[i])  # the raw action, not the target


def test_batched_read_agrees_with_ground_truth(clean_env):
    env = clean_env
    env.step(_random_actions(4))
    snap = env._snapshot()
    kin = env._kinematics(snap)
    for i, sim in enumerate(_synced_sims(env)):
        t = sim.truth()
        assert kin["seat_contact"][i] == t.seat_contact
        np.testing.assert_array_equal(snap.foot_contact[i], t.foot_contact)
        np.testing.assert_array_equal(snap.caster_contact[i], t.caster_contact)
        np.testing.assert_allclose(kin["pelvis_in_seat"][i, :2], t.pelvis_in_seat_xy_m, atol=1e-9)
        assert kin["torso_tilt"][i] == pytest.approx(t.torso_tilt_rad, abs=1e-9)
        assert kin["chair_tilt"][i] == pytest.approx(t.chair_tilt_rad, abs=1e-9)
        np.testing.assert_allclose(snap.foot_force[i, :, 2], t.foot_normal_force_n, atol=1e-9)
        # Free-joint velocities are one physics step newer than the snapshot: close, not equal.
        np.testing.assert_allclose(snap.pelvis_vel[i], t.pelvis_lin_vel_m_s, atol=0.05)


def test_noise_goes_to_the_actor_only():
    cfg = dataclasses.replace(EnvConfig(), random_initial_episode_time=False)
    env = SeatedLocomotionEnv(cfg, num_envs=2, num_threads=1, seed=0)
    try:
        obs = env.get_observations()
        actor, clean = obs["actor"].numpy(), obs["critic"].numpy()[:, :ACTOR_WIDTH]
        amp = noise_amplitudes(env.spec, cfg.noise)
        diff = np.abs(actor - clean)
        assert np.all(diff <= amp + 1e-6)
        assert diff[:, amp > 0].max() > 0.0, "noise is applied"
        assert np.all(diff[:, amp == 0] == 0.0), "last action and command are never corrupted"
    finally:
        env.close()


def _flags(**overrides):
    base = {
        "torso_tilt": np.zeros(2),
        "chair_tilt": np.zeros(2),
        "seat_contact": np.ones(2, bool),
        "no_seat_steps": np.zeros(2, dtype=np.int64),
        "episode_length": np.zeros(2, dtype=np.int64),
        "diverged": np.zeros(2, bool),
        "max_tilt_rad": math.radians(70),
        "seat_loss_steps": 50,
        "max_episode_length": 1000,
    }
    base.update(overrides)
    return termination_flags(**base)


def test_tilt_beyond_70_degrees_terminates():
    term, timeout, _, why = _flags(torso_tilt=np.radians([69.0, 71.0]))
    assert term.tolist() == [False, True] and why["tilt"].tolist() == [False, True] and not timeout.any()
    term, _, _, _ = _flags(chair_tilt=np.radians([71.0, 10.0]))
    assert term.tolist() == [True, False]


def test_seat_loss_terminates_after_one_second_continuous():
    term, _, no_seat, why = _flags(seat_contact=np.array([False, False]), no_seat_steps=np.array([48, 49]))
    assert (
        no_seat.tolist() == [49, 50] and term.tolist() == [False, True] and why["seat_lost"].tolist() == [False, True]
    )
    _, _, no_seat, _ = _flags(seat_contact=np.array([True, False]), no_seat_steps=np.array([49, 3]))
    assert no_seat.tolist() == [0, 4], "regaining the seat clears the count"


def test_timeout_is_a_truncation_not_a_failure(clean_env):
    env = clean_env
    env.episode_length[:] = env.max_episode_length - 1
    _, _, done, extras = env.step(torch.zeros(N_ENVS, 29))
    assert done.all() and extras["time_outs"].all()
    assert np.all(env.episode_length == 0), "timed-out envs were reset"
    m = env.pop_metrics()
    assert m["timeout_fraction"] == 1.0


def test_commands_include_zero_and_single_axis_draws():
    env = SeatedLocomotionEnv(
        dataclasses.replace(EnvConfig(), random_initial_episode_time=False), num_envs=1, num_threads=1, seed=5
    )
    try:
        ids = np.arange(1)
        cmds, modes = [], []
        for _ in range(3000):
            env.commands.draw(ids)
            cmds.append(env.command[0].copy())
            modes.append(env.commands.mode[0])
        cmds, modes = np.array(cmds), np.array(modes)
        assert 0.05 < np.mean(np.all(cmds == 0, axis=1)) < 0.15
        single = np.sum(cmds != 0, axis=1) == 1
        assert 0.3 < np.mean(single) < 0.5
        limits = env.current_limits()
        assert np.all(np.abs(cmds) <= limits + 1e-12)
    finally:
        env.close()


def test_domain_randomization_draws_models_biases_and_pushes():
    from g1runtime.train.config import DomainRandomizationConfig

    cfg = dataclasses.replace(
        EnvConfig(),
        random_initial_episode_time=False,
        domain_randomization=DomainRandomizationConfig(enabled=True, push_interval_s=(0.02, 0.04)),
    )
    env = SeatedLocomotionEnv(cfg, num_envs=2, num_threads=2, seed=7)
    try:
        ix = env.index
        frictions = [float(m.geom_friction[ix.sole_geoms[0], 0]) for m in env.sims.models]
        assert env.sims.models[0] is not env.sims.models[1] and frictions[0] != frictions[1]
        assert all(0.3 <= f <= 1.2 for f in frictions)
        assert np.all(np.abs(env.encoder_bias) <= 0.015) and np.any(env.encoder_bias != 0.0)
        for _ in range(5):
            _, reward, _, _ = env.step(torch.zeros(2, 29))
            assert torch.isfinite(reward).all()
        # The actor reads the biased encoders; the critic's copy is the true joint position.
        obs = env.get_observations()
        q_true = env._snap.q - env.spec.default_q_motor
        np.testing.assert_allclose(obs["critic"].numpy()[:, 6:35], q_true, atol=1e-5)
        np.testing.assert_allclose(
            obs["actor"].numpy()[:, 6:35], q_true + env.encoder_bias, atol=cfg.noise.joint_pos_rad + 1e-5
        )
    finally:
        env.close()
