"""`g1run`'s options for a simulator peer: `--robot-profile`, `--damping-kd`, `--imu-source`.

Kept apart from run.py so a profile stays one small, typed thing: the names come from
`g1runtime.runtime.robot_profile.PROFILES`, and the profile's own damping and ramp defaults apply
unless `--damping-kd` / `--ramp-s` is given.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass

from g1runtime.policy.observations import ImuSource
from g1runtime.runtime.robot_profile import PROFILES, ROBOT, RobotProfile
from g1runtime.runtime.safety import SafetyConfig
from g1runtime.runtime.state_machine import StateMachineConfig

log = logging.getLogger("g1run")

DAMPING_KD_RANGE = (0.5, 10.0)
"""--damping-kd bounds: below 0.5 a damped robot barely slows; above 10 a held-torque simulator (and
a real motor at 500 Hz with a late state) rings."""


@dataclass(frozen=True, kw_only=True)
class PeerSettings:
    """What the peer options resolved to."""

    profile: RobotProfile = ROBOT
    damping_kd: float = SafetyConfig().damping_kd
    """kd of the damping frame (kp = 0)."""
    passive_kd: float = SafetyConfig().passive_kd
    """kd of the PASSIVE frame before the ramp."""
    ramp_s: float = StateMachineConfig().ramp_s
    """The ramp's default length (`--ramp-s` overrides it)."""


def add_arguments(p: argparse.ArgumentParser, number) -> None:
    """`number(lo=, hi=, unit=)`: run.py's ranged-number argparse type."""
    p.add_argument(
        "--imu-source",
        choices=[s.value for s in ImuSource],
        help="which IMU feeds base_ang_vel: 'torso_from_pelvis' computes the torso IMU from the pelvis IMU "
        "and the waist (for robots/simulators without rt/secondary_imu); default: the policy's contract",
    )
    p.add_argument(
        "--robot-profile",
        choices=sorted(name for name in PROFILES if name != ROBOT.name),
        help="a simulator peer whose LowState_ differs from the G1's (unitree_mujoco: crc, tick and "
        "mode_machine 0, ~200 Hz); --backend real on a loopback --iface and a --domain other "
        "than 0 only; each relaxed check is logged at start",
    )
    lo, hi = DAMPING_KD_RANGE
    p.add_argument(
        "--damping-kd",
        type=number(lo=lo, hi=hi, unit="N·m·s/rad"),
        help=f"kd of the damping frame (kp 0) after a fault and at the end ({lo:g}..{hi:g}; default "
        f"{SafetyConfig().damping_kd:g}, or the robot profile's)",
    )


def settings(args: argparse.Namespace, p: argparse.ArgumentParser) -> PeerSettings:
    """Resolve the options; `p.error` (one line, exit 2) for a profile used where it must not be."""
    profile = PROFILES[args.robot_profile] if args.robot_profile else ROBOT
    if not profile.is_robot and args.backend != "real":
        p.error(
            f"--robot-profile {profile.name} is for --backend real against that simulator "
            "(the mirror plays it with g1sim --peer-profile)"
        )
    defaults = SafetyConfig()
    damping = args.damping_kd if args.damping_kd is not None else (profile.damping_kd or defaults.damping_kd)
    passive = profile.passive_kd if profile.passive_kd is not None else defaults.passive_kd
    ramp = profile.ramp_s if profile.ramp_s is not None else StateMachineConfig().ramp_s
    return PeerSettings(profile=profile, damping_kd=damping, passive_kd=min(passive, damping), ramp_s=ramp)


def stale_periods(args: argparse.Namespace) -> tuple[int, int] | None:
    """(default, maximum) --stale-periods of the chosen robot profile, or None (the backend's)."""
    return PROFILES[args.robot_profile].stale_periods if args.robot_profile else None
