"""Reward terms on hand-made inputs: finite, and each one moves the right way."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from firmware_msgs.g1_joints import JOINT_NAMES, LOWER_RAD, UPPER_RAD
from g1runtime.train import rewards as rw
from g1runtime.train.config import RewardConfig


def test_tracking_kernels_peak_at_the_command_and_give_gradient_at_0_3():
    cmd = np.array([[0.3, 0.0]])
    perfect = rw.track_lin_vel(cmd, np.array([[0.3, 0.0]]), 0.2)
    still = rw.track_lin_vel(cmd, np.array([[0.0, 0.0]]), 0.2)
    wrong = rw.track_lin_vel(cmd, np.array([[-0.3, 0.0]]), 0.2)
    assert perfect[0] == pytest.approx(1.0) and wrong[0] < still[0] < 0.2 < perfect[0]
    assert (
        rw.track_yaw_rate(np.array([-0.3]), np.array([-0.25]), 0.2)[0]
        > rw.track_yaw_rate(np.array([-0.3]), np.array([0.0]), 0.2)[0]
    )


def test_upright_posture_and_seat_terms_prefer_the_seated_default():
    assert rw.upright(np.array([[0.0, 0.0, -1.0]]), 0.25)[0] == pytest.approx(1.0)
    assert rw.upright(np.array([[0.3, 0.0, -0.95]]), 0.25)[0] < 0.5
    std = rw.posture_std_rad(JOINT_NAMES)
    assert std.shape == (29,) and np.all(std > 0)
    assert rw.posture(np.zeros((1, 29)), std)[0] == 1.0 > rw.posture(np.full((1, 29), 0.2), std)[0]
    assert rw.seat_position(np.zeros((1, 2)), 0.05)[0] == 1.0 > rw.seat_position(np.array([[0.05, 0.0]]), 0.05)[0]
    assert rw.indicator(np.array([True, False])).tolist() == [1.0, 0.0]


def test_foot_penalties():
    vel_still = np.zeros((1, 2, 2))
    vel_moving = np.array([[[0.5, 0.0], [0.0, 0.0]]])
    # Clearance: only a moving foot away from the target height costs.
    assert rw.foot_clearance(np.zeros((1, 2)), vel_still, 0.04)[0] == 0.0
    assert (
        rw.foot_clearance(np.zeros((1, 2)), vel_moving, 0.04)[0]
        > rw.foot_clearance(np.array([[0.04, 0.0]]), vel_moving, 0.04)[0]
    )
    # Slip: a sliding foot in contact, only under a non-zero command (paper's ε_slip gate).
    contact = np.array([[True, True]])
    moving_cmd, zero_cmd = np.array([[0.3, 0.0, 0.0]]), np.zeros((1, 3))
    assert rw.foot_slip(moving_cmd, contact, vel_moving, 0.05)[0] == pytest.approx(0.25)
    assert rw.foot_slip(zero_cmd, contact, vel_moving, 0.05)[0] == 0.0
    assert rw.foot_slip(moving_cmd, np.array([[False, True]]), vel_moving, 0.05)[0] == 0.0
    # Impact: only on touch-down.
    assert rw.foot_impact(np.array([[True, False]]), np.array([[80.0, 80.0]]))[0] == 80.0
    assert rw.foot_impact(np.array([[False, False]]), np.array([[80.0, 80.0]]))[0] == 0.0


def test_regularization_penalties_grow_with_the_fault():
    a0, a1 = np.zeros((1, 29)), np.full((1, 29), 0.1)
    assert rw.action_rate(a1, a0)[0] > rw.action_rate(a0, a0)[0] == 0.0
    assert rw.action_acc(a1, a0, a0)[0] > rw.action_acc(a1, a1, a1)[0] == 0.0
    assert rw.joint_acc_sq(a1, a0, 0.02)[0] > 0.0
    assert rw.ang_vel_xy_sq(np.array([[0.0, 0.0, 3.0]]))[0] == 0.0 < rw.ang_vel_xy_sq(np.array([[0.5, 0.0, 0.0]]))[0]
    mid = 0.5 * (LOWER_RAD + UPPER_RAD)[None]
    assert rw.joint_limit_violation(mid, LOWER_RAD, UPPER_RAD)[0] == 0.0
    assert rw.joint_limit_violation(UPPER_RAD[None], LOWER_RAD, UPPER_RAD)[0] > 0.0
    dev = np.full((1, 29), 0.1)
    assert rw.zero_command_deviation(np.zeros((1, 3)), dev)[0] > 0.0
    assert rw.zero_command_deviation(np.array([[0.3, 0.0, 0.0]]), dev)[0] == 0.0


def test_zero_command_motion_charges_joint_motion_only_at_a_zero_command():
    zero, moving = np.zeros((1, 3)), np.array([[0.3, 0.0, 0.0]])
    stepping = np.full((1, 29), 2.0)
    assert rw.zero_command_motion(zero, stepping)[0] == pytest.approx(29 * 4.0)
    assert rw.zero_command_motion(zero, np.zeros((1, 29)))[0] == 0.0
    assert rw.zero_command_motion(moving, stepping)[0] == 0.0
    cfg = dataclasses.replace(RewardConfig(), zero_command_motion=-0.01)
    term = rw.weighted_terms(_inputs(dq=np.tile(stepping, (2, 1))), cfg)["zero_command_motion"]
    assert term[0] == 0.0 and term[1] == pytest.approx(-0.01 * 29 * 4.0 * 0.02)  # the second env's command is zero
    with pytest.raises(ValueError, match="must be <= 0"):
        RewardConfig(zero_command_motion=0.5)


def test_zero_command_still_pays_for_stillness_only_at_a_zero_command():
    zero, moving = np.zeros((1, 3)), np.array([[0.3, 0.0, 0.0]])
    turn = np.array([[0.0, 0.0, 0.05]])
    assert rw.zero_command_still(zero, np.zeros((1, 3)), 0.1)[0] == 1.0
    assert rw.zero_command_still(zero, turn, 0.1)[0] == pytest.approx(np.exp(-0.25))
    assert rw.zero_command_still(moving, np.zeros((1, 3)), 0.1)[0] == 0.0
    cfg = dataclasses.replace(RewardConfig(), zero_command_still=2.0)
    filtered_turn = rw.weighted_terms(_inputs(twist_filtered=np.tile(turn, (2, 1))), cfg)["zero_command_still"]
    raw_jitter = rw.weighted_terms(_inputs(twist=np.tile([0.0, 0.0, 0.3], (2, 1))), cfg)["zero_command_still"]
    assert filtered_turn[1] < raw_jitter[1] == pytest.approx(2.0 * 0.02), "the filtered twist is what it reads"
    assert filtered_turn[0] == raw_jitter[0] == 0.0, "a moving command earns nothing here"
    # The slow turn the tracking kernel (σ 0.2) barely notices costs most of this one.
    assert 1.0 - rw.track_yaw_rate(zero[:, 2], turn[:, 2], 0.2)[0] < 0.07


def _inputs(**overrides) -> rw.RewardInputs:
    b, n = 2, 29
    base = {
        "command": np.array([[0.3, 0.0, 0.0], [0.0, 0.0, 0.0]]),
        "twist": np.zeros((b, 3)),
        "twist_filtered": np.zeros((b, 3)),
        "torso_gravity": np.tile([0.0, 0.0, -1.0], (b, 1)),
        "chair_gravity": np.tile([0.0, 0.0, -1.0], (b, 1)),
        "joint_dev": np.zeros((b, n)),
        "posture_std": rw.posture_std_rad(JOINT_NAMES),
        "seat_offset_xy": np.zeros((b, 2)),
        "seat_contact": np.ones(b, bool),
        "foot_height": np.zeros((b, 2)),
        "foot_vel_xy": np.zeros((b, 2, 2)),
        "foot_contact": np.ones((b, 2), bool),
        "foot_first_contact": np.zeros((b, 2), bool),
        "foot_normal_force": np.full((b, 2), 45.0),
        "torso_ang_vel": np.zeros((b, 3)),
        "action": np.zeros((b, n)),
        "prev_action": np.zeros((b, n)),
        "prev2_action": np.zeros((b, n)),
        "dq": np.zeros((b, n)),
        "prev_dq": np.zeros((b, n)),
        "q": np.tile(0.5 * (LOWER_RAD + UPPER_RAD), (b, 1)),
        "q_lower": LOWER_RAD,
        "q_upper": UPPER_RAD,
        "dt_s": 0.02,
    }
    base.update(overrides)
    return rw.RewardInputs(**base)


def test_weighted_terms_are_finite_and_moving_pays_off():
    cfg = dataclasses.replace(RewardConfig(), foot_slip=0.25)
    still = rw.weighted_terms(_inputs(), cfg)
    assert all(np.all(np.isfinite(v)) and v.shape == (2,) for v in still.values())
    twist = np.array([[0.3, 0.0, 0.0], [0.0, 0.0, 0.0]])
    moving = rw.weighted_terms(_inputs(twist=twist, twist_filtered=twist), cfg)

    def total(t):
        return sum(t.values())

    assert total(moving)[0] > total(still)[0], "tracking the 0.3 m/s command earns more than sitting still"
    # Penalty terms are never positive; every term is scaled by dt.
    for name in (
        "twist_jitter",
        "foot_clearance",
        "foot_slip",
        "foot_impact",
        "torso_ang_vel",
        "action_rate",
        "action_acc",
        "joint_acc",
        "joint_limits",
        "zero_command_deviation",
    ):
        assert np.all(still[name] <= 0.0) and np.all(moving[name] <= 0.0)
    assert still["seat_contact"][0] == pytest.approx(cfg.seat_contact * 0.02)


def test_filtered_tracking_keeps_a_sustained_push_and_jitter_is_paid_for():
    rng = np.random.default_rng(0)
    filtered, dt = np.zeros((1, 3)), 0.02
    for _ in range(200):  # a 0.3 rad/s turn under ±1 rad/s white wobble
        filtered = rw.low_pass(filtered, np.array([[0.0, 0.0, 0.3 + rng.normal(0.0, 1.0)]]), dt, 0.25)
    assert abs(filtered[0, 2] - 0.3) < 0.25
    assert rw.low_pass(filtered, np.ones((1, 3)), dt, 0.0)[0].tolist() == [1.0, 1.0, 1.0]
    assert (
        rw.twist_jitter(np.ones((1, 3)), np.ones((1, 3)))[0]
        == 0.0
        < rw.twist_jitter(np.ones((1, 3)), np.zeros((1, 3)))[0]
    )


def test_every_weight_has_a_declared_term_and_every_term_a_weight():
    """`REWARD_TERMS` and `RewardConfig` name the same terms (the rest of the config are parameters)."""
    weights = {f.name for f in dataclasses.fields(RewardConfig) if f.type in ("float", float)}
    parameters = {n for n in weights if n.endswith(("_std", "_mps", "_radps", "_m", "_s", "_threshold"))}
    assert set(rw.REWARD_TERMS) == weights - parameters - {"termination"}
    cfg = RewardConfig()
    terms = rw.weighted_terms(_inputs(), cfg)
    assert set(terms) == set(rw.REWARD_TERMS)
    zeroed = dataclasses.replace(cfg, **{name: 0.0 for name in rw.REWARD_TERMS})
    assert all(not np.any(v) for v in rw.weighted_terms(_inputs(), zeroed).values())
