"""Motor winding temperatures from the copper losses the battery model already computes."""

from __future__ import annotations

import math

import numpy as np

from firmware_msgs.g1_joints import NUM_JOINTS


class MotorThermal:
    """First-order winding temperatures: C·dT/dt = P_cu − (T − T_amb)/R, P_cu = c_i·τ_i².

    c_i are the battery model's copper-loss coefficients, so heating and the battery's I²R load
    agree. The case is reported halfway between winding and ambient. A model, not Unitree data.
    """

    def __init__(
        self, copper_w_per_nm2: np.ndarray, *, ambient_c: float, resistance_k_per_w: float, time_constant_s: float
    ):
        self._c = np.asarray(copper_w_per_nm2, dtype=np.float64)
        self.ambient_c = ambient_c
        self._r = resistance_k_per_w
        self._tau = time_constant_s
        self.winding_c = np.full(NUM_JOINTS, ambient_c)

    def reset(self) -> None:
        self.winding_c[:] = self.ambient_c

    def step(self, tau_nm: np.ndarray, dt_s: float) -> None:
        steady = self.ambient_c + self._r * self._c * np.square(tau_nm)
        self.winding_c += (steady - self.winding_c) * (1.0 - math.exp(-dt_s / self._tau))

    @property
    def case_c(self) -> np.ndarray:
        return 0.5 * (self.winding_c + self.ambient_c)
