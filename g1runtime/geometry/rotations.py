"""Quaternion maths, one copy: batched numpy functions and scalar twins for the hot paths.

Convention everywhere: unit quaternions (w, x, y, z), as MuJoCo and Unitree's IMUState_ carry
them; a quaternion maps body-frame vectors to the world (v_world = R(q) v_body); world z is up and
gravity points along −z. Roll/pitch/yaw are Unitree's IMUState_.rpy, the ZYX convention.

Batched functions take arrays of shape (..., 4) (angles (...)) and return (..., k): the
observation builder, the trainer and the evaluator feed many states at once. The `*_scalar`
functions take one (4,) quaternion and work on Python floats, ~10× cheaper per call than the
array path: the loop's tilt check runs every tick and the mirror writes rpy at 500 Hz. Each
scalar twin equals its batched function to float64 rounding (tests/test_geometry.py checks both
against MuJoCo's own quaternion routines).
"""

from __future__ import annotations

import math

import numpy as np


# ------------------------------------------------------------------------------------------ batched
def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) quaternions (rotate by b, then by a)."""
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return np.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        axis=-1,
    )


def axis_quat(angle_rad: np.ndarray | float, axis: int) -> np.ndarray:
    """(..., 4) rotation by `angle_rad` about body axis `axis` (0 = x, 1 = y, 2 = z)."""
    if axis not in (0, 1, 2):
        raise ValueError(f"axis={axis!r}; expected 0 (x), 1 (y) or 2 (z)")
    angle = np.asarray(angle_rad, dtype=np.float64)
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(angle / 2)
    q[..., 1 + axis] = np.sin(angle / 2)
    return q


def yaw_quat(yaw_rad: np.ndarray | float) -> np.ndarray:
    """(..., 4) rotation about world z by `yaw_rad` (a heading)."""
    return axis_quat(yaw_rad, 2)


def rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(quat) v: a body-frame (..., 3) vector in the world frame."""
    w, u = quat[..., :1], quat[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def rotate_inv(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(quat)ᵀ v: a world-frame (..., 3) vector in the body frame."""
    w, u = quat[..., :1], -quat[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) unit quaternions."""
    w, x, y, z = (quat[..., i] for i in range(4))
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), axis=-1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), axis=-1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=-1),
        ),
        axis=-2,
    )


def projected_gravity(quat_wxyz: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """World gravity direction (0, 0, −1) expressed in the body frame of `quat` (..., 4) → (..., 3).

    `out`: an existing (..., 3) array to write into (the in-place observation), else a new one.
    """
    w, x, y, z = quat_wxyz[..., 0], quat_wxyz[..., 1], quat_wxyz[..., 2], quat_wxyz[..., 3]
    # R^T @ (0, 0, -1) is minus the third row of the rotation matrix R(q).
    out = np.empty(np.shape(quat_wxyz)[:-1] + (3,)) if out is None else out
    out[..., 0] = -2.0 * (x * z - w * y)
    out[..., 1] = -2.0 * (y * z + w * x)
    out[..., 2] = 2.0 * (x * x + y * y) - 1.0
    return out


def tilt_of_gravity(gravity_b: np.ndarray) -> np.ndarray:
    """Angle between the body's −z axis and gravity (0 when upright), from projected gravity (..., 3)."""
    norm = np.sqrt(np.sum(gravity_b * gravity_b, axis=-1))
    cos = -gravity_b[..., 2] / np.maximum(norm, 1e-9)
    return np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0))


def tilt_of_matrix(rot: np.ndarray) -> np.ndarray:
    """Angle between a body's z axis and the world vertical from (..., 3, 3) rotation matrices."""
    return np.arccos(np.clip(rot[..., 2, 2], -1.0, 1.0))


def quat_to_rpy(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw (ZYX, as Unitree's IMUState_.rpy) of (..., 4) unit quaternions."""
    w, x, y, z = (quat_wxyz[..., i] for i in range(4))
    return np.stack(
        (
            np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
            np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0)),
            np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
        ),
        axis=-1,
    )


def yaw_of(quat_wxyz: np.ndarray) -> np.ndarray:
    """(...) heading (ZYX yaw) of (..., 4) unit quaternions."""
    w, x, y, z = (quat_wxyz[..., i] for i in range(4))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def to_heading_frame(v_world: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """(..., 2) horizontal part of world (..., ≥2) vectors in the yaw-only frame of heading `yaw_rad`."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    vx, vy = v_world[..., 0], v_world[..., 1]
    return np.stack((c * vx + s * vy, -s * vx + c * vy), axis=-1)


def normalized(quat_wxyz: np.ndarray) -> np.ndarray:
    """The (..., 4) quaternion scaled to unit length (float32 on the wire is not exactly unit); identity if zero."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    identity = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), q.shape)
    return np.where(n > 0, q / np.where(n > 0, n, 1.0), identity)


# ------------------------------------------------------------------------------------------ scalar
def tilt_scalar(quat_wxyz: np.ndarray) -> float:
    """`tilt_of_gravity(projected_gravity(q))` of one (4,) quaternion, in scalar maths (any norm)."""
    w, x, y, z = quat_wxyz.tolist()  # float32 → the same doubles as float(v), without a generator
    norm2 = w * w + x * x + y * y + z * z
    cos = 1.0 - 2.0 * (x * x + y * y) / norm2 if norm2 > 0 else -1.0
    return math.acos(min(max(cos, -1.0), 1.0))


def rpy_into(quat_wxyz: np.ndarray, out: np.ndarray) -> None:
    """`quat_to_rpy` of one (4,) unit quaternion, written into the existing (3,) `out`."""
    w, x, y, z = quat_wxyz.tolist()
    out[0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[1] = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    out[2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rpy_scalar(quat_wxyz: np.ndarray) -> np.ndarray:
    """`quat_to_rpy` of one (4,) unit quaternion, as a new (3,) array."""
    out = np.empty(3)
    rpy_into(np.asarray(quat_wxyz), out)
    return out


def yaw_scalar(quat_wxyz: np.ndarray) -> float:
    """`yaw_of` of one (4,) unit quaternion."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def tilt_of_matrix_scalar(xmat: np.ndarray) -> float:
    """`tilt_of_matrix` of one rotation matrix given flat, row-major (9,) as MuJoCo's `xmat` rows."""
    return math.acos(max(-1.0, min(1.0, float(xmat[8]))))
