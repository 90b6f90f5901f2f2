"""SceneIndex: every address the hot paths read, resolved once per compiled scene by name."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.sim import chair as chair_mod
from g1runtime.sim.scene_names import (
    CASTER_FLOOR_CONTACTS,
    FLOOR_GEOM,
    FOOT_BODIES,
    FOOT_FLOOR_CONTACTS,
    PELVIS_IMU_ACC,
    PELVIS_IMU_GYRO,
    PELVIS_IMU_LINVEL,
    PELVIS_IMU_QUAT,
    PELVIS_IMU_SITE,
    PELVIS_SEAT_CONTACT,
    ROBOT_FREEJOINT,
    ROBOT_ROOT_BODY,
    ROBOT_SEAT_CONTACT,
    SEAT_HINGE_POS,
    SEAT_TOUCH,
    TORSO_BODY,
    TORSO_IMU_ACC,
    TORSO_IMU_GYRO,
    TORSO_IMU_QUAT,
    TORSO_IMU_SITE,
)


def _contiguous(ids: np.ndarray) -> slice | np.ndarray:
    """A slice when `ids` are consecutive (numpy slicing is cheaper than fancy indexing)."""
    if ids.size and np.array_equal(ids, np.arange(ids[0], ids[0] + ids.size)):
        return slice(int(ids[0]), int(ids[0]) + ids.size)
    return ids


def _frozen(a: ArrayLike, dtype: DTypeLike = np.int64) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    arr.setflags(write=False)
    return arr


def _sensor_slice(model: mujoco.MjModel, name: str) -> slice:
    sid = model.sensor(name).id
    adr = int(model.sensor_adr[sid])
    return slice(adr, adr + int(model.sensor_dim[sid]))


def _collision_geoms(model: mujoco.MjModel, body_id: int) -> np.ndarray:
    ids = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == body_id and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]
    return _frozen(ids)


@dataclass(frozen=True, kw_only=True)
class SceneIndex:
    """Integer addresses into MjModel/MjData arrays, resolved once per model.

    Slices (contiguous ranges) where the layout allows; `*_ids` are int64 arrays. Joint-level
    entries are in motor order.
    """

    timestep_s: float
    joint_qpos: slice | np.ndarray
    """qpos addresses of the 29 joints (motor order)."""
    joint_dof: slice | np.ndarray
    """qvel/qfrc addresses of the 29 joints (motor order)."""
    actuators: slice | np.ndarray
    """ctrl addresses of the 29 motors (motor order)."""
    joint_range_rad: np.ndarray
    """(29, 2) joint limits from the compiled model."""
    effort_limit_nm: np.ndarray
    """(29,) forcerange upper bound of each motor (the effort limit MuJoCo clamps to)."""
    robot_qpos: slice
    """qpos of the robot's free joint (7: pos, quat w,x,y,z)."""
    robot_dof: slice
    """qvel of the robot's free joint (6: linear world, angular body-local)."""
    chair_qpos: slice
    """qpos of the chair base free joint."""
    chair_dof: slice
    """qvel of the chair base free joint."""
    seat_hinge_qpos: int
    seat_hinge_dof: int
    caster_qpos: np.ndarray
    """(5,) first qpos address of each caster ball joint (4 each)."""
    caster_dof: np.ndarray
    """(5,) first qvel address of each caster ball joint (3 each)."""
    pelvis_body: int
    torso_body: int
    chair_base_body: int
    chair_seat_body: int
    foot_bodies: np.ndarray
    """(2,) left, right ankle-roll links."""
    caster_bodies: np.ndarray
    floor_geom: int
    seat_cushion_geom: int
    caster_geoms: np.ndarray
    pelvis_geoms: np.ndarray
    """Collision geoms on the pelvis body (its lowest point rests on the seat)."""
    sole_geoms: np.ndarray
    """Collision geoms on both ankle-roll links."""
    robot_geoms: np.ndarray
    """All collision geoms of the robot."""
    pelvis_imu_site: int
    torso_imu_site: int
    seat_top_site: int
    pelvis_imu_quat: slice
    pelvis_imu_gyro: slice
    pelvis_imu_acc: slice
    pelvis_imu_linvel: slice
    torso_imu_quat: slice
    torso_imu_gyro: slice
    torso_imu_acc: slice
    joint_pos_sensor: slice
    """sensordata of the 29 jointpos sensors (motor order)."""
    joint_vel_sensor: slice
    seat_touch: slice
    seat_hinge_sensor: slice
    """Swivel angle (jointpos), consistent with the other sensors (qpos is one step ahead)."""
    robot_seat_contact: slice
    """[count, fx, fy, fz]: force the robot exerts on the cushion, world axes."""
    pelvis_seat_contact: slice
    foot_contacts: tuple[slice, slice]
    """[count, fx, fy, fz] per foot: force the foot exerts on the floor, world axes."""
    caster_contacts: tuple[slice, ...]
    """[count] per caster."""

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> SceneIndex:
        """Resolve everything by name; raises ValueError naming what the model lacks."""
        try:
            jids = [model.joint(name).id for name in JOINT_NAMES]
            aids = [model.actuator(name).id for name in JOINT_NAMES]
            robot_j = model.joint(ROBOT_FREEJOINT).id
            chair_j = model.joint(chair_mod.BASE_FREEJOINT).id
            hinge_j = model.joint(chair_mod.SEAT_HINGE).id
            caster_j = [model.joint(n).id for n in chair_mod.CASTER_JOINTS]
            pelvis = model.body(ROBOT_ROOT_BODY).id
            feet = [model.body(n).id for n in FOOT_BODIES]
            body = {n: model.body(n).id for n in (TORSO_BODY, chair_mod.BASE_BODY, chair_mod.SEAT_BODY)}
            casters_b = [model.body(n).id for n in chair_mod.CASTER_BODIES]
            casters_g = [model.geom(n).id for n in chair_mod.CASTER_GEOMS]
            floor = model.geom(FLOOR_GEOM).id
            cushion = model.geom(chair_mod.SEAT_CUSHION_GEOM).id
            sites = [model.site(n).id for n in (PELVIS_IMU_SITE, TORSO_IMU_SITE, chair_mod.SEAT_TOP_SITE)]
            sens = {
                n: _sensor_slice(model, n)
                for n in (
                    PELVIS_IMU_QUAT,
                    PELVIS_IMU_GYRO,
                    PELVIS_IMU_ACC,
                    PELVIS_IMU_LINVEL,
                    TORSO_IMU_QUAT,
                    TORSO_IMU_GYRO,
                    TORSO_IMU_ACC,
                    SEAT_TOUCH,
                    SEAT_HINGE_POS,
                    ROBOT_SEAT_CONTACT,
                    PELVIS_SEAT_CONTACT,
                    *FOOT_FLOOR_CONTACTS,
                    *CASTER_FLOOR_CONTACTS,
                )
            }
            jpos = [_sensor_slice(model, f"{n}_pos").start for n in JOINT_NAMES]
            jvel = [_sensor_slice(model, f"{n}_vel").start for n in JOINT_NAMES]
        except KeyError as exc:
            raise ValueError(f"model is not a g1runtime scene (build it with model.build_model): {exc}") from exc

        def contiguous_slice(starts: list[int], what: str) -> slice:
            s = _contiguous(np.array(starts))
            if not isinstance(s, slice):
                raise ValueError(f"{what} sensors are not consecutive in sensordata: {starts}")
            return s

        jids_a = np.array(jids)
        robot_geoms = [
            g
            for g in range(model.ngeom)
            if model.body_rootid[model.geom_bodyid[g]] == pelvis
            and (model.geom_contype[g] or model.geom_conaffinity[g])
        ]
        return cls(
            timestep_s=float(model.opt.timestep),
            joint_qpos=_contiguous(model.jnt_qposadr[jids_a].astype(np.int64)),
            joint_dof=_contiguous(model.jnt_dofadr[jids_a].astype(np.int64)),
            actuators=_contiguous(np.array(aids, dtype=np.int64)),
            joint_range_rad=_frozen(model.jnt_range[jids_a], np.float64),
            effort_limit_nm=_frozen(model.actuator_forcerange[aids, 1], np.float64),
            robot_qpos=slice(int(model.jnt_qposadr[robot_j]), int(model.jnt_qposadr[robot_j]) + 7),
            robot_dof=slice(int(model.jnt_dofadr[robot_j]), int(model.jnt_dofadr[robot_j]) + 6),
            chair_qpos=slice(int(model.jnt_qposadr[chair_j]), int(model.jnt_qposadr[chair_j]) + 7),
            chair_dof=slice(int(model.jnt_dofadr[chair_j]), int(model.jnt_dofadr[chair_j]) + 6),
            seat_hinge_qpos=int(model.jnt_qposadr[hinge_j]),
            seat_hinge_dof=int(model.jnt_dofadr[hinge_j]),
            caster_qpos=_frozen(model.jnt_qposadr[caster_j]),
            caster_dof=_frozen(model.jnt_dofadr[caster_j]),
            pelvis_body=pelvis,
            torso_body=body[TORSO_BODY],
            chair_base_body=body[chair_mod.BASE_BODY],
            chair_seat_body=body[chair_mod.SEAT_BODY],
            foot_bodies=_frozen(feet),
            caster_bodies=_frozen(casters_b),
            floor_geom=floor,
            seat_cushion_geom=cushion,
            caster_geoms=_frozen(casters_g),
            pelvis_geoms=_collision_geoms(model, pelvis),
            sole_geoms=_frozen(np.concatenate([_collision_geoms(model, f) for f in feet])),
            robot_geoms=_frozen(robot_geoms),
            pelvis_imu_site=sites[0],
            torso_imu_site=sites[1],
            seat_top_site=sites[2],
            pelvis_imu_quat=sens[PELVIS_IMU_QUAT],
            pelvis_imu_gyro=sens[PELVIS_IMU_GYRO],
            pelvis_imu_acc=sens[PELVIS_IMU_ACC],
            pelvis_imu_linvel=sens[PELVIS_IMU_LINVEL],
            torso_imu_quat=sens[TORSO_IMU_QUAT],
            torso_imu_gyro=sens[TORSO_IMU_GYRO],
            torso_imu_acc=sens[TORSO_IMU_ACC],
            joint_pos_sensor=contiguous_slice(jpos, "jointpos"),
            joint_vel_sensor=contiguous_slice(jvel, "jointvel"),
            seat_touch=sens[SEAT_TOUCH],
            seat_hinge_sensor=sens[SEAT_HINGE_POS],
            robot_seat_contact=sens[ROBOT_SEAT_CONTACT],
            pelvis_seat_contact=sens[PELVIS_SEAT_CONTACT],
            foot_contacts=(sens[FOOT_FLOOR_CONTACTS[0]], sens[FOOT_FLOOR_CONTACTS[1]]),
            caster_contacts=tuple(sens[n] for n in CASTER_FLOOR_CONTACTS),
        )
