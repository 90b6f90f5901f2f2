"""What the mirror is configured with (`MirrorConfig`) and what it reports (`MirrorStats`: its
counters, its status line)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from g1runtime.mirror.peer_profile import ROBOT_QUIRKS, PeerQuirks
from g1runtime.mirror.virtual_remote import parse_remote_script
from g1runtime.sim.battery import BatteryConfig
from g1runtime.sim.model import CONTROL_DECIMATION, POSES

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class MirrorConfig:
    """How the mirror runs and what robot it pretends to be."""

    state_rate_hz: float = 500.0
    """LowState_ and torso IMU rate in real-time mode (the G1: 500 Hz)."""
    bms_rate_hz: float = 10.0
    """BmsState_ rate, by simulated time (a real G1 is reported at ~10 Hz)."""
    truth_rate_hz: float = 50.0
    """Truth_ rate in real-time mode; lockstep publishes one per command."""
    mode_machine: int = 5
    """What LowState_.mode_machine reports; LowCmd_ carrying another value is ignored (29-DoF G1: 5)."""
    lockstep: bool = False
    """One control period per LowCmd_ instead of wall-clock pacing (evaluation)."""
    control_decimation: int = CONTROL_DECIMATION
    """Physics steps per LowCmd_ in lockstep (4 × 5 ms = the 50 Hz policy period)."""
    pose: str = "seated"
    """Starting pose, a name from g1runtime.sim.model.POSES."""
    seed: int | None = None
    """Seed for the starting joint noise; None starts exactly in the pose."""
    joint_noise_rad: float = 0.02
    """± uniform noise on the starting joint positions when `seed` is given."""
    hold_start_pose: bool = True
    """Until the first accepted LowCmd_, the motors hold the start pose with mjlab's gains: the
    operator has sat the robot down. False starts limp (motors disabled), and a seated robot then
    slumps before a controller connects, as one in zero-torque mode would."""
    remote_script: str = ""
    """Scripted remote events, e.g. "start@1,A@3,select@10" (g1runtime.mirror.virtual_remote)."""
    builtin_mode: str = ""
    """Non-empty: a built-in motion mode owns the robot (CheckMode answers it, LowCmd_ is
    ignored) until the motion switcher's ReleaseMode. DDS only. "" = debug mode, as the runtime
    expects after the operator released the robot."""
    headless: bool = True
    """No viewer even if a display exists."""
    gamepad_device: str | None = None
    """Linux joystick device for the virtual remote (g1sim passes /dev/input/js0); None or absent =
    no gamepad. Off by default so an evaluation never picks up a gamepad lying on the desk."""
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    """Battery model constants (g1runtime.sim.battery)."""
    battery_cycles: int = 0
    """Charge cycles BmsState_ reports."""
    battery_period_s: float = 0.05
    """Simulated time between battery and motor-temperature updates (sampled, 20 Hz: cheap, and
    well above the bandwidth of seated motion)."""
    motor_thermal_resistance_k_per_w: float = 2.0
    """Winding-to-ambient thermal resistance of every motor (model, not measured)."""
    motor_thermal_time_constant_s: float = 300.0
    """Winding temperature time constant (model, not measured)."""
    log_every_s: float = 5.0
    """Wall time between status log lines."""
    stall_threshold_s: float = 0.05
    """A gap in the real-time loop longer than this counts as a stall."""
    lockstep_heartbeat_s: float = 0.2
    """Lockstep: re-publish the initial state this often until the first command arrives."""
    viewer_rate_hz: float = 30.0
    """How often the passive viewer is synced."""
    quirks: PeerQuirks = ROBOT_QUIRKS
    """How the wire differs from the G1's when the mirror plays another peer (g1runtime.mirror.peer_profile)."""

    def __post_init__(self) -> None:
        rates = {
            "state_rate_hz": self.state_rate_hz,
            "bms_rate_hz": self.bms_rate_hz,
            "truth_rate_hz": self.truth_rate_hz,
            "viewer_rate_hz": self.viewer_rate_hz,
        }
        bad = [f"{k}={v}" for k, v in rates.items() if not (math.isfinite(v) and 0 < v <= 10_000)]
        if bad:
            raise ValueError(f"MirrorConfig: {', '.join(bad)}; rates must be in (0, 10000] Hz")
        if (
            isinstance(self.mode_machine, bool)
            or not isinstance(self.mode_machine, int)
            or not 0 <= self.mode_machine <= 255
        ):
            raise ValueError(
                f"MirrorConfig.mode_machine={self.mode_machine!r}; expected an integer "
                f"0..255 (a 29-DoF G1 reports 5 or 6, a 23-DoF 4)"
            )
        if self.control_decimation < 1:
            raise ValueError(f"MirrorConfig.control_decimation={self.control_decimation}; expected >= 1")
        if self.pose not in POSES:
            raise ValueError(f"MirrorConfig.pose={self.pose!r}; expected one of {', '.join(POSES)}")
        positive = {
            "battery_period_s": self.battery_period_s,
            "log_every_s": self.log_every_s,
            "stall_threshold_s": self.stall_threshold_s,
            "lockstep_heartbeat_s": self.lockstep_heartbeat_s,
            "motor_thermal_resistance_k_per_w": self.motor_thermal_resistance_k_per_w,
            "motor_thermal_time_constant_s": self.motor_thermal_time_constant_s,
        }
        bad = [f"{k}={v}" for k, v in positive.items() if not (math.isfinite(v) and v > 0)]
        if not (math.isfinite(self.joint_noise_rad) and self.joint_noise_rad >= 0):
            bad.append(f"joint_noise_rad={self.joint_noise_rad}")
        if bad:
            raise ValueError(f"MirrorConfig: {', '.join(bad)}; expected positive numbers")
        parse_remote_script(self.remote_script)  # raises ValueError naming the bad item


@dataclass(frozen=True, kw_only=True)
class MirrorStats:
    """Counters and timing of one mirror, for tests and telemetry (a snapshot)."""

    sim_time_s: float
    """Physics time."""
    physics_steps: int
    wall_time_s: float
    """Wall time since start()."""
    real_time_factor: float
    """Simulated / wall time since start (≈ 1 in real-time mode)."""
    commands_received: int
    """LowCmd_ samples seen (every sample, whatever its fate)."""
    commands_applied: int
    """Accepted by the motor drivers (or identical to the running command)."""
    commands_malformed: int
    commands_bad_crc: int
    commands_ab_mode: int
    """mode_pr != 0."""
    commands_wrong_mode_machine: int
    commands_builtin_mode: int
    """Ignored because a built-in motion mode owned the robot."""
    commands_rejected: int
    """Rejected by the motor drivers (NaN/inf, bad mode, absurd gains or τ_ff)."""
    last_rejection: str | None
    states_published: int
    imu_published: int
    bms_published: int
    truth_published: int
    missed_state_deadlines: int
    """Real-time: state deadlines skipped (never sent late in a burst)."""
    stalls: int
    """Real-time: loop gaps longer than stall_threshold_s."""
    catchup_steps: int
    """Real-time: physics steps run beyond the one due (while catching up)."""
    divergences: int
    """MuJoCo blow-ups (the sim was reset to the start pose)."""
    lowcmd_writers: int = 0
    """rt/lowcmd writers heard now (a g1run session has two: its loop and its silent supervisor)."""
    lowcmd_controllers_max: int = 0
    """Most distinct controllers heard writing rt/lowcmd at once (more than 1: commands interleaved)."""


@dataclass(slots=True)
class MirrorCounts:
    """The mirror's running counters (what `MirrorStats` snapshots), shared with its command filter."""

    received: int = 0
    applied: int = 0
    malformed: int = 0
    bad_crc: int = 0
    ab_mode: int = 0
    wrong_mode_machine: int = 0
    builtin_mode: int = 0
    rejected: int = 0
    states: int = 0
    imu: int = 0
    bms: int = 0
    truth: int = 0
    missed: int = 0
    stalls: int = 0
    catchup: int = 0
    divergences: int = 0
    steps: int = 0


class StatusLog:
    """The mirror's status line, every `log_every_s`: rates over the interval since the previous line."""

    def __init__(self, counts: MirrorCounts, *, lockstep: bool, control_period_s: float):
        self._counts = counts
        self._lockstep = lockstep
        self._control_period_s = control_period_s
        self.busy_s = 0.0
        """Wall time spent stepping and publishing in the real-time loop."""
        self._mark = (0.0, 0.0, 0.0, 0, 0)
        """(wall, sim time, busy, states, missed) at the last status line."""

    def mark(self, wall_s: float, sim_time_s: float) -> None:
        """Start a new interval now."""
        c = self._counts
        self._mark = (wall_s, sim_time_s, self.busy_s, c.states, c.missed)

    def log(self, now: float, sim_time_s: float, *, final: bool = False, extra: str = "") -> None:
        """One status line; `extra` is appended (e.g. the rt/lowcmd writers heard)."""
        c = self._counts
        w0, s0, b0, st0, m0 = self._mark
        busy = self.busy_s
        wall = max(now - w0, 1e-9)
        sim_dt = sim_time_s - s0
        states = c.states - st0
        commands = (
            f"commands {c.applied} applied / {c.received} received, ignored: crc {c.bad_crc}, "
            f"mode_machine {c.wrong_mode_machine}, mode_pr {c.ab_mode}, built-in {c.builtin_mode}, "
            f"rejected {c.rejected}{extra}"
        )
        if self._lockstep:
            logger.info(
                "%smirror (lockstep): sim %.2f s, %.0f control steps/s (%.1f× real time), %s",
                "final: " if final else "",
                sim_time_s,
                sim_dt / wall / self._control_period_s,
                sim_dt / wall,
                commands,
            )
        else:
            load = (busy - b0) / wall
            capacity = sim_dt / (busy - b0) if busy > b0 else math.inf
            logger.info(
                "%smirror: sim %.1f s, real-time factor %.3f (load %.0f %%, ~%.0f× capacity), "
                "%.0f states/s, missed deadlines %d (+%d), stalls %d, %s",
                "final: " if final else "",
                sim_time_s,
                sim_dt / wall,
                100 * load,
                capacity,
                states / wall,
                c.missed,
                c.missed - m0,
                c.stalls,
                commands,
            )
        self.mark(now, sim_time_s)
