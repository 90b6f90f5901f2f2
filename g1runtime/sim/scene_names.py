"""Names and constants of the simulated scene (bodies, joints, sensors), shared by its builder
(model.py), its index (scene_index.py) and its poses (poses.py)."""

from __future__ import annotations

from pathlib import Path

from g1runtime.sim import chair as chair_mod

DEFAULT_ROBOT_XML = Path(__file__).resolve().parent / "assets" / "g1_29dof.xml"

ROBOT_ROOT_BODY = "pelvis"
ROBOT_FREEJOINT = "floating_base_joint"
TORSO_BODY = "torso_link"
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
PELVIS_IMU_SITE = "imu_in_pelvis"
TORSO_IMU_SITE = "imu_in_torso"
FLOOR_GEOM = "floor"

# Sensor names (model.sensor(name)); dimensions in SceneIndex.
PELVIS_IMU_QUAT = "pelvis_imu_quat"
PELVIS_IMU_GYRO = "pelvis_imu_gyro"
PELVIS_IMU_ACC = "pelvis_imu_acc"
PELVIS_IMU_LINVEL = "pelvis_imu_linvel"
TORSO_IMU_QUAT = "torso_imu_quat"
TORSO_IMU_GYRO = "torso_imu_gyro"
TORSO_IMU_ACC = "torso_imu_acc"
SEAT_TOUCH = "seat_touch"
SEAT_HINGE_POS = "seat_hinge_pos"
ROBOT_SEAT_CONTACT = "robot_seat_contact"
PELVIS_SEAT_CONTACT = "pelvis_seat_contact"
FOOT_FLOOR_CONTACTS = ("left_foot_floor_contact", "right_foot_floor_contact")
CASTER_FLOOR_CONTACTS = tuple(f"caster{k}_floor_contact" for k in range(chair_mod.NUM_CASTERS))
FRAME_BODIES = (ROBOT_ROOT_BODY, TORSO_BODY, chair_mod.BASE_BODY, chair_mod.SEAT_BODY, *FOOT_BODIES)
"""Bodies with frame sensors `<body>_frame_pos` (xpos) and `<body>_frame_quat` (xquat, w,x,y,z), last in
sensordata: a batched rollout returns sensors but no MjData, so the trainer reads poses from them."""

CONTROL_DECIMATION = 4
"""Physics steps per 50 Hz policy step (mjlab: 4 × 0.005 s)."""
