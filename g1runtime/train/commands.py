"""Velocity commands during training: zero / weak-direction axis / box draws, and the curriculum (CC).

`CommandSampler` owns the per-env command state; random numbers come from the env's one Generator
(passed in), so a checkpoint of that Generator resumes the same stream.
"""

from __future__ import annotations

import numpy as np

from g1runtime.train.config import CommandConfig
from g1runtime.train.layout import DIRECTIONS

ZERO, AXIS, BOX = 0, 1, 2
"""Command modes."""


class CommandSampler:
    """(B, 3) commands [vx, vy, wz] (pelvis heading frame), resampled on per-env timers."""

    def __init__(self, cfg: CommandConfig, *, num_envs: int, dt_s: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.dt_s = dt_s
        self._rng = rng
        b = num_envs
        self.command = np.zeros((b, 3))
        self.mode = np.zeros(b, dtype=np.int64)
        self.direction = np.full(b, -1, dtype=np.int64)
        """Index into DIRECTIONS for single-axis draws, −1 otherwise."""
        self.timer = np.zeros(b, dtype=np.int64)
        self.age = np.zeros(b, dtype=np.int64)
        """Control steps since the command was drawn."""
        self.direction_difficulty = np.ones(len(DIRECTIONS))
        self.range_fraction = cfg.curriculum_start_fraction if cfg.curriculum else 1.0

    def current_limits(self) -> np.ndarray:
        """(3,) current max |vx|, |vy|, |wz| (the curriculum scales the linear ones, optionally yaw)."""
        c = self.cfg
        yaw_fraction = self.range_fraction if c.curriculum and c.curriculum_yaw else 1.0
        lin = c.lin_vel_max_mps * self.range_fraction
        return np.array([lin, lin, c.yaw_rate_max_radps * yaw_fraction])

    def resample_due(self) -> None:
        """Count the timers down one control step and redraw the commands whose timer ran out."""
        self.timer -= 1
        due = np.flatnonzero(self.timer <= 0)
        if due.size:
            self.draw(due)

    def expire(self, ids: np.ndarray) -> None:
        """Envs `ids` draw a new command at the next tick (after a reset)."""
        self.timer[ids] = 0

    def draw(self, ids: np.ndarray) -> None:
        """New commands for `ids`: zero, one weak-direction-weighted axis, or uniform over the box."""
        c = self.cfg
        rng = self._rng
        n = ids.size
        limits = self.current_limits()
        u = rng.uniform(size=n)
        mode = np.where(u < c.zero_fraction, ZERO, np.where(u < c.zero_fraction + c.axis_fraction, AXIS, BOX))
        cmd = rng.uniform(-1.0, 1.0, (n, 3)) * limits
        weights = self.direction_difficulty + c.difficulty_floor
        direction = rng.choice(len(DIRECTIONS), size=n, p=weights / weights.sum())
        axis, sign = direction // 2, np.where(direction % 2 == 0, 1.0, -1.0)
        magnitude = rng.uniform(c.axis_min_speed_fraction, 1.0, n) * limits[axis]
        axis_cmd = np.zeros((n, 3))
        axis_cmd[np.arange(n), axis] = sign * magnitude
        cmd = np.where((mode == AXIS)[:, None], axis_cmd, cmd)
        cmd = np.where((mode == ZERO)[:, None], 0.0, cmd)
        self.command[ids] = cmd
        self.mode[ids] = mode
        self.direction[ids] = np.where(mode == AXIS, direction, -1)
        lo, hi = c.resample_interval_s
        self.timer[ids] = np.round(rng.uniform(lo, hi, n) / self.dt_s).astype(np.int64)
        self.age[ids] = 0

    def hold_fixed(self, commands: np.ndarray) -> None:
        """Every env holds `commands` (B, 3) from now on (the deterministic checks)."""
        self.command[:] = np.asarray(commands, dtype=np.float64)
        self.mode[:] = BOX
        self.direction[:] = -1
        self.timer[:] = np.iinfo(np.int64).max // 2
        self.age[:] = 0

    def set_iteration(self, iteration: int) -> None:
        """CC: the command range for `iteration` (linear widening from the start fraction)."""
        c = self.cfg
        if c.curriculum:
            ramp = min(1.0, iteration / c.curriculum_ramp_iterations)
            self.range_fraction = c.curriculum_start_fraction + (1.0 - c.curriculum_start_fraction) * ramp
        else:
            self.range_fraction = 1.0

    def update_difficulty(self, rel_error: np.ndarray, seen: np.ndarray) -> None:
        """EMA of the six directions' relative tracking errors (where seen this iteration)."""
        alpha = self.cfg.difficulty_smoothing
        self.direction_difficulty = np.where(
            seen, (1 - alpha) * self.direction_difficulty + alpha * np.nan_to_num(rel_error), self.direction_difficulty
        )
