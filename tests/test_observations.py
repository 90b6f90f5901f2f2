"""Observation terms and the builder: gravity, history, batching, the 96-dim layout."""

from __future__ import annotations

import numpy as np
import pytest

from g1runtime.policy.observations import (
    ImuSource,
    ObservationBuilder,
    ObservationWriter,
    Proprioception,
    TermContext,
    TermSpec,
    canonical_term,
)

TERMS = tuple(
    TermSpec(name=n) for n in ("base_ang_vel", "projected_gravity", "joint_pos", "joint_vel", "actions", "command")
)


def _ctx(source=ImuSource.TORSO):
    return TermContext(
        joint_index=np.arange(29), default_q=np.full(29, 0.1), ang_vel_source=source, gravity_source=ImuSource.PELVIS
    )


def _proprio(batch=()):
    rng = np.random.default_rng(0)
    return Proprioception(
        q=rng.normal(size=batch + (29,)),
        dq=rng.normal(size=batch + (29,)),
        pelvis_quat=np.broadcast_to([1.0, 0, 0, 0], batch + (4,)),
        pelvis_gyro=np.full(batch + (3,), 1.0),
        torso_quat=np.broadcast_to([1.0, 0, 0, 0], batch + (4,)),
        torso_gyro=np.full(batch + (3,), 2.0),
    )


def test_the_96_dim_layout():
    b = ObservationBuilder(TERMS, _ctx())
    p = _proprio()
    obs = b.build(p, np.full(29, 0.5, np.float32), np.array([0.3, -0.2, 0.1]))
    assert obs.shape == (96,) and b.width == 96
    np.testing.assert_allclose(obs[0:3], 2.0)  # torso gyro
    np.testing.assert_allclose(obs[3:6], [0, 0, -1])
    np.testing.assert_allclose(obs[6:35], p.q - 0.1, rtol=1e-6)
    np.testing.assert_allclose(obs[35:64], p.dq, rtol=1e-6)
    np.testing.assert_allclose(obs[64:93], 0.5)
    np.testing.assert_allclose(obs[93:96], [0.3, -0.2, 0.1], rtol=1e-6)
    assert b.needs_torso_imu


def test_policy_joint_order_is_respected():
    idx = np.arange(29)[::-1].copy()
    ctx = TermContext(
        joint_index=idx, default_q=np.zeros(29), ang_vel_source=ImuSource.PELVIS, gravity_source=ImuSource.PELVIS
    )
    b = ObservationBuilder((TermSpec(name="joint_pos"),), ctx)
    p = _proprio()
    np.testing.assert_allclose(b.build(p, np.zeros(29), np.zeros(3)), p.q[::-1], rtol=1e-6)


def test_scale_clip_and_history_oldest_first():
    terms = (TermSpec(name="command", scale=2.0, clip=(-0.5, 0.5), history_length=3),)
    b = ObservationBuilder(terms, _ctx())
    p = _proprio()
    first = b.build(p, np.zeros(29), np.array([0.1, 0.2, 0.9])).copy()
    np.testing.assert_allclose(first, [0.2, 0.4, 1.0] * 3, rtol=1e-6)  # filled with the first frame
    b.build(p, np.zeros(29), np.array([0.0, 0.0, 0.0]))
    third = b.build(p, np.zeros(29), np.array([-0.1, 0.0, 0.0])).copy()
    np.testing.assert_allclose(third, [0.2, 0.4, 1.0, 0, 0, 0, -0.2, 0, 0], rtol=1e-6)
    b.reset()
    again = b.build(p, np.zeros(29), np.array([0.05, 0.0, 0.0]))
    np.testing.assert_allclose(again, [0.1, 0, 0] * 3, rtol=1e-6)


def test_batched_build_equals_single_builds_and_masked_reset():
    terms = TERMS[:2] + (TermSpec(name="joint_pos", history_length=2),)
    batch = ObservationBuilder(terms, _ctx(), batch_shape=(4,))
    p = _proprio((4,))
    out = batch.build(p, np.zeros((4, 29)), np.zeros((4, 3))).copy()
    for i in range(4):
        single = ObservationBuilder(terms, _ctx())
        pi = Proprioception(
            q=p.q[i],
            dq=p.dq[i],
            pelvis_quat=p.pelvis_quat[i],
            pelvis_gyro=p.pelvis_gyro[i],
            torso_quat=p.torso_quat[i],
            torso_gyro=p.torso_gyro[i],
        )
        np.testing.assert_allclose(out[i], single.build(pi, np.zeros(29), np.zeros(3)), rtol=1e-6)
    q2 = Proprioception(
        q=p.q + 1.0,
        dq=p.dq,
        pelvis_quat=p.pelvis_quat,
        pelvis_gyro=p.pelvis_gyro,
        torso_quat=p.torso_quat,
        torso_gyro=p.torso_gyro,
    )
    batch.reset(np.array([True, False, False, False]))
    out2 = batch.build(q2, np.zeros((4, 29)), np.zeros((4, 3)))
    hist0 = out2[0, 6:].reshape(2, 29)
    hist1 = out2[1, 6:].reshape(2, 29)
    np.testing.assert_allclose(hist0[0], hist0[1])  # reset env: refilled with the new frame
    np.testing.assert_allclose(hist1[1] - hist1[0], 1.0, rtol=1e-5)  # others: a real history


def test_term_names():
    assert canonical_term("last_action") == "actions"
    with pytest.raises(ValueError, match="cannot measure"):
        canonical_term("base_lin_vel")
    with pytest.raises(ValueError, match="unknown observation term 'foo'"):
        canonical_term("foo")


def test_missing_torso_imu_is_a_clear_error():
    b = ObservationBuilder(TERMS, _ctx(ImuSource.TORSO))
    p = _proprio()
    no_torso = Proprioception(q=p.q, dq=p.dq, pelvis_quat=p.pelvis_quat, pelvis_gyro=p.pelvis_gyro)
    with pytest.raises(ValueError, match="rt/secondary_imu"):
        b.build(no_torso, np.zeros(29), np.zeros(3))


def test_torso_imu_computed_from_the_pelvis_imu_and_waist_matches_the_simulated_torso_imu():
    import mujoco

    from g1runtime.policy.observations import torso_from_pelvis
    from g1runtime.sim.physics import SeatedG1Sim

    sim = SeatedG1Sim.from_config()
    sim.reset()
    rng = np.random.default_rng(7)
    ix = sim.index
    d = sim.data
    # Arbitrary pelvis attitude and spin, waist angles and rates (kinematics only).
    quat = rng.normal(size=4)
    d.qpos[3:7] = quat / np.linalg.norm(quat)
    d.qvel[:6] = rng.normal(size=6)
    q, dq = d.qpos[ix.joint_qpos].copy(), d.qvel[ix.joint_dof].copy()
    q[12:15], dq[12:15] = (0.7, -0.3, 0.4), rng.normal(size=3)
    d.qpos[ix.joint_qpos], d.qvel[ix.joint_dof] = q, dq
    mujoco.mj_forward(sim.model, d)
    s = d.sensordata
    quat, gyro = torso_from_pelvis(s[ix.pelvis_imu_quat], s[ix.pelvis_imu_gyro], q, dq)
    np.testing.assert_allclose(gyro, s[ix.torso_imu_gyro], atol=1e-9)
    assert abs(abs(float(np.dot(quat, s[ix.torso_imu_quat]))) - 1.0) < 1e-9  # same rotation (q ≡ −q)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("ang_vel", list(ImuSource))
def test_in_place_writer_equals_the_builder_bit_for_bit(dtype, ang_vel):
    """The hot path's writer: same bits as `build` over steps, clips, scales, history and reset."""
    terms = (
        TermSpec(name="base_ang_vel", scale=0.25, clip=(-1.0, 1.0)),
        TermSpec(name="projected_gravity", history_length=2),
        TermSpec(name="joint_pos", scale=tuple(np.linspace(0.5, 2.0, 29))),
        TermSpec(name="joint_vel", scale=0.05, clip=(-0.3, 0.3), history_length=3),
        TermSpec(name="actions"),
        TermSpec(name="command", clip=(-0.4, 0.4)),
    )
    ctx = TermContext(
        joint_index=np.arange(29)[::-1].copy(),
        default_q=np.linspace(-0.3, 0.3, 29),
        ang_vel_source=ang_vel,
        gravity_source=ImuSource.PELVIS,
    )
    rng = np.random.default_rng(7)
    sources = Proprioception(
        q=np.zeros(29, dtype),
        dq=np.zeros(29, dtype),
        pelvis_quat=np.zeros(4, dtype),
        pelvis_gyro=np.zeros(3, dtype),
        torso_quat=np.zeros(4, dtype),
        torso_gyro=np.zeros(3, dtype),
    )
    last_action, command = np.zeros(29, np.float32), np.zeros(3)
    out = np.full(ObservationBuilder(terms, ctx).width, np.nan, np.float32)
    writer = ObservationWriter(terms, ctx, sources=sources, last_action=last_action, command=command, out=out)
    builder = ObservationBuilder(terms, ctx)
    for step in range(8):
        if step == 5:
            writer.reset()
            builder.reset()
        for name in ("q", "dq", "pelvis_gyro", "torso_gyro"):
            a = getattr(sources, name)
            a[:] = rng.normal(scale=3.0, size=a.shape)
        for quat in (sources.pelvis_quat, sources.torso_quat):
            quat[:] = rng.normal(size=4)
            quat /= np.linalg.norm(quat)
        last_action[:] = rng.normal(size=29)
        command[:] = rng.normal(size=3)
        snapshot = Proprioception(
            **{
                f: getattr(sources, f).copy()
                for f in ("q", "dq", "pelvis_quat", "pelvis_gyro", "torso_quat", "torso_gyro")
            }
        )
        expected = builder.build(snapshot, last_action.copy(), command.copy())
        before = out.copy()
        writer.write(store=False)  # a rehearsal: computes, changes nothing (history, refill)
        np.testing.assert_array_equal(out.view(np.uint32), before.view(np.uint32))
        assert writer.write() is out
        np.testing.assert_array_equal(out.view(np.uint32), expected.view(np.uint32))


def test_in_place_writer_refuses_a_wrong_buffer():
    with pytest.raises(ValueError, match=r"expected float32 \(96,\)"):
        ObservationWriter(
            TERMS,
            _ctx(),
            sources=_proprio(),
            last_action=np.zeros(29, np.float32),
            command=np.zeros(3),
            out=np.zeros(95, np.float32),
        )
