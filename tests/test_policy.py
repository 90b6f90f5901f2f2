"""Policy loading: mjlab metadata, spec files, and every way a policy can be refused."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_msgs import g1_joints as gj
from g1runtime.policy import DEFAULT_POLICY, POLICIES_DIR, PolicyError, load_policy
from g1runtime.policy.metadata import parse
from g1runtime.policy.observations import ImuSource
from tests.support.onnx_factory import TERMS_96, linear_actor, mjlab_metadata

SPEC = POLICIES_DIR / "stay_seated_g1.toml"


def test_shipped_seated_hold_policy_loads_with_its_embedded_contract():
    policy = load_policy(DEFAULT_POLICY)
    spec = policy.spec
    assert spec.obs_width == 96 and spec.n_actions == 29
    assert spec.ang_vel_source is ImuSource.TORSO and spec.gravity_source is ImuSource.PELVIS
    assert spec.joint_names == gj.JOINT_NAMES
    assert spec.default_q_motor[gj.J.LEFT_KNEE] == pytest.approx(1.45)
    np.testing.assert_allclose(spec.kp_motor, gj.KP_MJLAB, rtol=1e-5)
    rng = np.random.default_rng(0)
    for _ in range(3):  # it is a posture hold: zero action whatever it sees
        assert not np.any(policy.actor(rng.normal(size=96).astype(np.float32)))


def test_mjlab_metadata_policy_with_spec(tmp_path):
    path = linear_actor(tmp_path / "p.onnx", metadata=mjlab_metadata())
    spec = load_policy(path, SPEC).spec
    assert spec.sources[0] == "metadata"
    assert [t.name for t in spec.terms] == list(TERMS_96)
    assert spec.action_scale[0] == pytest.approx(0.548)  # from the 3-decimal metadata


def test_metadata_only_policy_uses_defaults_for_what_mjlab_lacks(tmp_path):
    path = linear_actor(tmp_path / "p.onnx", metadata=mjlab_metadata())
    spec = load_policy(path).spec
    assert spec.control_period_s == 0.02 and spec.ang_vel_source is ImuSource.PELVIS
    assert spec.commands.vx_mps == (-1.0, 1.0)


def test_sidecar_spec_beside_the_onnx_is_found(tmp_path):
    path = linear_actor(tmp_path / "p.onnx", metadata=mjlab_metadata())
    (tmp_path / "p.toml").write_text(SPEC.read_text())
    assert load_policy(path).spec.ang_vel_source is ImuSource.TORSO


def test_bare_onnx_with_spec_file(tmp_path):
    path = linear_actor(tmp_path / "bare.onnx")
    spec = load_policy(path, SPEC).spec
    assert spec.sources == (f"spec:{SPEC}",)
    assert spec.default_q_motor[gj.J.RIGHT_SHOULDER_ROLL] == pytest.approx(-0.35)


def test_permuted_joint_order_is_mapped_by_name(tmp_path):
    order = list(gj.JOINT_NAMES)
    rng = np.random.default_rng(1)
    rng.shuffle(order)
    path = linear_actor(tmp_path / "perm.onnx", metadata=mjlab_metadata(joint_names=tuple(order)))
    spec = load_policy(path, None).spec
    assert [gj.JOINT_NAMES[i] for i in spec.joint_index] == order
    # Gains follow their joints: motor-order kp equals the table whatever the policy order.
    np.testing.assert_allclose(spec.kp_motor, gj.KP_MJLAB, atol=1e-3)
    np.testing.assert_allclose(spec.default_q_motor[gj.J.LEFT_KNEE], 1.45)


def test_no_metadata_and_no_spec_is_refused(tmp_path):
    path = linear_actor(tmp_path / "bare.onnx")
    with pytest.raises(PolicyError, match="has no mjlab metadata and no spec file"):
        load_policy(path)


def test_wrong_input_width_is_refused(tmp_path):
    path = linear_actor(tmp_path / "w.onnx", in_width=99, metadata=mjlab_metadata())
    with pytest.raises(PolicyError, match=r"make 96 values for 29 joints, but the ONNX input is 99 wide"):
        load_policy(path, SPEC)


def test_wrong_action_width_is_refused(tmp_path):
    path = linear_actor(tmp_path / "w.onnx", out_width=12, metadata=mjlab_metadata())
    with pytest.raises(PolicyError, match="outputs 12 actions but the policy names 29 joints"):
        load_policy(path)


def test_unknown_observation_term_is_refused(tmp_path):
    terms = ("base_ang_vel", "projected_gravity", "joint_pos", "joint_vel", "actions", "gait_phase")
    path = linear_actor(tmp_path / "t.onnx", metadata=mjlab_metadata(terms=terms))
    with pytest.raises(PolicyError, match="unknown observation term 'gait_phase'"):
        load_policy(path)


def test_linear_velocity_term_is_refused_with_the_reason(tmp_path):
    terms = ("base_lin_vel",) + TERMS_96
    path = linear_actor(tmp_path / "t.onnx", in_width=99, metadata=mjlab_metadata(terms=terms))
    with pytest.raises(PolicyError, match="base linear velocity, which the real G1 cannot measure"):
        load_policy(path)


def test_unknown_joint_names_are_refused(tmp_path):
    names = ("left_hip_pitch",) + gj.JOINT_NAMES[1:]
    props = mjlab_metadata()
    props["joint_names"] = ",".join(names)
    path = linear_actor(tmp_path / "j.onnx", metadata=props)
    with pytest.raises(PolicyError, match=r"unknown joint name\(s\) \['left_hip_pitch'\]"):
        load_policy(path)


def test_metadata_and_spec_that_disagree_are_refused(tmp_path):
    props = mjlab_metadata()
    q0 = [float(v) for v in props["default_joint_pos"].split(",")]
    q0[3] = 0.669  # a standing knee in a policy loaded with the seated spec
    props["default_joint_pos"] = ",".join(f"{v:.3f}" for v in q0)
    path = linear_actor(tmp_path / "d.onnx", metadata=props)
    with pytest.raises(PolicyError, match="default_pos in the ONNX metadata and the spec file disagree"):
        load_policy(path, SPEC)


def test_gains_permuted_like_unreleased_mjlab_exports_are_refused(tmp_path):
    props = mjlab_metadata()
    kp = props["joint_stiffness"].split(",")
    props["joint_stiffness"] = ",".join(kp[::-1])
    path = linear_actor(tmp_path / "g.onnx", metadata=props)
    with pytest.raises(PolicyError, match="permuted relative to joint_names.*unreleased mjlab main"):
        load_policy(path)


def test_malformed_onnx_is_refused(tmp_path):
    path = tmp_path / "junk.onnx"
    path.write_bytes(b"this is not a protobuf")
    with pytest.raises(PolicyError, match="is not a loadable ONNX model"):
        load_policy(path)


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "nope.onnx")


def test_policy_that_outputs_nan_is_refused_at_load(tmp_path):
    path = linear_actor(tmp_path / "nan.onnx", bias=np.full(29, np.nan), metadata=mjlab_metadata())
    with pytest.raises(PolicyError, match="non-finite"):
        load_policy(path)


def test_metadata_parser_accepts_both_clip_forms():
    old = parse({"joint_names": "a,b", "observation_term_clip": "[-inf, inf],[-1.0, 1.0]"})
    new = parse({"joint_names": "a,b", "observation_terms_clip": "-inf;inf,-1.000;1.000"})
    assert old.term_clips == new.term_clips == ((-np.inf, np.inf), (-1.0, 1.0))
    scales = parse({"joint_names": "a", "observation_terms_scale": "1.000,0.250;0.250;0.250"})
    assert scales.term_scales == (1.0, (0.25, 0.25, 0.25))
    assert parse({"other": "x"}) is None


def test_torso_from_pelvis_spec_needs_no_secondary_imu(tmp_path):
    text = SPEC.read_text().replace(
        'angular_velocity_source = "torso"', 'angular_velocity_source = "torso_from_pelvis"'
    )
    spec_path = tmp_path / "p.toml"
    spec_path.write_text(text)
    spec = load_policy(linear_actor(tmp_path / "p.onnx", metadata=mjlab_metadata())).spec
    assert spec.ang_vel_source is ImuSource.TORSO_FROM_PELVIS and not spec.needs_torso_imu
    spec_path.write_text(text.replace("torso_from_pelvis", "chest"))
    with pytest.raises(PolicyError, match="IMU source must be one of pelvis, torso, torso_from_pelvis"):
        load_policy(tmp_path / "p.onnx")


def test_mixed_bracketed_and_plain_scales_parse_per_term():
    # One mjlab version writes plain scalars beside bracketed per-dimension groups.
    meta = parse(
        {"joint_names": "a", "observation_names": "t1,t2,t3", "observation_terms_scale": "0.250,1.000,[2.0, 2.0, 0.25]"}
    )
    assert meta.term_scales == (0.25, 1.0, (2.0, 2.0, 0.25))
    clips = parse({"joint_names": "a", "observation_terms_clip": "-inf;inf,[-1.0, 1.0]"})
    assert clips.term_clips == ((-np.inf, np.inf), (-1.0, 1.0))
    with pytest.raises(ValueError, match="unbalanced"):
        parse({"joint_names": "a", "observation_terms_scale": "[1.0, 2.0"})


def test_every_unavailable_term_is_named_with_its_reason(tmp_path):
    terms = ("base_lin_vel", "height_scan") + TERMS_96
    path = linear_actor(tmp_path / "t.onnx", in_width=96 + 3 + 187, metadata=mjlab_metadata(terms=terms))
    with pytest.raises(PolicyError) as info:
        load_policy(path)
    message = str(info.value)
    assert "2 of 8 observation terms cannot be built" in message
    assert "base linear velocity" in message and "height scan" in message


def test_isaac_lab_velocity_commands_term_is_the_command(tmp_path):
    terms = tuple("velocity_commands" if t == "command" else t for t in TERMS_96)
    assert terms != TERMS_96
    spec = load_policy(linear_actor(tmp_path / "i.onnx", metadata=mjlab_metadata(terms=terms))).spec
    assert spec.obs_width == 96


def test_metadata_without_imu_source_assumes_pelvis_loudly(tmp_path, caplog):
    path = linear_actor(tmp_path / "m.onnx", metadata=mjlab_metadata())
    with caplog.at_level("WARNING"):
        spec = load_policy(path).spec
    assert spec.ang_vel_source is ImuSource.PELVIS and spec.imu_origin == "assumed"
    assert any("ASSUMING the pelvis IMU" in r.message and "--imu-source" in r.message for r in caplog.records)


@pytest.mark.parametrize(
    "props,expected",
    [
        ({"angular_velocity_source": "torso"}, ImuSource.TORSO),
        ({"observation_terms_sensor": "imu_in_torso/gyro,imu_in_pelvis/upvector,,,,"}, ImuSource.TORSO),
        ({"observation_terms_sensor": "imu_in_pelvis/gyro,imu_in_pelvis/upvector,,,,"}, ImuSource.PELVIS),
    ],
)
def test_metadata_imu_source_keys_are_read(tmp_path, props, expected, caplog):
    path = linear_actor(tmp_path / "m.onnx", metadata=mjlab_metadata(**props))
    with caplog.at_level("WARNING"):
        spec = load_policy(path).spec
    assert spec.ang_vel_source is expected and spec.imu_origin == "metadata"
    assert not any("ASSUMING" in r.message for r in caplog.records)


def test_imu_source_override_may_swap_torso_for_computed_torso_but_not_contradict(tmp_path):
    path = linear_actor(tmp_path / "m.onnx", metadata=mjlab_metadata())
    assumed = load_policy(path, imu_source=ImuSource.TORSO).spec
    assert assumed.ang_vel_source is ImuSource.TORSO and assumed.imu_origin == "--imu-source"
    seated = load_policy(path, SPEC, imu_source=ImuSource.TORSO_FROM_PELVIS).spec
    assert seated.ang_vel_source is ImuSource.TORSO_FROM_PELVIS and not seated.needs_torso_imu
    with pytest.raises(PolicyError, match="contradicts the policy's contract"):
        load_policy(path, SPEC, imu_source=ImuSource.PELVIS)


def test_our_exports_state_their_imu_sources():
    props = load_policy(DEFAULT_POLICY).actor.metadata_props
    spec = load_policy(DEFAULT_POLICY).spec
    from g1runtime.policy.export import contract_metadata

    written = contract_metadata(spec, None)
    assert written["angular_velocity_source"] == spec.ang_vel_source.value
    assert written["gravity_source"] == spec.gravity_source.value
    assert "joint_names" in props


def test_shipped_policies_are_found_in_the_checkout_or_where_the_environment_says(monkeypatch, tmp_path):
    from g1runtime.policy.shipped import POLICIES_ENV, policies_dir

    assert (policies_dir() / "seated_hold.onnx").is_file()  # the checkout's top-level policies/
    monkeypatch.setenv(POLICIES_ENV, str(tmp_path))
    assert policies_dir() == tmp_path
    with pytest.raises(
        PolicyError,
        match=rf"'{tmp_path}/seated.onnx' does not exist; shipped policies are read "
        rf"from {tmp_path} .*set G1RUNTIME_POLICIES, or pass the policy file",
    ):
        load_policy(tmp_path / "seated.onnx")


def test_bound_policy_gives_the_same_actions_as_a_plain_call():
    actor = load_policy(DEFAULT_POLICY).actor
    bound = actor.bind()
    obs_view, action_view = bound.obs, bound.action
    rng = np.random.default_rng(3)
    for _ in range(5):
        obs = rng.normal(size=actor.input_width).astype(np.float32)
        bound.obs[:] = obs
        assert bound.run() is action_view
        np.testing.assert_array_equal(bound.action, actor(obs))
    assert bound.obs is obs_view
