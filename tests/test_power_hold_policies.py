"""The two hold policies of the stationary power comparison: reproducible files, the intended contract."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from firmware_msgs import g1_joints as gj
from g1runtime.policy import POLICIES_DIR, load_policy
from g1runtime.sim.model import STOOD_BESIDE

pytest.importorskip("onnx")
_spec = importlib.util.spec_from_file_location(
    "make_seated_hold", POLICIES_DIR.parent / "tools" / "make_seated_hold.py"
)
make_seated_hold = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_seated_hold)

LEGS_AND_WAIST = [i for i, n in enumerate(gj.JOINT_NAMES) if not any(k in n for k in ("shoulder", "elbow", "wrist"))]


def test_the_tool_rebuilds_both_committed_files_byte_for_byte():
    seated = make_seated_hold.build().SerializeToString()
    assert seated == (POLICIES_DIR / "seated_hold.onnx").read_bytes()
    standing = make_seated_hold.build(POLICIES_DIR / "standing_hold.toml", name="standing_hold").SerializeToString()
    assert standing == (POLICIES_DIR / "standing_hold.onnx").read_bytes()


def test_standing_hold_holds_the_mirrors_standing_pose_with_stiff_legs_and_waist():
    spec = load_policy(POLICIES_DIR / "standing_hold.onnx").spec
    assert spec.name == "standing-hold-g1-96" and spec.obs_width == 96 and spec.n_actions == 29
    np.testing.assert_allclose(spec.default_q_motor, STOOD_BESIDE.joint_array())
    assert len(LEGS_AND_WAIST) == 15
    np.testing.assert_array_equal(spec.kp_motor[LEGS_AND_WAIST], 400.0)
    np.testing.assert_array_equal(spec.kd_motor[LEGS_AND_WAIST], 4.0)
    arms = np.setdiff1d(np.arange(29), LEGS_AND_WAIST)
    np.testing.assert_allclose(spec.kp_motor[arms], gj.KP_MJLAB[arms], rtol=1e-4)
    np.testing.assert_allclose(spec.kd_motor[arms], gj.KD_MJLAB[arms], rtol=1e-4)
