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

Safety is independent of the policy and runs every control tick. Every state passes the intake
(`intake.py`: CRC, robot tick, plausibility) before anything reads it; an implausible state, a
tick going backwards or a changed mode_machine → DAMPING in the same tick. Freshness means the
robot's tick advanced; staleness is judged by how many control ticks the loop really ran without a
fresh state (so the loop's own stall never looks like a dead robot). Non-finite or out-of-bound
actions, excessive tilt, a lapsed remote e-stop or an exception → DAMPING in the same tick.
Passive and damping frames are constant (q = dq = τ = kp = 0, kd > 0, the live mode_machine), so
nothing the robot measured can put a NaN on the wire; the encoder refuses non-finite values
anyway. An exception is recorded and re-raised after damping has been sent — never swallowed.
An abnormal end (exception, `abort()`) still sends `final_damping_s` of damping.

After a fault the loop stays in DAMPING. Only an explicit operator *start* (remote start, key r)
re-arms it (→ RAMP from the measured posture), and only once fresh, plausible state without any
active fault condition has flowed for `rearm_s`; `--autostart` never re-arms.

Why this module is long: what one control tick decides — faults and their hints, operator events,
re-arming, the remote e-stop, the state machine's actions, the hooks' record — reads as one story
over the loop's own counters; what could go has gone (pacing.py: when ticks run; loop_types.py:
config and records; intake.py: state checks; hot_path.py: the tick's numbers).
"""

from __future__ import annotations

import logging
import math
import queue
import time
import traceback
from collections.abc import Callable

import numpy as np

from firmware_msgs.remote import Key, KeyEdges, RemoteState
from g1runtime.geometry.rotations import projected_gravity, tilt_of_gravity, tilt_scalar
from g1runtime.policy import LoadedPolicy
from g1runtime.runtime.commands import CommandSource
from g1runtime.runtime.cycle import DeadlineSchedule, Stats
from g1runtime.runtime.estop import EstopSource
from g1runtime.runtime.guards import Guard
from g1runtime.runtime.hot_path import HOT_PATHS, make_hot_path
from g1runtime.runtime.intake import Measured, StateIntake
from g1runtime.runtime.loop_types import Fault, LoopConfig, LoopError, TickRecord, _with_hint
from g1runtime.runtime.pacing import Pacing
from g1runtime.runtime.plausibility import StateBounds
from g1runtime.runtime.safety import peak_abs
from g1runtime.runtime.settle import Settler
from g1runtime.runtime.state_machine import DRIVEN, Event, State, StateMachine
from g1runtime.system import rt
from g1runtime.transport.base import Topic, Transport

log = logging.getLogger(__name__)

__all__ = ["HOT_PATHS", "REMOTE_EVENTS", "ControlLoop", "Fault", "LoopConfig", "LoopError", "TickRecord"]

REMOTE_EVENTS: dict[Key, Event] = {
    Key.START: Event.START,
    Key.A: Event.ENGAGE,
    Key.B: Event.DISENGAGE,
    Key.SELECT: Event.ESTOP,
}
"""Unitree remote buttons (edge-triggered): start ramps in, A engages, B settles and holds (B again
while settling: damping), select damps at once."""


class ControlLoop(Pacing):
    """Runs one session: PASSIVE → … → EXIT. Create, `run()`, read `summary()`.

    What one tick does lives here; when ticks run (real time, lockstep, the final damping) in
    `pacing.Pacing`."""

    config: LoopConfig

    def __init__(
        self,
        *,
        transport: Transport,
        policy: LoadedPolicy,
        commands: CommandSource,
        config: LoopConfig = LoopConfig(),
        hooks: tuple[Callable[[TickRecord], None], ...] = (),
        estop: EstopSource | None = None,
        guards: tuple[Guard, ...] = (),
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.transport = transport
        self.policy = policy
        self.spec = policy.spec
        self.commands = commands
        self.config = config
        self.hooks = hooks
        self.estop = estop
        self.guards = guards
        """Checked every control tick (`g1runtime.runtime.guards`): a complaint → fault → DAMPING."""
        self._clock, self._sleep = clock, sleep
        self.sm = StateMachine(config.state_machine)
        self.events: queue.SimpleQueue[tuple[Event, str]] = queue.SimpleQueue()
        """Thread-safe: keyboard threads and signal handlers put (event, reason) here."""
        spec = self.spec
        self.intake = StateIntake(
            transport,
            StateBounds.of(config.plausibility),
            in_place=config.hot_path == "lean",
            profile=config.robot_profile,
        )
        self._path = make_hot_path(config.hot_path, policy, config.safety, self.intake)
        self._needs_torso_imu = spec.needs_torso_imu
        self._edges = KeyEdges()
        self._remote_seen: RemoteState | None = None
        self._tick_inputs: dict = {}
        """What the current tick consumed and decided beyond the loop's state (for `TickRecord`)."""
        self._frame: bytes | None = None
        """The encoded command of the latest control tick, re-sent between ticks."""
        self._command_clamped = False
        self._wanted: tuple[float, ...] = ()
        """The last command the source gave (as floats): an unchanged one is not clamped again."""
        self._stale_ticks = 0
        self._stale_imu_ticks = 0
        self._healthy_ticks = 0
        self._rearm_ticks = math.ceil(config.rearm_s / spec.control_period_s - 1e-9)
        self._estop_beats = 0
        self._estop_quiet_ticks = 0
        self._estop_lapse_ticks = math.ceil(config.estop_timeout_s / spec.control_period_s - 1e-9)
        self._start_refused_logged = False
        self._settler = Settler(config.settle, spec.control_period_s)
        self._transitions_seen = 0
        self.stops: list[dict] = []
        """Every stop of a driven robot: a settle (how it ended, how long) or a cut to damping."""
        self._t0 = 0.0
        self._t_last = 0.0
        self._hold_since: float | None = None
        self._last_tick_start: float | None = None
        self._error: BaseException | None = None
        self._abort_reason: str | None = None
        # Counters and statistics for the summary.
        self.ticks = 0
        self.sends = 0
        self.rehearsals = 0
        self.faults: list[Fault] = []
        self.clamp_counts = {"joint_limit": 0, "effort": 0, "step": 0}
        self.commands_clamped = 0
        self.max_abs_action = 0.0
        self.period_err = Stats()
        self.compute = Stats()
        self.inference = Stats()
        self.latency = Stats()
        self._schedule: DeadlineSchedule | None = None
        self.max_tilt_rad = 0.0
        self.duration_s = 0.0

    @property
    def _measured(self) -> Measured:
        """The latest accepted state: ticks run only once `_wait_first_state` has taken one."""
        m = self.intake.measured
        if m is None:
            raise LoopError("no state has been taken yet (start() or run() takes the first)")
        return m

    @property
    def crc_rejected(self) -> int:
        return self.intake.crc_rejected

    def abort(self, reason: str) -> None:
        """End the run as soon as possible, with `final_damping_s` of damping (thread/signal safe)."""
        if self._abort_reason is None:
            self._abort_reason = reason

    # ----------------------------------------------------------------------------------- faults
    def _fault(self, t: float, kind: str, detail: str) -> None:
        """Record a fault and go to DAMPING; a condition that persists is recorded once."""
        if self.sm.state in (State.DAMPING, State.EXIT) and any(f.kind == kind for f in self.faults):
            return
        detail = _with_hint(kind, detail)
        self.faults.append(Fault(t, kind, detail))
        log.error("fault at %.3f s: %s (%s)", t, kind, detail)
        self.sm.handle(Event.FAULT, t, f"{kind}: {detail}")
        if self.config.exit_on_fault:
            self.sm.handle(Event.EXIT, t, f"fault: {kind}")

    def _safety_checks(self, t: float, fresh: bool, fresh_imu: bool) -> None:
        """Faults from this tick's inputs; counts the healthy ticks that re-arming needs."""
        cfg = self.config.safety
        healthy = fresh
        problem, self.intake.problem = self.intake.problem, None
        if problem is not None:
            self._fault(t, *problem)
            healthy = False
        self._stale_ticks = 0 if fresh else self._stale_ticks + 1
        if self._stale_ticks >= cfg.stale_control_periods:
            self._fault(t, "stale_state", f"no fresh LowState_ for {self._stale_ticks} control ticks")
        for guard in self.guards:
            complaint = guard.check()
            if complaint is not None:
                self._fault(t, guard.kind, complaint)
        if self._needs_torso_imu:
            self._stale_imu_ticks = 0 if fresh_imu else self._stale_imu_ticks + 1
            if self._stale_imu_ticks >= cfg.stale_control_periods:
                self._fault(
                    t, "stale_torso_imu", f"no fresh rt/secondary_imu for {self._stale_imu_ticks} control ticks"
                )
                healthy = False
        if self.estop is not None and not self._estop_ok(t):
            healthy = False
        m = self._measured
        tilt = tilt_scalar(m.pelvis_quat)  # scalar maths: ~1 µs every tick, the array path ~10
        self.max_tilt_rad = max(self.max_tilt_rad, tilt)
        if tilt > cfg.max_tilt_rad:
            self._fault(t, "tilt", f"pelvis tilt {np.degrees(tilt):.1f}° > {np.degrees(cfg.max_tilt_rad):.1f}°")
            healthy = False
        self._healthy_ticks = self._healthy_ticks + 1 if healthy else 0

    def _estop_ok(self, t: float) -> bool:
        """Remote e-stop: a stop request or a lapsed keep-alive is a fault; False until armed."""
        estop = self.estop
        if estop is None:
            return True
        beats = estop.beats
        if beats != self._estop_beats:
            self._estop_beats, self._estop_quiet_ticks = beats, 0
        else:
            self._estop_quiet_ticks += 1
        if beats == 0:
            return False
        if estop.stop_requested:
            self._fault(t, "estop_remote", f"stop requested on {estop.name}")
            return False
        if self._estop_quiet_ticks >= self._estop_lapse_ticks:
            self._fault(t, "estop_lapsed", f"no keep-alive on {estop.name} for {self._estop_quiet_ticks} control ticks")
            return False
        return True

    # ----------------------------------------------------------------------------- the control
    def _start_allowed(self, event: Event) -> bool:
        """START and ENGAGE need an armed remote e-stop, when there is one."""
        if self.estop is None or event not in (Event.START, Event.ENGAGE) or self.estop.beats > 0:
            return True
        if not self._start_refused_logged:
            log.warning("%s refused: no keep-alive yet from the remote e-stop on %s", event.value, self.estop.name)
            self._start_refused_logged = True
        return False

    def _operator(self, event: Event, t: float, reason: str) -> None:
        """An event from a person (remote, keys, signals): a START in DAMPING asks to re-arm."""
        if not self._start_allowed(event):
            return
        if event is Event.START and self.sm.state is State.DAMPING:
            self._rearm(t, reason)
            return
        self.sm.handle(event, t, reason)

    def _rearm(self, t: float, reason: str) -> None:
        if self.sm.exit_requested:
            log.warning("re-arm (%s) refused: the run is ending", reason)
        elif self._healthy_ticks < self._rearm_ticks:
            period = self.spec.control_period_s
            log.warning(
                "re-arm (%s) refused: fresh, plausible state without a fault for %.2f s, %.2f s needed",
                reason,
                self._healthy_ticks * period,
                self._rearm_ticks * period,
            )
        else:
            self.sm.rearm(t, f"re-armed by the operator ({reason})")

    def _events(self, t: float, fresh: bool) -> None:
        m = self._measured
        if fresh and m.remote is not self._remote_seen:  # the intake decodes the remote only when its bytes change
            self._remote_seen = m.remote
            for key in Key(self._edges.update(m.remote.keys)):
                if key in REMOTE_EVENTS:
                    self._operator(REMOTE_EVENTS[key], t, f"remote {key.name}")
        events = self.events
        while not events.empty():  # this thread is the only consumer: not empty means get succeeds
            event, reason = events.get_nowait()
            self._operator(event, t, reason)
            self._tick_inputs["events"] += ((event.value, reason),)
        cfg = self.config
        if cfg.duration_s is not None and t >= cfg.duration_s and not self.sm.exit_requested:
            self.sm.handle(Event.EXIT, t, f"duration {cfg.duration_s:g} s reached")
        if cfg.autostart and not self.faults:  # autostart ends at the first fault: it never re-arms
            if self.sm.state is State.PASSIVE and not self.sm.exit_requested and self._start_allowed(Event.START):
                self.sm.handle(Event.START, t, "autostart")
            if self.sm.state is State.HOLD and not self.sm.exit_requested:
                self._hold_since = self._hold_since if self._hold_since is not None else t
                if t - self._hold_since >= cfg.autostart_hold_s and self._start_allowed(Event.ENGAGE):
                    self.sm.handle(Event.ENGAGE, t, "autostart")
            else:
                self._hold_since = None

    def _on_enter(self, state: State) -> None:
        """Capture what a newly entered state blends from."""
        if state is State.RAMP:
            self._path.enter_ramp(self._measured.q)
        elif state is State.HOLD:
            self._path.enter_hold()
        elif state is State.POLICY:
            self._path.enter_policy()

    def _policy_action(self, t: float) -> np.ndarray | None:
        """Observation → ONNX → raw action (n,), or None after a fault (non-finite, beyond bound)."""
        path, spec = self._path, self.spec
        obs = path.observe()
        if not math.isfinite(peak_abs(obs)):
            self._fault(t, "nan_action", "non-finite observation")
            return None
        t_inf = time.perf_counter()
        action = path.infer(obs)
        self.inference.add(time.perf_counter() - t_inf)
        peak = peak_abs(action)
        if not math.isfinite(peak):
            self._fault(t, "nan_action", "non-finite action")
            return None
        self.max_abs_action = max(self.max_abs_action, peak)
        if peak > spec.max_abs_action:
            self._fault(t, "action_bound", f"|action| {peak:.3g} > {spec.max_abs_action:g} (the policy ran away)")
            return None
        if self.hooks:
            self._tick_inputs["obs"], self._tick_inputs["action"] = obs.copy(), action.copy()
        return action

    def _take_command(self, t: float) -> None:
        wanted = self.commands.command(t, self._measured.remote)
        if self.hooks:
            self._tick_inputs["wanted"] = np.array(wanted, dtype=np.float64)
        if self.sm.state is State.SETTLE:  # the settle ramps the command to zero; what is wanted waits
            self._wanted = ()
            return
        values = tuple(np.asarray(wanted, dtype=np.float64).tolist())
        if values == self._wanted:  # the usual tick: the same command as the last one, clamped or not
            self.commands_clamped += self._command_clamped
            return
        self._wanted = values
        if not all(map(math.isfinite, values)):
            self._path.set_command(np.zeros(3))
            return
        wanted_array = np.array(values)
        command = self.spec.commands.clamp(wanted_array)
        self._path.set_command(command)
        clamped = bool((command != wanted_array).any())
        if clamped:
            self.commands_clamped += 1
            if not self._command_clamped:
                log.warning(
                    "command %s clamped to the policy's ranges: %s",
                    np.round(wanted, 3).tolist(),
                    np.round(command, 3).tolist(),
                )
        self._command_clamped = clamped

    def _control_tick(self, t: float, fresh: bool) -> None:
        """One 50 Hz step, in order: inputs → faults → state machine → command → targets → clamps.

        The hot path (`self._path`, `hot_path.py`) computes the numbers; this decides which.
        """
        self._tick_inputs = {"events": (), "faults_before": len(self.faults), "clamps": (0, 0, 0), "stops": ()}
        fresh_imu = self._tick_inputs["imu_fresh"] = self.intake.take_torso_imu()
        entered_with = len(self.sm.transitions)
        self._safety_checks(t, fresh, fresh_imu)
        self._events(t, fresh)
        self.sm.update(t)
        self._take_command(t)
        self._note_stops()
        if self.sm.state is State.SETTLE:
            self._settle(t)
        if len(self.sm.transitions) != entered_with and self.sm.state in (State.RAMP, State.HOLD, State.POLICY):
            self._on_enter(self.sm.state)
        path, state, progress = self._path, self.sm.state, self.sm.progress(t)
        if state in DRIVEN:
            action = self._policy_action(t)
            state = self.sm.state  # a fault above went to DAMPING
            if action is not None:
                path.policy_targets(action, progress)
                state = State.POLICY
        if state is State.RAMP:
            path.ramp_targets(progress)
        elif state is State.HOLD:
            path.hold_targets(progress)
        elif state is not State.POLICY:  # PASSIVE, DAMPING, EXIT (or a fault above): a constant frame, no stiffness
            path.constant_frame(path.passive_kd if state is State.PASSIVE else path.damping_kd)
            return
        report = path.clamp(self._measured.q)
        self.clamp_counts["joint_limit"] += report.joint_limit
        self.clamp_counts["effort"] += report.effort
        self.clamp_counts["step"] += report.step
        self._tick_inputs["clamps"] = (report.joint_limit, report.effort, report.step)

    def _settle(self, t: float) -> None:
        """One settle tick: the ramped command for the policy, and the hold once the robot is at rest."""
        settler, m = self._settler, self._measured
        if not settler.active:
            settler.begin(self._path.command)
        outcome = settler.step(m.dq, m.pelvis_gyro)
        self._path.set_command(settler.command)
        if outcome is not None:
            self._stop_changed(
                outcome="at rest" if outcome.at_rest else "timed out", settle_s=round(outcome.duration_s, 3)
            )
            (log.info if outcome.at_rest else log.warning)("settle: %s", outcome.reason)
            self.sm.settled(t, outcome.reason)

    def _note_stops(self) -> None:
        """Record each stop of a driven robot as the state machine takes it (settle or cut)."""
        transitions = self.sm.transitions
        for tr in transitions[self._transitions_seen :]:
            if tr.source is State.POLICY and tr.target is State.SETTLE:
                self.stops.append({"t": round(tr.t, 4), "reason": tr.reason, "kind": "settle"})
                self._stop_changed(outcome=None, settle_s=None)
                log.info("stop (%s): settling — the policy brings the chair to rest at a zero command", tr.reason)
            elif tr.source is State.SETTLE and tr.target is State.DAMPING:
                ticks = self._settler.abandon()
                self._stop_changed(outcome=f"cut: {tr.reason}", settle_s=round(ticks * self.spec.control_period_s, 3))
            elif tr.source is State.POLICY and tr.target is State.DAMPING:
                self.stops.append({"t": round(tr.t, 4), "reason": tr.reason, "kind": "cut"})
                self._stop_changed(outcome="damping", settle_s=0.0)
        self._transitions_seen = len(transitions)

    def _stop_changed(self, **fields) -> None:
        """Update the latest stop, and hand it to this tick's record (the recorder writes it)."""
        self.stops[-1].update(fields)
        self._tick_inputs["stops"] += (dict(self.stops[-1]),)

    def _encode(self) -> bytes:
        """The current command as LowCmd_ bytes: all 29 motors enabled, live mode_machine, CRC.

        Raises NonFiniteCommandError rather than encode a NaN (the caller then damps)."""
        mode_machine = self.intake.mode_machine
        if mode_machine is None:
            raise LoopError("no CRC-valid LowState_ yet: no mode_machine to send; nothing was encoded")
        return self._path.encode(mode_machine)

    def _send(self) -> None:
        if self._frame is None:
            return
        self.transport.publish(Topic.LOWCMD, self._frame)
        self.sends += 1

    # ---------------------------------------------------------------------------------- running
    def _wait_first_state(self) -> None:
        """The first fresh, plausible LowState_ (and torso IMU), inside the tilt limit — or LoopError."""
        deadline = self._clock() + self.config.first_state_timeout_s
        intake = self.intake
        while self._clock() < deadline and self._abort_reason is None:
            remaining = deadline - self._clock()
            sample = self.transport.wait_newer(Topic.LOWSTATE, intake.seen_state_seq, min(remaining, 0.1))
            if sample is None:
                continue
            if intake.take_state():
                self._check_start_tilt()
                self._wait_first_torso_imu(deadline)
                return
            if intake.problem is not None:
                raise LoopError(
                    f"the first LowState_ is refused: {intake.problem[0]}: {intake.problem[1]}; nothing was sent"
                )
        if self._abort_reason is not None:
            raise LoopError(f"interrupted ({self._abort_reason}) before the first state; nothing was sent")
        raise LoopError(
            f"no valid LowState_ within {self.config.first_state_timeout_s:g} s on {Topic.LOWSTATE.value} "
            f"(CRC-rejected: {intake.crc_rejected}); check the interface, the domain id and that the robot "
            "or mirror is running; nothing was sent"
        )

    def _check_start_tilt(self) -> None:
        tilt, limit = tilt_scalar(self._measured.pelvis_quat), self.config.safety.max_tilt_rad
        if tilt > limit:
            raise LoopError(
                f"the robot is tilted {np.degrees(tilt):.1f}° at start (limit {np.degrees(limit):.1f}°, "
                "--max-tilt-deg); sit it upright on the chair; nothing was sent"
            )

    def _wait_first_torso_imu(self, deadline: float) -> None:
        if not self._needs_torso_imu:
            return
        intake = self.intake
        while self._clock() < deadline:
            sample = self.transport.wait_newer(
                Topic.SECONDARY_IMU, intake.seen_imu_seq, min(deadline - self._clock(), 0.1)
            )
            if sample is not None and intake.take_torso_imu():
                return
        raise LoopError(
            f'the policy observes the torso IMU (angular_velocity_source = "torso") but nothing plausible arrived '
            f"on {Topic.SECONDARY_IMU.value} within {self.config.first_state_timeout_s:g} s; if this robot does not "
            'publish it, set angular_velocity_source = "torso_from_pelvis" in the policy spec (the same '
            "quantity, computed from the pelvis IMU and the waist joints); nothing was sent"
        )

    def _tick(self, t: float, fresh: bool, t_start: float) -> None:
        """Control tick + publish. `compute` spans state decode → … → encoded command (no I/O)."""
        self._t_last = t
        self._control_tick(t, fresh)
        self._frame = self._encode()
        t_end = time.perf_counter()
        self.compute.add(t_end - t_start)
        self._send()
        if fresh:
            self.latency.add((time.monotonic_ns() - self._measured.t_recv_ns) / 1e9)
        self.ticks += 1
        self._emit(t, t_start, t_end, fresh)

    def _emit(self, t: float, t_start: float, t_end: float, fresh: bool = False) -> None:
        if not self.hooks:
            return
        m, inputs, intake = self._measured, self._tick_inputs, self.intake
        gravity = projected_gravity(m.pelvis_quat)
        record = TickRecord(
            t=t,
            state=self.sm.state.value,
            q=m.q.astype(np.float64),
            dq=m.dq.copy(),
            tau_est=m.tau.copy(),
            q_target=np.array(self._path.q_target, dtype=np.float64),
            command=np.array(self._path.command, dtype=np.float64),
            gravity=gravity,
            tilt_rad=float(tilt_of_gravity(gravity)),
            period_err_us=self.period_err.last * 1e6,
            compute_us=(t_end - t_start) * 1e6,
            inference_us=self.inference.last * 1e6,
            faults=len(self.faults),
            mode_machine=m.mode_machine,
            fresh=fresh,
            state_seq=intake.seen_state_seq,
            measured_seq=m.seq,
            imu_seq=intake.seen_imu_seq,
            torso_seq=intake.torso_seq if intake.torso is not None else 0,
            imu_fresh=inputs.get("imu_fresh", False),
            wanted=inputs.get("wanted"),
            events=inputs.get("events", ()),
            obs=inputs.get("obs"),
            action=inputs.get("action"),
            kp=np.array(self._path.kp, dtype=np.float64),
            kd=np.array(self._path.kd, dtype=np.float64),
            clamps=inputs.get("clamps", (0, 0, 0)),
            new_faults=tuple(self.faults[inputs.get("faults_before", len(self.faults)) :]),
            stops=inputs.get("stops", ()),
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
                rt.apply(self.config.realtime)
                self._run_realtime()
        finally:
            self._finish()
        if self._error is not None:
            raise self._error

    @property
    def _running(self) -> bool:
        return not self.sm.finished and self._abort_reason is None

    def _guarded_tick(self, t: float, fresh: bool, t_start: float) -> None:
        try:
            self._tick(t, fresh, t_start)
        except Exception as exc:  # never swallowed: recorded, damped, re-raised after the loop
            self._tick_failed(t, exc)

    def _tick_failed(self, t: float, exc: Exception) -> None:
        if self._error is None:
            self._error = exc
        log.error("exception in control tick:\n%s", traceback.format_exc())
        self.faults.append(Fault(t, "exception", f"{type(exc).__name__}: {exc}"))
        self.sm.handle(Event.FAULT, t, f"exception: {type(exc).__name__}")
        self.abort(f"exception: {type(exc).__name__}")

    # ----------------------------------------------------------------------------- offline replay
    def start(self) -> None:
        """Take the first state as `run` does, without running: for a driver that calls `step`."""
        self._wait_first_state()

    def step(self, t: float) -> None:
        """One control tick at loop time `t` on what the transport holds now (`g1replay`).

        The same path as `run`'s ticks (state, safety, state machine, policy, clamps, encode,
        publish, hooks); an exception is recorded and damped as there, and kept in `error`.
        """
        t_start = time.perf_counter()  # as in `run`: the tick compute includes taking the state
        fresh = self.intake.take_state()
        self._guarded_tick(t, fresh, t_start)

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
        self._note_stops()  # an abort ends the run outside a tick
        period = self.period_err.summary_us()
        intake = self.intake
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
                "hot_path": self.config.hot_path,
                "rehearsals": self.rehearsals,
            },
            "tick_compute_us": self.compute.summary_us(),
            "inference_us": self.inference.summary_us(("p50", "p99")),
            "state_to_command_us": self.latency.summary_us(),
            "crc_rejected": intake.crc_rejected,
            "decode_errors": intake.decode_errors,
            "repeated_states": intake.repeated,
            "implausible_states": intake.implausible,
            "clamped_joint_ticks": dict(self.clamp_counts),
            "commands_clamped_ticks": self.commands_clamped,
            "max_abs_action": round(self.max_abs_action, 4),
            "max_tilt_deg": round(float(np.degrees(self.max_tilt_rad)), 2),
            "stops": [dict(stop) for stop in self.stops],
        }
