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

Everything the hot paths read is resolved once into `SceneIndex` (integer addresses and slices,
scene_index.py); names live in scene_names.py, poses and their placement in poses.py.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco

from firmware_msgs.g1_joints import G1_JOINTS, JOINT_NAMES
from g1runtime.sim import chair as chair_mod
from g1runtime.sim.chair import ChairConfig
from g1runtime.sim.poses import POSES, SEATED, STOOD_BESIDE, Pose, joint_vector, lowest_point_z, set_pose
from g1runtime.sim.scene_index import SceneIndex
from g1runtime.sim.scene_names import (
    CASTER_FLOOR_CONTACTS,
    CONTROL_DECIMATION,
    DEFAULT_ROBOT_XML,
    FLOOR_GEOM,
    FOOT_BODIES,
    FOOT_FLOOR_CONTACTS,
    FRAME_BODIES,
    PELVIS_IMU_LINVEL,
    PELVIS_IMU_SITE,
    PELVIS_SEAT_CONTACT,
    ROBOT_ROOT_BODY,
    ROBOT_SEAT_CONTACT,
    SEAT_HINGE_POS,
    SEAT_TOUCH,
    TORSO_IMU_SITE,
)

logger = logging.getLogger(__name__)

__all__ = [  # the scene's one import point: its builder here, its names, index and poses re-exported
    "CONTROL_DECIMATION",
    "DEFAULT_ROBOT_XML",
    "FRAME_BODIES",
    "POSES",
    "SEATED",
    "STOOD_BESIDE",
    "Pose",
    "ROBOT_ROOT_BODY",
    "SceneConfig",
    "SceneIndex",
    "SolverConfig",
    "apply_solver_options",
    "build_model",
    "build_spec",
    "joint_vector",
    "lowest_point_z",
    "set_pose",
    "with_chair",
]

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
    joint_friction_nm: float = 0.0
    """Coulomb friction (MuJoCo frictionloss) on every robot joint, N·m; 0 leaves the robot MJCF's
    (ours has none: the model the policies were trained on). unitree_mujoco's G1 has 0.2 (wrists
    0.1) for the drives' gear friction; under it seated.onnx stalls at small commands
    (docs/unitree_mujoco.md)."""

    def __post_init__(self) -> None:
        if self.robot_xml is not None and not Path(self.robot_xml).is_file():
            raise ValueError(
                f"SceneConfig.robot_xml={str(self.robot_xml)!r} does not exist; pass an MJCF path "
                f"or None for the built-in {DEFAULT_ROBOT_XML.name}"
            )
        if not (math.isfinite(self.floor_friction) and self.floor_friction >= 0.0):
            raise ValueError(f"SceneConfig.floor_friction={self.floor_friction}; expected >= 0")
        if not (math.isfinite(self.joint_friction_nm) and 0.0 <= self.joint_friction_nm <= 5.0):
            raise ValueError(f"SceneConfig.joint_friction_nm={self.joint_friction_nm}; expected 0..5 N·m")


# --------------------------------------------------------------------------------------------
# Building
# --------------------------------------------------------------------------------------------


def apply_solver_options(spec: mujoco.MjSpec, solver: SolverConfig) -> None:
    """The scene's integrator and contact-solver options on `spec` (also the unitree_mujoco scene's)."""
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


def _add_sensor(
    spec: mujoco.MjSpec,
    name: str,
    kind: mujoco.mjtSensor,
    objtype: mujoco.mjtObj,
    objname: str,
    reftype: mujoco.mjtObj = mujoco.mjtObj.mjOBJ_UNKNOWN,
    refname: str = "",
    intprm: tuple[int, int, int] = (0, 0, 0),
) -> None:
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
        _add_sensor(
            spec,
            sensor_name,
            s.mjSENS_CONTACT,
            geom,
            caster_geom,
            geom,
            FLOOR_GEOM,
            (_CONTACT_DATA_FOUND, _CONTACT_REDUCE_NETFORCE, 1),
        )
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
    apply_solver_options(spec, cfg.solver)
    _prepare_robot(spec, cfg.robot_self_collision)
    if cfg.joint_friction_nm > 0.0:
        for name in JOINT_NAMES:
            spec.joint(name).frictionloss = cfg.joint_friction_nm

    world = spec.worldbody
    floor = world.add_geom(
        name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05], rgba=[0.55, 0.55, 0.5, 1.0]
    )
    floor.contype, floor.conaffinity = chair_mod.SCENE_CONTYPE, chair_mod.SCENE_CONAFFINITY
    floor.condim = 3
    floor.friction = [cfg.floor_friction, 0.005, 0.0001]
    world.add_light(
        name="sun",
        pos=[0.0, 0.0, 3.0],
        dir=[0.0, 0.0, -1.0],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        castshadow=False,
    )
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
        spec.add_key(name=pose.name, qpos=data.qpos.tolist(), qvel=[0.0] * model.nv, ctrl=[0.0] * model.nu)
    return spec.compile()


def with_chair(cfg: SceneConfig, chair: ChairConfig) -> SceneConfig:
    """`cfg` with another chair (e.g. a domain-randomized one)."""
    return dataclasses.replace(cfg, chair=chair)
