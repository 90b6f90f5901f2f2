"""Robot poses (seated on the chair, stood beside it) and placing one in MjData without penetration."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from firmware_msgs.g1_joints import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS
from g1runtime.geometry.rotations import yaw_quat
from g1runtime.sim.scene_index import SceneIndex


def joint_vector(overrides: dict[str, float]) -> tuple[float, ...]:
    """(29,) joint positions in motor order: zeros except `overrides` (joint name → rad)."""
    unknown = sorted(set(overrides) - set(JOINT_NAMES))
    if unknown:
        raise ValueError(f"unknown joint name(s) {unknown}; expected names from firmware_msgs.g1_joints")
    return tuple(float(overrides.get(name, 0.0)) for name in JOINT_NAMES)


@dataclass(frozen=True, kw_only=True)
class Pose:
    """A named starting configuration; heights are found from the geometry at reset."""

    name: str
    """Also the keyframe name in the compiled model."""
    joint_pos_rad: tuple[float, ...]
    """(29,) joint positions in motor order."""
    on_seat: bool
    """True: pelvis on the seat top, pelvis_xy_m in the seat frame; False: soles on the floor, xy in the world."""
    pelvis_xy_m: tuple[float, float]
    """Pelvis origin, horizontal (see on_seat for the frame)."""
    pelvis_yaw_rad: float = 0.0
    """Pelvis heading relative to the seat (on_seat) or the world."""

    def __post_init__(self) -> None:
        if len(self.joint_pos_rad) != NUM_JOINTS:
            raise ValueError(
                f"Pose {self.name!r}: expected {NUM_JOINTS} joint positions, got {len(self.joint_pos_rad)}"
            )

    def joint_array(self) -> np.ndarray:
        """(29,) float64, rad, motor order."""
        return np.array(self.joint_pos_rad)


_SEATED_ARMS = {
    "left_shoulder_pitch_joint": 0.2,
    "right_shoulder_pitch_joint": 0.2,
    "left_shoulder_roll_joint": 0.35,
    "right_shoulder_roll_joint": -0.35,
    "left_elbow_joint": 1.28,
    "right_elbow_joint": 1.28,
}

SEATED = Pose(
    name="seated",
    joint_pos_rad=joint_vector(
        {
            "left_hip_pitch_joint": -1.57,
            "right_hip_pitch_joint": -1.57,
            "left_knee_joint": 1.45,
            "right_knee_joint": 1.45,
            "left_ankle_pitch_joint": 0.1,
            "right_ankle_pitch_joint": 0.1,
            **_SEATED_ARMS,
        }
    ),
    on_seat=True,
    pelvis_xy_m=(-0.06, 0.0),
)
"""The seated default: thighs level, shins near vertical, soles flat; pelvis 6 cm behind the seat centre."""

STOOD_BESIDE = Pose(
    name="stood_beside",
    joint_pos_rad=joint_vector(
        {
            "left_hip_pitch_joint": -0.312,
            "right_hip_pitch_joint": -0.312,
            "left_knee_joint": 0.669,
            "right_knee_joint": 0.669,
            "left_ankle_pitch_joint": -0.363,
            "right_ankle_pitch_joint": -0.363,
            **_SEATED_ARMS,
        }
    ),
    on_seat=False,
    pelvis_xy_m=(0.0, -0.75),
)
"""mjlab's knees-bent stance (legs) with the seated arms, standing 0.75 m to the chair's right."""

POSES = {p.name: p for p in (SEATED, STOOD_BESIDE)}


_POSE_CLEARANCE_M = 0.0005
"""Gap left under the resting geoms at reset, so nothing starts in penetration."""


def lowest_point_z(model: mujoco.MjModel, data: mujoco.MjData, geom_ids: np.ndarray) -> float:
    """Lowest world z over `geom_ids` (exact for spheres, capsules, boxes; bounding box otherwise).

    Needs `mj_kinematics` (geom_xpos/xmat) to be current.
    """
    lowest = math.inf
    for g in geom_ids:
        z = data.geom_xpos[g, 2]
        rot_z = data.geom_xmat[g, 6:9]  # third row of R: world-z of each local axis
        size = model.geom_size[g]
        kind = model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            low = z - size[0]
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            low = z - size[0] - abs(rot_z[2]) * size[1]
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            low = z - float(np.abs(rot_z) @ size)
        else:
            centre = data.geom_xpos[g] + data.geom_xmat[g].reshape(3, 3) @ model.geom_aabb[g, :3]
            low = centre[2] - float(np.abs(rot_z) @ model.geom_aabb[g, 3:])
        lowest = min(lowest, low)
    return lowest


_HIP_PITCH = (JOINT_INDEX["left_hip_pitch_joint"], JOINT_INDEX["right_hip_pitch_joint"])
_ANKLE_PITCH = (JOINT_INDEX["left_ankle_pitch_joint"], JOINT_INDEX["right_ankle_pitch_joint"])


def _place_root(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, root: np.ndarray, q: np.ndarray) -> None:
    data.qpos[index.robot_qpos] = root
    data.qpos[index.joint_qpos] = q
    mujoco.mj_kinematics(model, data)


def _lift_soles_on_seat(
    model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, root: np.ndarray, q: np.ndarray
) -> np.ndarray:
    """Joint positions with the thighs raised just enough that the soles clear the floor.

    For a seat lower than the pose was made for: hip pitch −δ raises the knees and feet, ankle
    pitch +δ keeps the soles level. δ by a few secant steps on the lowest sole point; clipped to
    the joint ranges (the caller lifts the pelvis if that is not enough).
    """
    lo, hi = index.joint_range_rad[:, 0], index.joint_range_rad[:, 1]

    def sole_gap(delta: float) -> tuple[float, np.ndarray]:
        trial = q.copy()
        trial[list(_HIP_PITCH)] -= delta
        trial[list(_ANKLE_PITCH)] += delta
        trial = np.clip(trial, lo, hi)
        _place_root(model, data, index, root, trial)
        return lowest_point_z(model, data, index.sole_geoms) - _POSE_CLEARANCE_M, trial

    d0, (g0, best) = 0.0, sole_gap(0.0)
    d1 = -g0 / 0.4  # the feet are ~0.4 m ahead of the hips: lift ≈ 0.4 m × δ
    g1, best = sole_gap(d1)
    for _ in range(4):
        if abs(g1) < 1e-5 or g1 == g0:
            break
        d0, g0, d1 = d1, g1, d1 - g1 * (d1 - d0) / (g1 - g0)
        g1, best = sole_gap(d1)
    return best


def set_pose(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    index: SceneIndex,
    pose: Pose,
    *,
    joint_pos_rad: np.ndarray | None = None,
    chair_xy_m: tuple[float, float] = (0.0, 0.0),
    chair_yaw_rad: float = 0.0,
) -> None:
    """Write `pose` into `data` (zero velocities), with the chair upright at `chair_xy_m`.

    Heights come from the geometry. Standing: the soles rest on the floor. On the seat: the pelvis
    underside rests on the seat top; if the seat is lower than the pose was made for (e.g. a
    randomized chair base height), the thighs are raised a little (`_lift_soles_on_seat`) so the
    soles do not start in the floor, rather than dropping the robot onto the seat from above.
    Nothing starts in penetration. Runs `mj_forward` at the end, so sensors are valid.
    """
    mujoco.mj_resetData(model, data)
    q = pose.joint_array() if joint_pos_rad is None else np.array(joint_pos_rad, dtype=float)
    chair = data.qpos[index.chair_qpos]
    chair[:3] = (chair_xy_m[0], chair_xy_m[1], 0.0)
    chair[3:] = yaw_quat(chair_yaw_rad)
    data.qpos[index.chair_qpos] = chair
    data.qpos[index.seat_hinge_qpos] = 0.0
    for adr in index.caster_qpos:
        data.qpos[adr : adr + 4] = (1.0, 0.0, 0.0, 0.0)

    if pose.on_seat:
        c, s = math.cos(chair_yaw_rad), math.sin(chair_yaw_rad)
        x, y = pose.pelvis_xy_m
        xy = (chair_xy_m[0] + c * x - s * y, chair_xy_m[1] + s * x + c * y)
        yaw = chair_yaw_rad + pose.pelvis_yaw_rad
    else:
        xy, yaw = pose.pelvis_xy_m, pose.pelvis_yaw_rad
    root = np.concatenate([[xy[0], xy[1], 0.0], yaw_quat(yaw)])
    _place_root(model, data, index, root, q)

    if pose.on_seat:
        seat_top = data.site_xpos[index.seat_top_site, 2]
        root[2] = seat_top - lowest_point_z(model, data, index.pelvis_geoms) + _POSE_CLEARANCE_M
        _place_root(model, data, index, root, q)
        if lowest_point_z(model, data, index.sole_geoms) < _POSE_CLEARANCE_M:
            q = _lift_soles_on_seat(model, data, index, root, q)
    sole_low = lowest_point_z(model, data, index.sole_geoms)
    if not pose.on_seat or sole_low < 0.0:
        root[2] += _POSE_CLEARANCE_M - sole_low
    _place_root(model, data, index, root, q)
    mujoco.mj_forward(model, data)
