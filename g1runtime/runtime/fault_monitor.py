"""Faults from each control tick's inputs, and how long the state has been healthy since.

Every check that turns an input into a fault lives here: what the state intake refused (CRC,
tick, plausibility), staleness of the state and of the torso IMU counted in control ticks the loop
really ran (the loop's own stall never looks like a dead robot), the loop guards (a second writer,
a second source of the state), the remote e-stop's keep-alive, and the pelvis tilt. A fault is
recorded once while its condition persists in DAMPING, logged, and handed to the loop
(`on_fault`: DAMPING, and the run's end under `exit_on_fault`). Re-arming needs `rearm_s` of
healthy ticks in a row.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np

from g1runtime.geometry.rotations import tilt_scalar
from g1runtime.runtime.estop import EstopSource
from g1runtime.runtime.guards import Guard
from g1runtime.runtime.intake import Measured, StateIntake
from g1runtime.runtime.loop_types import Fault, LoopConfig, _with_hint

log = logging.getLogger(__name__)


class FaultMonitor:
    """The loop's fault checks and their counters (one instance per run)."""

    def __init__(
        self,
        config: LoopConfig,
        *,
        control_period_s: float,
        intake: StateIntake,
        needs_torso_imu: bool,
        guards: tuple[Guard, ...],
        estop: EstopSource | None,
        on_fault: Callable[[float, str, str], None],
        damped: Callable[[], bool],
    ):
        self._safety = config.safety
        self._intake, self._needs_torso_imu = intake, needs_torso_imu
        self._guards, self._estop = guards, estop
        self._on_fault, self._damped = on_fault, damped
        self.faults: list[Fault] = []
        self.max_tilt_rad = 0.0
        self.healthy_ticks = 0
        self.rearm_ticks = math.ceil(config.rearm_s / control_period_s - 1e-9)
        self._stale_ticks = 0
        self._stale_imu_ticks = 0
        self._estop_beats = 0
        self._estop_quiet_ticks = 0
        self._estop_lapse_ticks = math.ceil(config.estop_timeout_s / control_period_s - 1e-9)

    def fault(self, t: float, kind: str, detail: str) -> None:
        """Record a fault and hand it to the loop; a condition that persists in DAMPING is recorded once."""
        if self._damped() and any(f.kind == kind for f in self.faults):
            return
        detail = _with_hint(kind, detail)
        self.faults.append(Fault(t, kind, detail))
        log.error("fault at %.3f s: %s (%s)", t, kind, detail)
        self._on_fault(t, kind, detail)

    def check(self, t: float, fresh: bool, fresh_imu: bool, measured: Measured) -> None:
        """This tick's faults; counts the healthy ticks that re-arming needs."""
        cfg = self._safety
        healthy = fresh
        problem, self._intake.problem = self._intake.problem, None
        if problem is not None:
            self.fault(t, *problem)
            healthy = False
        self._stale_ticks = 0 if fresh else self._stale_ticks + 1
        if self._stale_ticks >= cfg.stale_control_periods:
            self.fault(t, "stale_state", f"no fresh LowState_ for {self._stale_ticks} control ticks")
        for guard in self._guards:
            complaint = guard.check()
            if complaint is not None:
                self.fault(t, guard.kind, complaint)
        if self._needs_torso_imu:
            self._stale_imu_ticks = 0 if fresh_imu else self._stale_imu_ticks + 1
            if self._stale_imu_ticks >= cfg.stale_control_periods:
                self.fault(t, "stale_torso_imu", f"no fresh rt/secondary_imu for {self._stale_imu_ticks} control ticks")
                healthy = False
        if self._estop is not None and not self._estop_ok(t, self._estop):
            healthy = False
        tilt = tilt_scalar(measured.pelvis_quat)  # scalar maths: ~1 µs every tick, the array path ~10
        self.max_tilt_rad = max(self.max_tilt_rad, tilt)
        if tilt > cfg.max_tilt_rad:
            self.fault(t, "tilt", f"pelvis tilt {np.degrees(tilt):.1f}° > {np.degrees(cfg.max_tilt_rad):.1f}°")
            healthy = False
        self.healthy_ticks = self.healthy_ticks + 1 if healthy else 0

    def _estop_ok(self, t: float, estop: EstopSource) -> bool:
        """Remote e-stop: a stop request or a lapsed keep-alive is a fault; False until armed."""
        beats = estop.beats
        if beats != self._estop_beats:
            self._estop_beats, self._estop_quiet_ticks = beats, 0
        else:
            self._estop_quiet_ticks += 1
        if beats == 0:
            return False
        if estop.stop_requested:
            self.fault(t, "estop_remote", f"stop requested on {estop.name}")
            return False
        if self._estop_quiet_ticks >= self._estop_lapse_ticks:
            self.fault(t, "estop_lapsed", f"no keep-alive on {estop.name} for {self._estop_quiet_ticks} control ticks")
            return False
        return True

    @property
    def rearm_ready(self) -> bool:
        """Fresh, plausible state without a fault condition for `rearm_s` of control ticks."""
        return self.healthy_ticks >= self.rearm_ticks
