"""The real-time control loop: state bytes → observation → policy → safety → command bytes.

The loop knows a `Transport`, a loaded policy and its inputs — never whether the other end is a
G1 or the MuJoCo mirror. Timing:

- Control ticks (50 Hz) run on absolute deadlines. Each tick opens a short window around its
  deadline and fires on the first *fresh* LowState_ arriving inside it (or at the window's end),
  so the command is computed from a state that is at most a window old (state→command latency is
  compute time, not polling time) while the period stays locked to the deadlines.
- Between control ticks the latest command is re-sent at `send_rate_hz` (default 500 Hz) with the
  live `mode_machine`, as the robot expects a steady command stream.
- Missed deadlines are counted and skipped, never caught up in a burst.
- Lockstep (evaluation against the mirror): publish, then wait for the state that answers it;
  time is the simulated time of the control ticks, and nothing sleeps.

Safety is independent of the policy and runs every control tick: CRC-bad states are dropped and
counted; staleness is judged by how many control ticks the loop really ran without a fresh state
(so the loop's own stall never looks like a dead robot); NaN/inf anywhere, excessive tilt, or an
exception → DAMPING in the same tick. An exception is recorded and re-raised after damping has
been sent — never swallowed.
"""

from __future__ import annotations

import logging
import queue
import time
import traceback
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from firmware_msgs import g1_joints as gj
from firmware_msgs import remote as remote_bytes
from firmware_msgs.codec import IMUSTATE, LowCmdEncoder, WireFormatError, decode_lowstate, lowstate_tick
from firmware_msgs.remote import Key, KeyEdges, RemoteState
from g1runtime.runtime.commands import CommandSource
from g1runtime.runtime.cycle import DeadlineSchedule, Stats
from g1runtime.geometry.rotations import projected_gravity, tilt_of_gravity, tilt_scalar
from g1runtime.runtime.observations import ObservationBuilder, Proprioception, TermContext
from g1runtime.policy import LoadedPolicy
from g1runtime.runtime.safety import SafetyConfig, TargetBounds, all_finite, bound_gains, clamp_targets
from g1runtime.runtime.state_machine import Event, State, StateMachine, StateMachineConfig
from g1runtime.transport.base import Topic, Transport

log = logging.getLogger(__name__)

REMOTE_EVENTS: dict[Key, Event] = {
    Key.START: Event.START,
    Key.A: Event.ENGAGE,
    Key.B: Event.DISENGAGE,
    Key.SELECT: Event.ESTOP,
}
"""Unitree remote buttons (edge-triggered): start ramps in, A engages, B holds, select damps."""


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
    state_machine: StateMachineConfig = field(default_factory=StateMachineConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self):
        if self.duration_s is not None and self.duration_s <= 0:
            raise ValueError("duration_s must be positive")
        if not 10.0 <= self.send_rate_hz <= 2000.0:
            raise ValueError("send_rate_hz must be in [10, 2000]")
        if not 0.0 <= self.state_window_s <= 0.005:
            raise ValueError("state_window_s must be in [0, 5 ms]")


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


class LoopError(RuntimeError):
    """The loop could not start (no state, bad state) — nothing unsafe was sent."""


@dataclass
class _Measured:
    """The latest valid robot state, decoded."""

    q: np.ndarray
    """(29,) float32 views, motor order."""
    dq: np.ndarray
    tau: np.ndarray
    pelvis_quat: np.ndarray
    pelvis_gyro: np.ndarray
    mode_machine: int
    remote: RemoteState
    t_recv_ns: int
    seq: int = 0
    """Transport seq of the sample it was decoded from."""


def _decode_state(data: bytes, t_recv_ns: int) -> _Measured | None:
    """Views into a freshly decoded record (each decode owns its buffer, so views stay valid)."""
    rec = decode_lowstate(data)
    if not rec.crc_ok:
        return None
    motors, imu = rec["motor_state"], rec["imu_state"]
    n = gj.NUM_JOINTS
    return _Measured(
        q=motors["q"][:n],
        dq=motors["dq"][:n],
        tau=motors["tau_est"][:n],
        pelvis_quat=imu["quaternion"],
        pelvis_gyro=imu["gyroscope"],
        mode_machine=int(rec["mode_machine"]),
        remote=remote_bytes.decode(rec["wireless_remote"].tobytes()),
        t_recv_ns=t_recv_ns,
    )


class ControlLoop:
    """Runs one session: PASSIVE → … → EXIT. Create, `run()`, read `summary()`."""

    def __init__(
        self,
        *,
        transport: Transport,
        policy: LoadedPolicy,
        commands: CommandSource,
        config: LoopConfig = LoopConfig(),
        hooks: tuple[Callable[[TickRecord], None], ...] = (),
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.transport = transport
        self.policy = policy
        self.spec = policy.spec
        self.commands = commands
        self.config = config
        self.hooks = hooks
        self._clock, self._sleep = clock, sleep
        self.sm = StateMachine(config.state_machine)
        self.events: queue.SimpleQueue[tuple[Event, str]] = queue.SimpleQueue()
        """Thread-safe: keyboard threads and signal handlers put (event, reason) here."""
        spec = self.spec
        self._obs = ObservationBuilder(
            spec.terms,
            TermContext(
                joint_index=spec.joint_index,
                default_q=spec.default_q,
                ang_vel_source=spec.ang_vel_source,
                gravity_source=spec.gravity_source,
            ),
        )
        self._encoder = LowCmdEncoder()
        self._bounds = TargetBounds.of(config.safety, spec.control_period_s)
        self._needs_torso_imu = spec.needs_torso_imu
        self._edges = KeyEdges()
        n = gj.NUM_JOINTS
        self._q_target = np.zeros(n)
        self._kp = np.zeros(n)
        self._kd = np.full(n, config.safety.passive_kd)
        self._zeros = np.zeros(n)
        self._last_action = np.zeros(spec.n_actions, dtype=np.float32)
        self._command = np.zeros(3)
        self._blend_from = np.zeros(n)
        self._measured: _Measured | None = None
        self._torso: tuple[np.ndarray, np.ndarray] | None = None
        self._torso_seq = 0
        self._tick_inputs: dict = {}
        """What the current tick consumed and decided beyond the loop's state (for `TickRecord`)."""
        self._seen_state_seq = 0
        self._seen_imu_seq = 0
        self._stale_ticks = 0
        self._stale_imu_ticks = 0
        self._t0 = 0.0
        self._hold_since: float | None = None
        self._last_tick_start: float | None = None
        self._error: BaseException | None = None
        # Counters and statistics for the summary.
        self.ticks = 0
        self.sends = 0
        self.crc_rejected = 0
        self.decode_errors = 0
        self.faults: list[Fault] = []
        self.clamp_counts = {"joint_limit": 0, "effort": 0, "step": 0}
        self.period_err = Stats()
        self.compute = Stats()
        self.inference = Stats()
        self.latency = Stats()
        self._schedule: DeadlineSchedule | None = None
        self.max_tilt_rad = 0.0
        self.duration_s = 0.0

    # ----------------------------------------------------------------------------------- inputs
    def _take_state(self) -> bool:
        """Consume a new LowState_ if one arrived; returns whether it was fresh and valid."""
        sample = self.transport.latest(Topic.LOWSTATE)
        if sample is None or sample.seq == self._seen_state_seq:
            return False
        self._seen_state_seq = sample.seq
        try:
            measured = _decode_state(sample.data, sample.t_recv_ns)
        except WireFormatError as exc:
            self.decode_errors += 1
            log.warning("dropped LowState_: %s", exc)
            return False
        if measured is None:
            self.crc_rejected += 1
            if self.crc_rejected in (1, 10, 100, 1000) or self.crc_rejected % 10000 == 0:
                log.warning("dropped LowState_ with a bad CRC (%d so far)", self.crc_rejected)
            return False
        measured.seq = sample.seq
        self._measured = measured
        return True

    def _take_torso_imu(self) -> bool:
        sample = self.transport.latest(Topic.SECONDARY_IMU)
        if sample is None or sample.seq == self._seen_imu_seq:
            return False
        self._seen_imu_seq = sample.seq
        try:
            rec = IMUSTATE.decode(sample.data)
        except WireFormatError as exc:
            self.decode_errors += 1
            log.warning("dropped IMUState_: %s", exc)
            return False
        self._torso = (rec["quaternion"], rec["gyroscope"])
        self._torso_seq = sample.seq
        return True

    def _fault(self, t: float, kind: str, detail: str) -> None:
        """Record a fault and go to DAMPING; a condition that persists is recorded once."""
        if self.sm.state in (State.DAMPING, State.EXIT) and any(f.kind == kind for f in self.faults):
            return
        self.faults.append(Fault(t, kind, detail))
        log.error("fault at %.3f s: %s (%s)", t, kind, detail)
        self.sm.handle(Event.FAULT, t, f"{kind}: {detail}")

    # ----------------------------------------------------------------------------- the control
    def _events(self, t: float, fresh: bool) -> None:
        if fresh and self._measured is not None:
            for key in Key(self._edges.update(self._measured.remote.keys)):
                if key in REMOTE_EVENTS:
                    self.sm.handle(REMOTE_EVENTS[key], t, f"remote {key.name}")
        while True:
            try:
                event, reason = self.events.get_nowait()
            except queue.Empty:
                break
            self.sm.handle(event, t, reason)
            self._tick_inputs["events"] += ((event.value, reason),)
        cfg = self.config
        if cfg.duration_s is not None and t >= cfg.duration_s and not self.sm.stopping:
            self.sm.handle(Event.EXIT, t, f"duration {cfg.duration_s:g} s reached")
        if cfg.autostart:
            if self.sm.state is State.PASSIVE and not self.sm.stopping:
                self.sm.handle(Event.START, t, "autostart")
            if self.sm.state is State.HOLD and not self.sm.stopping:
                self._hold_since = self._hold_since if self._hold_since is not None else t
                if t - self._hold_since >= cfg.autostart_hold_s:
                    self.sm.handle(Event.ENGAGE, t, "autostart")
            else:
                self._hold_since = None

    def _safety_checks(self, t: float, fresh: bool, fresh_imu: bool) -> None:
        m, cfg = self._measured, self.config.safety
        self._stale_ticks = 0 if fresh else self._stale_ticks + 1
        if self._stale_ticks >= cfg.stale_control_periods:
            self._fault(t, "stale_state", f"no fresh LowState_ for {self._stale_ticks} control ticks")
        if self._needs_torso_imu:
            self._stale_imu_ticks = 0 if fresh_imu else self._stale_imu_ticks + 1
            if self._stale_imu_ticks >= cfg.stale_control_periods:
                self._fault(t, "stale_torso_imu", f"no fresh rt/secondary_imu for {self._stale_imu_ticks} control ticks")
        if m is None:
            return
        if not all_finite(m.q, m.dq, m.pelvis_quat, m.pelvis_gyro):
            self._fault(t, "nan_state", "non-finite value in LowState_")
            return
        tilt = tilt_scalar(m.pelvis_quat)  # scalar maths: ~1 µs every tick, the array path ~10
        self.max_tilt_rad = max(self.max_tilt_rad, tilt)
        if tilt > cfg.max_tilt_rad:
            self._fault(t, "tilt", f"pelvis tilt {np.degrees(tilt):.1f}° > {np.degrees(cfg.max_tilt_rad):.1f}°")

    def _on_enter(self, state: State) -> None:
        """Capture what a newly entered state blends from."""
        if state is State.RAMP:
            self._blend_from = self._measured.q.astype(np.float64)
            self._q_target = self._measured.q.astype(np.float64)
        elif state is State.HOLD:
            self._blend_from = self._q_target.copy()
        elif state is State.POLICY:
            self._obs.reset()
            self._last_action[:] = 0.0

    def _policy_targets(self, blend: float) -> np.ndarray | None:
        m, spec = self._measured, self.spec
        torso_quat, torso_gyro = self._torso if self._torso is not None else (None, None)
        proprio = Proprioception(
            q=m.q, dq=m.dq, pelvis_quat=m.pelvis_quat, pelvis_gyro=m.pelvis_gyro,
            torso_quat=torso_quat, torso_gyro=torso_gyro,
        )
        obs = self._obs.build(proprio, self._last_action, self._command)
        if not all_finite(obs):
            return None
        t_inf = time.perf_counter()
        action = self.policy.actor(obs)
        self.inference.add(time.perf_counter() - t_inf)
        if not all_finite(action) or np.max(np.abs(action)) > self.config.safety.max_abs_action:
            return None
        self._last_action[:] = action
        self._tick_inputs["obs"], self._tick_inputs["action"] = obs.copy(), action.copy()
        return spec.motor_targets(action, blend)

    def _control_tick(self, t: float, fresh: bool) -> None:
        """One 50 Hz step: inputs, faults, state machine, targets, safety. Sets the command."""
        self._tick_inputs = {"events": (), "faults_before": len(self.faults), "clamps": (0, 0, 0)}
        fresh_imu = self._tick_inputs["imu_fresh"] = self._take_torso_imu()
        entered_with = len(self.sm.transitions)
        self._safety_checks(t, fresh, fresh_imu)
        self._events(t, fresh)
        self.sm.update(t)
        m, spec, cfg = self._measured, self.spec, self.config.safety
        wanted = self.commands.command(t, m.remote)
        self._tick_inputs["wanted"] = np.array(wanted, dtype=np.float64)
        self._command = spec.commands.clamp(wanted) if all_finite(wanted) else np.zeros(3)
        if len(self.sm.transitions) != entered_with:
            self._on_enter(self.sm.state)
        state, progress = self.sm.state, self.sm.progress(t)
        kp_spec, kd_spec = spec.kp_motor, spec.kd_motor
        if state is State.POLICY:
            target = self._policy_targets(progress)
            if target is None:
                self._fault(t, "nan_action", "non-finite observation or action, or |action| beyond bound")
                state = self.sm.state
            kp, kd = kp_spec, kd_spec
        if state is State.RAMP:
            target = self._blend_from + progress * (spec.default_q_motor - self._blend_from)
            kp = progress * kp_spec
            kd = cfg.passive_kd + progress * (kd_spec - cfg.passive_kd)
        elif state is State.HOLD:
            target = self._blend_from + progress * (spec.default_q_motor - self._blend_from)
            kp, kd = kp_spec, kd_spec
        elif state is not State.POLICY:  # PASSIVE, DAMPING, EXIT: no stiffness, only damping
            target = m.q.astype(np.float64)
            kp = self._zeros
            kd = np.full(gj.NUM_JOINTS, cfg.passive_kd if state is State.PASSIVE else cfg.damping_kd)
        if state in (State.RAMP, State.HOLD, State.POLICY):
            kp, kd = bound_gains(kp, kd, kp_spec, np.maximum(kd_spec, cfg.passive_kd))
            target, report = clamp_targets(
                target, q_measured=m.q, q_previous_target=self._q_target, kp=kp, bounds=self._bounds
            )
            self.clamp_counts["joint_limit"] += report.joint_limit
            self.clamp_counts["effort"] += report.effort
            self.clamp_counts["step"] += report.step
            self._tick_inputs["clamps"] = (report.joint_limit, report.effort, report.step)
        self._q_target, self._kp, self._kd = target, kp, kd

    def _encode(self) -> bytes:
        """The current command as LowCmd_ bytes: all 29 motors enabled, live mode_machine, CRC."""
        return self._encoder.encode(
            q=self._q_target, dq=self._zeros, tau=self._zeros, kp=self._kp, kd=self._kd,
            mode=1, mode_machine=self._measured.mode_machine,
        )

    def _send(self) -> None:
        if self._measured is None:
            return
        self.transport.publish(Topic.LOWCMD, self._encode())
        self.sends += 1

    # ---------------------------------------------------------------------------------- running
    def _wait_first_state(self) -> None:
        deadline = self._clock() + self.config.first_state_timeout_s
        while self._clock() < deadline:
            remaining = deadline - self._clock()
            sample = self.transport.wait_newer(Topic.LOWSTATE, self._seen_state_seq, min(remaining, 0.1))
            if sample is not None and self._take_state():
                if not all_finite(self._measured.q, self._measured.dq, self._measured.pelvis_quat):
                    raise LoopError("the first LowState_ holds non-finite values; nothing was sent")
                self._wait_first_torso_imu(deadline)
                return
        raise LoopError(
            f"no valid LowState_ within {self.config.first_state_timeout_s:g} s on {Topic.LOWSTATE.value} "
            f"(CRC-rejected: {self.crc_rejected}); check the interface, the domain id and that the robot "
            "or mirror is running; nothing was sent"
        )

    def _wait_first_torso_imu(self, deadline: float) -> None:
        if not self._needs_torso_imu:
            return
        while self._clock() < deadline:
            sample = self.transport.wait_newer(Topic.SECONDARY_IMU, self._seen_imu_seq, min(deadline - self._clock(), 0.1))
            if sample is not None and self._take_torso_imu():
                return
        raise LoopError(
            f"the policy observes the torso IMU (angular_velocity_source = \"torso\") but nothing arrived on "
            f"{Topic.SECONDARY_IMU.value} within {self.config.first_state_timeout_s:g} s; if this robot does not "
            "publish it, set angular_velocity_source = \"torso_from_pelvis\" in the policy spec (the same "
            "quantity, computed from the pelvis IMU and the waist joints); nothing was sent"
        )

    def _tick(self, t: float, fresh: bool, t_start: float) -> None:
        """Control tick + publish. `compute` spans state decode → … → encoded command (no I/O)."""
        self._control_tick(t, fresh)
        data = self._encode()
        t_end = time.perf_counter()
        self.compute.add(t_end - t_start)
        self.transport.publish(Topic.LOWCMD, data)
        self.sends += 1
        if fresh:
            self.latency.add((time.monotonic_ns() - self._measured.t_recv_ns) / 1e9)
        self.ticks += 1
        self._emit(t, t_start, t_end, fresh)

    def _emit(self, t: float, t_start: float, t_end: float, fresh: bool = False) -> None:
        if not self.hooks or self._measured is None:
            return
        m, inputs = self._measured, self._tick_inputs
        gravity = projected_gravity(m.pelvis_quat)
        record = TickRecord(
            t=t,
            state=self.sm.state.value,
            q=m.q.astype(np.float64),
            dq=m.dq.copy(),
            tau_est=m.tau.copy(),
            q_target=self._q_target.copy(),
            command=self._command.copy(),
            gravity=gravity,
            tilt_rad=float(tilt_of_gravity(gravity)),
            period_err_us=self.period_err.last * 1e6,
            compute_us=(t_end - t_start) * 1e6,
            inference_us=self.inference.last * 1e6,
            faults=len(self.faults),
            fresh=fresh,
            state_seq=self._seen_state_seq,
            measured_seq=m.seq,
            imu_seq=self._seen_imu_seq,
            torso_seq=self._torso_seq if self._torso is not None else 0,
            imu_fresh=inputs.get("imu_fresh", False),
            wanted=inputs.get("wanted"),
            events=inputs.get("events", ()),
            obs=inputs.get("obs"),
            action=inputs.get("action"),
            kp=np.array(self._kp, dtype=np.float64),
            kd=np.array(self._kd, dtype=np.float64),
            clamps=inputs.get("clamps", (0, 0, 0)),
            new_faults=tuple(self.faults[inputs.get("faults_before", len(self.faults)):]),
        )
        for hook in self.hooks:
            hook(record)

    def run(self) -> None:
        """Run until EXIT. Raises LoopError if it cannot start; re-raises a tick's exception at the end."""
        self._wait_first_state()
        try:
            if self.config.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self._finish()
        if self._error is not None:
            raise self._error

    def _guarded_tick(self, t: float, fresh: bool, t_start: float) -> None:
        try:
            self._tick(t, fresh, t_start)
        except Exception as exc:  # never swallowed: recorded, damped, re-raised after the loop
            if self._error is None:
                self._error = exc
            log.error("exception in control tick:\n%s", traceback.format_exc())
            self.faults.append(Fault(t, "exception", f"{type(exc).__name__}: {exc}"))
            self.sm.handle(Event.FAULT, t, f"exception: {type(exc).__name__}")
            self.sm.handle(Event.EXIT, t, "exception")
            self._damp_now()

    def _damp_now(self) -> None:
        m = self._measured
        self._q_target = m.q.astype(np.float64) if m is not None else self._q_target
        self._kp, self._kd = self._zeros, np.full(gj.NUM_JOINTS, self.config.safety.damping_kd)
        try:
            self._send()
        except Exception:  # the transport itself failed; nothing more can be sent
            log.exception("could not send damping")

    def _run_realtime(self) -> None:
        period = self.spec.control_period_s
        send_period = 1.0 / self.config.send_rate_hz
        window = self.config.state_window_s
        self._t0 = self._clock()
        schedule = DeadlineSchedule(period, self._t0)
        self._schedule = schedule
        next_send = self._t0
        while not self.sm.finished:
            deadline = schedule.deadline
            # Re-send the latest command until the state window of the next control tick opens.
            while True:
                now = self._clock()
                opens = deadline - window
                if now >= opens:
                    break
                if now >= next_send:
                    self._send()
                    next_send += send_period
                    if next_send < now:
                        next_send = now + send_period
                    continue
                self._sleep(max(min(next_send, opens) - now, 0.0))
            # Fire on the first fresh state inside the window, or at its end.
            seq_at_open = self.transport.latest(Topic.LOWSTATE)
            seq_at_open = seq_at_open.seq if seq_at_open is not None else 0
            remaining = deadline + window - self._clock()
            if remaining > 0:
                self.transport.wait_newer(Topic.LOWSTATE, seq_at_open, remaining)
            t_start = time.perf_counter()
            now = self._clock()
            if self._last_tick_start is not None:
                self.period_err.add((now - self._last_tick_start) - period)
            self._last_tick_start = now
            fresh = self._take_state()
            self._guarded_tick(now - self._t0, fresh, t_start)
            next_send = now + send_period
            schedule.advance(self._clock())
        self.duration_s = self._clock() - self._t0

    def _run_lockstep(self) -> None:
        period = self.spec.control_period_s
        k = 0
        while not self.sm.finished:
            t_start = time.perf_counter()
            fresh = self._take_state()
            tick_used = lowstate_tick(self.transport.latest(Topic.LOWSTATE).data)
            self._guarded_tick(k * period, fresh, t_start)
            k += 1
            if self.sm.finished:
                break
            if not self._await_answer(tick_used):
                log.error("lockstep: no state answered command %d within %.1f s", k, self.config.lockstep_timeout_s)
        self.duration_s = k * period

    def _await_answer(self, tick_used: int) -> bool:
        """Wait for the state that answers the last command: one whose robot tick has advanced.

        A state that arrives but carries the old tick (a robot re-sending its initial state until
        it hears from us) is not an answer; taking it would put two commands in flight and a
        keep-last-1 reader on the robot side would drop one.
        """
        deadline = self._clock() + self.config.lockstep_timeout_s
        seq = self._seen_state_seq
        while (remaining := deadline - self._clock()) > 0:
            sample = self.transport.wait_newer(Topic.LOWSTATE, seq, remaining)
            if sample is None:
                return False
            if len(sample.data) < 20 or lowstate_tick(sample.data) != tick_used:
                return True
            seq = sample.seq
        return False

    def _finish(self) -> None:
        """If the loop ended anywhere but EXIT (e.g. KeyboardInterrupt), leave the robot damped."""
        if self.sm.state is not State.EXIT:
            self._damp_now()

    # ----------------------------------------------------------------------------- offline replay
    def start(self) -> None:
        """Take the first state as `run` does, without running: for a driver that calls `step`."""
        self._wait_first_state()

    def step(self, t: float) -> None:
        """One control tick at loop time `t` on what the transport holds now (`g1replay`).

        The same path as `run`'s ticks (state, safety, state machine, policy, clamps, encode,
        publish, hooks); an exception is recorded and damped as there, and kept in `error`.
        """
        fresh = self._take_state()
        self._guarded_tick(t, fresh, time.perf_counter())

    @property
    def error(self) -> BaseException | None:
        """The first exception a tick raised (re-raised by `run` at its end)."""
        return self._error

    # ---------------------------------------------------------------------------------- summary
    @property
    def missed_deadlines(self) -> int:
        return self._schedule.missed if self._schedule is not None else 0

    def summary(self) -> dict:
        """The run summary (`--summary PATH.json`)."""
        period = self.period_err.summary_us()
        return {
            "policy": self.spec.name,
            "ticks": self.ticks,
            "sends": self.sends,
            "duration_s": round(self.duration_s, 3),
            "final_state": self.sm.state.value,
            "transitions": [tr.as_dict() for tr in self.sm.transitions],
            "faults": [f.as_dict() for f in self.faults],
            "loop": {
                "period_err_p50_us": period["p50"],
                "period_err_p99_us": period["p99"],
                "period_err_max_us": period["max"],
                "missed_deadlines": self.missed_deadlines,
                "lockstep": self.config.lockstep,
            },
            "tick_compute_us": self.compute.summary_us(),
            "inference_us": self.inference.summary_us(("p50", "p99")),
            "state_to_command_us": self.latency.summary_us(),
            "crc_rejected": self.crc_rejected,
            "decode_errors": self.decode_errors,
            "clamped_joint_ticks": dict(self.clamp_counts),
            "max_tilt_deg": round(float(np.degrees(self.max_tilt_rad)), 2),
        }
