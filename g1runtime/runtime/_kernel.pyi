"""Numeric steps of a control tick, in C (`_kernel.c`); see hot_path.py and plausibility.py."""

import numpy as np

def joints_plausible(
    q: np.ndarray, dq: np.ndarray, tau: np.ndarray, q_mid: np.ndarray, q_half: np.ndarray, dq_max: np.ndarray, /
) -> bool: ...
def clamp(
    pending: np.ndarray,
    q: np.ndarray,
    previous: np.ndarray,
    reach: np.ndarray,
    max_step: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    target: np.ndarray,
    /,
) -> tuple[int, int, int]: ...
def policy_targets(
    pending: np.ndarray,
    default_q_motor: np.ndarray,
    default_policy: np.ndarray,
    action_scale: np.ndarray,
    blend: float,
    action: np.ndarray,
    joint_index: np.ndarray,
    /,
) -> None: ...
def peak_abs(a: np.ndarray, /) -> float: ...
