"""The motor model inside MuJoCo's step: the scene's actuators are the drivers' law (motors.py).

Fast path vs plain reference (as MuJoCo's rollout_test does): the actuator force MuJoCo computes
for a state is compared with `pd_torque` evaluated by hand on that state.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from firmware_msgs.g1_joints import EFFORT_LIMIT_NM, KD_MJLAB, KP_MJLAB, NUM_JOINTS, J
from g1runtime.sim.model import CONTROL_DECIMATION, SEATED, build_model
from g1runtime.sim.motors import MotorCommand, integration_gain_caps, pd_torque
from g1runtime.sim.physics import SeatedG1Sim


def _random_command(rng: np.random.Generator) -> MotorCommand:
    return MotorCommand(
        q_rad=rng.uniform(-1, 1, NUM_JOINTS),
        dq_rad_s=rng.uniform(-2, 2, NUM_JOINTS),
        tau_nm=rng.uniform(-0.5, 0.5, NUM_JOINTS) * EFFORT_LIMIT_NM,
        kp=rng.uniform(0, 150, NUM_JOINTS),
        kd=rng.uniform(0, 6, NUM_JOINTS),
        mode=rng.integers(0, 2, NUM_JOINTS),
    )


def _set_joint_state(sim: SeatedG1Sim, q: np.ndarray, dq: np.ndarray) -> None:
    sim.data.qpos[sim.index.joint_qpos] = q
    sim.data.qvel[sim.index.joint_dof] = dq
    mujoco.mj_forward(sim.model, sim.data)


def test_actuators_give_the_drivers_law_for_the_same_state(model):
    """MuJoCo's actuator force = clip(τ_ff + kp(q* − q) + kd(dq* − dq), ±τmax), 0 where disabled,
    for random commands (some clipped) and states, on both the actuator and the explicit path."""
    rng = np.random.default_rng(11)
    clipped = 0
    for explicit in (False, True):
        sim = SeatedG1Sim(build_model(), explicit=explicit)
        for _ in range(10):
            cmd = _random_command(rng)
            sim.reset(SEATED, command=cmd)
            q, dq = SEATED.joint_array() + rng.uniform(-0.3, 0.3, NUM_JOINTS), rng.uniform(-4, 4, NUM_JOINTS)
            if explicit:  # the explicit path writes ctrl from the state before each step
                _set_joint_state(sim, q, dq)
                sim.driver.torque_into(q, dq, sim.data.ctrl[sim.index.actuators])
            _set_joint_state(sim, q, dq)
            kp, kd = sim.driver.applied_gains
            expected = pd_torque(q, dq, cmd.q_rad, cmd.dq_rad_s, cmd.tau_nm, kp, kd, cmd.mode, EFFORT_LIMIT_NM)
            np.testing.assert_allclose(sim.data.actuator_force[sim.index.actuators], expected, atol=1e-9)
            np.testing.assert_allclose(sim.robot_state().tau_est_nm, expected, atol=1e-9)
            clipped += int(np.sum(np.abs(expected) >= EFFORT_LIMIT_NM - 1e-9))
    assert clipped > 0, "some torques hit the effort limit (the clamp was exercised)"


def test_disabled_motors_give_zero_torque(model, index):
    sim = SeatedG1Sim(model, index)
    rng = np.random.default_rng(5)
    cmd = _random_command(rng)
    cmd = MotorCommand(
        q_rad=cmd.q_rad,
        dq_rad_s=cmd.dq_rad_s,
        tau_nm=cmd.tau_nm,
        kp=cmd.kp,
        kd=cmd.kd,
        mode=np.zeros(NUM_JOINTS, dtype=np.int64),
    )
    sim.reset(SEATED, command=cmd)
    for _ in range(5):
        sim.step(CONTROL_DECIMATION)
        np.testing.assert_array_equal(sim.robot_state().tau_est_nm, np.zeros(NUM_JOINTS))
    # ... and switching them on afterwards gives torque again (the gains follow the command).
    sim.driver.submit(MotorCommand.hold(SEATED.joint_array()))
    sim.step(1)
    assert np.abs(sim.robot_state().tau_est_nm).max() > 1.0


def _damping_sim(model, index) -> SeatedG1Sim:
    sim = SeatedG1Sim(model, index)
    z = np.zeros(NUM_JOINTS)
    sim.reset(
        SEATED,
        command=MotorCommand(
            q_rad=z, dq_rad_s=z, tau_nm=z, kp=z, kd=np.full(NUM_JOINTS, 8.0), mode=np.ones(NUM_JOINTS, dtype=int)
        ),
    )
    return sim


@pytest.mark.parametrize("joint", [J.LEFT_WRIST_ROLL, J.LEFT_WRIST_PITCH, J.RIGHT_ANKLE_ROLL])
def test_damping_mode_is_stable_even_when_saturated(model, index, joint):
    """kd 8 on every joint (the runtime's damping mode). A joint kicked to 5 rad/s saturates its
    damping torque (5–25 N·m limits); MuJoCo then integrates it explicitly, so without the kd cap a
    wrist jumps between +5 and −26 rad/s each step. With the cap it comes to rest within a step or two."""
    sim = _damping_sim(model, index)
    assert sim.driver.capped_count == 1
    kp_cap, kd_cap = integration_gain_caps(model.dof_armature[index.joint_dof], model.opt.timestep)
    np.testing.assert_allclose(sim.driver.applied_gains[1], np.minimum(8.0, kd_cap))
    worst = 0.0
    for _ in range(50):
        sim.step(CONTROL_DECIMATION)
        worst = max(worst, float(np.abs(sim.robot_state().dq_rad_s).max()))
    assert worst < 5.0, "no integration chatter while seated"
    sim.data.qvel[index.joint_dof.start + joint] = 5.0
    velocities = []
    for _ in range(6):
        sim.step(1)
        velocities.append(abs(float(sim.data.qvel[index.joint_dof.start + joint])))
    assert max(velocities[2:]) < 0.5, f"damped out, not oscillating: {velocities}"
    # mjlab's gains are below the caps and run unchanged.
    assert np.all(KP_MJLAB <= kp_cap) and np.all(KD_MJLAB <= kd_cap)


def test_actuator_and_explicit_paths_agree_on_a_seated_hold(model, index):
    """Same command, same start: implicit vs explicit damping change the trajectory only a little."""
    out = []
    for explicit in (False, True):
        sim = SeatedG1Sim(build_model(), explicit=explicit)
        sim.reset(SEATED, command=MotorCommand.hold(SEATED.joint_array() + 0.05))
        for _ in range(50):
            sim.step(CONTROL_DECIMATION)
        out.append(sim.robot_state().q_rad)
    assert np.abs(out[0] - out[1]).max() < 0.02


def test_sims_sharing_a_model_each_run_their_own_gains():
    """The gains live in the shared MjModel: each sim writes its own before it steps."""
    model = build_model()
    soft, stiff = SeatedG1Sim(model), SeatedG1Sim(model)
    soft.reset(SEATED, command=MotorCommand.hold(SEATED.joint_array() + 0.1, kp=KP_MJLAB * 0.5, kd=KD_MJLAB))
    stiff.reset(SEATED, command=MotorCommand.hold(SEATED.joint_array() + 0.1))
    for _ in range(3):
        for sim in (soft, stiff):
            sim.step(CONTROL_DECIMATION)
            s = sim.robot_state()
            cmd = sim.driver.command
            kp, kd = sim.driver.applied_gains
            expected = pd_torque(
                s.q_rad, s.dq_rad_s, cmd.q_rad, cmd.dq_rad_s, cmd.tau_nm, kp, kd, cmd.mode, EFFORT_LIMIT_NM
            )
            np.testing.assert_allclose(s.tau_est_nm, expected, atol=1e-9)
