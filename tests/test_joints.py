"""The joint table: order, names, limits and the mjlab gains derived from it."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_msgs import g1_joints as gj


def test_table_shape_and_order():
    assert len(gj.G1_JOINTS) == 29
    assert [j.index for j in gj.G1_JOINTS] == list(range(29))
    assert gj.JOINT_NAMES[:6] == (
        "left_hip_pitch_joint",
        "left_hip_roll_joint",
        "left_hip_yaw_joint",
        "left_knee_joint",
        "left_ankle_pitch_joint",
        "left_ankle_roll_joint",
    )
    assert gj.JOINT_NAMES[12:15] == ("waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint")
    assert gj.JOINT_NAMES[28] == "right_wrist_yaw_joint"
    assert gj.J.RIGHT_KNEE == 9 and gj.J.LEFT_SHOULDER_PITCH == 15
    assert np.all(gj.LOWER_RAD < gj.UPPER_RAD)


def test_mjlab_gains_and_action_scale():
    # Published mjlab values (3-decimal metadata of a stock export).
    kp = (
        [40.179, 99.098, 40.179, 99.098, 28.501, 28.501] * 2
        + [40.179, 28.501, 28.501]
        + ([14.251] * 5 + [16.778] * 2) * 2
    )
    kd = [2.558, 6.309, 2.558, 6.309, 1.814, 1.814] * 2 + [2.558, 1.814, 1.814] + ([0.907] * 5 + [1.068] * 2) * 2
    np.testing.assert_allclose(gj.KP_MJLAB, kp, atol=6e-4)
    np.testing.assert_allclose(gj.KD_MJLAB, kd, atol=6e-4)
    assert gj.ACTION_SCALE_MJLAB[0] == pytest.approx(0.547546, abs=1e-5)
    assert gj.ACTION_SCALE_MJLAB[20] == pytest.approx(0.074501, abs=1e-5)


def test_mirror_is_an_involution_that_swaps_sides():
    perm, sign = gj.mirror_permutation()
    q = np.random.default_rng(0).normal(size=29)
    mirrored = sign * q[perm]
    np.testing.assert_allclose(sign * mirrored[perm], q)
    assert perm[gj.J.LEFT_KNEE] == gj.J.RIGHT_KNEE
    assert sign[gj.J.LEFT_HIP_ROLL] == -1 and sign[gj.J.LEFT_HIP_PITCH] == 1 and sign[gj.J.WAIST_YAW] == -1
    # Mirroring the joint limits gives the twin's limits (roll/yaw swap and negate).
    np.testing.assert_allclose(np.where(sign > 0, gj.LOWER_RAD[perm], -gj.UPPER_RAD[perm]), gj.LOWER_RAD)


def test_indices_by_name_errors():
    assert list(gj.indices_by_name(["right_knee_joint", "left_knee_joint"])) == [9, 3]
    with pytest.raises(ValueError, match=r"unknown joint name\(s\) \['left_knee'\]"):
        gj.indices_by_name(["left_knee"])
    with pytest.raises(ValueError, match="duplicate"):
        gj.indices_by_name(["left_knee_joint", "left_knee_joint"])
