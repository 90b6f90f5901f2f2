"""Reward terms of the seated-locomotion MDP (paper Sec. III-D), as small pure functions.

Every function takes batched numpy arrays with a leading batch dimension B and returns (B,)
float64. Positive terms are rewards in [0, 1] (exp kernels, indicators); penalty terms return a
non-negative *magnitude* that `weighted_terms` multiplies by its (negative) weight, so a test can
check each term's direction on hand-made inputs. `REWARD_TERMS` declares them by name (mjlab's
`{name: term(func, weight, params)}`, the weight and parameters in `RewardConfig`);
`weighted_terms` is the only place where weights and the control period meet:
r = Σ_k w_k · term_k · dt (mjlab's convention; the paper's r = r_task + r_posture + r_seat +
r_foot + r_reg).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from g1runtime.train.config import RewardConfig

# ------------------------------------------------------------------------------------------
# Task
# ------------------------------------------------------------------------------------------


def exp_kernel(error_sq: np.ndarray, std: float) -> np.ndarray:
    """exp(−e²/σ²): 1 at zero error, 0.37 at one σ."""
    return np.exp(-error_sq / (std * std))


def track_lin_vel(command_xy: np.ndarray, vel_xy: np.ndarray, std_mps: float) -> np.ndarray:
    """Kernel of the planar velocity error. command_xy, vel_xy (B, 2) m/s, pelvis heading frame."""
    return exp_kernel(np.sum(np.square(command_xy - vel_xy), axis=-1), std_mps)


def track_yaw_rate(command_wz: np.ndarray, yaw_rate: np.ndarray, std_radps: float) -> np.ndarray:
    """Kernel of the yaw-rate error. (B,) rad/s."""
    return exp_kernel(np.square(command_wz - yaw_rate), std_radps)


def low_pass(filtered: np.ndarray, value: np.ndarray, dt_s: float, time_constant_s: float) -> np.ndarray:
    """One EMA step: filtered + α(value − filtered), α = dt/(τ + dt) (τ = 0: no filtering)."""
    alpha = dt_s / (time_constant_s + dt_s)
    return filtered + alpha * (value - filtered)


def twist_jitter(twist: np.ndarray, twist_filtered: np.ndarray) -> np.ndarray:
    """|twist − filtered|², (B, 3) → (B,): the high-frequency wobble of the pelvis."""
    return np.sum(np.square(twist - twist_filtered), axis=-1)


# ------------------------------------------------------------------------------------------
# Posture and seat
# ------------------------------------------------------------------------------------------


def upright(gravity_b: np.ndarray, std: float) -> np.ndarray:
    """exp(−|g_xy|²/σ²) of a body's projected gravity (B, 3); 1 when perfectly upright."""
    return exp_kernel(np.sum(np.square(gravity_b[..., :2]), axis=-1), std)


def posture(joint_dev_rad: np.ndarray, std_rad: np.ndarray) -> np.ndarray:
    """exp(−mean_j (Δq_j/σ_j)²) of the deviation (B, n) from the seated default, σ (n,) per joint."""
    return np.exp(-np.mean(np.square(joint_dev_rad / std_rad), axis=-1))


def seat_position(pelvis_offset_xy_m: np.ndarray, std_m: float) -> np.ndarray:
    """Paper r_seat,pos: kernel of the pelvis offset (B, 2) from its nominal place on the seat.

    The paper writes |p_pelvis,xy − p_chair,xy|; the seated default puts the pelvis 6 cm behind
    the hub axis, so the offset is taken from that nominal point (otherwise the reward would pull
    the robot forward off its seated pose).
    """
    return exp_kernel(np.sum(np.square(pelvis_offset_xy_m), axis=-1), std_m)


def indicator(flag: np.ndarray) -> np.ndarray:
    """(B,) bool → 1.0 / 0.0."""
    return np.asarray(flag, dtype=np.float64)


# ------------------------------------------------------------------------------------------
# Feet (penalty magnitudes, >= 0)
# ------------------------------------------------------------------------------------------


def foot_clearance(
    foot_height_m: np.ndarray, foot_vel_xy: np.ndarray, target_m: float, speed_scale_mps: float = 0.1
) -> np.ndarray:
    """Σ_feet (h − h_target)² · tanh(|v_xy|/v0): a foot that moves should be lifted to h_target.

    foot_height_m (B, 2) above its resting height; foot_vel_xy (B, 2, 2) m/s.
    """
    speed = np.linalg.norm(foot_vel_xy, axis=-1)
    return np.sum(np.square(foot_height_m - target_m) * np.tanh(speed / speed_scale_mps), axis=-1)


def foot_slip(
    command: np.ndarray, foot_contact: np.ndarray, foot_vel_xy: np.ndarray, command_threshold: float
) -> np.ndarray:
    """Paper's slip penalty (without w_slip): I(|u_xy| + |u_ω| > ε)·Σ_feet I_contact·|v_foot,xy|².

    command (B, 3); foot_contact (B, 2) bool; foot_vel_xy (B, 2, 2) m/s.
    """
    active = (np.linalg.norm(command[..., :2], axis=-1) + np.abs(command[..., 2])) > command_threshold
    slip = np.sum(foot_contact * np.sum(np.square(foot_vel_xy), axis=-1), axis=-1)
    return active * slip


def foot_impact(first_contact: np.ndarray, normal_force_n: np.ndarray) -> np.ndarray:
    """Σ_feet I(touch-down this step)·F_normal [N]: a hard landing costs more. (B, 2) each."""
    return np.sum(first_contact * np.maximum(normal_force_n, 0.0), axis=-1)


# ------------------------------------------------------------------------------------------
# Regularization (penalty magnitudes, >= 0)
# ------------------------------------------------------------------------------------------


def ang_vel_xy_sq(ang_vel: np.ndarray) -> np.ndarray:
    """|ω_xy|² (roll and pitch rates) of a body, (B, 3) rad/s."""
    return np.sum(np.square(ang_vel[..., :2]), axis=-1)


def action_rate(action: np.ndarray, prev_action: np.ndarray) -> np.ndarray:
    """|a_t − a_{t−1}|², (B, n)."""
    return np.sum(np.square(action - prev_action), axis=-1)


def action_acc(action: np.ndarray, prev_action: np.ndarray, prev2_action: np.ndarray) -> np.ndarray:
    """|a_t − 2a_{t−1} + a_{t−2}|², (B, n)."""
    return np.sum(np.square(action - 2.0 * prev_action + prev2_action), axis=-1)


def joint_acc_sq(dq: np.ndarray, prev_dq: np.ndarray, dt_s: float) -> np.ndarray:
    """|q̈|² with q̈ by finite difference over one control step, (B, n) rad/s → (B,) (rad/s²)²."""
    return np.sum(np.square((dq - prev_dq) / dt_s), axis=-1)


def joint_limit_violation(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, soft_factor: float = 0.9) -> np.ndarray:
    """Σ_j distance [rad] beyond the soft limits (the middle `soft_factor` of each range). q (B, n)."""
    mid, half = 0.5 * (upper + lower), 0.5 * (upper - lower) * soft_factor
    return np.sum(np.maximum(q - (mid + half), 0.0) + np.maximum((mid - half) - q, 0.0), axis=-1)


def zero_command_still(
    command: np.ndarray, twist_filtered: np.ndarray, std: float, threshold: float = 1e-6
) -> np.ndarray:
    """I(u = 0)·exp(−|filtered twist|²/σ²), (B, 3) → (B,): no slow turn when told to keep still.

    Why beside the tracking kernels: at a zero command they compare the filtered twist with 0 through
    σ = 0.2 rad/s, so a slow 0.05 rad/s turn on the swivel seat costs 6 % of one kernel and survived
    stage F (g1eval's zero hold: −0.056 rad/s). The filtered twist, not the raw one: under exploration
    noise (std 0.25) the raw yaw rate at a zero command jitters by 0.3 rad/s RMS, which saturates a
    narrow kernel on it (measured: it paid 5 % of its weight, no gradient); the 0.25 s filter removes
    the jitter and keeps a sustained turn.
    """
    still = np.all(np.abs(command) < threshold, axis=-1)
    return still * exp_kernel(np.sum(np.square(twist_filtered), axis=-1), std)


def zero_command_motion(command: np.ndarray, dq: np.ndarray, threshold: float = 1e-6) -> np.ndarray:
    """I(u = 0)·Σ_j q̇_j² (B, n) → (B,): under a zero command, the joints keep still.

    Why: at a zero command stage F's actor kept stepping — over a 10 s hold the chair base turned
    −0.33 rad on its casters and the seat swivelled −0.20 rad (g1eval's "slow turn", −0.056 rad/s).
    Leg motion is the cause; this charges it where it happens, as the soft stop's at-rest test
    (every |q̇| ≤ 0.6 rad/s) judges it.
    """
    still = np.all(np.abs(command) < threshold, axis=-1)
    return still * np.sum(np.square(dq), axis=-1)


def zero_command_deviation(command: np.ndarray, joint_dev_rad: np.ndarray, threshold: float = 1e-6) -> np.ndarray:
    """I(u = 0)·Σ_j Δq_j²: under a zero command, stay in the seated default. command (B, 3)."""
    still = np.all(np.abs(command) < threshold, axis=-1)
    return still * np.sum(np.square(joint_dev_rad), axis=-1)


# ------------------------------------------------------------------------------------------
# Composition
# ------------------------------------------------------------------------------------------

POSTURE_STD_BY_JOINT: tuple[tuple[str, float], ...] = (
    ("hip_pitch", 0.6),
    ("knee", 0.6),
    ("ankle_pitch", 0.4),
    ("hip_roll", 0.3),
    ("hip_yaw", 0.3),
    ("ankle_roll", 0.15),
    ("waist_yaw", 0.2),
    ("waist_roll", 0.15),
    ("waist_pitch", 0.15),
    ("shoulder", 0.3),
    ("elbow", 0.3),
    ("wrist", 0.3),
)
"""σ of the posture kernel per joint group, rad: wide for the pushing leg joints, tight for the waist."""


def posture_std_rad(joint_names: tuple[str, ...]) -> np.ndarray:
    """(n,) posture σ for `joint_names` (first matching group in POSTURE_STD_BY_JOINT)."""
    out = []
    for name in joint_names:
        match = next((std for key, std in POSTURE_STD_BY_JOINT if key in name), None)
        if match is None:
            raise ValueError(f"posture_std_rad: no posture σ for joint '{name}'; extend POSTURE_STD_BY_JOINT")
        out.append(match)
    return np.array(out)


@dataclass(frozen=True, kw_only=True)
class RewardInputs:
    """Everything the reward reads at one control step. B = number of envs, n = policy joints."""

    command: np.ndarray
    """(B, 3) [vx, vy, wz] command, pelvis heading frame."""
    twist: np.ndarray
    """(B, 3) [vx, vy, wz] pelvis twist: velocity in the heading frame (m/s), world-z yaw rate (rad/s)."""
    twist_filtered: np.ndarray
    """(B, 3) the same, low-pass filtered (what the tracking kernels compare with the command)."""
    torso_gravity: np.ndarray
    """(B, 3) projected gravity in the torso frame."""
    chair_gravity: np.ndarray
    """(B, 3) projected gravity in the chair base frame."""
    joint_dev: np.ndarray
    """(B, n) q − q_default, rad (true q, policy order)."""
    posture_std: np.ndarray
    """(n,) σ of the posture kernel."""
    seat_offset_xy: np.ndarray
    """(B, 2) pelvis offset from its nominal seat point, seat frame, m."""
    seat_contact: np.ndarray
    """(B,) bool, robot on the seat top."""
    foot_height: np.ndarray
    """(B, 2) above resting height, m."""
    foot_vel_xy: np.ndarray
    """(B, 2, 2) horizontal foot velocity, m/s."""
    foot_contact: np.ndarray
    """(B, 2) bool."""
    foot_first_contact: np.ndarray
    """(B, 2) bool, touched down this step."""
    foot_normal_force: np.ndarray
    """(B, 2) N."""
    torso_ang_vel: np.ndarray
    """(B, 3) torso angular velocity, torso frame, rad/s."""
    action: np.ndarray
    """(B, n) this step's raw action."""
    prev_action: np.ndarray
    prev2_action: np.ndarray
    dq: np.ndarray
    """(B, n) joint velocities now."""
    prev_dq: np.ndarray
    """(B, n) joint velocities one control step ago."""
    q: np.ndarray
    """(B, n) joint positions (true), rad."""
    q_lower: np.ndarray
    """(n,) joint lower limits."""
    q_upper: np.ndarray
    dt_s: float
    """Control period."""


@dataclass(frozen=True)
class Term:
    """One reward term: its function of the step's inputs and its parameters, and the sign its
    `RewardConfig` weight (the field of the term's name) is applied with."""

    value: Callable[[RewardInputs, RewardConfig], np.ndarray]
    """(B,) the term before weighting: a reward in [0, 1] or a penalty magnitude ≥ 0."""
    sign: float = 1.0
    """−1 where the weight is given as a positive number and subtracted (the paper's w_slip)."""


REWARD_TERMS: dict[str, Term] = {
    "track_lin_fine": Term(
        lambda x, c: track_lin_vel(x.command[:, :2], x.twist_filtered[:, :2], c.track_lin_fine_std_mps)
    ),
    "track_lin_coarse": Term(
        lambda x, c: track_lin_vel(x.command[:, :2], x.twist_filtered[:, :2], c.track_lin_coarse_std_mps)
    ),
    "track_yaw_fine": Term(
        lambda x, c: track_yaw_rate(x.command[:, 2], x.twist_filtered[:, 2], c.track_yaw_fine_std_radps)
    ),
    "track_yaw_coarse": Term(
        lambda x, c: track_yaw_rate(x.command[:, 2], x.twist_filtered[:, 2], c.track_yaw_coarse_std_radps)
    ),
    "twist_jitter": Term(lambda x, c: twist_jitter(x.twist, x.twist_filtered)),
    "torso_upright": Term(lambda x, c: upright(x.torso_gravity, c.torso_upright_std)),
    "chair_upright": Term(lambda x, c: upright(x.chair_gravity, c.chair_upright_std)),
    "posture": Term(lambda x, c: posture(x.joint_dev, x.posture_std)),
    "seat_pos": Term(lambda x, c: seat_position(x.seat_offset_xy, c.seat_pos_std_m)),
    "seat_contact": Term(lambda x, c: indicator(x.seat_contact)),
    "foot_clearance": Term(lambda x, c: foot_clearance(x.foot_height, x.foot_vel_xy, c.foot_clearance_target_m)),
    "foot_slip": Term(
        lambda x, c: foot_slip(x.command, x.foot_contact, x.foot_vel_xy, c.foot_slip_command_threshold), sign=-1.0
    ),
    "foot_impact": Term(lambda x, c: foot_impact(x.foot_first_contact, x.foot_normal_force)),
    "torso_ang_vel": Term(lambda x, c: ang_vel_xy_sq(x.torso_ang_vel)),
    "action_rate": Term(lambda x, c: action_rate(x.action, x.prev_action)),
    "action_acc": Term(lambda x, c: action_acc(x.action, x.prev_action, x.prev2_action)),
    "joint_acc": Term(lambda x, c: joint_acc_sq(x.dq, x.prev_dq, x.dt_s)),
    "joint_limits": Term(lambda x, c: joint_limit_violation(x.q, x.q_lower, x.q_upper)),
    "zero_command_deviation": Term(lambda x, c: zero_command_deviation(x.command, x.joint_dev)),
    "zero_command_motion": Term(lambda x, c: zero_command_motion(x.command, x.dq)),
    "zero_command_still": Term(lambda x, c: zero_command_still(x.command, x.twist_filtered, c.zero_command_still_std)),
}
"""The MDP's reward, declared: name → term; the weight is `RewardConfig.<name>` (per second).
A new term is a function above, its entry here and its weight in `RewardConfig` (plus a
`RewardInputs` field if it reads something new); tests/test_train_rewards.py checks that every
weight has a term and every term a weight."""


def weighted_terms(x: RewardInputs, cfg: RewardConfig) -> dict[str, np.ndarray]:
    """Each term's contribution w·term·dt, (B,) each; their sum is the step reward."""
    dt = x.dt_s
    return {name: (term.sign * getattr(cfg, name)) * term.value(x, cfg) * dt for name, term in REWARD_TERMS.items()}
