"""A cheap, honest 3D view of the mirror: the scene's collision primitives at their world poses.

The mirror publishes the pelvis and chair poses (`sim/truth`) and the joint angles (`rt/lowstate`);
nothing else is needed to place every body. So the viewer side rebuilds the same MuJoCo scene in
its own process (`g1runtime.sim.model.build_model`), writes those few numbers into `qpos` and
runs `mj_kinematics` — forward kinematics only, no dynamics, ~20 µs — and draws the primitives
(capsules, spheres, boxes, cylinders) the physics actually collides with, not meshes that might
hide what touches what. Caster swivels are not on the wire and are drawn at rest.

The geometry is that of the default `SceneConfig`; a mirror started with another robot file or
a randomized chair draws with the default shapes at the true poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from firmware_msgs.g1_joints import NUM_JOINTS
from g1runtime.geometry.rotations import normalized
from g1runtime.sim.model import SceneIndex, build_model

SHAPES = {
    "capsules": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "spheres": mujoco.mjtGeom.mjGEOM_SPHERE,
    "boxes": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinders": mujoco.mjtGeom.mjGEOM_CYLINDER,
}
"""Which MuJoCo primitives are drawn, by entity name; planes (the floor) are drawn separately."""


@dataclass(frozen=True, kw_only=True)
class ShapeSet:
    """The geoms of one primitive type: fixed sizes and colours (the poses come per frame)."""

    geom_ids: np.ndarray
    """(k,) MuJoCo geom ids."""
    size: np.ndarray
    """(k, 3) MuJoCo geom_size: sphere [r], capsule/cylinder [r, half-length], box half-extents."""
    rgba_u8: np.ndarray
    """(k, 4) uint8 colours."""
    names: tuple[str, ...]


@dataclass(frozen=True, kw_only=True)
class ScenePose:
    """World poses of every drawn geom at one instant (arrays indexed like each ShapeSet)."""

    t_s: float
    """Loop time of the joint angles used."""
    centers_m: dict[str, np.ndarray]
    """shape name → (k, 3) geom centres, world frame."""
    rotations: dict[str, np.ndarray]
    """shape name → (k, 3, 3) geom orientations (columns: the geom's axes in world coordinates)."""
    quats_xyzw: dict[str, np.ndarray]
    """shape name → (k, 4) the same orientations as unit quaternions, x, y, z, w (Rerun's order)."""
    chair_pos_m: np.ndarray | None = None
    """(3,) the chair's origin, world frame (what the 3D view follows)."""
    chair_quat_xyzw: np.ndarray | None = None
    """(4,) the chair's orientation, x, y, z, w."""


class SceneGeometry:
    """The scene model plus one MjData, posed from wire data. Not thread-safe (one worker uses it)."""

    def __init__(self, model: mujoco.MjModel | None = None):
        self.model = model if model is not None else build_model(with_keyframes=False)
        self.data = mujoco.MjData(self.model)
        self.index = SceneIndex.from_model(self.model)
        m = self.model
        self.shapes: dict[str, ShapeSet] = {}
        for name, kind in SHAPES.items():
            ids = np.flatnonzero(m.geom_type == kind)
            self.shapes[name] = ShapeSet(
                geom_ids=ids,
                size=m.geom_size[ids].copy(),
                rgba_u8=np.clip(np.rint(m.geom_rgba[ids] * 255.0), 0, 255).astype(np.uint8),
                names=tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{g}" for g in ids),
            )
        self._quat = np.zeros(4)

    def pose(
        self,
        *,
        t_s: float,
        q_motor_rad: np.ndarray,
        pelvis_pos_m: np.ndarray,
        pelvis_quat_wxyz: np.ndarray,
        chair_pos_m: np.ndarray,
        chair_quat_wxyz: np.ndarray,
        seat_hinge_rad: float,
    ) -> ScenePose:
        """Forward kinematics of the scene for joint angles (29,) rad and the pelvis/chair poses."""
        q = np.asarray(q_motor_rad, dtype=np.float64)
        if q.shape != (NUM_JOINTS,):
            raise ValueError(f"q_motor_rad has shape {q.shape}; expected ({NUM_JOINTS},) in motor order")
        d, ix = self.data, self.index
        d.qpos[ix.robot_qpos] = np.concatenate([pelvis_pos_m, normalized(pelvis_quat_wxyz)])
        d.qpos[ix.joint_qpos] = q
        d.qpos[ix.chair_qpos] = np.concatenate([chair_pos_m, normalized(chair_quat_wxyz)])
        d.qpos[ix.seat_hinge_qpos] = float(seat_hinge_rad)
        mujoco.mj_kinematics(self.model, d)
        centers, rotations, quats = {}, {}, {}
        for name, shape in self.shapes.items():
            ids = shape.geom_ids
            centers[name] = d.geom_xpos[ids].copy()
            mats = d.geom_xmat[ids]
            rotations[name] = mats.reshape(-1, 3, 3).copy()
            out = np.empty((ids.size, 4))
            for k in range(ids.size):
                mujoco.mju_mat2Quat(self._quat, mats[k])
                out[k] = self._quat[[1, 2, 3, 0]]
            quats[name] = out
        chair = normalized(chair_quat_wxyz)
        return ScenePose(
            t_s=t_s,
            centers_m=centers,
            rotations=rotations,
            quats_xyzw=quats,
            chair_pos_m=np.asarray(chair_pos_m, dtype=np.float64).copy(),
            chair_quat_xyzw=chair[[1, 2, 3, 0]],
        )


def capsule_base(centers_m: np.ndarray, rotations: np.ndarray, half_length_m: np.ndarray) -> np.ndarray:
    """(k, 3) the end a Rerun capsule starts from: Rerun's capsule spans (0,0,0)..(0,0,length) in
    its own frame, MuJoCo's is centred on its origin along local z with half-length size[1]."""
    return centers_m - rotations[:, :, 2] * np.asarray(half_length_m)[:, None]
