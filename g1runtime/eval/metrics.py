"""The paper's evaluation metrics (Sec. IV), as pure functions of one rollout's time series.

Conventions. Measured velocity is the pelvis twist in its heading (yaw-only) frame, [vx, vy, wz],
the frame the command lives in. A rollout *succeeds* (timeout success) when it reaches its end
without a termination: torso or chair tilt above 70°, or the robot–seat contact lost continuously
for at least 1 s. Seat-relative displacement is the pelvis position in the seat frame relative to
where it started. CoT = W+/(M g d): W+ the positive joint work Σ max(τ q̇, 0) Δt (summed per
physics step by the mirror), M the robot mass, d the horizontal path length of the pelvis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TILT_TERMINATION_RAD = float(np.deg2rad(70.0))
SEAT_LOSS_TERMINATION_S = 1.0
GRAVITY_M_S2 = 9.81


@dataclass(frozen=True, kw_only=True)
class Series:
    """One rollout's samples at the control rate, from the moment the policy took over.

    Shapes: t (T,), requested/command/measured (T, 3), pelvis_xy (T, 2), seat_xy (T, 2), foot_* (T, 2).
    """

    t: np.ndarray
    requested: np.ndarray
    """The evaluation's command schedule at each tick (what the protocol asked for)."""
    command: np.ndarray
    """The command the loop gave the policy (after the contract's clamp)."""
    measured: np.ndarray
    pelvis_xy: np.ndarray
    seat_xy: np.ndarray
    torso_tilt: np.ndarray
    chair_tilt: np.ndarray
    seat_contact: np.ndarray
    foot_contact: np.ndarray
    foot_normal_n: np.ndarray
    foot_tangential_n: np.ndarray
    positive_work_j: np.ndarray
    """(T,) cumulative positive joint work since the start of the rollout."""
    joint_speed_max: np.ndarray
    """(T,) the largest |q̇| of the 29 motors as the runtime measured it (LowState_), rad/s: what the
    soft stop's at-rest test reads. A chair can stand still while the legs keep tapping."""

    def window(self, start_s: float, end_s: float = np.inf) -> Series:
        """The samples with start_s <= t < end_s."""
        keep = (self.t >= start_s) & (self.t < end_s)
        return Series(**{k: getattr(self, k)[keep] for k in self.__dataclass_fields__})

    def __len__(self) -> int:
        return len(self.t)


def termination(series: Series, dt_s: float) -> str | None:
    """Why the rollout would have been terminated in training, or None."""
    if np.any(series.torso_tilt > TILT_TERMINATION_RAD):
        return "torso_tilt"
    if np.any(series.chair_tilt > TILT_TERMINATION_RAD):
        return "chair_tilt"
    lost = 0
    limit = int(np.ceil(SEAT_LOSS_TERMINATION_S / dt_s - 1e-9))
    for contact in series.seat_contact:
        lost = 0 if contact else lost + 1
        if lost >= limit:
            return "seat_contact_lost"
    return None


def tracking_rmse(series: Series, *, against: str = "command") -> np.ndarray:
    """(3,) RMSE of [vx, vy, wz] against the command the loop sent ("command") or the one the
    protocol asked for ("requested"; they differ where the policy's contract clamps)."""
    if len(series) == 0:
        return np.full(3, np.nan)
    return np.sqrt(np.mean((series.measured - getattr(series, against)) ** 2, axis=0))


def time_since_change(series: Series) -> np.ndarray:
    """(T,) seconds since the requested command last changed (the first sample counts as a change):
    how long the chair has had to reach what it is scored against."""
    if len(series) == 0:
        return np.zeros(0)
    changed = np.ones(len(series), dtype=bool)
    changed[1:] = np.any(series.requested[1:] != series.requested[:-1], axis=1)
    last_change = np.maximum.accumulate(np.where(changed, np.arange(len(series)), 0))
    return series.t - series.t[last_change]


def seat_relative_rms(series: Series) -> float:
    """RMS distance of the pelvis from its starting position on the seat (m)."""
    if len(series) == 0:
        return float("nan")
    d = series.seat_xy - series.seat_xy[0]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def tilt_rms(series: Series) -> float:
    return float(np.sqrt(np.mean(series.torso_tilt**2))) if len(series) else float("nan")


def joints_at_rest_fraction(series: Series, limit_radps: float) -> float:
    """Share of the ticks in which every joint's |q̇| is at most `limit_radps` (nan for no ticks)."""
    return float(np.mean(series.joint_speed_max <= limit_radps)) if len(series) else float("nan")


def path_length_m(series: Series) -> float:
    return float(np.sum(np.linalg.norm(np.diff(series.pelvis_xy, axis=0), axis=1))) if len(series) > 1 else 0.0


def cost_of_transport(series: Series, robot_mass_kg: float) -> float:
    """W+/(M g d) over the series; NaN when the robot did not move."""
    d = path_length_m(series)
    if len(series) < 2 or d < 1e-3:
        return float("nan")
    work = float(series.positive_work_j[-1] - series.positive_work_j[0])
    return work / (robot_mass_kg * GRAVITY_M_S2 * d)


def contact_fractions(series: Series) -> dict[str, float]:
    """Fractions of samples with the left foot only, the right only, exactly one, and none down."""
    if len(series) == 0:
        return {k: float("nan") for k in ("left_only", "right_only", "single", "flight")}
    left, right = series.foot_contact[:, 0].astype(bool), series.foot_contact[:, 1].astype(bool)
    return {
        "left_only": float(np.mean(left & ~right)),
        "right_only": float(np.mean(right & ~left)),
        "single": float(np.mean(left ^ right)),
        "flight": float(np.mean(~left & ~right)),
    }


def mean_foot_forces(series: Series) -> dict[str, float]:
    """Mean tangential and normal floor force on the feet, averaged over samples in contact."""
    contact = series.foot_contact.astype(bool)
    if not contact.any():
        return {"tangential_n": float("nan"), "normal_n": float("nan")}
    return {
        "tangential_n": float(np.mean(series.foot_tangential_n[contact])),
        "normal_n": float(np.mean(series.foot_normal_n[contact])),
    }


def command_area(errors: np.ndarray, cell_area: float, thresholds: np.ndarray) -> np.ndarray:
    """Area of grid cells whose summed tracking error is below each threshold (Margolis et al.)."""
    errors = np.asarray(errors, dtype=np.float64).ravel()
    return np.array([np.count_nonzero(errors < e) * cell_area for e in thresholds])
