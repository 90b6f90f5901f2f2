"""The paper's episode-end rules (Sec. III): a failure ends the episode, a time-out truncates it."""

from __future__ import annotations

import numpy as np


def termination_flags(
    *,
    torso_tilt: np.ndarray,
    chair_tilt: np.ndarray,
    seat_contact: np.ndarray,
    no_seat_steps: np.ndarray,
    episode_length: np.ndarray,
    diverged: np.ndarray,
    max_tilt_rad: float,
    seat_loss_steps: int,
    max_episode_length: int,
):
    """The paper's episode end rules, all (B,) arrays.

    Failure (`terminated`): torso or chair tilted beyond `max_tilt_rad`, seat contact lost for
    `seat_loss_steps` consecutive steps, or the simulation diverged. Truncation (`time_out`): the
    episode reached `max_episode_length` steps (bootstrapped by PPO, not a failure).
    Returns (terminated, time_out, updated no_seat_steps, {reason: (B,) bool}).
    """
    no_seat = np.where(seat_contact, 0, no_seat_steps + 1)
    with np.errstate(invalid="ignore"):  # NaN tilts of a diverged env compare False; `diverged` covers them
        tilted = (torso_tilt > max_tilt_rad) | (chair_tilt > max_tilt_rad)
    seat_lost = no_seat >= seat_loss_steps
    terminated = tilted | seat_lost | diverged
    time_out = episode_length >= max_episode_length
    return terminated, time_out, no_seat, {"tilt": tilted, "seat_lost": seat_lost, "diverged": diverged.copy()}
