"""How battery readings travel in the G1's `BmsState_` (`rt/lf/bmsstate`), in one place.

The mirror packs its battery model into these fields with `bms_fields_from`; the power logger
reads the real robot's (or the mirror's) samples with `power_from_bms`. Both sides import this
module, so the convention cannot drift apart.

What is known and what is our choice (public sources read: unitree_sdk2_python, unitree_ros2,
unitree_mujoco, several community G1 tools; none of Unitree's own code states units):

| field | convention here | status |
|---|---|---|
| `bmsvoltage[0]` | pack voltage, mV | community G1 code (ROS 2 bridges, a BMS logger, status tools) uniformly reads `bmsvoltage[0] / 1000` as volts; not stated by Unitree |
| `bmsvoltage[1]`, `[2]` | 0 | meaning unknown; nobody reads them |
| `current` | pack current, mA, **discharge positive** | mA: community code reads `current / 1000` as amperes. Sign: **not verified** — one community logger takes `abs()`, which hints the real sign may be negative while discharging; check once on hardware (robot on battery, not charging) and pass `discharge_sign=-1` if it reads negative |
| `soc`, `soh` | percent (0..100) | Unitree's own simulator publishes `soc = 100`; community code reads both as percent |
| `cell_vol[0..12]` | cell voltages, mV (13S pack), rest 0 | community code reads non-zero entries as mV; the slot count actually used is our choice |
| `temperature[0..1]` | pack (cell) temperature, whole °C | **chosen**: community code disagrees (raw °C in some tools, tenths in one) |
| `temperature[2]` | BMS board temperature, whole °C | chosen; unused slots are 0, which community code already skips |
| `cycle` | charge cycles | as named |
| `bmsstate[0..4]` | 0 = no fault flags | chosen |
| rate | about 10 Hz | reported by a community logger on a real G1 ("~10 Hz"); Unitree's simulator comment only says "low rate" |

Power is always computed as volts × amperes here, never taken from another field.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

PACK_VOLTAGE_INDEX = 0
"""Which `bmsvoltage` entry carries the pack voltage."""
MV_PER_V = 1000.0
MA_PER_A = 1000.0
PACK_TEMPERATURE_SLOTS = (0, 1)
"""`temperature` entries carrying the pack (cell) temperature."""
BOARD_TEMPERATURE_SLOT = 2
"""`temperature` entry carrying the BMS board temperature."""
NUM_CELL_SLOTS = 40
NUM_TEMPERATURE_SLOTS = 12


class BatteryLike(Protocol):
    """What `bms_fields_from` reads (g1runtime.sim.battery.BatteryReading has it).

    Read-only members (properties), so a frozen dataclass's fields satisfy them.
    """

    @property
    def pack_voltage_v(self) -> float: ...
    @property
    def current_a(self) -> float: ...
    @property
    def soc_percent(self) -> float: ...
    @property
    def cell_voltages_v(self) -> Sequence[float]: ...
    @property
    def pack_temperature_c(self) -> float: ...
    @property
    def bms_temperature_c(self) -> float: ...


def _clip_int(value: float, lo: int, hi: int) -> int:
    if not math.isfinite(value):
        raise ValueError(f"BMS value {value!r} is not finite; the battery model must produce numbers")
    return int(min(max(round(value), lo), hi))


def bms_fields_from(reading: BatteryLike, *, soh_percent: int = 100, cycle: int = 0) -> dict[str, object]:
    """BmsState_ field values (name → int or int array) for one battery reading.

    Assign them into a `firmware_msgs.codec.BMSSTATE` record: `rec[name] = value`. Integers are
    rounded and clipped to the field's type; unused array slots are 0.
    """
    if len(reading.cell_voltages_v) > NUM_CELL_SLOTS:
        raise ValueError(
            f"bms_fields_from: {len(reading.cell_voltages_v)} cells, BmsState_ has room for {NUM_CELL_SLOTS}"
        )
    cells = np.zeros(NUM_CELL_SLOTS, dtype=np.uint16)
    for k, v in enumerate(reading.cell_voltages_v):
        cells[k] = _clip_int(v * MV_PER_V, 0, 0xFFFF)
    voltage = np.zeros(3, dtype=np.uint32)
    voltage[PACK_VOLTAGE_INDEX] = _clip_int(reading.pack_voltage_v * MV_PER_V, 0, 0xFFFFFFFF)
    temps = np.zeros(NUM_TEMPERATURE_SLOTS, dtype=np.int16)
    for slot in PACK_TEMPERATURE_SLOTS:
        temps[slot] = _clip_int(reading.pack_temperature_c, -32768, 32767)
    temps[BOARD_TEMPERATURE_SLOT] = _clip_int(reading.bms_temperature_c, -32768, 32767)
    return {
        "cell_vol": cells,
        "bmsvoltage": voltage,
        "current": _clip_int(reading.current_a * MA_PER_A, -(2**31), 2**31 - 1),
        "soc": _clip_int(reading.soc_percent, 0, 100),
        "soh": _clip_int(soh_percent, 0, 100),
        "temperature": temps,
        "cycle": _clip_int(cycle, 0, 0xFFFF),
        "bmsstate": np.zeros(5, dtype=np.uint32),
    }


def _field(msg, name: str):
    """A field of a codec Record (`rec[name]`) or of a typed BmsState_ sample (`msg.name`)."""
    try:
        return msg[name]
    except (TypeError, KeyError, ValueError, IndexError):
        return getattr(msg, name)


def power_from_bms(msg, *, discharge_sign: int = 1) -> tuple[float, float, float]:
    """(volts, amperes, watts) of a BmsState_ (a decoded codec Record or a typed sample).

    Amperes and watts are positive while discharging under our convention; `discharge_sign=-1`
    for a robot whose BMS reports discharge as negative (see the module docstring).
    """
    if discharge_sign not in (1, -1):
        raise ValueError(f"discharge_sign={discharge_sign!r}; expected 1 or -1")
    volts = float(_field(msg, "bmsvoltage")[PACK_VOLTAGE_INDEX]) / MV_PER_V
    amps = discharge_sign * float(_field(msg, "current")) / MA_PER_A
    return volts, amps, volts * amps
