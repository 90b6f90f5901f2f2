"""Real MuJoCo runs of the seated G1 on the caster chair, the motor law and the battery model."""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import pytest

from firmware_msgs.g1_joints import EFFORT_LIMIT_NM, NUM_JOINTS, J
from g1runtime.geometry.rotations import rpy_scalar
from g1runtime.sim.battery import Battery, BatteryConfig, electrical_power_w
from g1runtime.sim.chair import ChairConfig, with_randomization
from g1runtime.sim.model import CONTROL_DECIMATION, SEATED, STOOD_BESIDE, SceneConfig
from g1runtime.sim.motors import (
    CommandLimits,
    MotorCommand,
    MotorDriver,
    command_violation,
    pd_torque,
)
from g1runtime.sim.physics import SeatedG1Sim, SimulationDivergedError

POLICY_STEPS_PER_S = 50
FAR_AWAY = dataclasses.replace(STOOD_BESIDE, name="far_away", pelvis_xy_m=(3.0, 3.0))
"""The robot out of the chair's way (motors off, it just lies there)."""


@pytest.fixture
def seated_sim(model, index) -> SeatedG1Sim:
    sim = SeatedG1Sim(model, index)
    sim.reset(SEATED, command=MotorCommand.hold(SEATED.joint_array()))
    return sim


def _yaw(quat_wxyz: np.ndarray) -> float:
    return float(rpy_scalar(quat_wxyz)[2])


# ------------------------------------------------------------------------------------------
# Seated hold, chair push, swivel
# ------------------------------------------------------------------------------------------


def test_seated_default_hold_for_20_s_stays_seated(seated_sim):
    sim = seated_sim
    start = sim.truth()
    seated = feet_down = 0
    worst_drift = worst_torso = worst_chair = worst_sink = 0.0
    steps = 20 * POLICY_STEPS_PER_S
    for _ in range(steps):
        sim.step(CONTROL_DECIMATION)
        t = sim.truth()
        seated += t.seat_contact
        feet_down += bool(t.foot_contact.all())
        worst_drift = max(worst_drift, float(np.linalg.norm(t.pelvis_in_seat_xy_m - start.pelvis_in_seat_xy_m)))
        worst_sink = max(worst_sink, start.pelvis_pos_m[2] - t.pelvis_pos_m[2])
        worst_torso = max(worst_torso, t.torso_tilt_rad)
        worst_chair = max(worst_chair, t.chair_tilt_rad)
    end = sim.truth()
    assert sim.time_s == pytest.approx(20.0)
    assert seated / steps >= 0.95
    assert feet_down / steps >= 0.95, "feet rest flat on the floor in the seated default"
    assert worst_drift < 0.03, "pelvis stays where it sat on the seat"
    assert worst_sink < 0.01, "no sinking into seat or floor"
    assert worst_torso < math.radians(12.0)
    assert worst_chair < math.radians(3.0)
    assert end.caster_contact.all()
    np.testing.assert_allclose(end.pelvis_in_seat_xy_m, SEATED.pelvis_xy_m, atol=0.03)
    assert end.seat_force_on_robot_n[2] > 150.0, "most of the weight on the seat"
    assert np.all(end.foot_normal_force_n > 20.0) and np.all(end.foot_tangential_force_n < 10.0)
    assert abs(end.seat_force_on_robot_n[2] + end.foot_normal_force_n.sum() - 33.34 * 9.81) < 15.0


def test_push_on_chair_base_rolls_it_on_its_casters(seated_sim, index):
    sim = seated_sim
    sim.step(200)
    before = sim.truth()
    sim.set_external_wrench(index.chair_base_body, force_n=(150.0, 0.0, 0.0))
    worst_tilt = 0.0
    for i in range(300):
        if i == 100:  # 0.5 s push, then 1 s coasting
            sim.set_external_wrench(index.chair_base_body)
        sim.step(1)
        worst_tilt = max(worst_tilt, sim.truth().chair_tilt_rad)
    after = sim.truth()
    moved = after.chair_base_pos_m - before.chair_base_pos_m
    assert moved[0] > 0.05, "it rolls several cm"
    assert abs(moved[1]) < 0.02 and worst_tilt < math.radians(10.0)
    assert after.caster_contact.all() and after.seat_contact


@pytest.mark.parametrize("base_height_offset_m", [-0.02, 0.02])
def test_randomized_chairs_hold_the_seated_robot(base_height_offset_m):
    rng = np.random.default_rng(11)
    chair = dataclasses.replace(with_randomization(ChairConfig(), rng), base_height_offset_m=base_height_offset_m)
    sim = SeatedG1Sim.from_config(SceneConfig(chair=chair))
    sim.reset(SEATED, command=MotorCommand.hold(SEATED.joint_array()))
    start = sim.truth()
    seated = 0
    for _ in range(150):
        sim.step(CONTROL_DECIMATION)
        seated += sim.truth().seat_contact
    end = sim.truth()
    assert seated >= 145 and end.foot_contact.all()
    assert np.linalg.norm(end.pelvis_in_seat_xy_m - start.pelvis_in_seat_xy_m) < 0.02
    assert end.torso_tilt_rad < math.radians(12.0) and end.chair_tilt_rad < math.radians(3.0)


def test_pelvis_does_not_slide_on_the_seat_under_a_lateral_push(seated_sim, index):
    sim = seated_sim
    sim.step(400)
    before = sim.truth()
    sim.set_external_wrench(index.pelvis_body, force_n=(0.0, 60.0, 0.0))
    sim.step(100)
    sim.set_external_wrench(index.pelvis_body)
    sim.step(200)
    after = sim.truth()
    assert np.linalg.norm(after.pelvis_in_seat_xy_m - before.pelvis_in_seat_xy_m) < 0.005
    assert after.chair_base_pos_m[1] - before.chair_base_pos_m[1] > 0.05, "robot and chair roll away together"
    assert after.pelvis_tilt_rad < math.radians(3.0) and after.seat_contact


def test_empty_chair_rolls_freely(model, index):
    sim = SeatedG1Sim(model, index)
    sim.reset(FAR_AWAY)
    sim.step(100)
    before = sim.truth()
    sim.set_external_wrench(index.chair_base_body, force_n=(30.0, 0.0, 0.0))
    sim.step(100)
    sim.set_external_wrench(index.chair_base_body)
    sim.step(100)
    after = sim.truth()
    # 30 N on 9.75 kg for 0.5 s would move a frictionless chair 0.38 m; casters roll, they do not drag.
    assert after.chair_base_pos_m[0] - before.chair_base_pos_m[0] > 0.15
    assert after.chair_tilt_rad < math.radians(3.0) and after.caster_contact.all()
    assert abs(_yaw(after.chair_base_quat_wxyz)) < math.radians(2.0)


def test_seat_swivels_on_its_hinge(model, index):
    sim = SeatedG1Sim(model, index)
    sim.reset(FAR_AWAY)
    sim.step(50)
    sim.set_external_wrench(index.chair_seat_body, torque_nm=(0.0, 0.0, 3.0))
    sim.step(200)
    sim.set_external_wrench(index.chair_seat_body)
    after = sim.truth()
    assert after.seat_hinge_rad > 0.5
    assert after.seat_ang_vel_rad_s[2] > 0.5
    relative = _yaw(after.seat_quat_wxyz) - _yaw(after.chair_base_quat_wxyz)
    assert relative == pytest.approx(after.seat_hinge_rad, abs=1e-6)


def test_seat_swivels_with_the_robot_on_it(seated_sim, index):
    sim = seated_sim
    sim.step(100)
    sim.set_external_wrench(index.chair_seat_body, torque_nm=(0.0, 0.0, 20.0))
    sim.step(200)
    sim.set_external_wrench(index.chair_seat_body)
    sim.step(100)
    after = sim.truth()
    assert abs(_yaw(after.seat_quat_wxyz)) > 0.3
    assert after.seat_contact and after.chair_tilt_rad < math.radians(5.0)


# ------------------------------------------------------------------------------------------
# Motor law and driver
# ------------------------------------------------------------------------------------------


def test_pd_law_hand_computed_with_clipping_and_mode_0():
    q, dq = np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS)
    q_des, dq_des, tau_ff = np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS)
    kp, kd = np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS)
    mode = np.ones(NUM_JOINTS, dtype=int)
    # knee: 2 + 100·(0.5 − 0.4) + 5·(0 − 1.0) = 2 + 10 − 5 = 7
    q[J.LEFT_KNEE], dq[J.LEFT_KNEE], q_des[J.LEFT_KNEE] = 0.4, 1.0, 0.5
    tau_ff[J.LEFT_KNEE], kp[J.LEFT_KNEE], kd[J.LEFT_KNEE] = 2.0, 100.0, 5.0
    # wrist pitch (5 N·m): 40·(1.0 − 0) = 40 → clipped to 5
    q_des[J.LEFT_WRIST_PITCH], kp[J.LEFT_WRIST_PITCH] = 1.0, 40.0
    # ankle pitch (50 N·m): 1·(−0.5) − 60·1 = −60.5 ... clipped to −50
    dq[J.RIGHT_ANKLE_PITCH], dq_des[J.RIGHT_ANKLE_PITCH] = 1.0, 0.5
    tau_ff[J.RIGHT_ANKLE_PITCH], kd[J.RIGHT_ANKLE_PITCH], kp[J.RIGHT_ANKLE_PITCH] = -60.0, 1.0, 0.0
    # hip pitch would give 30 N·m but is disabled
    q_des[J.LEFT_HIP_PITCH], kp[J.LEFT_HIP_PITCH], mode[J.LEFT_HIP_PITCH] = 1.0, 30.0, 0
    tau = pd_torque(q, dq, q_des, dq_des, tau_ff, kp, kd, mode, EFFORT_LIMIT_NM)
    expected = np.zeros(NUM_JOINTS)
    expected[J.LEFT_KNEE] = 7.0
    expected[J.LEFT_WRIST_PITCH] = 5.0
    expected[J.RIGHT_ANKLE_PITCH] = -50.0
    np.testing.assert_allclose(tau, expected, atol=1e-12)

    # The driver gives the same torques (τ_ff within the limit, as submitted commands must be).
    driver = MotorDriver()
    assert driver.submit(
        MotorCommand(
            q_rad=q_des,
            dq_rad_s=dq_des,
            tau_nm=np.clip(tau_ff, -EFFORT_LIMIT_NM, EFFORT_LIMIT_NM),
            kp=kp,
            kd=kd,
            mode=mode,
        )
    )
    np.testing.assert_allclose(driver.torque(q, dq), expected, atol=1e-12)


def test_driver_matches_the_law_for_random_commands():
    rng = np.random.default_rng(3)
    driver = MotorDriver()
    for _ in range(20):
        cmd = MotorCommand(
            q_rad=rng.uniform(-2, 2, NUM_JOINTS),
            dq_rad_s=rng.uniform(-3, 3, NUM_JOINTS),
            tau_nm=rng.uniform(-1, 1, NUM_JOINTS) * EFFORT_LIMIT_NM,
            kp=rng.uniform(0, 200, NUM_JOINTS),
            kd=rng.uniform(0, 10, NUM_JOINTS),
            mode=rng.integers(0, 2, NUM_JOINTS),
        )
        assert driver.submit(cmd)
        q, dq = rng.uniform(-2, 2, NUM_JOINTS), rng.uniform(-5, 5, NUM_JOINTS)
        expected = pd_torque(q, dq, cmd.q_rad, cmd.dq_rad_s, cmd.tau_nm, cmd.kp, cmd.kd, cmd.mode, EFFORT_LIMIT_NM)
        np.testing.assert_allclose(driver.torque(q, dq), expected, rtol=1e-12, atol=1e-9)


def test_sim_applies_the_law_on_every_physics_step(model, index):
    sim = SeatedG1Sim(model, index)
    q_des = SEATED.joint_array() + 0.1  # off the rest pose, so q changes during the step
    cmd = MotorCommand.hold(q_des)
    sim.reset(SEATED, command=cmd)
    initial = sim.robot_state()
    sim.step(CONTROL_DECIMATION)
    state = sim.robot_state()
    kp, kd = sim.driver.applied_gains

    def law(s):
        return pd_torque(s.q_rad, s.dq_rad_s, cmd.q_rad, cmd.dq_rad_s, cmd.tau_nm, kp, kd, cmd.mode, EFFORT_LIMIT_NM)

    np.testing.assert_allclose(initial.tau_est_nm, law(initial), atol=1e-9)
    # The torque of the last substep follows the joint state of that substep, not the first one.
    np.testing.assert_allclose(state.tau_est_nm, law(state), atol=1e-9)
    assert np.abs(state.tau_est_nm - initial.tau_est_nm).max() > 0.1
    assert state.time_s == pytest.approx((CONTROL_DECIMATION - 1) * sim.timestep_s)
    np.testing.assert_allclose(sim.data.actuator_force, state.tau_est_nm, atol=1e-12)


@pytest.mark.parametrize(
    ("field", "value", "reason"),
    [
        ("q_rad", np.nan, "q_rad is not finite"),
        ("dq_rad_s", np.inf, "dq_rad_s is not finite"),
        ("tau_nm", -np.inf, "tau_nm is not finite"),
        ("kp", 600.0, "kp outside"),
        ("kp", -1.0, "kp outside"),
        ("kd", 60.0, "kd outside"),
        ("kd", np.nan, "kd is not finite"),
        ("tau_nm", 100.0, "effort limit"),
        ("mode", 2, "mode must be 0 or 1"),
    ],
)
def test_bad_commands_are_rejected_counted_and_change_nothing(seated_sim, field, value, reason):
    sim = seated_sim
    good = sim.driver.command
    sim.step(10)
    state = sim.robot_state()
    before = sim.driver.torque(state.q_rad, state.dq_rad_s)
    arrays = {f.name: np.array(getattr(good, f.name), dtype=float) for f in dataclasses.fields(good)}
    arrays[field][J.WAIST_PITCH] = value  # waist pitch: 50 N·m limit, so 100 N·m is out of range
    bad = MotorCommand(**arrays)
    assert reason in command_violation(bad, CommandLimits())
    assert not sim.driver.submit(bad)
    assert sim.driver.rejected_count == 1 and reason in sim.driver.last_rejection
    np.testing.assert_array_equal(sim.driver.torque(state.q_rad, state.dq_rad_s), before)
    assert sim.driver.command is good
    sim.step(1)
    assert np.all(np.isfinite(sim.robot_state().tau_est_nm))


def test_position_target_update_keeps_gains_and_rejects_nan():
    driver = MotorDriver()
    hold = MotorCommand.hold(SEATED.joint_array())
    assert driver.submit(hold)
    q, dq = np.zeros(NUM_JOINTS), np.full(NUM_JOINTS, 0.3)
    target = SEATED.joint_array() + 0.05
    assert driver.set_position_targets(target)
    expected = pd_torque(q, dq, target, hold.dq_rad_s, hold.tau_nm, hold.kp, hold.kd, hold.mode, EFFORT_LIMIT_NM)
    np.testing.assert_allclose(driver.torque(q, dq), expected, atol=1e-12)
    np.testing.assert_array_equal(driver.command.q_rad, target)
    bad = target.copy()
    bad[J.LEFT_ELBOW] = np.nan
    assert not driver.set_position_targets(bad) and driver.rejected_count == 1
    np.testing.assert_allclose(driver.torque(q, dq), expected, atol=1e-12)


def test_wrong_shape_is_rejected():
    driver = MotorDriver()
    z = np.zeros(NUM_JOINTS)
    assert not driver.submit(MotorCommand(q_rad=np.zeros(35), dq_rad_s=z, tau_nm=z, kp=z, kd=z, mode=z))
    assert "shape" in driver.last_rejection and driver.rejected_count == 1 and driver.accepted_count == 0


def test_diverged_state_raises_and_reset_recovers(seated_sim, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    sim = seated_sim
    sim.step(2)
    sim.data.qvel[sim.index.joint_dof.start] = np.nan
    with pytest.raises(SimulationDivergedError, match="reset"):
        sim.step(2)
    sim.reset()
    sim.step(2)
    assert np.all(np.isfinite(sim.robot_state().q_rad))


# ------------------------------------------------------------------------------------------
# Sensors and threads
# ------------------------------------------------------------------------------------------


def test_robot_state_imus_at_rest(seated_sim):
    sim = seated_sim
    sim.step(600)  # the torso settles onto its PD sag within ~2 s
    s = sim.robot_state()
    assert s.q_rad.shape == s.dq_rad_s.shape == s.tau_est_nm.shape == (NUM_JOINTS,)
    assert np.linalg.norm(s.pelvis_quat_wxyz) == pytest.approx(1.0)
    assert s.pelvis_acc_m_s2[2] == pytest.approx(9.81, abs=0.3), "accelerometer reads specific force"
    assert np.linalg.norm(s.pelvis_gyro_rad_s) < 0.05 and np.linalg.norm(s.torso_gyro_rad_s) < 0.05
    assert abs(s.pelvis_rpy_rad[0]) < 0.05 and abs(s.pelvis_rpy_rad[1]) < 0.05
    np.testing.assert_allclose(s.pelvis_quat_wxyz, sim.truth().pelvis_quat_wxyz, atol=1e-9)
    # Torso tilted by the waist's PD sag: its accelerometer sees gravity at that angle.
    tilt = sim.truth().torso_tilt_rad
    assert np.linalg.norm(s.torso_acc_m_s2) == pytest.approx(9.81, abs=0.3)
    assert math.acos(s.torso_acc_m_s2[2] / np.linalg.norm(s.torso_acc_m_s2)) == pytest.approx(tilt, abs=0.02)


def test_truth_velocities_are_of_the_body_frames(model, index):
    sim = SeatedG1Sim(model, index)
    sim.reset(FAR_AWAY)
    sim.data.qvel[index.robot_dof] = (0.3, 0.1, 0.0, 0.5, -0.4, 1.0)  # world linear, body-local angular
    mujoco.mj_forward(model, sim.data)
    t = sim.truth()
    np.testing.assert_allclose(t.pelvis_lin_vel_m_s, (0.3, 0.1, 0.0), atol=1e-12)
    rot = sim.data.xmat[index.pelvis_body].reshape(3, 3)
    np.testing.assert_allclose(t.pelvis_ang_vel_rad_s, rot @ np.array([0.5, -0.4, 1.0]), atol=1e-12)


def test_quat_to_rpy():
    roll, pitch, yaw = 0.1, -0.2, 0.3
    quat = np.empty(4)
    mujoco.mju_euler2Quat(quat, np.array([roll, pitch, yaw]), "XYZ")  # any rotation will do
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, quat)
    rpy = rpy_scalar(quat)
    # ZYX convention: R = Rz(yaw) Ry(pitch) Rx(roll); recompute R from rpy and compare.
    cz, sz, cy, sy, cx, sx = (
        np.cos(rpy[2]),
        np.sin(rpy[2]),
        np.cos(rpy[1]),
        np.sin(rpy[1]),
        np.cos(rpy[0]),
        np.sin(rpy[0]),
    )
    expected = np.array(
        [
            [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
            [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
            [-sy, cy * sx, cy * cx],
        ]
    )
    np.testing.assert_allclose(rot.reshape(3, 3), expected, atol=1e-12)


def _rollout(sim: SeatedG1Sim, seed: int) -> np.ndarray:
    sim.reset(SEATED, np.random.default_rng(seed), command=MotorCommand.hold(SEATED.joint_array()))
    for _ in range(50):
        sim.step(CONTROL_DECIMATION)
    return sim.robot_state().q_rad


def test_instances_share_a_model_across_threads(model, index):
    sims = [SeatedG1Sim(model, index) for _ in range(4)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        threaded = list(pool.map(_rollout, sims, range(4)))
    sequential = [_rollout(SeatedG1Sim(model, index), seed) for seed in range(4)]
    for a, b in zip(threaded, sequential):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(threaded[0], threaded[1]), "reset noise comes from the rng"


# ------------------------------------------------------------------------------------------
# Battery
# ------------------------------------------------------------------------------------------


def test_battery_during_seated_hold_is_plausible(seated_sim):
    sim = seated_sim
    battery = Battery()
    first = battery.reading()
    readings = []
    for _ in range(200):
        sim.step(1)
        s = sim.robot_state()
        readings.append(battery.step(s.tau_est_nm, s.dq_rad_s, sim.timestep_s))
    last = readings[-1]
    for r in readings:
        assert 40.0 < r.pack_voltage_v < 55.0
        assert 60.0 < r.power_w < 200.0 and r.current_a > 0.0
        assert r.pack_voltage_v < r.open_circuit_voltage_v
        assert sum(r.cell_voltages_v) == pytest.approx(r.pack_voltage_v)
        assert 20.0 < r.pack_temperature_c < 45.0
    assert last.soc_percent < first.soc_percent
    assert np.mean([r.power_w for r in readings]) == pytest.approx(101.25, abs=10.0)
    assert last.energy_used_wh == pytest.approx(np.mean([r.power_w for r in readings]) * 1.0 / 3600, rel=0.05)


def test_battery_power_standing_above_seated_and_soc_voltage_fall():
    cfg = BatteryConfig()
    seated_tau = np.zeros(NUM_JOINTS)
    seated_tau[J.WAIST_PITCH], seated_tau[J.LEFT_SHOULDER_ROLL], seated_tau[J.RIGHT_SHOULDER_ROLL] = 2.7, 1.6, -1.6
    standing_tau = np.zeros(NUM_JOINTS)
    standing_tau[[J.LEFT_KNEE, J.RIGHT_KNEE]] = 12.0
    standing_tau[[J.LEFT_ANKLE_PITCH, J.RIGHT_ANKLE_PITCH]] = -5.0
    standing_tau[[J.LEFT_SHOULDER_ROLL, J.RIGHT_SHOULDER_ROLL]] = (1.6, -1.6)
    still = np.zeros(NUM_JOINTS)
    seated_w, standing_w = electrical_power_w(seated_tau, still, cfg), electrical_power_w(standing_tau, still, cfg)
    assert 90.0 < seated_w < 110.0 and standing_w - seated_w == pytest.approx(10.0, abs=4.0)

    # Braking is not recovered, motoring costs 1/η.
    motoring = 2.0 * np.sign(seated_tau)  # rad/s, along the torque
    mech_w = float(seated_tau @ motoring)
    assert electrical_power_w(seated_tau, motoring, cfg) == pytest.approx(seated_w + mech_w / cfg.drive_efficiency)
    assert electrical_power_w(seated_tau, -motoring, cfg) == pytest.approx(seated_w)

    battery = Battery(BatteryConfig(initial_soc_percent=100.0))
    full = battery.step(standing_tau, still, 1.0)
    hour = battery.step(standing_tau, still, 3600.0)
    assert 50.0 < full.pack_voltage_v < 55.0
    assert hour.soc_percent < 80.0 and hour.pack_voltage_v < full.pack_voltage_v
    with pytest.raises(ValueError, match="dt_s"):
        battery.step(standing_tau, still, -1.0)
