"""What a control loop is configured with and what it reports: config, faults, tick records.

Apart from `loop.py` so that the loop's consumers (telemetry, the recorder, replay, the CLI) and
the loop itself share these types without the loop's machinery.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from g1runtime.geometry.rotations import projected_gravity, tilt_of_gravity
from g1runtime.runtime.hot_path import HotPath
from g1runtime.runtime.intake import Measured, StateIntake
from g1runtime.runtime.plausibility import PlausibilityLimits
from g1runtime.runtime.robot_profile import ROBOT, RobotProfile
from g1runtime.runtime.safety import SafetyConfig
from g1runtime.runtime.settle import SettleConfig
from g1runtime.runtime.state_machine import State, StateMachineConfig
from g1runtime.system import rt


@dataclass(frozen=True, kw_only=True)
class LoopConfig:
    """How the loop runs."""

    duration_s: float | None = None
    """Stop (orderly) after this long; None runs until an exit event."""
    send_rate_hz: float = 500.0
    """LowCmd_ re-send rate; a multiple of the control rate is not required."""
    state_window_s: float = 0.001
    """A control tick fires on a fresh state arriving within ± this of its deadline."""
    lockstep: bool = False
    """Evaluation mode: one command, one answering state, simulated time."""
    lockstep_timeout_s: float = 2.0
    first_state_timeout_s: float = 5.0
    """How long to wait for the first valid LowState_ before giving up."""
    autostart: bool = False
    """Start the ramp at once and engage the policy `autostart_hold_s` after reaching HOLD."""
    autostart_hold_s: float = 1.0
    exit_on_fault: bool = False
    """End the run (after `damping_exit_s` of damping) on the first fault: unattended runs."""
    rearm_s: float = 1.0
    """Fresh, plausible state needed (in control ticks the loop ran) before an operator may re-arm."""
    final_damping_s: float = 0.25
    """Damping sent at an abnormal end (exception, `abort()`), real time only."""
    estop_timeout_s: float = 0.5
    """With a remote e-stop: no keep-alive across this long of control ticks → DAMPING."""
    realtime: rt.RealtimeConfig = field(default_factory=rt.RealtimeConfig)
    """Scheduling aids of the real-time loop (spin, rehearsal, affinity, SCHED_FIFO); off by default."""
    state_machine: StateMachineConfig = field(default_factory=StateMachineConfig)
    settle: SettleConfig = field(default_factory=SettleConfig)
    """How an operator stop of a driven robot brings the chair to rest before the hold."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plausibility: PlausibilityLimits = field(default_factory=PlausibilityLimits)
    robot_profile: RobotProfile = ROBOT
    """The robot, or a named simulator peer whose stream differs (zero CRC, no tick): `robot_profile`."""

    def __post_init__(self):
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError("duration_s must be a positive, finite number of seconds")
        if not 10.0 <= self.send_rate_hz <= 2000.0:
            raise ValueError("send_rate_hz must be in [10, 2000]")
        if not 0.0 <= self.state_window_s <= 0.005:
            raise ValueError("state_window_s must be in [0, 5 ms]")
        if not 0.0 <= self.rearm_s <= 60.0 or not 0.0 <= self.final_damping_s <= 5.0:
            raise ValueError("rearm_s must be in [0, 60] s and final_damping_s in [0, 5] s")
        if not 0.05 <= self.estop_timeout_s <= 10.0:
            raise ValueError("estop_timeout_s must be in [0.05, 10] s")


@dataclass(frozen=True, slots=True)
class Fault:
    t: float
    kind: str
    detail: str

    def as_dict(self) -> dict:
        return {"t": round(self.t, 4), "kind": self.kind, "detail": self.detail}


@dataclass(frozen=True, slots=True)
class TickRecord:
    """What one control tick saw and did (for telemetry; arrays are copies, motor order)."""

    t: float
    state: str
    q: np.ndarray
    dq: np.ndarray
    tau_est: np.ndarray
    q_target: np.ndarray
    command: np.ndarray
    gravity: np.ndarray
    tilt_rad: float
    period_err_us: float
    compute_us: float
    inference_us: float
    faults: int
    mode_machine: int = 0
    """LowState_.mode_machine of the state this tick used (the command echoes it)."""
    # What the tick consumed and decided, for the recorder (`g1runtime.record`) and offline replay.
    fresh: bool = False
    """Whether this tick took a new valid LowState_."""
    state_seq: int = 0
    """Transport seq of the last LowState_ the loop consumed (valid or not)."""
    measured_seq: int = 0
    """Transport seq of the LowState_ the tick's measured state came from."""
    imu_seq: int = 0
    """Transport seq of the last rt/secondary_imu sample consumed (0: none yet)."""
    torso_seq: int = 0
    """Transport seq of the torso IMU sample in use (0: none)."""
    imu_fresh: bool = False
    """Whether this tick took a new valid torso IMU sample."""
    wanted: np.ndarray | None = None
    """(3,) the command source's [vx, vy, wz] before clamping to the policy's ranges."""
    events: tuple[tuple[str, str], ...] = ()
    """Operator events (event value, reason) taken from `ControlLoop.events` this tick."""
    obs: np.ndarray | None = None
    """(obs_width,) float32 observation, when the policy ran this tick."""
    action: np.ndarray | None = None
    """(n_actions,) float32 raw policy output, when the policy ran this tick."""
    kp: np.ndarray | None = None
    """(29,) gains sent, motor order."""
    kd: np.ndarray | None = None
    clamps: tuple[int, int, int] = (0, 0, 0)
    """Joints changed this tick by the joint-limit, effort and step clamps."""
    new_faults: tuple[Fault, ...] = ()
    """Faults raised in this tick."""
    stops: tuple[dict, ...] = ()
    """Stops of a driven robot that began or ended in this tick (`ControlLoop.stops` entries, copied)."""


@dataclass(slots=True)
class TickInputs:
    """What one control tick consumed and decided beyond the loop's own state: the part of its
    `TickRecord` that only the tick knows (a new one every tick)."""

    faults_before: int
    """How many faults there were when the tick began (the record carries the new ones)."""
    imu_fresh: bool = False
    events: tuple[tuple[str, str], ...] = ()
    wanted: np.ndarray | None = None
    obs: np.ndarray | None = None
    action: np.ndarray | None = None
    clamps: tuple[int, int, int] = (0, 0, 0)
    stops: tuple[dict, ...] = ()


class LoopError(RuntimeError):
    """The loop could not start (no state, bad state) — nothing unsafe was sent."""


FAULT_HINTS: dict[str, str] = {
    "stale_state": "--stale-periods",
    "stale_torso_imu": "--stale-periods",
    "tilt": "--max-tilt-deg",
    "action_bound": "[policy] max_abs_action in the policy spec",
    "estop_lapsed": "--estop-timeout-s",
}
"""Fault kind → what tunes it (named in the fault's log line)."""


def _with_hint(kind: str, detail: str) -> str:
    hint = FAULT_HINTS.get(kind)
    return f"{detail}; tune with {hint}" if hint else detail


def tick_record(
    t: float,
    *,
    state: State,
    measured: Measured,
    inputs: TickInputs,
    intake: StateIntake,
    path: HotPath,
    compute_us: float,
    period_err_us: float,
    inference_us: float,
    faults: list[Fault],
    fresh: bool,
) -> TickRecord:
    """The record of a tick that just ran (copies: the loop reuses its buffers)."""
    m = measured
    gravity = projected_gravity(m.pelvis_quat)
    return TickRecord(
        t=t,
        state=state.value,
        q=m.q.astype(np.float64),
        dq=m.dq.copy(),
        tau_est=m.tau.copy(),
        q_target=np.array(path.q_target, dtype=np.float64),
        command=np.array(path.command, dtype=np.float64),
        gravity=gravity,
        tilt_rad=float(tilt_of_gravity(gravity)),
        period_err_us=period_err_us,
        compute_us=compute_us,
        inference_us=inference_us,
        faults=len(faults),
        mode_machine=m.mode_machine,
        fresh=fresh,
        state_seq=intake.seen_state_seq,
        measured_seq=m.seq,
        imu_seq=intake.seen_imu_seq,
        torso_seq=intake.torso_seq if intake.torso is not None else 0,
        imu_fresh=inputs.imu_fresh,
        wanted=inputs.wanted,
        events=inputs.events,
        obs=inputs.obs,
        action=inputs.action,
        kp=np.array(path.kp, dtype=np.float64),
        kd=np.array(path.kd, dtype=np.float64),
        clamps=inputs.clamps,
        new_faults=tuple(faults[inputs.faults_before :]),
        stops=inputs.stops,
    )
