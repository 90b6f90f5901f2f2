"""The 29 joints of the Unitree G1 (29-DoF, rev 1.0) in motor index order.

This table is the single source of truth for joint order, names, limits and motor types in the
whole project. The motor index is the position in `LowCmd_.motor_cmd` / `LowState_.motor_state`
(slots 29..34 are unused on this robot). Names are mjlab's / the MJCF's (`*_joint`), which are also
the names an mjlab ONNX export lists in `joint_names`. The mjlab policy order (MJCF tree order)
equals motor order for this robot, but nothing in the project relies on that: policies are
mapped by name.

Sources of the numbers (facts, not code): joint ranges from the G1 MJCF (mjlab `g1.xml`,
unitree_mujoco `g1_29dof.xml`), effort limits per motor type, reflected inertia (armature) of
each motor's two-stage planetary gearbox as mjlab computes it, and mjlab's gain rule
kp = a·ω², kd = 2ζ·a·ω with ω = 2π·10 Hz, ζ = 2.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

NUM_MOTOR_SLOTS = 35
"""Length of the motor arrays in the unitree_hg messages."""

NUM_JOINTS = 29
"""Joints actually driven on a 29-DoF G1 (motor slots 0..28)."""


@dataclass(frozen=True, kw_only=True)
class MotorType:
    """One actuator family of the G1."""

    name: str
    armature_kgm2: float
    """Reflected rotor inertia at the joint."""
    effort_limit_nm: float
    velocity_limit_rads: float


_NATURAL_FREQ_RADS = 2.0 * math.pi * 10.0
_DAMPING_RATIO = 2.0

M7520_14 = MotorType(name="7520-14", armature_kgm2=0.0101775, effort_limit_nm=88.0, velocity_limit_rads=32.0)
M7520_22 = MotorType(name="7520-22", armature_kgm2=0.0251019, effort_limit_nm=139.0, velocity_limit_rads=20.0)
M5020 = MotorType(name="5020", armature_kgm2=0.0036097, effort_limit_nm=25.0, velocity_limit_rads=37.0)
M4010 = MotorType(name="4010", armature_kgm2=0.00425, effort_limit_nm=5.0, velocity_limit_rads=22.0)
# Ankles and waist roll/pitch are 4-bar linkages driven by two 5020 motors (modelled as one joint).
M2X5020 = MotorType(name="2x5020", armature_kgm2=2 * 0.0036097, effort_limit_nm=50.0, velocity_limit_rads=37.0)


@dataclass(frozen=True, kw_only=True)
class Joint:
    """One row of the joint table."""

    index: int
    """Motor index in LowCmd_/LowState_."""
    name: str
    lower_rad: float
    upper_rad: float
    motor: MotorType

    @property
    def effort_limit_nm(self) -> float:
        return self.motor.effort_limit_nm

    @property
    def armature_kgm2(self) -> float:
        return self.motor.armature_kgm2

    @property
    def kp(self) -> float:
        """mjlab's stiffness for this joint (N·m/rad)."""
        return self.motor.armature_kgm2 * _NATURAL_FREQ_RADS**2

    @property
    def kd(self) -> float:
        """mjlab's damping for this joint (N·m·s/rad)."""
        return 2.0 * _DAMPING_RATIO * self.motor.armature_kgm2 * _NATURAL_FREQ_RADS

    @property
    def action_scale(self) -> float:
        """mjlab's action scale 0.25·effort/kp (rad per unit action)."""
        return 0.25 * self.effort_limit_nm / self.kp


def _leg(side: str, first: int, roll: tuple[float, float]) -> list[Joint]:
    return [
        Joint(index=first + 0, name=f"{side}_hip_pitch_joint", lower_rad=-2.5307, upper_rad=2.8798, motor=M7520_14),
        Joint(index=first + 1, name=f"{side}_hip_roll_joint", lower_rad=roll[0], upper_rad=roll[1], motor=M7520_22),
        Joint(index=first + 2, name=f"{side}_hip_yaw_joint", lower_rad=-2.7576, upper_rad=2.7576, motor=M7520_14),
        Joint(index=first + 3, name=f"{side}_knee_joint", lower_rad=-0.087267, upper_rad=2.8798, motor=M7520_22),
        Joint(index=first + 4, name=f"{side}_ankle_pitch_joint", lower_rad=-0.87267, upper_rad=0.5236, motor=M2X5020),
        Joint(index=first + 5, name=f"{side}_ankle_roll_joint", lower_rad=-0.2618, upper_rad=0.2618, motor=M2X5020),
    ]


def _arm(side: str, first: int, roll: tuple[float, float]) -> list[Joint]:
    return [
        Joint(index=first + 0, name=f"{side}_shoulder_pitch_joint", lower_rad=-3.0892, upper_rad=2.6704, motor=M5020),
        Joint(index=first + 1, name=f"{side}_shoulder_roll_joint", lower_rad=roll[0], upper_rad=roll[1], motor=M5020),
        Joint(index=first + 2, name=f"{side}_shoulder_yaw_joint", lower_rad=-2.618, upper_rad=2.618, motor=M5020),
        Joint(index=first + 3, name=f"{side}_elbow_joint", lower_rad=-1.0472, upper_rad=2.0944, motor=M5020),
        Joint(index=first + 4, name=f"{side}_wrist_roll_joint", lower_rad=-1.97222, upper_rad=1.97222, motor=M5020),
        Joint(index=first + 5, name=f"{side}_wrist_pitch_joint", lower_rad=-1.61443, upper_rad=1.61443, motor=M4010),
        Joint(index=first + 6, name=f"{side}_wrist_yaw_joint", lower_rad=-1.61443, upper_rad=1.61443, motor=M4010),
    ]


G1_JOINTS: tuple[Joint, ...] = tuple(
    _leg("left", 0, (-0.5236, 2.9671))
    + _leg("right", 6, (-2.9671, 0.5236))
    + [
        Joint(index=12, name="waist_yaw_joint", lower_rad=-2.618, upper_rad=2.618, motor=M7520_14),
        Joint(index=13, name="waist_roll_joint", lower_rad=-0.52, upper_rad=0.52, motor=M2X5020),
        Joint(index=14, name="waist_pitch_joint", lower_rad=-0.52, upper_rad=0.52, motor=M2X5020),
    ]
    + _arm("left", 15, (-1.5882, 2.2515))
    + _arm("right", 22, (-2.2515, 1.5882))
)

JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in G1_JOINTS)
JOINT_INDEX: dict[str, int] = {j.name: j.index for j in G1_JOINTS}


def _joint_enum() -> Any:
    """Built from the one joint table above (typed Any: a type checker cannot list computed members)."""
    return enum.IntEnum("J", {name.removesuffix("_joint").upper(): i for i, name in enumerate(JOINT_NAMES)})


J = _joint_enum()
"""Motor indices by name, e.g. `J.LEFT_KNEE == 3`."""

LOWER_RAD = np.array([j.lower_rad for j in G1_JOINTS])
"""(29,) float64, rad."""
UPPER_RAD = np.array([j.upper_rad for j in G1_JOINTS])
"""(29,) float64, rad."""
EFFORT_LIMIT_NM = np.array([j.effort_limit_nm for j in G1_JOINTS])
"""(29,) float64, N·m."""
VELOCITY_LIMIT_RADS = np.array([j.motor.velocity_limit_rads for j in G1_JOINTS])
"""(29,) float64, rad/s."""
ARMATURE_KGM2 = np.array([j.armature_kgm2 for j in G1_JOINTS])
KP_MJLAB = np.array([j.kp for j in G1_JOINTS])
KD_MJLAB = np.array([j.kd for j in G1_JOINTS])
ACTION_SCALE_MJLAB = np.array([j.action_scale for j in G1_JOINTS])


def mirror_permutation() -> tuple[np.ndarray, np.ndarray]:
    """Left/right mirror of a joint vector: `mirrored = sign * q[perm]`.

    Swapping sides maps each joint to its twin; roll and yaw joints flip sign under a reflection
    about the sagittal (x–z) plane, pitch joints (and knees, elbows) keep it.
    """
    perm = np.empty(NUM_JOINTS, dtype=np.int64)
    sign = np.ones(NUM_JOINTS)
    for j in G1_JOINTS:
        twin = j.name.replace("left_", "@").replace("right_", "left_").replace("@", "right_")
        perm[j.index] = JOINT_INDEX[twin]
        if "_roll_" in j.name or "_yaw_" in j.name:
            sign[j.index] = -1.0
    return perm, sign


def indices_by_name(names: list[str] | tuple[str, ...]) -> np.ndarray:
    """Motor indices of `names`, raising a `ValueError` that lists what is unknown or missing."""
    unknown = [n for n in names if n not in JOINT_INDEX]
    if unknown:
        raise ValueError(
            f"unknown joint name(s) {unknown}; expected the 29 G1 names such as "
            f"'{JOINT_NAMES[0]}' … '{JOINT_NAMES[-1]}' (firmware_msgs.g1_joints)"
        )
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if list(names).count(n) > 1})
        raise ValueError(f"duplicate joint name(s) {dupes}")
    return np.array([JOINT_INDEX[n] for n in names], dtype=np.int64)
