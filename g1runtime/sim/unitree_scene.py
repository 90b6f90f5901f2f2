"""A seated scene for Unitree's own simulator (unitree_mujoco): their G1, our chair, a seated start.

unitree_mujoco's `simulate_python` loads `config.ROBOT_SCENE` and steps it from the model's
reference configuration: `MjData` is made and stepped, no keyframe is applied. So a seated start
has to be the model's reference configuration itself. `seated_scene` bakes it in: it takes their
`g1_29dof.xml` as it is (their motors, their sensor order, which their bridge indexes by position,
their meshes and joint dynamics), adds the mirror's chair (five casters, swivel seat, backrest:
`chair.add_chair`, the same chair the mirror and the trainer use, so velocity commands roll it), a
floor, a light and our solver options, and then rewrites every robot body's frame to where it is in
the seated pose, with each hinge's `ref` set to its seated angle. MuJoCo's reference configuration
(qpos0) is then the seated pose, with the joint angles the robot reports unchanged (`ref` only
says which angle the frames in the file are drawn at). Nothing in `unitree_mujoco.py` changes.
A `seated` keyframe holds the same pose for tools that reset to a keyframe.

The seated pose is the mirror's (`poses.SEATED`, placed on the chair by `poses.set_pose` in our
scene): the pelvis on the cushion, the soles just above the floor.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.geometry.rotations import quat_mul, rotate_inv
from g1runtime.sim import chair as chair_mod
from g1runtime.sim.model import ROBOT_ROOT_BODY, SEATED, SceneConfig, apply_solver_options, build_model

G1_XML = "g1_29dof.xml"
"""unitree_mujoco's 29-DoF G1, in `unitree_robots/g1/`."""
SCENE_XML = "scene_29dof_seated.xml"
"""What `write_seated_scene` writes beside it."""


class SceneError(ValueError):
    """The unitree_mujoco checkout is not where it was said to be, or its G1 is not the one expected."""


def g1_dir(unitree_mujoco: Path) -> Path:
    """`unitree_robots/g1` of a unitree_mujoco checkout (or that directory itself)."""
    for candidate in (unitree_mujoco / "unitree_robots" / "g1", unitree_mujoco):
        if (candidate / G1_XML).is_file():
            return candidate
    raise SceneError(
        f"no {G1_XML} under {unitree_mujoco} (expected a unitree_mujoco checkout, whose G1 is "
        f"unitree_robots/g1/{G1_XML}); pass the checkout's directory"
    )


def _seated_qpos(seated: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Joint name → qpos slice of the mirror's seated keyframe (robot free joint, 29 hinges, chair)."""
    key = seated.key(SEATED.name)
    out = {}
    for j in range(seated.njnt):
        size = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4}.get(int(seated.jnt_type[j]), 1)
        adr = seated.jnt_qposadr[j]
        out[seated.joint(j).name] = np.array(key.qpos[adr : adr + size])
    return out


def seated_scene(g1_xml: Path) -> mujoco.MjSpec:
    """Their G1 on our chair, with the seated pose as the model's reference configuration."""
    try:
        spec = mujoco.MjSpec.from_file(str(g1_xml))
    except ValueError as exc:
        raise SceneError(f"{g1_xml}: MuJoCo cannot load it ({exc})") from None
    missing = [name for name in JOINT_NAMES if spec.joint(name) is None]
    if missing or spec.body(ROBOT_ROOT_BODY) is None or len(spec.actuators) != len(JOINT_NAMES):
        raise SceneError(
            f"{g1_xml} is not unitree_mujoco's 29-DoF G1 (missing joints {missing[:3]}, or not "
            f"{len(JOINT_NAMES)} motors)"
        )
    spec.modelname = "g1_29dof_seated_on_caster_chair"
    apply_solver_options(spec, SceneConfig().solver)
    world = spec.worldbody
    floor = world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05], rgba=[0.55, 0.55, 0.5, 1.0]
    )
    floor.contype, floor.conaffinity = chair_mod.SCENE_CONTYPE, chair_mod.SCENE_CONAFFINITY
    world.add_light(
        name="sun",
        pos=[0.0, 0.0, 3.0],
        dir=[0.0, 0.0, -1.0],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        castshadow=False,
    )
    chair_mod.add_chair(spec, chair_mod.ChairConfig())
    model = spec.compile()
    data = mujoco.MjData(model)
    pose = _seated_qpos(build_model())
    for j in range(model.njnt):
        name = model.joint(j).name
        if name in pose:
            adr = model.jnt_qposadr[j]
            data.qpos[adr : adr + len(pose[name])] = pose[name]
    mujoco.mj_kinematics(model, data)
    root = model.body(ROBOT_ROOT_BODY).id
    for b in range(1, model.nbody):
        if model.body_rootid[b] != root:
            continue
        body = spec.body(model.body(b).name)
        parent = model.body_parentid[b]
        parent_quat = data.xquat[parent]
        body.pos = rotate_inv(parent_quat, data.xpos[b] - data.xpos[parent]).tolist()
        body.quat = quat_mul(parent_quat * np.array([1.0, -1.0, -1.0, -1.0]), data.xquat[b]).tolist()
    for name in JOINT_NAMES:
        spec.joint(name).ref = float(pose[name][0])
    spec.add_key(name=SEATED.name, qpos=data.qpos.tolist(), qvel=[0.0] * model.nv, ctrl=[0.0] * model.nu)
    return spec


def write_seated_scene(unitree_mujoco: Path) -> Path:
    """Write `SCENE_XML` beside unitree_mujoco's `g1_29dof.xml` (its meshes resolve from there)."""
    directory = g1_dir(unitree_mujoco)
    spec = seated_scene(directory / G1_XML)
    spec.compile()
    path = directory / SCENE_XML
    path.write_text(spec.to_xml())
    return path
