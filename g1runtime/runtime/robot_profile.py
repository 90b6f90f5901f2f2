"""What the runtime expects of the robot's state stream, and the named peers that differ from it.

The real G1 fills the LowState_ CRC, counts its `tick` in ms, reports its hardware variant in
`mode_machine` (4, 5 or 6) and publishes at 500 Hz; intake and pre-flight insist on all four
(`ROBOT`). Unitree's own Python simulator (unitree_mujoco's simulate_python) leaves crc, tick and
mode_machine at 0 and publishes at ~200 Hz (facts §2). A `RobotProfile` is a small, named set of
relaxations of exactly those checks and nothing else: plausibility, tilt, staleness, the
fixed mode_machine and every clamp stay as for the robot. A profile other than `ROBOT` is for a
simulator on loopback only (`check_peer_wire`), never next to the robot on its NIC and domain 0.

Freshness without a tick: by *content*, not by arrival. unitree_mujoco publishes from its own
timer thread, whatever the physics thread does; when physics stops (its joystick gotcha ends the
physics thread, or a slow machine starves it) the same snapshot keeps arriving on time. Arrival
would call that fresh; content change (joint positions, velocities, torques and the IMU) sees
that it is not, and the stale watchdog trips as it would on a robot whose tick froze.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path

from firmware_msgs.codec import Record
from g1runtime.runtime.state_machine import StateMachineConfig


class Freshness(str, enum.Enum):
    TICK = "tick"
    """A state is fresh when the robot's tick advanced (the G1)."""
    CONTENT = "content"
    """A state is fresh when its measured content changed (a peer whose tick stays 0)."""


@dataclass(frozen=True, kw_only=True)
class RobotProfile:
    """Which robot-stream checks are relaxed, and the defaults that suit that peer."""

    name: str = "robot"
    """Its name on the command line (`--robot-profile`); "robot" is the G1 itself."""
    accept_zero_crc: bool = False
    """Take a LowState_ whose crc field is 0 (unset) as valid; any other CRC mismatch is still dropped."""
    freshness: Freshness = Freshness.TICK
    """How a fresh state is recognised (see the module docstring)."""
    accept_mode_machine_zero: bool = False
    """Allow mode_machine 0 (a G1 reports 4, 5 or 6); it is still echoed and must not change."""
    min_state_rate_hz: float = 200.0
    """Pre-flight refuses a LowState_ stream slower than this (the G1 sends 500 Hz)."""
    damping_kd: float | None = None
    """Default kd of the damping frame for this peer (None: `SafetyConfig.damping_kd`)."""
    passive_kd: float | None = None
    """Default kd of the PASSIVE frame for this peer (None: `SafetyConfig.passive_kd`)."""
    stale_periods: tuple[int, int] | None = None
    """(default, maximum) of `--stale-periods` for this peer (None: the robot's, 3 and 10)."""
    motion_switcher: bool = True
    """Whether the peer runs Unitree's motion switcher (an RPC service): the G1 does, a simulator does not,
    so pre-flight neither asks nor waits for one."""
    stream_window_s: float = 1.0
    """How long pre-flight measures the state stream (rate, tick, content)."""
    first_state_timeout_s: float = 5.0
    """How long pre-flight waits for the first valid LowState_ (a simulator started after g1run takes longer)."""
    ramp_s: float | None = None
    """Default `--ramp-s` for this peer (None: the robot's 3 s)."""

    def __post_init__(self):
        if not (math.isfinite(self.min_state_rate_hz) and 1.0 <= self.min_state_rate_hz <= 2000.0):
            raise ValueError(f"min_state_rate_hz {self.min_state_rate_hz} must be in [1, 2000] Hz")
        if not (0.05 <= self.stream_window_s <= 5.0 and 1.0 <= self.first_state_timeout_s <= 120.0):
            raise ValueError("stream_window_s must be in [0.05, 5] s and first_state_timeout_s in [1, 120] s")
        if self.ramp_s is not None and not 0.5 <= self.ramp_s <= 60.0:
            raise ValueError(f"ramp_s {self.ramp_s} must be in [0.5, 60] s")
        for name in ("damping_kd", "passive_kd"):
            value = getattr(self, name)
            if value is not None and not 0.0 < value <= 20.0:
                raise ValueError(f"{name} {value} must be in (0, 20]")

    @property
    def is_robot(self) -> bool:
        return self == ROBOT

    def relaxations(self) -> tuple[str, ...]:
        """One line per check this profile relaxes against the robot's (printed at start)."""
        out = []
        if self.accept_zero_crc:
            out.append("LowState_ with crc = 0 accepted (any other CRC mismatch is still dropped)")
        if self.freshness is Freshness.CONTENT:
            out.append(
                "tick not required to advance: a state is fresh when its joints or IMU changed "
                "(by content, not by arrival: a stopped physics thread re-sending one snapshot is stale)"
            )
        if self.accept_mode_machine_zero:
            out.append("mode_machine 0 accepted (still echoed, still fixed for the run)")
        if self.min_state_rate_hz < ROBOT.min_state_rate_hz:
            out.append(
                f"state rate down to {self.min_state_rate_hz:g} Hz accepted (robot: {ROBOT.min_state_rate_hz:g} Hz)"
            )
        if self.damping_kd is not None:
            out.append(f"damping kd {self.damping_kd:g} by default (the simulator holds each torque per command)")
        if self.passive_kd is not None:
            out.append(f"passive kd {self.passive_kd:g} by default")
        if not self.motion_switcher:
            out.append("no motion switcher (the simulator has none): not asked, not waited for")
        if self.stream_window_s < ROBOT.stream_window_s:
            out.append(
                f"state stream measured over {self.stream_window_s:g} s (robot: {ROBOT.stream_window_s:g} s), so "
                "the first command follows the stream check at once: the simulated G1 gets no torque before it "
                "and slumps"
            )
        if self.first_state_timeout_s > ROBOT.first_state_timeout_s:
            out.append(
                f"the first state awaited for up to {self.first_state_timeout_s:g} s (robot: "
                f"{ROBOT.first_state_timeout_s:g} s): start g1run first, then the simulator"
            )
        if self.ramp_s is not None:
            out.append(
                f"ramp {self.ramp_s:g} s by default (robot: {StateMachineConfig().ramp_s:g} s): the simulated G1 is "
                "limp until the first command, and a slower ramp's gains, rising from zero, let it fall before they "
                "hold it"
            )
        if self.stale_periods is not None:
            out.append(
                f"stale watchdog {self.stale_periods[0]} control periods by default, at most "
                f"{self.stale_periods[1]} (robot: 3, at most 10): a simulator shares this machine's CPUs and "
                "often runs slower than real time"
            )
        return tuple(out)


ROBOT = RobotProfile()
"""The G1: every check as specified."""

UNITREE_MUJOCO = RobotProfile(
    name="unitree_mujoco",
    accept_zero_crc=True,
    freshness=Freshness.CONTENT,
    accept_mode_machine_zero=True,
    min_state_rate_hz=50.0,
    damping_kd=1.0,
    passive_kd=1.0,
    stale_periods=(25, 50),
    ramp_s=1.0,
    motion_switcher=False,
    stream_window_s=0.05,
    first_state_timeout_s=60.0,
)
"""unitree_mujoco's simulate_python (G1 29-DoF): crc, tick and mode_machine 0, ~200 Hz, no motion
switcher, and the PD torque computed once per LowCmd_ on state that updates every 5 ms and then held.
Its physics starts with its first state and applies no torque until the first LowCmd_: a limp G1
on the seated scene (sim/unitree_scene.py) tilts 16° in 0.5 s and falls off the chair within 2 s,
so pre-flight is short (0.05 s of stream check, no switcher: the first command lands within
~0.1 s of the physics start; after 0.2 s limp their G1 has rolled ~15° on its pelvis mesh,
for good) and g1run is best started first. Damping with a
held torque rings above kd ≈ 1.5 (the wrists, the lightest joints): kd 8 saturates 19 of 29
motors at up to 31 rad/s, kd 2 still 8 motors at 21 rad/s, kd 1.5 / 1 / 0.5 none, under 1.5 rad/s
(README, "Dry run with unitree_mujoco"). kd 1 leaves a margin."""

PROFILES: dict[str, RobotProfile] = {p.name: p for p in (ROBOT, UNITREE_MUJOCO)}


def crc_acceptable(rec: Record, profile: RobotProfile) -> bool:
    """Whether a decoded LowState_ may be used: a matching CRC, or crc 0 where the profile allows it."""
    return bool(rec.crc_ok) or (profile.accept_zero_crc and int(rec["crc"]) == 0)


def content_key(rec: Record) -> bytes:
    """What must change for a state to be fresh by content: motor states and the pelvis IMU."""
    return rec["motor_state"].tobytes() + rec["imu_state"].tobytes()


def _is_loopback(iface: str) -> bool:
    if iface == "lo":
        return True
    try:  # ARPHRD_LOOPBACK
        return Path(f"/sys/class/net/{iface}/type").read_text().strip() == "772"
    except OSError:
        return False


def check_peer_wire(profile: RobotProfile, *, transport: str, iface: str | None, domain: int | None) -> None:
    """ValueError unless a relaxed profile runs over DDS on a loopback interface, off domain 0."""
    if profile.is_robot:
        return
    where = f"--robot-profile {profile.name}"
    if transport != "dds":
        raise ValueError(f"{where} is for a simulator over DDS on loopback; got --transport {transport}")
    if iface is None or not _is_loopback(iface):
        raise ValueError(
            f"{where} relaxes the robot's checks: only on a loopback interface (--iface lo), "
            f"got --iface {iface}; a real G1 needs no profile"
        )
    if domain is None or domain == 0:
        raise ValueError(
            f"{where} needs the simulator's DDS domain (--domain 1 for unitree_mujoco), never 0 "
            f"(the robot's); got --domain {domain if domain is not None else '(default 0)'}"
        )
