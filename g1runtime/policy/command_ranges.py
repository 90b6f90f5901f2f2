"""The velocity command limits a policy was trained for (the runtime clamps commands to them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class CommandRanges:
    """Velocity command limits in the base frame."""

    vx_mps: tuple[float, float] = (-1.0, 1.0)
    vy_mps: tuple[float, float] = (-1.0, 1.0)
    wz_radps: tuple[float, float] = (-0.5, 0.5)

    def lower(self) -> np.ndarray:
        return np.array([self.vx_mps[0], self.vy_mps[0], self.wz_radps[0]])

    def upper(self) -> np.ndarray:
        return np.array([self.vx_mps[1], self.vy_mps[1], self.wz_radps[1]])

    def clamp(self, command: np.ndarray) -> np.ndarray:
        lo, hi = self.lower(), self.upper()
        return np.minimum(np.maximum(command, lo), hi)
