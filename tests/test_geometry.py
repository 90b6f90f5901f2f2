"""One geometry module: batched rotations against MuJoCo's own quaternion routines, scalar twins
against the batched path."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from g1runtime.geometry import rotations as rot


@pytest.fixture(scope="module")
def quats() -> np.ndarray:
    """(200, 4) random unit quaternions (w, x, y, z)."""
    q = np.random.default_rng(3).normal(size=(200, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _mj_mat(q: np.ndarray) -> np.ndarray:
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def test_batched_rotations_equal_mujoco(quats):
    rng = np.random.default_rng(4)
    v = rng.normal(size=(len(quats), 3))
    other = np.roll(quats, 1, axis=0)
    mats = rot.quat_to_matrix(quats)
    for k, q in enumerate(quats):
        np.testing.assert_allclose(mats[k], _mj_mat(q), atol=1e-12)
        expected = np.empty(3)
        mujoco.mju_rotVecQuat(expected, v[k], q)
        np.testing.assert_allclose(rot.rotate(quats, v)[k], expected, atol=1e-12)
        np.testing.assert_allclose(rot.rotate_inv(quats, v)[k], _mj_mat(q).T @ v[k], atol=1e-12)
        product = np.empty(4)
        mujoco.mju_mulQuat(product, q, other[k])
        np.testing.assert_allclose(rot.quat_mul(quats, other)[k], product, atol=1e-12)
        np.testing.assert_allclose(rot.projected_gravity(quats)[k], _mj_mat(q).T @ (0, 0, -1), atol=1e-12)
    # Every function is batched: a (5, 40, 4) stack gives the same numbers as the flat (200, 4).
    stack = quats.reshape(5, 40, 4)
    np.testing.assert_allclose(rot.quat_to_rpy(stack).reshape(-1, 3), rot.quat_to_rpy(quats))
    np.testing.assert_allclose(
        rot.tilt_of_matrix(rot.quat_to_matrix(stack)).reshape(-1),
        rot.tilt_of_gravity(rot.projected_gravity(quats)),
        atol=1e-7,
    )


def test_axis_and_yaw_quaternions():
    np.testing.assert_allclose(rot.axis_quat(np.pi / 2, 1), [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])
    yaws = np.linspace(-3.0, 3.0, 13)
    np.testing.assert_allclose(rot.yaw_of(rot.yaw_quat(yaws)), yaws, atol=1e-12)
    with pytest.raises(ValueError, match="axis=3"):
        rot.axis_quat(0.1, 3)


def test_projected_gravity_and_tilt():
    np.testing.assert_allclose(rot.projected_gravity(np.array([1.0, 0, 0, 0])), [0, 0, -1])
    # Pitched forward 90° (about +y): gravity points along -x... in the body frame, +x.
    q = np.array([np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])
    np.testing.assert_allclose(rot.projected_gravity(q), [1, 0, 0], atol=1e-12)
    assert float(rot.tilt_of_gravity(rot.projected_gravity(q))) == pytest.approx(np.pi / 2)
    roll = np.array([np.cos(0.2), np.sin(0.2), 0, 0])  # 0.4 rad about x
    assert float(rot.tilt_of_gravity(rot.projected_gravity(roll))) == pytest.approx(0.4)


def test_scalar_tilt_equals_the_array_path():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        assert rot.tilt_scalar(q) == pytest.approx(float(rot.tilt_of_gravity(rot.projected_gravity(q))), abs=1e-9)


def test_scalar_tilt_ignores_the_norm_and_a_zero_quaternion_reads_upside_down():
    q = np.array([np.cos(0.2), np.sin(0.2), 0, 0])
    assert rot.tilt_scalar(3.0 * q) == pytest.approx(0.4)
    assert rot.tilt_scalar(np.zeros(4)) == pytest.approx(np.pi)  # no orientation: fails the tilt check


def test_fast_rpy_equals_the_physics_definition(quats):
    out = np.zeros(3)
    for q in quats:
        rot.rpy_into(q, out)
        np.testing.assert_allclose(out, rot.quat_to_rpy(q), atol=1e-12)
        np.testing.assert_allclose(rot.rpy_scalar(q), out, atol=0)


def test_scalar_twins_equal_the_batched_functions(quats):
    yaw = rot.yaw_of(quats)
    tilt = rot.tilt_of_matrix(rot.quat_to_matrix(quats))
    for k, q in enumerate(quats):
        assert rot.yaw_scalar(q) == pytest.approx(float(yaw[k]), abs=1e-12)
        assert rot.tilt_of_matrix_scalar(_mj_mat(q).reshape(-1)) == pytest.approx(float(tilt[k]), abs=1e-7)


def test_heading_frame_and_normalisation():
    v = np.array([[1.0, 0.0, 5.0], [0.0, 2.0, -1.0]])
    np.testing.assert_allclose(
        rot.to_heading_frame(v, np.array([np.pi / 2, 0.0])), [[0.0, -1.0], [0.0, 2.0]], atol=1e-12
    )
    np.testing.assert_allclose(
        rot.normalized(np.array([[0.0, 0, 0, 2.0], [0.0, 0, 0, 0]])), [[0, 0, 0, 1.0], [1.0, 0, 0, 0]]
    )
