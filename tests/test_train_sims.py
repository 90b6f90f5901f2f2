"""The trainer's batched stepping (one mujoco.rollout call per control step) against plain SeatedG1Sim."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from g1runtime.sim.model import CONTROL_DECIMATION
from g1runtime.sim.motors import MotorCommand
from g1runtime.sim.physics import SeatedG1Sim
from g1runtime.train.config import DomainRandomizationConfig, EnvConfig
from g1runtime.train.contract import load_contract
from g1runtime.train.sims import RolloutSims, make_sim_batch

B = 4


@pytest.fixture(scope="module")
def hold() -> MotorCommand:
    spec, _ = load_contract(EnvConfig().spec_path)
    return MotorCommand.hold(spec.default_q_motor, kp=spec.kp_motor, kd=spec.kd_motor)


def _twins(batch: RolloutSims, hold: MotorCommand) -> list[SeatedG1Sim]:
    """One plain SeatedG1Sim per row, started from that row's state."""
    twins = []
    for i, model in enumerate(batch.models):
        sim = SeatedG1Sim(model)
        sim.reset(command=hold)
        mujoco.mj_setState(model, sim.data, batch.state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(model, sim.data)
        twins.append(sim)
    return twins


@pytest.mark.parametrize("dr", [False, True])
def test_batched_rows_equal_seatedg1sim_stepped_one_by_one(hold, dr):
    """Same targets, same start: bit-identical sensors and velocities (rollout starts each call's solver
    cold, so the twin clears its warm start before each control step too), with DR's per-env models."""
    cfg = dataclasses.replace(EnvConfig(), domain_randomization=DomainRandomizationConfig(enabled=dr))
    batch = make_sim_batch(cfg, num_envs=B, num_threads=2, seed=1, hold=hold, stepping="batched")
    try:
        batch.reset(np.arange(B), np.random.default_rng(0), joint_noise_rad=0.03)
        twins = _twins(batch, hold)
        rng = np.random.default_rng(1)
        for step in range(30):
            q_target = hold.q_rad + rng.normal(0.0, 0.1, (B, 29))
            if step == 10:
                kicks = np.tile([0.2, -0.1, 0.0, 0.1, 0.0, 0.3], (2, 1))
                batch.push(np.array([0, 2]), kicks)
                for i in (0, 2):
                    twins[i].data.qvel[batch.index.robot_dof] += kicks[0]
            diverged = batch.step(q_target)
            assert not diverged.any()
            for i, sim in enumerate(twins):
                sim.driver.set_position_targets(q_target[i])
                sim.data.qacc_warmstart[:] = 0.0
                sim.step(CONTROL_DECIMATION)
        for i, sim in enumerate(twins):
            np.testing.assert_array_equal(batch.sens[i], sim.data.sensordata)
            np.testing.assert_array_equal(batch.qv_robot[i], sim.data.qvel[batch.index.robot_dof])
            np.testing.assert_array_equal(batch.qv_chair[i], sim.data.qvel[batch.index.chair_dof])
            np.testing.assert_allclose(batch.xpos[i, 0], sim.data.xpos[sim.index.pelvis_body], atol=1e-12)
            np.testing.assert_allclose(batch.xquat[i, 1], sim.data.xquat[sim.index.torso_body], atol=1e-12)
        assert not np.array_equal(batch.sens[0], batch.sens[1]), "rows are independent"
    finally:
        batch.close()


def test_a_row_that_blows_up_is_flagged_and_reset_recovers(hold, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    batch = make_sim_batch(EnvConfig(), num_envs=B, num_threads=2, seed=1, hold=hold, stepping="batched")
    try:
        rng = np.random.default_rng(0)
        batch.reset(np.arange(B), rng, joint_noise_rad=0.0)
        batch.step(np.tile(hold.q_rad, (B, 1)))
        batch.state[2, batch._qvel_adr + batch.index.joint_dof.start] = np.nan
        diverged = batch.step(np.tile(hold.q_rad, (B, 1)))
        assert diverged.tolist() == [False, False, True, False]
        batch.reset(np.array([2]), rng, joint_noise_rad=0.0)
        assert not batch.step(np.tile(hold.q_rad, (B, 1))).any()
        assert np.isfinite(batch.sens).all()
    finally:
        batch.close()


def test_unknown_stepping_is_refused(hold):
    with pytest.raises(ValueError, match="stepping='fast'; expected one of"):
        make_sim_batch(EnvConfig(), num_envs=1, num_threads=1, seed=0, hold=hold, stepping="fast")
