"""The safety layer: applied to every command, every tick, whatever produced it (policy or ramp).

Pure functions of (targets, measured state, limits) → (safe targets, what was changed). They never
trust their input: a NaN anywhere is a fault (the caller goes to DAMPING in the same tick), and
every clamp is counted so a summary shows how often the policy was overruled.

Order of the target clamps, each bounding the previous result:
1. what the effort limit allows at the current position, |kp·(q_target − q)| ≤ τmax (beyond it the
   motor saturates anyway, so this changes no trained behaviour but caps spikes);
2. the step from the previous target, ≤ velocity limit × control period (no jump in a tick);
3. joint limits shrunk by a margin (the PD then never drives a joint into its hard stop) — last,
   so it always wins: the effort and step clamps centre on the *measured* q and the previous
   target, which may lie outside the range, and run before it could move a target back out.
   (With the joint limits first, a wrist measured beyond its range once took 784 stiff targets up
   to 0.59 rad past its limit.) When the measured q is outside, the limit may exceed the effort
   reach; the motor then saturates at τmax, which is what the effort clamp models anyway.
Invariant (`tests/test_safety.py`, a property over random states, targets and gains): every
finite output lies inside [lower + margin, upper − margin]. NaN propagates (to the encoder, which
refuses it); plausibility keeps non-finite states away from here in the first place.
Gains are bounded elementwise by the spec's gains (a ramp may lower them, nothing may raise them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_msgs import g1_joints as gj
from g1runtime.runtime.native import kernel as _kernel


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """Limits checked every tick."""

    joint_margin_rad: float = 0.02
    """Targets stay this far inside each joint's range."""
    max_tilt_rad: float = float(np.deg2rad(45.0))
    """Pelvis tilt that trips DAMPING (training terminates at 70°; stay well inside)."""
    stale_control_periods: int = 3
    """DAMPING when no fresh LowState_ arrived across this many control periods the loop really ran."""
    velocity_limit_factor: float = 1.0
    """Max target step per tick = factor × joint velocity limit × control period."""
    damping_kd: float = 8.0
    """kd of the DAMPING state (kp = 0), as Unitree's examples use."""
    passive_kd: float = 3.0
    """kd of the PASSIVE state before the ramp starts."""

    def __post_init__(self):
        if not 0.0 <= self.joint_margin_rad < 0.2:
            raise ValueError(f"joint_margin_rad {self.joint_margin_rad} must be in [0, 0.2)")
        if not 0.0 < self.max_tilt_rad <= np.deg2rad(70.0):
            raise ValueError("max_tilt_rad must be in (0, 70°]: beyond the training termination nothing is trained")
        if self.stale_control_periods < 1:
            raise ValueError("stale_control_periods must be >= 1")
        if not 0.0 < self.velocity_limit_factor <= 2.0:
            raise ValueError("velocity_limit_factor must be in (0, 2]")
        if not 0.0 < self.damping_kd <= 20.0 or not 0.0 <= self.passive_kd <= 20.0:
            raise ValueError("damping_kd must be in (0, 20] and passive_kd in [0, 20]")


@dataclass(frozen=True, slots=True)
class ClampReport:
    """How many joints each clamp changed in one call."""

    joint_limit: int
    effort: int
    step: int

    @property
    def any(self) -> bool:
        return bool(self.joint_limit or self.effort or self.step)


def peak_abs(a: np.ndarray) -> float:
    """max |a| of a 1-D array, NaN when any element is NaN: one `math.isfinite` then checks them all."""
    if _kernel is not None and a.dtype == np.float32 and a.ndim == 1:
        return _kernel.peak_abs(a)
    return float(np.abs(a).max()) if a.size else 0.0


@dataclass(frozen=True, kw_only=True)
class TargetBounds:
    """The per-joint constants of `clamp_targets`, computed once per run (motor order, (29,))."""

    lower_rad: np.ndarray
    upper_rad: np.ndarray
    max_step_rad: np.ndarray

    @classmethod
    def of(cls, config: SafetyConfig, control_period_s: float) -> TargetBounds:
        return cls(
            lower_rad=gj.LOWER_RAD + config.joint_margin_rad,
            upper_rad=gj.UPPER_RAD - config.joint_margin_rad,
            max_step_rad=config.velocity_limit_factor * gj.VELOCITY_LIMIT_RADS * control_period_s,
        )


def _clamp(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    return np.minimum(np.maximum(x, lo), hi)  # np.clip's dispatch costs ~5 µs on (29,) arrays


def clamp_targets(
    q_target: np.ndarray,
    *,
    q_measured: np.ndarray,
    q_previous_target: np.ndarray,
    kp: np.ndarray,
    bounds: TargetBounds,
) -> tuple[np.ndarray, ClampReport]:
    """Safe (29,) targets in motor order and what was clamped (see module docstring)."""
    reach = gj.EFFORT_LIMIT_NM / np.maximum(kp, 1e-6)
    effort = _clamp(q_target, q_measured - reach, q_measured + reach)
    n_effort = int(np.count_nonzero(effort != q_target))

    stepped = _clamp(effort, q_previous_target - bounds.max_step_rad, q_previous_target + bounds.max_step_rad)
    n_step = int(np.count_nonzero(stepped != effort))

    limited = _clamp(stepped, bounds.lower_rad, bounds.upper_rad)
    n_limit = int(np.count_nonzero(limited != stepped))
    return limited, ClampReport(n_limit, n_effort, n_step)


def bound_gains(
    kp: np.ndarray, kd: np.ndarray, kp_max: np.ndarray, kd_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gains within [0, spec gains], elementwise."""
    return _clamp(kp, 0.0, kp_max), _clamp(kd, 0.0, kd_max)
