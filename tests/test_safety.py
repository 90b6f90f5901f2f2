"""The safety layer's pure functions: limits, effort reach, step bound, gain bounds, config."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from firmware_msgs import g1_joints as gj
from g1runtime.policy.spec import MAX_KP
from g1runtime.runtime.plausibility import PlausibilityLimits
from g1runtime.runtime.safety import SafetyConfig, TargetBounds, bound_gains, clamp_targets, peak_abs

CFG = SafetyConfig()
KP = gj.KP_MJLAB


def _clamp(target, q, prev):
    return clamp_targets(target, q_measured=q, q_previous_target=prev, kp=KP, bounds=TargetBounds.of(CFG, 0.02))


def test_targets_inside_everything_are_untouched():
    q = np.zeros(29)
    target = np.full(29, 0.01)
    safe, report = _clamp(target, q, q)
    np.testing.assert_array_equal(safe, target)
    assert not report.any


def test_joint_limits_with_margin():
    q = gj.UPPER_RAD - 0.01
    target = gj.UPPER_RAD + 1.0
    safe, report = _clamp(target, q, q)
    assert np.all(safe <= gj.UPPER_RAD - CFG.joint_margin_rad + 1e-12)
    assert report.joint_limit == 29


def test_effort_reach_bounds_the_target_around_the_measured_position():
    q = np.zeros(29)
    target = np.full(29, 0.3)
    prev = target.copy()  # no step limit in play
    safe, report = _clamp(target, q, prev)
    reach = gj.EFFORT_LIMIT_NM / KP
    within_limits = np.minimum(0.3, gj.UPPER_RAD - CFG.joint_margin_rad)
    np.testing.assert_allclose(safe, np.minimum(within_limits, reach))
    # Only the 5 N·m wrists (reach 5 / 16.8 = 0.298 rad) are bounded by their effort here.
    assert report.effort == int(np.count_nonzero(reach < within_limits)) == 4
    assert np.all(np.abs(KP * (safe - q)) <= gj.EFFORT_LIMIT_NM + 1e-9)


def test_step_per_tick_is_bounded_by_the_velocity_limit():
    q = np.zeros(29)
    prev = np.zeros(29)
    target = np.full(29, 0.25)
    safe, report = _clamp(target, q, prev)
    max_step = gj.VELOCITY_LIMIT_RADS * 0.02
    assert np.all(np.abs(safe - prev) <= max_step + 1e-12)
    assert report.step == int(np.count_nonzero(np.minimum(0.25, gj.EFFORT_LIMIT_NM / KP) > max_step))


def test_gain_bounds_and_finite_checks():
    kp, kd = bound_gains(np.full(29, 1e3), np.full(29, -1.0), KP, gj.KD_MJLAB)
    np.testing.assert_array_equal(kp, KP)
    assert not kd.any()
    for dtype in (np.float32, np.float64):  # the native kernel and the numpy path
        assert math.isfinite(peak_abs(np.array([0.0, -2.0], dtype=dtype)))
        assert not math.isfinite(peak_abs(np.array([0.0, np.inf], dtype=dtype)))
        assert not math.isfinite(peak_abs(np.array([np.nan, 1.0], dtype=dtype)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"max_tilt_rad": 1.3}, "70°"),
        ({"joint_margin_rad": -0.1}, "joint_margin_rad"),
        ({"stale_control_periods": 0}, "stale_control_periods"),
        ({"damping_kd": 0.0}, "damping_kd"),
    ],
)
def test_config_rejects_unsafe_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SafetyConfig(**kwargs)


# Issue #13: with the joint-limit clamp first, the effort clamp (centred on a measured q beyond the
# range) moved a wrist target 0.59 rad back out of its range. Whatever the inputs, no more.
_joint_vec = arrays(np.float64, 29, elements=st.floats(-1.0, 1.0))


@settings(max_examples=200, deadline=None)
@given(
    target_u=_joint_vec,
    measured_u=_joint_vec,
    previous_u=_joint_vec,
    kp_u=arrays(np.float64, 29, elements=st.floats(0.0, 1.0)),
    spread=st.sampled_from([0.0, 0.1, 1.0, 100.0]),
)
def test_every_clamped_target_lies_inside_the_joint_limits_minus_the_margin(
    target_u, measured_u, previous_u, kp_u, spread
):
    # States as far out as plausibility lets through (range + 0.1 rad), targets and previous targets
    # anywhere up to `spread` rad beyond the range, gains from 0 to the spec bound.
    mid, half = (gj.UPPER_RAD + gj.LOWER_RAD) / 2, (gj.UPPER_RAD - gj.LOWER_RAD) / 2
    q = mid + measured_u * (half + PlausibilityLimits().joint_margin_rad)
    target = mid + target_u * (half + spread)
    previous = mid + previous_u * (half + spread)
    kp = kp_u * MAX_KP
    safe, _ = clamp_targets(target, q_measured=q, q_previous_target=previous, kp=kp, bounds=TargetBounds.of(CFG, 0.02))
    assert np.all(safe >= gj.LOWER_RAD + CFG.joint_margin_rad - 1e-12)
    assert np.all(safe <= gj.UPPER_RAD - CFG.joint_margin_rad + 1e-12)


def test_the_wrist_case_from_the_issue_stays_inside():
    q = np.zeros(29)
    q[20] = 2.5  # left wrist pitch measured beyond its 1.614 rad limit
    target = q.copy()
    safe, report = _clamp(target, q, q)
    assert safe[20] == pytest.approx(gj.UPPER_RAD[20] - CFG.joint_margin_rad) and report.joint_limit >= 1
