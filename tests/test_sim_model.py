"""The compiled scene against the joint table, the paper's solver settings and the chair design."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from firmware_msgs.g1_joints import ARMATURE_KGM2, EFFORT_LIMIT_NM, JOINT_NAMES, LOWER_RAD, UPPER_RAD
from g1runtime.sim import chair as chair_mod
from g1runtime.sim.chair import ChairConfig, with_randomization
from g1runtime.sim.model import (
    DEFAULT_ROBOT_XML,
    POSES,
    SEATED,
    STOOD_BESIDE,
    SceneConfig,
    SceneIndex,
    SolverConfig,
    build_model,
    build_spec,
    lowest_point_z,
    set_pose,
)


def _robot_bodies(model: mujoco.MjModel, index: SceneIndex) -> list[int]:
    return [b for b in range(model.nbody) if model.body_rootid[b] == index.pelvis_body]


def test_29_hinge_joints_in_motor_order_with_table_limits_and_armature(model, index):
    joint_ids = [model.joint(name).id for name in JOINT_NAMES]
    assert joint_ids == sorted(joint_ids), "MJCF tree order must equal motor order"
    assert all(model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE for j in joint_ids)
    assert index.joint_qpos == slice(7, 36) and index.joint_dof == slice(6, 35)
    np.testing.assert_allclose(model.jnt_range[joint_ids, 0], LOWER_RAD)
    np.testing.assert_allclose(model.jnt_range[joint_ids, 1], UPPER_RAD)
    np.testing.assert_allclose(model.dof_armature[index.joint_dof], ARMATURE_KGM2)
    np.testing.assert_allclose(model.dof_damping[index.joint_dof], 0.0)
    np.testing.assert_allclose(model.dof_frictionloss[index.joint_dof], 0.0)


def test_motors_are_pd_actuators_named_like_joints_in_motor_order(model, index):
    """τ = ctrl + b1·q + b2·dq (affine bias; gains set per command, zero = off), clamped to ±effort."""
    assert model.nu == 29 and index.actuators == slice(0, 29)
    for i, name in enumerate(JOINT_NAMES):
        assert model.actuator(i).name == name
        assert model.actuator_trnid[i, 0] == model.joint(name).id
    np.testing.assert_allclose(model.actuator_gear[:, 0], 1.0)
    np.testing.assert_allclose(model.actuator_gainprm[:, 0], 1.0)
    assert (model.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE).all()
    np.testing.assert_allclose(model.actuator_biasprm, 0.0)
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], EFFORT_LIMIT_NM)
    np.testing.assert_allclose(model.actuator_forcerange[:, 0], -EFFORT_LIMIT_NM)
    np.testing.assert_allclose(index.effort_limit_nm, EFFORT_LIMIT_NM)
    assert model.actuator_forcelimited.all() and not model.actuator_ctrllimited.any()


def test_masses(model, index):
    robot_kg = sum(model.body_mass[b] for b in _robot_bodies(model, index))
    assert robot_kg == pytest.approx(33.34, abs=0.05)
    chair_kg = sum(model.body_mass[b] for b in range(model.nbody) if model.body_rootid[b] == index.chair_base_body)
    assert chair_kg == pytest.approx(ChairConfig().total_mass_kg) == pytest.approx(9.75)


def test_default_solver_options_are_the_papers(model):
    opt = model.opt
    assert opt.timestep == 0.005
    assert opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert opt.impratio == 10.0
    assert opt.iterations == 15
    assert opt.ls_iterations == 20
    assert opt.ccd_iterations == 50
    assert opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert opt.solver == mujoco.mjtSolver.mjSOL_NEWTON


def test_solver_options_as_configured():
    cfg = SceneConfig(
        solver=SolverConfig(
            timestep_s=0.002,
            cone="pyramidal",
            impratio=1.0,
            iterations=7,
            ls_iterations=9,
            ccd_iterations=11,
            integrator="euler",
            jacobian="dense",
        )
    )
    opt = build_model(cfg, with_keyframes=False).opt
    assert (opt.timestep, opt.impratio, opt.iterations, opt.ls_iterations, opt.ccd_iterations) == (0.002, 1.0, 7, 9, 11)
    assert opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert opt.jacobian == mujoco.mjtJacobian.mjJAC_DENSE


def test_sites_excludes_and_sensors(model, index):
    np.testing.assert_allclose(model.site("imu_in_pelvis").pos, [0.04525, 0.0, -0.08339])
    assert model.site_bodyid[model.site("imu_in_pelvis").id] == index.pelvis_body
    np.testing.assert_allclose(model.site("imu_in_torso").pos, [-0.03959, -0.00224, 0.14792])
    assert model.site_bodyid[model.site("imu_in_torso").id] == index.torso_body
    for side in ("left", "right"):
        site = model.site(f"{side}_foot")
        np.testing.assert_allclose(site.pos, [0.04, 0.0, -0.037])
        assert model.body(int(site.bodyid[0])).name == f"{side}_ankle_roll_link"

    excluded = {
        frozenset((model.body(int(s >> 16)).name, model.body(int(s & 0xFFFF)).name)) for s in model.exclude_signature
    }
    assert excluded == {
        frozenset(("pelvis", "left_hip_roll_link")),
        frozenset(("pelvis", "right_hip_roll_link")),
        frozenset(("left_elbow_link", "left_wrist_pitch_link")),
        frozenset(("right_elbow_link", "right_wrist_pitch_link")),
    }
    sizes = {"quat": 4, "gyro": 3, "acc": 3}
    for prefix in ("pelvis", "torso"):
        for kind, dim in sizes.items():
            sl = getattr(index, f"{prefix}_imu_{kind}")
            assert sl.stop - sl.start == dim
    assert index.joint_pos_sensor.stop - index.joint_pos_sensor.start == 29
    assert index.robot_seat_contact.stop - index.robot_seat_contact.start == 4
    assert len(index.caster_contacts) == 5


def test_feet_are_mjlab_soles(model, index):
    assert index.sole_geoms.size == 14
    for g in index.sole_geoms:
        assert model.geom_condim[g] == 3 and model.geom_priority[g] == 1
        assert model.geom_friction[g, 0] == pytest.approx(0.6)
        assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE


@pytest.mark.parametrize("pose", [SEATED, STOOD_BESIDE], ids=lambda p: p.name)
def test_poses_start_resting_without_penetration(model, index, pose):
    data = mujoco.MjData(model)
    set_pose(model, data, index, pose)
    np.testing.assert_allclose(data.qpos[index.joint_qpos], pose.joint_array())
    assert all(c.dist > -1e-6 for c in data.contact[: data.ncon])
    sole_low = lowest_point_z(model, data, index.sole_geoms)
    assert 0.0 < sole_low < 0.002, "soles flat on the floor"
    if pose.on_seat:
        seat_top = data.site_xpos[index.seat_top_site, 2]
        assert 0.0 < lowest_point_z(model, data, index.pelvis_geoms) - seat_top < 0.003
        np.testing.assert_allclose(data.xpos[index.pelvis_body, :2], pose.pelvis_xy_m, atol=1e-9)


def test_seated_geometry_feet_flat_and_seat_clear_of_limbs(model, index):
    """Seat height is where the soles touch the floor with the pelvis on the seat; nothing else overlaps."""
    data = mujoco.MjData(model)
    set_pose(model, data, index, SEATED)
    sole_z = data.geom_xpos[index.sole_geoms, 2]
    assert np.ptp(sole_z) < 0.005, "soles nearly level in the seated default"
    mujoco.mj_collision(model, data)
    robot = set(index.robot_geoms.tolist())
    for c in data.contact[: data.ncon]:
        if c.geom1 in robot or c.geom2 in robot:
            assert c.dist > -1e-6
    # Hands hang beside the cushion, not into it.
    half_width = ChairConfig().seat_width_m / 2
    for side in ("left", "right"):
        hand = model.geom(f"{side}_hand_collision").id
        assert abs(data.geom_xpos[hand, 1]) - model.geom_size[hand, 0] > half_width


def test_keyframes_named_like_poses(model, index):
    assert {model.key(k).name for k in range(model.nkey)} == set(POSES)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("seated").id)
    np.testing.assert_allclose(data.qpos[index.joint_qpos], SEATED.joint_array())


def test_robot_xml_override_keeps_names_and_replaces_actuators(tmp_path: Path):
    text = DEFAULT_ROBOT_XML.read_text()
    extra = '<actuator><position name="stray" joint="left_knee_joint" kp="100"/></actuator>\n</mujoco>'
    other = tmp_path / "robot_with_actuator.xml"
    other.write_text(text.replace("</mujoco>", extra))
    model = build_model(SceneConfig(robot_xml=other), with_keyframes=False)
    assert [model.actuator(i).name for i in range(model.nu)] == list(JOINT_NAMES)
    SceneIndex.from_model(model)


def test_robot_xml_missing_joint_is_refused(tmp_path: Path):
    broken = tmp_path / "broken.xml"
    broken.write_text(DEFAULT_ROBOT_XML.read_text().replace('name="left_wrist_yaw_joint"', 'name="renamed"'))
    with pytest.raises(ValueError, match="left_wrist_yaw_joint"):
        build_spec(SceneConfig(robot_xml=broken))


def test_self_collision_toggle():
    on = build_model(SceneConfig(robot_self_collision=True), with_keyframes=False)
    off = build_model(SceneConfig(robot_self_collision=False), with_keyframes=False)
    thigh, torso = on.geom("left_thigh_collision").id, on.geom("torso_collision").id

    def collide(m, a, b):
        return bool(m.geom_contype[a] & m.geom_conaffinity[b] or m.geom_contype[b] & m.geom_conaffinity[a])

    assert collide(on, thigh, torso) and not collide(off, thigh, torso)
    cushion = off.geom(chair_mod.SEAT_CUSHION_GEOM).id
    assert collide(off, thigh, cushion) and collide(on, thigh, cushion)


def test_chair_structure(model, index):
    cfg = ChairConfig()
    assert model.jnt_type[model.joint(chair_mod.BASE_FREEJOINT).id] == mujoco.mjtJoint.mjJNT_FREE
    hinge = model.joint(chair_mod.SEAT_HINGE).id
    assert model.jnt_type[hinge] == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(model.jnt_axis[hinge], [0, 0, 1])
    assert model.dof_damping[model.jnt_dofadr[hinge]] == pytest.approx(cfg.seat_hinge_damping_nms_per_rad)
    for k, name in enumerate(chair_mod.CASTER_JOINTS):
        j = model.joint(name).id
        assert model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL
        geom = index.caster_geoms[k]
        assert model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert model.geom_size[geom, 0] == pytest.approx(cfg.caster_radius_m)
        # Inertial at the sphere centre, or the caster turns into a pendulum.
        np.testing.assert_allclose(model.body_ipos[index.caster_bodies[k]], 0.0, atol=1e-12)
        reach = np.hypot(*model.body_pos[index.caster_bodies[k], :2])
        assert reach == pytest.approx(cfg.leg_reach_m)
    data = mujoco.MjData(model)
    set_pose(model, data, index, SEATED)
    assert data.site_xpos[index.seat_top_site, 2] == pytest.approx(cfg.seat_top_height_m)


def test_chair_randomization_ranges_and_effects():
    rng = np.random.default_rng(7)
    base = ChairConfig()
    for _ in range(20):
        cfg = with_randomization(base, rng)
        assert all(abs(v) <= lim for v, lim in zip(cfg.base_com_offset_m, (0.02, 0.02, 0.01)))
        assert abs(cfg.base_height_offset_m) <= 0.02
        assert all(abs(v) <= 0.015 for pair in cfg.caster_offsets_m for v in pair)
        assert 0.8 <= cfg.base_friction <= 1.4 and 1.4 <= cfg.seat_hinge_damping_nms_per_rad <= 2.2
        assert 0.6 <= cfg.caster_damping_nms_per_rad / base.caster_damping_nms_per_rad <= 1.4

    nominal = build_model(SceneConfig(), with_keyframes=False)

    def vary(**changes) -> mujoco.MjModel:
        return build_model(SceneConfig(chair=dataclasses.replace(base, **changes)), with_keyframes=False)

    base_id = nominal.body(chair_mod.BASE_BODY).id
    moved_com = vary(base_com_offset_m=(0.02, -0.01, 0.005))
    np.testing.assert_allclose(
        moved_com.body_ipos[base_id] - nominal.body_ipos[base_id], [0.02, -0.01, 0.005], atol=1e-12
    )
    seat_id = nominal.body(chair_mod.SEAT_BODY).id
    assert vary(base_height_offset_m=0.015).body_pos[seat_id, 2] - nominal.body_pos[seat_id, 2] == pytest.approx(0.015)
    caster = nominal.body(chair_mod.CASTER_BODIES[0]).id
    assert vary(caster_offsets_m=((0.01, 0.0),) + ((0.0, 0.0),) * 4).body_pos[caster, 0] - nominal.body_pos[
        caster, 0
    ] == pytest.approx(0.01)
    rough = vary(base_friction=1.3)
    assert rough.geom_friction[rough.geom(chair_mod.CASTER_GEOMS[0]).id, 0] == pytest.approx(1.3)
    damped = vary(caster_damping_nms_per_rad=0.003, seat_hinge_damping_nms_per_rad=2.0)
    assert damped.dof_damping[damped.jnt_dofadr[damped.joint(chair_mod.CASTER_JOINTS[0]).id]] == pytest.approx(0.003)
    assert damped.dof_damping[damped.jnt_dofadr[damped.joint(chair_mod.SEAT_HINGE).id]] == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: SolverConfig(cone="round"), "cone"),
        (lambda: SolverConfig(iterations=0), "iterations"),
        (lambda: SceneConfig(robot_xml=Path("/nonexistent/g1.xml")), "does not exist"),
        (lambda: ChairConfig(caster_mass_kg=-1.0), "caster_mass_kg"),
        (lambda: ChairConfig(caster_offsets_m=((0.0, 0.0),)), "caster_offsets_m"),
        (lambda: ChairConfig(seat_top_height_m=0.15), "seat_top_height_m"),
    ],
)
def test_config_validation(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_lowest_point_of_primitives(model, index):
    data = mujoco.MjData(model)
    set_pose(model, data, index, SEATED)
    cushion = np.array([index.seat_cushion_geom])
    cfg = ChairConfig()
    assert lowest_point_z(model, data, cushion) == pytest.approx(cfg.seat_top_height_m - cfg.seat_thickness_m)
    assert lowest_point_z(model, data, index.caster_geoms) == pytest.approx(0.0, abs=1e-9)
    assert math.isinf(lowest_point_z(model, data, np.array([], dtype=int)))


def test_joint_friction_is_put_on_the_robot_joints_only(index):
    rough = build_model(SceneConfig(joint_friction_nm=0.2), with_keyframes=False)
    ix = SceneIndex.from_model(rough)
    assert np.all(rough.dof_frictionloss[ix.joint_dof] == 0.2)
    others = np.setdiff1d(np.arange(rough.nv), np.arange(rough.nv)[ix.joint_dof])
    assert others.size > 0 and not np.any(rough.dof_frictionloss[others])  # free joints, casters, seat
    smooth = build_model(SceneConfig(), with_keyframes=False)
    assert not np.any(smooth.dof_frictionloss)  # the model the policies were trained on
    with pytest.raises(ValueError, match="joint_friction_nm=-0.1; expected 0..5"):
        SceneConfig(joint_friction_nm=-0.1)


def test_joint_friction_randomisation_draws_after_the_table_iii_draws():
    """Off by default (a run without it draws what it drew before); on, per joint within its range."""
    from g1runtime.sim.randomization import DomainRandomizationConfig, randomized_model

    def draw(**kw):
        return randomized_model(DomainRandomizationConfig(enabled=True, **kw), np.random.default_rng(7))

    base, rough = draw(), draw(joint_friction_nm=(0.05, 0.3))
    ix = SceneIndex.from_model(base)
    assert not np.any(base.dof_frictionloss[ix.joint_dof])
    friction = rough.dof_frictionloss[ix.joint_dof]
    assert np.all((friction >= 0.05) & (friction <= 0.3)) and len(set(friction.tolist())) == len(JOINT_NAMES)
    np.testing.assert_array_equal(rough.geom_friction, base.geom_friction)  # the earlier draws unchanged
    np.testing.assert_array_equal(rough.body_ipos, base.body_ipos)
    with pytest.raises(ValueError, match="expected 0 <= lo <= hi <= 5"):
        DomainRandomizationConfig(joint_friction_nm=(0.3, 0.1))
