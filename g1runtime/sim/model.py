"""The simulated scene: G1 (29 DoF) + passive caster chair + floor, built with `mujoco.MjSpec`.

The robot comes from an MJCF file (ours, `assets/g1_29dof.xml`, primitives only; or, through
`SceneConfig.robot_xml`, e.g. mjlab's mesh MJCF). To it we add, whatever the file:

* joint armature from `firmware_msgs.g1_joints` (the single joint table);
* 29 actuators, gear 1, in motor order, each **named exactly like its joint**
  (`left_hip_pitch_joint`, …; MuJoCo keeps separate namespaces per object type). Actuator i is
  motor i: the drivers' law τ = clip(ctrl − kp·q − kd·dq, ±effort limit) with an affine bias
  whose kp, kd the motor model (motors.py) sets per command and ctrl = τ_ff + kp·q* + kd·dq*, so
  MuJoCo evaluates it inside every physics step and, under implicitfast, integrates the kd term
  implicitly (as mjlab's G1 actuators). Any actuator already in the file is removed so that
  nothing else pushes on the joints;
* the chair (chair.py), a floor, a light;
* sensors: both IMUs (framequat w,x,y,z, gyro, accelerometer; velocimeter on the pelvis IMU for
  evaluation), 29 jointpos + 29 jointvel in motor order, the seat swivel angle, a touch sensor
  over the whole seat top, and contact sensors (robot↔cushion, pelvis↔cushion, each
  foot↔floor, each caster↔floor) reporting a contact count and the net force in world axes.

Solver (SolverConfig): the paper's settings — timestep 0.005 s, elliptic cone, impratio 10,
15 iterations, 20 line-search iterations, 50 CCD iterations, Newton, implicitfast (mjlab's
default integrator) — with no deviation. They are stable here with the refined pelvis underside,
the flat seat box and the caster inertials at the sphere centres (tests/test_sim_physics.py).
The one non-paper option is `jacobian="sparse"`: MuJoCo's auto choice is dense below nv = 60
(we have 57) and sparse is ~25 % faster for this tree.

Refined pelvis (assets/g1_29dof.xml), measured in a 20 s seated hold with mjlab's gains: with
the stock model's sphere-only pelvis the pelvis tilts 3.7°, the torso 11°, the pelvis drifts
7.5 mm on the seat and slides 8 mm sideways under a 60 N, 0.5 s lateral push; with the
underside capsules + plate: 0.06°, 5.5°, 0.1 mm and 0.3 mm.

Collision bits: robot collision geoms get contype 1 and conaffinity 1 (self-collision on, as
mjlab's FULL_COLLISION) or 2 (off); floor and chair geoms use 3/3, so they meet the robot either
way.

Everything the hot paths read is resolved once into `SceneIndex` (integer addresses and slices).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from firmware_msgs.g1_joints import G1_JOINTS, JOINT_INDEX, JOINT_NAMES, NUM_JOINTS
from g1runtime.sim import chair as chair_mod
from g1runtime.sim.chair import ChairConfig

logger = logging.getLogger(__name__)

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

_ROBOT_CONTYPE = 1
_ROBOT_CONAFFINITY_SELF = 1
_ROBOT_CONAFFINITY_NO_SELF = 2

# Contact sensor intprm: [data bits, reduce, num]; data bit 0 = found, bit 1 = force.
_CONTACT_DATA_FOUND = 1
_CONTACT_DATA_FORCE = 2
_CONTACT_REDUCE_NETFORCE = 3


@dataclass(frozen=True, kw_only=True)
class SolverConfig:
    """MuJoCo integration and contact-solver options."""

    timestep_s: float = 0.005
    """Physics step (paper: 0.005 s)."""
    integrator: str = "implicitfast"
    """One of euler, implicit, implicitfast, rk4 (mjlab default: implicitfast)."""
    solver: str = "newton"
    """One of newton, cg, pgs."""
    cone: str = "elliptic"
    """Friction cone, elliptic or pyramidal (paper: elliptic)."""
    impratio: float = 10.0
    """Frictional-to-normal constraint impedance ratio (paper: 10)."""
    iterations: int = 15
    """Main solver iterations (paper: 15)."""
    ls_iterations: int = 20
    """Line-search iterations (paper: 20)."""
    ccd_iterations: int = 50
    """Convex collision detection iterations (paper: 50)."""
    jacobian: str = "sparse"
    """Constraint Jacobian layout, sparse or dense; not a paper setting: sparse is ~25 % faster here (nv = 57)."""

    def __post_init__(self) -> None:
        choices = {
            "integrator": (self.integrator, ("euler", "implicit", "implicitfast", "rk4")),
            "solver": (self.solver, ("newton", "cg", "pgs")),
            "cone": (self.cone, ("elliptic", "pyramidal")),
            "jacobian": (self.jacobian, ("sparse", "dense")),
        }
        for name, (value, allowed) in choices.items():
            if value not in allowed:
                raise ValueError(f"SolverConfig.{name}={value!r}; expected one of {', '.join(allowed)}")
        if not (math.isfinite(self.timestep_s) and 0.0 < self.timestep_s <= 0.02):
            raise ValueError(f"SolverConfig.timestep_s={self.timestep_s}; expected 0 < timestep_s <= 0.02")
        for name in ("iterations", "ls_iterations", "ccd_iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"SolverConfig.{name}={getattr(self, name)}; expected >= 1")
        if not self.impratio >= 1.0:
            raise ValueError(f"SolverConfig.impratio={self.impratio}; expected >= 1")


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """What to build: which robot file, which chair, which solver settings."""

    chair: ChairConfig = field(default_factory=ChairConfig)
    """Chair geometry and passive dynamics (chair.py)."""
    solver: SolverConfig = field(default_factory=SolverConfig)
    """MuJoCo options."""
    robot_xml: Path | None = None
    """Robot MJCF to load instead of ours (e.g. mjlab's mesh g1.xml); None = assets/g1_29dof.xml."""
    robot_self_collision: bool = True
    """Collide robot geoms with each other (mjlab FULL_COLLISION does)."""
    floor_friction: float = 1.0
    """Floor sliding friction; feet, casters and seat have priority 1, so it only matters for other robot geoms."""

    def __post_init__(self) -> None:
        if self.robot_xml is not None and not Path(self.robot_xml).is_file():
            raise ValueError(
                f"SceneConfig.robot_xml={str(self.robot_xml)!r} does not exist; pass an MJCF path "
                f"or None for the built-in {DEFAULT_ROBOT_XML.name}"
            )
        if not (math.isfinite(self.floor_friction) and self.floor_friction >= 0.0):
            raise ValueError(f"SceneConfig.floor_friction={self.floor_friction}; expected >= 0")


# --------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Building
# --------------------------------------------------------------------------------------------


def _apply_options(spec: mujoco.MjSpec, solver: SolverConfig) -> None:
    opt = spec.option
    opt.timestep = solver.timestep_s
    opt.integrator = {
        "euler": mujoco.mjtIntegrator.mjINT_EULER,
        "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
        "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    }[solver.integrator]
    opt.solver = {
        "newton": mujoco.mjtSolver.mjSOL_NEWTON,
        "cg": mujoco.mjtSolver.mjSOL_CG,
        "pgs": mujoco.mjtSolver.mjSOL_PGS,
    }[solver.solver]
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if solver.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.impratio = solver.impratio
    opt.iterations = solver.iterations
    opt.ls_iterations = solver.ls_iterations
    opt.ccd_iterations = solver.ccd_iterations
    opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE if solver.jacobian == "sparse" else mujoco.mjtJacobian.mjJAC_DENSE


def _prepare_robot(spec: mujoco.MjSpec, self_collision: bool) -> None:
    """Joint table → armature; actuators; collision bits. Raises ValueError if joints are missing."""
    joints = {j.name: j for j in spec.joints}
    missing = [name for name in JOINT_NAMES if name not in joints]
    if missing:
        raise ValueError(f"robot MJCF lacks joint(s) {missing}; expected the 29 G1 joints of firmware_msgs.g1_joints")
    if spec.body(ROBOT_ROOT_BODY) is None:
        raise ValueError(f"robot MJCF has no body {ROBOT_ROOT_BODY!r} (the free root)")
    for row in G1_JOINTS:
        joints[row.name].armature = row.armature_kgm2

    for actuator in list(spec.actuators):
        logger.info("removing actuator %r from the robot MJCF; the PD motors replace it", actuator.name)
        spec.delete(actuator)
    for row in G1_JOINTS:
        act = spec.add_actuator(name=row.name, target=row.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.gear = [1.0, 0, 0, 0, 0, 0]
        # The driver law τ = ctrl − kp·q − kd·dq (affine bias; motors.py sets kp, kd per command),
        # clamped to the effort limit by MuJoCo; ctrl itself is unlimited (it carries kp·q*).
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.biasprm = [0.0] * 10
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-row.effort_limit_nm, row.effort_limit_nm]

    conaffinity = _ROBOT_CONAFFINITY_SELF if self_collision else _ROBOT_CONAFFINITY_NO_SELF
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:
            geom.contype = _ROBOT_CONTYPE
            geom.conaffinity = conaffinity


def _add_sensor(spec: mujoco.MjSpec, name: str, kind: mujoco.mjtSensor, objtype: mujoco.mjtObj, objname: str,
                reftype: mujoco.mjtObj = mujoco.mjtObj.mjOBJ_UNKNOWN, refname: str = "",
                intprm: tuple[int, int, int] = (0, 0, 0)) -> None:
    sensor = spec.add_sensor(name=name, type=kind, objtype=objtype, objname=objname)
    if refname:
        sensor.reftype = reftype
        sensor.refname = refname
    sensor.intprm = list(intprm)


def _add_sensors(spec: mujoco.MjSpec) -> None:
    obj = mujoco.mjtObj
    site, geom, body, xbody = obj.mjOBJ_SITE, obj.mjOBJ_GEOM, obj.mjOBJ_BODY, obj.mjOBJ_XBODY
    s = mujoco.mjtSensor
    for prefix, site_name in (("pelvis", PELVIS_IMU_SITE), ("torso", TORSO_IMU_SITE)):
        _add_sensor(spec, f"{prefix}_imu_quat", s.mjSENS_FRAMEQUAT, site, site_name)
        _add_sensor(spec, f"{prefix}_imu_gyro", s.mjSENS_GYRO, site, site_name)
        _add_sensor(spec, f"{prefix}_imu_acc", s.mjSENS_ACCELEROMETER, site, site_name)
    _add_sensor(spec, PELVIS_IMU_LINVEL, s.mjSENS_VELOCIMETER, site, PELVIS_IMU_SITE)
    for name in JOINT_NAMES:
        _add_sensor(spec, f"{name}_pos", s.mjSENS_JOINTPOS, mujoco.mjtObj.mjOBJ_JOINT, name)
    for name in JOINT_NAMES:
        _add_sensor(spec, f"{name}_vel", s.mjSENS_JOINTVEL, mujoco.mjtObj.mjOBJ_JOINT, name)

    _add_sensor(spec, SEAT_TOUCH, s.mjSENS_TOUCH, site, chair_mod.SEAT_TOP_SITE)
    _add_sensor(spec, SEAT_HINGE_POS, s.mjSENS_JOINTPOS, mujoco.mjtObj.mjOBJ_JOINT, chair_mod.SEAT_HINGE)
    found_force = (_CONTACT_DATA_FOUND | _CONTACT_DATA_FORCE, _CONTACT_REDUCE_NETFORCE, 1)
    # subtree (XBODY) of the root = every robot geom.
    cushion = chair_mod.SEAT_CUSHION_GEOM
    _add_sensor(spec, ROBOT_SEAT_CONTACT, s.mjSENS_CONTACT, xbody, ROBOT_ROOT_BODY, geom, cushion, found_force)
    _add_sensor(spec, PELVIS_SEAT_CONTACT, s.mjSENS_CONTACT, body, ROBOT_ROOT_BODY, geom, cushion, found_force)
    for sensor_name, foot in zip(FOOT_FLOOR_CONTACTS, FOOT_BODIES):
        _add_sensor(spec, sensor_name, s.mjSENS_CONTACT, body, foot, geom, FLOOR_GEOM, found_force)
    for sensor_name, caster_geom in zip(CASTER_FLOOR_CONTACTS, chair_mod.CASTER_GEOMS):
        _add_sensor(spec, sensor_name, s.mjSENS_CONTACT, geom, caster_geom, geom, FLOOR_GEOM,
                    (_CONTACT_DATA_FOUND, _CONTACT_REDUCE_NETFORCE, 1))
    for name in FRAME_BODIES:
        _add_sensor(spec, f"{name}_frame_pos", s.mjSENS_FRAMEPOS, xbody, name)
    for name in FRAME_BODIES:
        _add_sensor(spec, f"{name}_frame_quat", s.mjSENS_FRAMEQUAT, xbody, name)


def build_spec(cfg: SceneConfig | None = None) -> mujoco.MjSpec:
    """The uncompiled scene. Callers may edit it further before `compile()`."""
    cfg = cfg or SceneConfig()
    robot_xml = Path(cfg.robot_xml) if cfg.robot_xml is not None else DEFAULT_ROBOT_XML
    spec = mujoco.MjSpec.from_file(str(robot_xml))
    spec.modelname = "g1_seated_on_caster_chair"
    _apply_options(spec, cfg.solver)
    _prepare_robot(spec, cfg.robot_self_collision)

    world = spec.worldbody
    floor = world.add_geom(name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05],
                           rgba=[0.55, 0.55, 0.5, 1.0])
    floor.contype, floor.conaffinity = chair_mod.SCENE_CONTYPE, chair_mod.SCENE_CONAFFINITY
    floor.condim = 3
    floor.friction = [cfg.floor_friction, 0.005, 0.0001]
    world.add_light(name="sun", pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0],
                    type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=False)
    chair_mod.add_chair(spec, cfg.chair)
    _add_sensors(spec)
    return spec


def build_model(cfg: SceneConfig | None = None, *, with_keyframes: bool = True) -> mujoco.MjModel:
    """Compile the scene. With keyframes, `POSES` are added as keyframes (a second compile)."""
    spec = build_spec(cfg)
    model = spec.compile()
    if not with_keyframes:
        return model
    index = SceneIndex.from_model(model)
    data = mujoco.MjData(model)
    for pose in POSES.values():
        set_pose(model, data, index, pose)
        spec.add_key(name=pose.name, qpos=data.qpos.tolist(), qvel=[0.0] * model.nv,
                     ctrl=[0.0] * model.nu)
    return spec.compile()


# --------------------------------------------------------------------------------------------
# Index
# --------------------------------------------------------------------------------------------


def _contiguous(ids: np.ndarray) -> slice | np.ndarray:
    """A slice when `ids` are consecutive (numpy slicing is cheaper than fancy indexing)."""
    if ids.size and np.array_equal(ids, np.arange(ids[0], ids[0] + ids.size)):
        return slice(int(ids[0]), int(ids[0]) + ids.size)
    return ids


def _frozen(a, dtype=np.int64) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    arr.setflags(write=False)
    return arr


def _sensor_slice(model: mujoco.MjModel, name: str) -> slice:
    sid = model.sensor(name).id
    adr = int(model.sensor_adr[sid])
    return slice(adr, adr + int(model.sensor_dim[sid]))


def _collision_geoms(model: mujoco.MjModel, body_id: int) -> np.ndarray:
    ids = [g for g in range(model.ngeom)
           if model.geom_bodyid[g] == body_id and (model.geom_contype[g] or model.geom_conaffinity[g])]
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
            sens = {n: _sensor_slice(model, n) for n in (
                PELVIS_IMU_QUAT, PELVIS_IMU_GYRO, PELVIS_IMU_ACC, PELVIS_IMU_LINVEL, TORSO_IMU_QUAT,
                TORSO_IMU_GYRO, TORSO_IMU_ACC, SEAT_TOUCH, SEAT_HINGE_POS, ROBOT_SEAT_CONTACT, PELVIS_SEAT_CONTACT,
                *FOOT_FLOOR_CONTACTS, *CASTER_FLOOR_CONTACTS)}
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
        robot_geoms = [g for g in range(model.ngeom)
                       if model.body_rootid[model.geom_bodyid[g]] == pelvis
                       and (model.geom_contype[g] or model.geom_conaffinity[g])]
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
            foot_contacts=tuple(sens[n] for n in FOOT_FLOOR_CONTACTS),
            caster_contacts=tuple(sens[n] for n in CASTER_FLOOR_CONTACTS),
        )


# --------------------------------------------------------------------------------------------
# Placing a pose
# --------------------------------------------------------------------------------------------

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


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


_HIP_PITCH = (JOINT_INDEX["left_hip_pitch_joint"], JOINT_INDEX["right_hip_pitch_joint"])
_ANKLE_PITCH = (JOINT_INDEX["left_ankle_pitch_joint"], JOINT_INDEX["right_ankle_pitch_joint"])


def _place_root(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, root: np.ndarray,
                q: np.ndarray) -> None:
    data.qpos[index.robot_qpos] = root
    data.qpos[index.joint_qpos] = q
    mujoco.mj_kinematics(model, data)


def _lift_soles_on_seat(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, root: np.ndarray,
                        q: np.ndarray) -> np.ndarray:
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


def set_pose(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, pose: Pose, *,
             joint_pos_rad: np.ndarray | None = None, chair_xy_m: tuple[float, float] = (0.0, 0.0),
             chair_yaw_rad: float = 0.0) -> None:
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
    chair[3:] = _yaw_quat(chair_yaw_rad)
    data.qpos[index.chair_qpos] = chair
    data.qpos[index.seat_hinge_qpos] = 0.0
    for adr in index.caster_qpos:
        data.qpos[adr:adr + 4] = (1.0, 0.0, 0.0, 0.0)

    if pose.on_seat:
        c, s = math.cos(chair_yaw_rad), math.sin(chair_yaw_rad)
        x, y = pose.pelvis_xy_m
        xy = (chair_xy_m[0] + c * x - s * y, chair_xy_m[1] + s * x + c * y)
        yaw = chair_yaw_rad + pose.pelvis_yaw_rad
    else:
        xy, yaw = pose.pelvis_xy_m, pose.pelvis_yaw_rad
    root = np.concatenate([[xy[0], xy[1], 0.0], _yaw_quat(yaw)])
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


def with_chair(cfg: SceneConfig, chair: ChairConfig) -> SceneConfig:
    """`cfg` with another chair (e.g. a domain-randomized one)."""
    return dataclasses.replace(cfg, chair=chair)
