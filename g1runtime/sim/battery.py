"""A battery model for the simulated G1's BmsState_: pack voltage, current, SOC, temperatures.

All constants are approximations, not Unitree data. They are calibrated only roughly, so that
holding the seated default with mjlab's gains draws ≈ 101 W and a standing hold ≈ 111 W at
the battery, the two stationary means the paper measured on the real robot (101.25 W seated,
111.06 W standing; Sec. "stationary power"). Use it for plausible telemetry and relative
comparisons, not for absolute energy budgets.

Electrical power drawn from the pack:

    P = P_base + Σ_i [ c_i·τ_i² + max(τ_i·ω_i, 0)/η + ρ·min(τ_i·ω_i, 0) ]

* P_base (99 W): computers, motor-driver quiescent power, sensors, fans and DC/DC losses —
  everything that does not depend on torque. It dominates a stationary robot, which is why
  sitting saves only ~10 % on the real robot.
* c_i·τ_i²: copper loss (τ/k_t)²·R referred to the joint output, per motor family. c is chosen
  so that each family dissipates a few hundred watts at its peak torque (7520-22: 0.025 W/(N·m)²,
  483 W at 139 N·m; 7520-14 with its lower reduction: 0.06; 5020: 0.15; 4010: 1.5; the 2×5020
  linkages share torque between two motors: 0.075). In a standing hold the knees (≈12 N·m) and
  ankles (≈5 N·m) add ≈ 11 W, which is the measured standing–seated gap.
* Positive mechanical power is drawn through gearbox + inverter efficiency η = 0.85.
* Negative mechanical power (braking) is **not** recovered (ρ = 0): the energy ends as heat in
  windings and drivers. This is the conservative choice; the real bus may take some regeneration
  back, and ρ is a field.

Pack: 13S Li-ion, 9 Ah, 46.8 V nominal (3.6 V/cell), 421.2 Wh. Open-circuit voltage from a
piecewise-linear NMC cell curve of SOC (3.0 V empty … 4.15 V full); terminal voltage
V = V_oc − I·R with R = 0.12 Ω for the pack (≈ 9 mΩ per parallel cell group, plus wiring); the
current solves P = V_oc·I − R·I². SOC integrates the current (coulomb counting) against the
rated capacity. Temperature: one thermal mass (2.5 kJ/K) heated by I²R, cooled to ambient
through 2 K/W; at ~2 A it barely rises, as on a resting robot.

Current is positive when discharging. Outputs are plain numbers in SI units (V, A, W, %, °C); the
wire layer packs them into BmsState_ (mV, mA, …) with whatever sign convention the robot uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_msgs.g1_joints import G1_JOINTS, NUM_JOINTS

# Cell open-circuit voltage vs state of charge (NMC 18650/21700 type, room temperature).
_OCV_SOC_PERCENT = np.array([0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0])
_OCV_CELL_V = np.array([3.00, 3.30, 3.45, 3.53, 3.58, 3.62, 3.66, 3.72, 3.80, 3.90, 4.02, 4.15])


@dataclass(frozen=True, kw_only=True)
class BatteryConfig:
    """Pack and load constants (approximations, see the module docstring)."""

    series_cells: int = 13
    """Cells in series (13S)."""
    capacity_ah: float = 9.0
    """Rated capacity used for coulomb counting."""
    pack_resistance_ohm: float = 0.12
    """Internal resistance of the whole pack."""
    initial_soc_percent: float = 90.0
    """State of charge at reset."""
    base_load_w: float = 99.0
    """Torque-independent electrical load (computers, driver quiescent power, sensors, fans)."""
    copper_loss_w_per_nm2: tuple[tuple[str, float], ...] = (
        ("7520-14", 0.06),
        ("7520-22", 0.025),
        ("5020", 0.15),
        ("4010", 1.5),
        ("2x5020", 0.075),
    )
    """Per motor family (names as firmware_msgs.g1_joints): R/k_t² at the joint output, W/(N·m)²."""
    drive_efficiency: float = 0.85
    """Mechanical output / electrical input for positive mechanical power (gearbox × inverter)."""
    regen_recovery_fraction: float = 0.0
    """Fraction of braking (negative mechanical) power returned to the pack."""
    ambient_temperature_c: float = 25.0
    """Ambient temperature; the pack starts here."""
    thermal_capacity_j_per_k: float = 2500.0
    """Heat capacity of the pack."""
    thermal_resistance_k_per_w: float = 2.0
    """Pack-to-ambient thermal resistance."""
    bms_board_offset_c: float = 3.0
    """BMS board temperature above the pack (its own electronics)."""

    def __post_init__(self) -> None:
        positive = {
            "series_cells": self.series_cells,
            "capacity_ah": self.capacity_ah,
            "pack_resistance_ohm": self.pack_resistance_ohm,
            "drive_efficiency": self.drive_efficiency,
            "thermal_capacity_j_per_k": self.thermal_capacity_j_per_k,
            "thermal_resistance_k_per_w": self.thermal_resistance_k_per_w,
        }
        bad = [f"{k}={v}" for k, v in positive.items() if not (math.isfinite(v) and v > 0)]
        if not 0.0 <= self.initial_soc_percent <= 100.0:
            bad.append(f"initial_soc_percent={self.initial_soc_percent} (expected 0..100)")
        if not 0.0 < self.drive_efficiency <= 1.0:
            bad.append(f"drive_efficiency={self.drive_efficiency} (expected 0 < η <= 1)")
        if not 0.0 <= self.regen_recovery_fraction <= 1.0:
            bad.append(f"regen_recovery_fraction={self.regen_recovery_fraction} (expected 0..1)")
        if self.base_load_w < 0:
            bad.append(f"base_load_w={self.base_load_w} (expected >= 0)")
        families = {j.motor.name for j in G1_JOINTS}
        given = dict(self.copper_loss_w_per_nm2)
        if set(given) != families:
            bad.append(f"copper_loss_w_per_nm2 covers {sorted(given)}, expected exactly {sorted(families)}")
        if bad:
            raise ValueError(f"BatteryConfig: {'; '.join(bad)}")

    def copper_coefficients(self) -> np.ndarray:
        """(29,) W/(N·m)² per joint, motor order."""
        table = dict(self.copper_loss_w_per_nm2)
        return np.array([table[j.motor.name] for j in G1_JOINTS])

    @property
    def nominal_energy_wh(self) -> float:
        return self.series_cells * 3.6 * self.capacity_ah


@dataclass(frozen=True, kw_only=True)
class BatteryReading:
    """One BMS sample."""

    time_s: float
    """Integrated time since reset."""
    pack_voltage_v: float
    """Terminal voltage under load."""
    open_circuit_voltage_v: float
    current_a: float
    """Pack current, positive when discharging."""
    power_w: float
    """Electrical power at the battery terminals."""
    soc_percent: float
    energy_used_wh: float
    """Energy delivered since reset."""
    cell_voltages_v: tuple[float, ...]
    """Terminal voltage of each series cell (cells are modelled identical)."""
    pack_temperature_c: float
    bms_temperature_c: float


def open_circuit_cell_voltage_v(soc_percent: float) -> float:
    """Cell open-circuit voltage at `soc_percent` (0..100, clipped)."""
    return float(np.interp(soc_percent, _OCV_SOC_PERCENT, _OCV_CELL_V))


def electrical_power_w(
    tau_nm: np.ndarray, dq_rad_s: np.ndarray, cfg: BatteryConfig, copper_w_per_nm2: np.ndarray | None = None
) -> float:
    """Battery-side power (W) for joint torques `tau_nm` and speeds `dq_rad_s`, each (29,).

    `copper_w_per_nm2` is `cfg.copper_coefficients()`, passed in to skip the lookup in a loop.
    """
    tau = np.asarray(tau_nm, dtype=np.float64)
    omega = np.asarray(dq_rad_s, dtype=np.float64)
    if tau.shape != (NUM_JOINTS,) or omega.shape != (NUM_JOINTS,):
        raise ValueError(
            f"electrical_power_w: expected ({NUM_JOINTS},) torques and speeds, got {tau.shape} and {omega.shape}"
        )
    c = cfg.copper_coefficients() if copper_w_per_nm2 is None else copper_w_per_nm2
    mech = tau * omega
    motoring = float(np.sum(np.maximum(mech, 0.0))) / cfg.drive_efficiency
    braking = float(np.sum(np.minimum(mech, 0.0))) * cfg.regen_recovery_fraction
    copper = float(np.dot(c, tau * tau))
    return cfg.base_load_w + copper + motoring + braking


class Battery:
    """Integrates pack state from the joint torques and speeds the simulator applies."""

    def __init__(self, cfg: BatteryConfig | None = None) -> None:
        self.cfg = cfg or BatteryConfig()
        self._copper = self.cfg.copper_coefficients()
        self.reset()

    def reset(self, soc_percent: float | None = None) -> None:
        """Full pack state back to the start (SOC = `soc_percent` or the configured initial value)."""
        soc = self.cfg.initial_soc_percent if soc_percent is None else float(soc_percent)
        if not 0.0 <= soc <= 100.0:
            raise ValueError(f"Battery.reset: soc_percent={soc}; expected 0..100")
        self._soc = soc
        self._time_s = 0.0
        self._energy_wh = 0.0
        self._temp_c = self.cfg.ambient_temperature_c
        self._last = self._reading(power_w=self.cfg.base_load_w)

    def _current_a(self, power_w: float, ocv_v: float) -> float:
        r = self.cfg.pack_resistance_ohm
        disc = ocv_v * ocv_v - 4.0 * r * power_w
        if disc < 0.0:  # more than the pack can deliver: it sags to half its OCV
            return ocv_v / (2.0 * r)
        return (ocv_v - math.sqrt(disc)) / (2.0 * r)

    def _reading(self, power_w: float) -> BatteryReading:
        ocv = self.cfg.series_cells * open_circuit_cell_voltage_v(self._soc)
        current = self._current_a(power_w, ocv)
        voltage = ocv - current * self.cfg.pack_resistance_ohm
        cell = voltage / self.cfg.series_cells
        return BatteryReading(
            time_s=self._time_s,
            pack_voltage_v=voltage,
            open_circuit_voltage_v=ocv,
            current_a=current,
            power_w=voltage * current,
            soc_percent=self._soc,
            energy_used_wh=self._energy_wh,
            cell_voltages_v=(cell,) * self.cfg.series_cells,
            pack_temperature_c=self._temp_c,
            bms_temperature_c=self._temp_c + self.cfg.bms_board_offset_c,
        )

    def step(self, tau_nm: np.ndarray, dq_rad_s: np.ndarray, dt_s: float) -> BatteryReading:
        """Advance `dt_s` seconds with the motors at `tau_nm`, `dq_rad_s` (29,) and return the sample."""
        if not dt_s >= 0.0:
            raise ValueError(f"Battery.step: dt_s={dt_s}; expected >= 0")
        power = electrical_power_w(tau_nm, dq_rad_s, self.cfg, self._copper)
        reading = self._reading(power)
        cfg = self.cfg
        self._soc = max(0.0, self._soc - 100.0 * reading.current_a * dt_s / (3600.0 * cfg.capacity_ah))
        self._energy_wh += reading.power_w * dt_s / 3600.0
        heat_w = reading.current_a**2 * cfg.pack_resistance_ohm
        cooling_w = (self._temp_c - cfg.ambient_temperature_c) / cfg.thermal_resistance_k_per_w
        self._temp_c += (heat_w - cooling_w) * dt_s / cfg.thermal_capacity_j_per_k
        self._time_s += dt_s
        self._last = self._reading(power)
        return self._last

    def reading(self) -> BatteryReading:
        """The latest sample (after the last `step`, or the reset state)."""
        return self._last
