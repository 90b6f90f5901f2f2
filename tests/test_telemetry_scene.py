"""The 3D scene logger places every primitive where MuJoCo does, from wire-sized inputs."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from g1runtime.geometry.rotations import normalized, quat_to_matrix
from g1runtime.sim.model import SEATED, STOOD_BESIDE, SceneIndex, build_model, set_pose
from g1runtime.telemetry.scene import SceneGeometry, capsule_base


@pytest.fixture(scope="module")
def model():
    return build_model(with_keyframes=False)


def quat_to_mat(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (the reference: g1runtime.geometry, tested against MuJoCo; the
    scene itself poses by MuJoCo's forward kinematics)."""
    return quat_to_matrix(normalized(np.asarray(q_wxyz, dtype=np.float64)))


def reference(model, pose, *, chair_xy=(0.3, -0.2), chair_yaw=0.7, hinge=0.4, joint_offset=0.05):
    """A posed MjData (the mirror's view) and the wire-sized inputs the telemetry would see."""
    data = mujoco.MjData(model)
    index = SceneIndex.from_model(model)
    q = pose.joint_array() + joint_offset * np.sin(np.arange(29))
    q = np.clip(q, index.joint_range_rad[:, 0], index.joint_range_rad[:, 1])
    set_pose(model, data, index, pose, joint_pos_rad=q, chair_xy_m=chair_xy, chair_yaw_rad=chair_yaw)
    data.qpos[index.seat_hinge_qpos] = hinge
    mujoco.mj_kinematics(model, data)
    robot, chair = data.qpos[index.robot_qpos], data.qpos[index.chair_qpos]
    inputs = dict(
        q_motor_rad=data.qpos[index.joint_qpos].copy(),
        pelvis_pos_m=robot[:3].copy(),
        pelvis_quat_wxyz=robot[3:].copy(),
        chair_pos_m=chair[:3].copy(),
        chair_quat_wxyz=chair[3:].copy(),
        seat_hinge_rad=hinge,
    )
    return data, inputs


@pytest.mark.parametrize("pose", [SEATED, STOOD_BESIDE], ids=lambda p: p.name)
def test_world_poses_equal_mujocos(model, pose):
    data, inputs = reference(model, pose)
    scene = SceneGeometry(model)
    out = scene.pose(t_s=1.0, **inputs)
    drawn = 0
    for name, shape in scene.shapes.items():
        np.testing.assert_allclose(out.centers_m[name], data.geom_xpos[shape.geom_ids], atol=1e-12)
        np.testing.assert_allclose(out.rotations[name], data.geom_xmat[shape.geom_ids].reshape(-1, 3, 3), atol=1e-12)
        drawn += shape.geom_ids.size
    assert drawn == model.ngeom - 1  # everything but the floor plane
    assert {"capsules", "spheres", "boxes", "cylinders"} == {n for n, s in scene.shapes.items() if s.geom_ids.size}


def test_a_pelvis_geom_matches_a_hand_computed_transform(model):
    _, inputs = reference(model, SEATED, chair_yaw=-1.1)
    scene = SceneGeometry(model)
    out = scene.pose(t_s=0.0, **inputs)
    pelvis = model.body("pelvis").id
    R = quat_to_mat(inputs["pelvis_quat_wxyz"])
    checked = 0
    for name, shape in scene.shapes.items():
        for k, g in enumerate(shape.geom_ids):
            if model.geom_bodyid[g] != pelvis:
                continue
            expected_center = inputs["pelvis_pos_m"] + R @ model.geom_pos[g]
            expected_rot = R @ quat_to_mat(model.geom_quat[g])
            np.testing.assert_allclose(out.centers_m[name][k], expected_center, atol=1e-12)
            np.testing.assert_allclose(out.rotations[name][k], expected_rot, atol=1e-12)
            checked += 1
    assert checked >= 2


def test_quaternions_are_xyzw_of_the_same_rotation_and_capsules_start_at_their_base(model):
    _, inputs = reference(model, STOOD_BESIDE)
    scene = SceneGeometry(model)
    out = scene.pose(t_s=0.0, **inputs)
    for name in scene.shapes:
        xyzw = out.quats_xyzw[name]
        wxyz = xyzw[:, [3, 0, 1, 2]]
        np.testing.assert_allclose(np.linalg.norm(xyzw, axis=1), 1.0, atol=1e-12)
        for k in range(len(xyzw)):
            np.testing.assert_allclose(quat_to_mat(wxyz[k]), out.rotations[name][k], atol=1e-9)
    caps = scene.shapes["capsules"]
    half = caps.size[:, 1]
    base = capsule_base(out.centers_m["capsules"], out.rotations["capsules"], half)
    axis = out.rotations["capsules"][:, :, 2]
    # Rerun spans (0,0,0)..(0,0,2h) from the base: the far end is MuJoCo's other cap centre.
    np.testing.assert_allclose(
        base + 2 * half[:, None] * axis, out.centers_m["capsules"] + half[:, None] * axis, atol=1e-12
    )


def test_float32_wire_quaternions_are_normalised(model):
    data, inputs = reference(model, SEATED)
    scene = SceneGeometry(model)
    wire = {k: (np.asarray(v, dtype=np.float32) if isinstance(v, np.ndarray) else v) for k, v in inputs.items()}
    wire["pelvis_quat_wxyz"] = wire["pelvis_quat_wxyz"] * np.float32(1.0001)  # not quite unit on the wire
    out = scene.pose(t_s=0.0, **wire)
    caps = scene.shapes["capsules"].geom_ids
    np.testing.assert_allclose(out.centers_m["capsules"], data.geom_xpos[caps], atol=2e-6)


def test_wrong_joint_vector_is_a_clear_error(model):
    scene = SceneGeometry(model)
    with pytest.raises(ValueError, match=r"q_motor_rad has shape \(12,\); expected \(29,\) in motor order"):
        scene.pose(
            t_s=0.0,
            q_motor_rad=np.zeros(12),
            pelvis_pos_m=np.zeros(3),
            pelvis_quat_wxyz=np.array([1, 0, 0, 0.0]),
            chair_pos_m=np.zeros(3),
            chair_quat_wxyz=np.array([1, 0, 0, 0.0]),
            seat_hinge_rad=math.pi,
        )
