"""Batched rotation helpers for the trainer's numpy-over-the-batch MDP (pure functions)."""

from __future__ import annotations

import numpy as np


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) w, x, y, z unit quaternions → (..., 3, 3) rotation matrices (body → world)."""
    w, x, y, z = (q[..., i] for i in range(4))
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def yaw_of(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions → (...,) heading angle (ZYX yaw), rad."""
    w, x, y, z = (q[..., i] for i in range(4))
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def to_heading(v_world: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(..., 3) world vectors rotated by −yaw (...,) into the heading frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty_like(v_world)
    out[..., 0] = c * v_world[..., 0] + s * v_world[..., 1]
    out[..., 1] = -s * v_world[..., 0] + c * v_world[..., 1]
    out[..., 2] = v_world[..., 2]
    return out


def tilt_of(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) → (...,) angle between the body's z axis and the world vertical, rad."""
    return np.arccos(np.clip(rot[..., 2, 2], -1.0, 1.0))
