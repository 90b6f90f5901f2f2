"""What the MDP reads at one control step, batched, from the simulators' raw buffers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g1runtime.geometry.rotations import quat_to_matrix as quat_to_mat
from g1runtime.geometry.rotations import to_heading_frame
from g1runtime.sim.model import SceneIndex
from g1runtime.sim.physics import CONTACT_FORCE_THRESHOLD_N, SEAT_TOUCH_THRESHOLD_N
from g1runtime.train.layout import BASE, PELVIS


def to_heading(v_world: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(..., 3) world vectors rotated by −yaw (...,) into the heading frame (z kept)."""
    return np.concatenate([to_heading_frame(v_world, yaw), v_world[..., 2:3]], axis=-1)


@dataclass(frozen=True, kw_only=True)
class Snapshot:
    """One control step's snapshot of all B envs (see g1runtime.sim.physics for the timing)."""

    q: np.ndarray
    """(B, 29) true joint positions, motor order."""
    dq: np.ndarray
    pelvis_quat: np.ndarray
    """(B, 4) pelvis IMU orientation."""
    pelvis_gyro: np.ndarray
    torso_quat: np.ndarray
    """(B, 4) torso IMU orientation."""
    torso_gyro: np.ndarray
    pos: np.ndarray
    """(B, 6, 3) body origins (layout.BODIES), world."""
    quat: np.ndarray
    """(B, 6, 4) body orientations, w, x, y, z."""
    rot: np.ndarray
    """(B, 6, 3, 3) body orientations, world."""
    pelvis_vel: np.ndarray
    """(B, 3) pelvis origin velocity, world."""
    pelvis_omega: np.ndarray
    """(B, 3) pelvis angular velocity, world."""
    chair_vel: np.ndarray
    chair_omega: np.ndarray
    seat_touch_n: np.ndarray
    """(B,) summed normal force on the seat top."""
    seat_contact: np.ndarray
    """(B,) bool, the robot sits on the seat (touch above g1runtime.sim.physics' threshold)."""
    seat_force: np.ndarray
    """(B, 3) force of the cushion on the robot, world."""
    pelvis_seat: np.ndarray
    """(B,) bool, pelvis body on the cushion."""
    pelvis_seat_force: np.ndarray
    foot_force: np.ndarray
    """(B, 2, 3) floor force on each foot, world."""
    foot_contact: np.ndarray
    """(B, 2) bool."""
    caster_contact: np.ndarray
    """(B, 5) bool."""
    seat_swivel: np.ndarray
    """(B,) rad."""


def snapshot_of(
    ix: SceneIndex, sens: np.ndarray, xpos: np.ndarray, xquat: np.ndarray, qv_robot: np.ndarray, qv_chair: np.ndarray
) -> Snapshot:
    """The Snapshot of sensordata (B, nsens), body poses (B, 6, 3|4) and free-joint velocities (B, 6);
    contact flags with the same thresholds as SeatedG1Sim.truth()."""
    s = sens
    rot = quat_to_mat(xquat)
    pelvis_rot, chair_rot = rot[:, PELVIS], rot[:, BASE]
    feet = np.stack([s[:, sl] for sl in ix.foot_contacts], axis=1)  # (B, 2, 4) count, force by the foot
    foot_force = -feet[:, :, 1:4]
    robot_seat = s[:, ix.robot_seat_contact]
    pelvis_seat = s[:, ix.pelvis_seat_contact]
    touch = s[:, ix.seat_touch][:, 0].copy()
    return Snapshot(
        q=s[:, ix.joint_pos_sensor].copy(),
        dq=s[:, ix.joint_vel_sensor].copy(),
        pelvis_quat=s[:, ix.pelvis_imu_quat].copy(),
        pelvis_gyro=s[:, ix.pelvis_imu_gyro].copy(),
        torso_quat=s[:, ix.torso_imu_quat].copy(),
        torso_gyro=s[:, ix.torso_imu_gyro].copy(),
        pos=np.array(xpos),
        quat=np.array(xquat),
        rot=rot,
        pelvis_vel=qv_robot[:, :3].copy(),
        pelvis_omega=np.einsum("bij,bj->bi", pelvis_rot, qv_robot[:, 3:6]),
        chair_vel=qv_chair[:, :3].copy(),
        chair_omega=np.einsum("bij,bj->bi", chair_rot, qv_chair[:, 3:6]),
        seat_touch_n=touch,
        seat_contact=touch > SEAT_TOUCH_THRESHOLD_N,
        seat_force=-robot_seat[:, 1:4],
        pelvis_seat=(pelvis_seat[:, 0] > 0) & (np.linalg.norm(pelvis_seat[:, 1:4], axis=1) > CONTACT_FORCE_THRESHOLD_N),
        pelvis_seat_force=-pelvis_seat[:, 1:4],
        foot_force=foot_force,
        foot_contact=(feet[:, :, 0] > 0) & (foot_force[:, :, 2] > CONTACT_FORCE_THRESHOLD_N),
        caster_contact=np.stack([s[:, sl][:, 0] > 0 for sl in ix.caster_contacts], axis=1),
        seat_swivel=s[:, ix.seat_hinge_sensor][:, 0].copy(),
    )
