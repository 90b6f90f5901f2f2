"""The seated scene for unitree_mujoco (`g1scene`): their G1 file as it is, our chair, the seated
pose as the model's reference configuration (what a plain `MjData` starts from).

unitree_mujoco is not on this machine, so its G1 file is played by ours with what theirs has that
ours does not — 29 motors in motor order and their sensor list (joint position, velocity and
torque per motor, then the pelvis IMU) — built here with MjSpec and written where their checkout
keeps it (unitree_robots/g1/g1_29dof.xml). Real MuJoCo throughout.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.cli import scene as scene_cli
from g1runtime.geometry.rotations import tilt_scalar
from g1runtime.sim.model import SEATED, build_model
from g1runtime.sim.scene_names import DEFAULT_ROBOT_XML, PELVIS_IMU_SITE
from g1runtime.sim.unitree_scene import SCENE_XML, SceneError, write_seated_scene


def _their_g1(root) -> list[str]:
    """A unitree_mujoco-like checkout under `root`; returns its sensor names in order."""
    spec = mujoco.MjSpec.from_file(str(DEFAULT_ROBOT_XML))
    for name in JOINT_NAMES:  # their joint dynamics
        joint = spec.joint(name)
        joint.armature, joint.frictionloss = 0.01, 0.2
        joint.damping = [0.05, 0.0, 0.0]
    for name in JOINT_NAMES:
        spec.add_actuator(
            name=name.removesuffix("_joint"), target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT
        ).set_to_motor()
    s, joint, site = mujoco.mjtSensor, mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_SITE
    for kind, suffix in ((s.mjSENS_JOINTPOS, "pos"), (s.mjSENS_JOINTVEL, "vel"), (s.mjSENS_JOINTACTFRC, "torque")):
        for name in JOINT_NAMES:
            spec.add_sensor(name=f"{name.removesuffix('_joint')}_{suffix}", type=kind, objtype=joint, objname=name)
    for name, kind in (
        ("imu_quat", s.mjSENS_FRAMEQUAT),
        ("imu_gyro", s.mjSENS_GYRO),
        ("imu_acc", s.mjSENS_ACCELEROMETER),
        ("frame_pos", s.mjSENS_FRAMEPOS),
    ):
        spec.add_sensor(name=name, type=kind, objtype=site, objname=PELVIS_IMU_SITE)
    g1 = root / "unitree_robots" / "g1"
    g1.mkdir(parents=True)
    spec.compile()
    (g1 / "g1_29dof.xml").write_text(spec.to_xml())
    return [spec.sensors[k].name for k in range(len(spec.sensors))]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("unitree_mujoco")
    sensors = _their_g1(root)
    path = write_seated_scene(root)
    return root, path, sensors, mujoco.MjModel.from_xml_path(str(path))


def test_it_is_written_beside_their_g1_and_keeps_their_motors_and_sensor_order(written):
    root, path, sensors, model = written
    assert path == root / "unitree_robots" / "g1" / SCENE_XML
    assert model.nu == 29 and [model.actuator(k).name for k in range(29)] == [
        n.removesuffix("_joint") for n in JOINT_NAMES
    ]
    assert [model.sensor(k).name for k in range(len(sensors))] == sensors  # their bridge reads sensordata by position
    assert model.body("chair_base").id > 0 and model.joint("chair_seat_hinge").id > 0


def test_a_plain_mjdata_starts_seated_exactly_where_the_mirror_seats_the_robot(written):
    _, _, _, model = written
    data = mujoco.MjData(model)  # what unitree_mujoco.py does: no keyframe applied
    mujoco.mj_kinematics(model, data)
    ours = build_model()
    ref = mujoco.MjData(ours)
    mujoco.mj_resetDataKeyframe(ours, ref, ours.key(SEATED.name).id)
    mujoco.mj_kinematics(ours, ref)
    for name in ("pelvis", "torso_link", "left_ankle_roll_link", "right_wrist_yaw_link", "chair_seat"):
        assert np.allclose(data.xpos[model.body(name).id], ref.xpos[ours.body(name).id], atol=1e-5), name
    for name, angle in zip(JOINT_NAMES, SEATED.joint_pos_rad):
        assert data.qpos[model.joint(name).qposadr[0]] == pytest.approx(angle, abs=1e-6), name  # what the robot reports
    assert np.array_equal(data.qpos, model.key("seated").qpos)
    assert tilt_scalar(data.xquat[model.body("pelvis").id]) < 1e-6


def test_held_at_the_seated_default_it_stays_seated_and_a_push_rolls_the_chair(written):
    _, _, _, model = written
    data = mujoco.MjData(model)
    q0 = np.array([data.qpos[model.joint(n).qposadr[0]] for n in JOINT_NAMES])
    dofs = np.array([model.joint(n).dofadr[0] for n in JOINT_NAMES])
    qadr = np.array([model.joint(n).qposadr[0] for n in JOINT_NAMES])
    base = model.body("chair_base").id
    start = data.xpos[base].copy()
    for k in range(600):  # 3 s: a stiff PD at the seated default, as a controller would hold it
        data.ctrl[:] = 60.0 * (q0 - data.qpos[qadr]) - 2.0 * data.qvel[dofs]
        if 200 <= k < 300:
            data.xfrc_applied[base, 0] = 150.0  # half a second of push on the chair, forward (the held feet resist)
        else:
            data.xfrc_applied[base, 0] = 0.0
        mujoco.mj_step(model, data)
    assert tilt_scalar(data.xquat[model.body("pelvis").id]) < np.radians(10)
    assert data.xpos[base][0] - start[0] > 0.05  # it rolls: casters, not a fixed seat box


def test_not_a_checkout_is_one_line_and_status_2(tmp_path, capsys):
    assert scene_cli.main(["--unitree-mujoco", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no g1_29dof.xml under" in err[0] and "unitree_robots/g1/g1_29dof.xml" in err[0]
    with pytest.raises(SceneError, match="MuJoCo cannot load it"):
        (tmp_path / "unitree_robots" / "g1").mkdir(parents=True)
        (tmp_path / "unitree_robots" / "g1" / "g1_29dof.xml").write_text("<mujoco><worldbody><body>")
        write_seated_scene(tmp_path)


def test_the_command_prints_the_config_lines(written, capsys):
    root = written[0]
    assert scene_cli.main(["--unitree-mujoco", str(root)]) == 0
    out = capsys.readouterr().out
    assert 'ROBOT_SCENE = "../unitree_robots/g1/scene_29dof_seated.xml"' in out and "USE_JOYSTICK = 0" in out
