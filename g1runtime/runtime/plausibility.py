"""Is a decoded robot state physically possible? Checked on every state before anything uses it.

A CRC only proves that the bytes were not damaged in flight; a wrong or failing sensor, a
corrupting relay or a replaying peer sends well-formed nonsense (a wrist at 2.5 rad where its range
ends at 1.61, a hip at 1e30, NaN). A state that fails any check here is a fault (DAMPING in the
same tick) and never reaches the observation, the ramp or the safety clamps.

- `check_joints`, `check_imu`: pure functions of (decoded arrays, `StateBounds`) → violations;
  an empty tuple when the state is plausible. Comparisons are written so that NaN fails them, so
  "finite" needs no separate pass. A few vectorised numpy calls for the joints, scalar math for
  the IMU (this runs every control tick).
- `TickWatch`: freshness by the robot's own `tick` (ms). A state whose tick has not advanced is
  not fresh (a frozen or byte-identical re-sent state); a tick that goes backwards (a replay) or a
  `mode_machine` that changes mid-run is a fault.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from firmware_msgs import g1_joints as gj
from g1runtime.runtime.native import kernel as _kernel


@dataclass(frozen=True, kw_only=True)
class PlausibilityLimits:
    """What a measured state may hold."""

    joint_margin_rad: float = 0.1
    """A measured q may lie this far outside the joint's range (encoder offset, stop compliance)."""
    joint_speed_factor: float = 1.5
    """|dq| may reach this multiple of the joint's velocity limit (impacts read a little above it)."""
    max_gyro_radps: float = 35.0
    """|ω| of an IMU; the G1's IMUs saturate at ±2000 °/s = 34.9 rad/s."""
    max_accel_mps2: float = 160.0
    """|a| of an IMU; ±16 g is the accelerometer's full scale."""
    quat_norm_tol: float = 0.02
    """An IMU quaternion's norm may differ from 1 by this (sensor fusion normalises it)."""

    def __post_init__(self):
        if not 0.0 <= self.joint_margin_rad <= 0.5:
            raise ValueError(f"joint_margin_rad {self.joint_margin_rad} must be in [0, 0.5] rad")
        if not 1.0 <= self.joint_speed_factor <= 5.0:
            raise ValueError(f"joint_speed_factor {self.joint_speed_factor} must be in [1, 5]")
        if not 0.0 < self.max_gyro_radps <= 100.0 or not 0.0 < self.max_accel_mps2 <= 1000.0:
            raise ValueError("max_gyro_radps must be in (0, 100] and max_accel_mps2 in (0, 1000]")
        if not 0.0 < self.quat_norm_tol <= 0.2:
            raise ValueError(f"quat_norm_tol {self.quat_norm_tol} must be in (0, 0.2]")


@dataclass(frozen=True, kw_only=True)
class StateBounds:
    """`PlausibilityLimits` as per-joint arrays, computed once per run ((29,), motor order)."""

    q_mid_rad: np.ndarray
    q_half_range_rad: np.ndarray
    """Half the joint range plus the margin: |q − mid| must not exceed it."""
    dq_max_rads: np.ndarray
    max_gyro2: float
    """Squared bound on |ω| (compared without a square root)."""
    max_accel2: float
    quat_norm2_lo: float
    quat_norm2_hi: float

    @classmethod
    def of(cls, limits: PlausibilityLimits) -> StateBounds:
        tol = limits.quat_norm_tol
        return cls(
            q_mid_rad=(gj.UPPER_RAD + gj.LOWER_RAD) / 2.0,
            q_half_range_rad=(gj.UPPER_RAD - gj.LOWER_RAD) / 2.0 + limits.joint_margin_rad,
            dq_max_rads=limits.joint_speed_factor * gj.VELOCITY_LIMIT_RADS,
            max_gyro2=limits.max_gyro_radps**2,
            max_accel2=limits.max_accel_mps2**2,
            quat_norm2_lo=(1.0 - tol) ** 2,
            quat_norm2_hi=(1.0 + tol) ** 2,
        )


@dataclass(frozen=True, slots=True)
class Violation:
    """One implausible value: which field, which element, what it held, what was allowed."""

    field: str
    value: float
    allowed: str
    joint: str = ""

    def __str__(self) -> str:
        where = f"{self.field}[{self.joint}]" if self.joint else self.field
        if not math.isfinite(self.value):
            return f"{where} = {self.value} (not finite)"
        return f"{where} = {self.value:.6g} outside {self.allowed}"

    @property
    def finite(self) -> bool:
        return math.isfinite(self.value)


NO_VIOLATIONS: tuple[Violation, ...] = ()


def check_joints(q: np.ndarray, dq: np.ndarray, tau: np.ndarray, bounds: StateBounds) -> tuple[Violation, ...]:
    """Violations of (29,) measured q, dq, tau_est (motor order); () when all are plausible."""
    if _kernel is not None and _kernel.joints_plausible(
        q, dq, tau, bounds.q_mid_rad, bounds.q_half_range_rad, bounds.dq_max_rads
    ):
        return NO_VIOLATIONS  # the usual case in one native call; the numpy below names what failed
    q_ok = np.abs(q - bounds.q_mid_rad) <= bounds.q_half_range_rad  # NaN compares False
    dq_ok = np.abs(dq) <= bounds.dq_max_rads
    if q_ok.all() and dq_ok.all() and np.isfinite(tau).all():
        return NO_VIOLATIONS
    out = []
    for i in np.flatnonzero(~q_ok):
        lo = bounds.q_mid_rad[i] - bounds.q_half_range_rad[i]
        hi = bounds.q_mid_rad[i] + bounds.q_half_range_rad[i]
        out.append(Violation("q", float(q[i]), f"[{lo:.3f}, {hi:.3f}] rad", gj.JOINT_NAMES[i]))
    for i in np.flatnonzero(~dq_ok):
        out.append(Violation("dq", float(dq[i]), f"±{bounds.dq_max_rads[i]:.1f} rad/s", gj.JOINT_NAMES[i]))
    for i in np.flatnonzero(~np.isfinite(tau)):
        out.append(Violation("tau_est", float(tau[i]), "finite values", gj.JOINT_NAMES[i]))
    return tuple(out)


def check_imu(
    quat: np.ndarray, gyro: np.ndarray, accel: np.ndarray | None, bounds: StateBounds, *, name: str = "imu"
) -> tuple[Violation, ...]:
    """Violations of one IMU's (4,) quaternion w,x,y,z, (3,) gyroscope and (3,) accelerometer."""
    w, x, y, z = quat.tolist()
    gx, gy, gz = gyro.tolist()
    norm2 = w * w + x * x + y * y + z * z
    gyro2 = gx * gx + gy * gy + gz * gz
    accel2 = 0.0
    if accel is not None:
        ax, ay, az = accel.tolist()
        accel2 = ax * ax + ay * ay + az * az
    if (
        bounds.quat_norm2_lo <= norm2 <= bounds.quat_norm2_hi
        and gyro2 <= bounds.max_gyro2
        and accel2 <= bounds.max_accel2
    ):
        return NO_VIOLATIONS
    out = []
    if not bounds.quat_norm2_lo <= norm2 <= bounds.quat_norm2_hi:
        out.append(
            Violation(
                f"{name}.quaternion norm",
                math.sqrt(norm2) if norm2 >= 0 else norm2,
                f"[{math.sqrt(bounds.quat_norm2_lo):.3f}, {math.sqrt(bounds.quat_norm2_hi):.3f}]",
            )
        )
    if not gyro2 <= bounds.max_gyro2:
        out.append(
            Violation(f"{name}.gyroscope |ω|", math.sqrt(gyro2), f"[0, {math.sqrt(bounds.max_gyro2):.1f}] rad/s")
        )
    if not accel2 <= bounds.max_accel2:
        out.append(
            Violation(f"{name}.accelerometer |a|", math.sqrt(accel2), f"[0, {math.sqrt(bounds.max_accel2):.0f}] m/s²")
        )
    return tuple(out)


def fault_kind(violations: tuple[Violation, ...]) -> str:
    """ "nan_state" when any value is NaN/inf, else "implausible_state"."""
    return "implausible_state" if all(v.finite for v in violations) else "nan_state"


def describe(violations: tuple[Violation, ...], limit: int = 3) -> str:
    """A one-line summary of the first few violations."""
    text = "; ".join(str(v) for v in violations[:limit])
    return text + (f"; and {len(violations) - limit} more" if len(violations) > limit else "")


class TickVerdict(str, enum.Enum):
    FRESH = "fresh"
    """The tick advanced: a new measurement."""
    REPEAT = "repeat"
    """The same tick again (a frozen sensor stream or a re-sent sample): not fresh, not a fault."""
    BACKWARDS = "backwards"
    """The tick went back (a replay, or a robot that restarted under us): a fault."""
    MODE_CHANGED = "mode_changed"
    """`mode_machine` differs from the one the run started with: a fault."""


_HALF_RANGE = 1 << 31
"""`tick` is a uint32 in ms: it wraps after 49.7 days; a step back of less than half the range is
a step back, more is a wrap."""


class TickWatch:
    """Freshness by robot tick and a fixed `mode_machine` (see the module docstring)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.last_tick: int | None = None
        """The newest tick taken as fresh."""
        self.mode_machine: int | None = None
        """The mode_machine of the first state (the robot's hardware variant; it does not change)."""
        self.last_content: bytes | None = None
        """`observe_content`: the content of the newest state taken as fresh."""

    def observe(self, tick: int, mode_machine: int) -> TickVerdict:
        if self.mode_machine is None:
            self.mode_machine = mode_machine
        elif mode_machine != self.mode_machine:
            return TickVerdict.MODE_CHANGED
        last = self.last_tick
        if last is not None:
            if tick == last:
                return TickVerdict.REPEAT
            if 0 < (last - tick) % (1 << 32) < _HALF_RANGE:
                return TickVerdict.BACKWARDS
        self.last_tick = tick
        return TickVerdict.FRESH

    def observe_content(self, content: bytes, mode_machine: int) -> TickVerdict:
        """For a peer whose tick never advances: fresh when `content` changed (never BACKWARDS)."""
        if self.mode_machine is None:
            self.mode_machine = mode_machine
        elif mode_machine != self.mode_machine:
            return TickVerdict.MODE_CHANGED
        if content == self.last_content:
            return TickVerdict.REPEAT
        self.last_content = content
        return TickVerdict.FRESH
