"""The control loop: state bytes → observation → policy → safety → command bytes, one tick at a time.

The loop knows a `Transport`, a loaded policy and its inputs — never whether the other end is a
G1 or the MuJoCo mirror. This module decides what one tick does, in order: take the state, check
it (`fault_monitor`: CRC, tick, plausibility, staleness in ticks the loop ran, guards, e-stop,
tilt → DAMPING in the same tick), take the operator's inputs (`operator_input`), advance the state
machine, take the command (`command_intake`) or, settling, ramp it (`settle`), compute the targets
(`hot_path`: policy, ramp, hold, or a constant frame with no stiffness), clamp, encode, send, and
hand a `TickRecord` to the hooks. When ticks run is `pacing`'s (real time on absolute deadlines, or
lockstep); before the first, `startup` takes a plausible first state. An exception in a tick is
recorded, damped and re-raised after the loop — never swallowed; an abnormal end still sends
`final_damping_s` of damping. After a fault the loop stays in DAMPING until the operator re-arms.
"""

from __future__ import annotations

import logging
import math
import time
import traceback
from collections.abc import Callable

import numpy as np

from g1runtime.policy import LoadedPolicy
from g1runtime.runtime.command_intake import CommandIntake
from g1runtime.runtime.commands import CommandSource
from g1runtime.runtime.cycle import Stats
from g1runtime.runtime.estop import EstopSource
from g1runtime.runtime.fault_monitor import FaultMonitor
from g1runtime.runtime.guards import Guard
from g1runtime.runtime.hot_path import HotPath, LeanPath
from g1runtime.runtime.intake import Measured, StateIntake
from g1runtime.runtime.loop_types import Fault, LoopConfig, LoopError, TickInputs, TickRecord, tick_record
from g1runtime.runtime.operator_input import REMOTE_EVENTS, OperatorInput
from g1runtime.runtime.pacing import Pacer
from g1runtime.runtime.physics_rate import physics_watch
from g1runtime.runtime.plausibility import StateBounds
from g1runtime.runtime.run_summary import run_summary
from g1runtime.runtime.safety import peak_abs
from g1runtime.runtime.settle import Settler, StopLog, exit_posture
from g1runtime.runtime.startup import take_first_state
from g1runtime.runtime.state_machine import DRIVEN, Event, State, StateMachine
from g1runtime.transport.base import Topic, Transport

log = logging.getLogger(__name__)

__all__ = ["REMOTE_EVENTS", "ControlLoop", "Fault", "LoopConfig", "LoopError", "TickRecord"]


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
        estop: EstopSource | None = None,
        guards: tuple[Guard, ...] = (),
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        hot_path: type[HotPath] = LeanPath,
    ):
        spec = self.spec = policy.spec
        self.transport, self.policy, self.config, self.hooks, self.estop = transport, policy, config, hooks, estop
        self._clock = clock
        self.sm = StateMachine(config.state_machine)
        bounds = StateBounds.of(config.plausibility)
        self.intake = StateIntake(transport, bounds, in_place=hot_path.in_place_intake, profile=config.robot_profile)
        self._path: HotPath = hot_path(policy, config.safety, self.intake)
        self.monitor = FaultMonitor(
            config,
            control_period_s=spec.control_period_s,
            intake=self.intake,
            needs_torso_imu=spec.needs_torso_imu,
            guards=guards,
            estop=estop,
            on_fault=self._damp,
            damped=lambda: self.sm.state in (State.DAMPING, State.EXIT),
        )
        self._operator = OperatorInput(config, self.sm, self.monitor, estop, control_period_s=spec.control_period_s)
        self.events = self._operator.events
        """Thread-safe: keyboard threads and signal handlers put (event, reason) here."""
        self._commands = CommandIntake(commands, spec.commands)
        self._settler = Settler(config.settle, spec.control_period_s)
        self._exit_posture = exit_posture(spec.default_q_motor, config.settle.exit_lean_rad)
        self._stops = StopLog(self._settler, spec.control_period_s)
        self._pacer = Pacer(self, clock=clock, sleep=sleep)
        self._inputs = TickInputs(faults_before=0)
        """What the current tick consumed and decided beyond the loop's state (for its `TickRecord`)."""
        self._frame: bytes | None = None
        """The encoded command of the latest control tick, re-sent between ticks."""
        self._t_last = 0.0
        self._error: BaseException | None = None
        self._abort_reason: str | None = None
        self.physics_rate = physics_watch(config.robot_profile)
        """A simulator peer without a clock: how fast its physics ran against the wall (`physics_rate.py`)."""
        self.ticks = 0
        self.sends = 0
        self.clamp_counts = {"joint_limit": 0, "effort": 0, "step": 0}
        self.max_abs_action = 0.0
        self.compute, self.inference, self.latency = Stats(), Stats(), Stats()

    # ------------------------------------------------------------------------------- the parts
    @property
    def commands(self) -> CommandSource:
        return self._commands.source

    @commands.setter
    def commands(self, source: CommandSource) -> None:
        self._commands.source = source

    @property
    def faults(self) -> list[Fault]:
        return self.monitor.faults

    @property
    def stops(self) -> list[dict]:
        """Every stop of a driven robot: a settle (how it ended, how long) or a cut to damping."""
        return self._stops.stops

    @property
    def duration_s(self) -> float:
        return self._pacer.duration_s

    @property
    def missed_deadlines(self) -> int:
        return self._pacer.missed_deadlines

    @property
    def _measured(self) -> Measured:
        """The latest accepted state: ticks run only once the first state was taken."""
        m = self.intake.measured
        if m is None:
            raise LoopError("no state has been taken yet (start() or run() takes the first)")
        return m

    def abort(self, reason: str) -> None:
        """End the run as soon as possible, with `final_damping_s` of damping (thread/signal safe)."""
        if self._abort_reason is None:
            self._abort_reason = reason

    # ----------------------------------------------------------------------------- the control
    def _damp(self, t: float, kind: str, detail: str) -> None:
        """A fault (FaultMonitor): DAMPING now, and the run ends under `exit_on_fault`."""
        self.sm.handle(Event.FAULT, t, f"{kind}: {detail}")
        if self.config.exit_on_fault:
            self.sm.handle(Event.EXIT, t, f"fault: {kind}")

    def _take_command(self, t: float) -> None:
        wanted = self._commands.wanted(t, self._measured.remote)
        if self.hooks:
            self._inputs.wanted = wanted.copy()
        if self.sm.state is State.SETTLE:  # the settle ramps the command to zero; what is wanted waits
            self._commands.forget()
            return
        command = self._commands.apply(wanted)
        if command is not None:
            self._path.set_command(command)

    def _settle(self, t: float) -> None:
        """One settle tick: the ramped command for the policy, and the hold once the robot is at rest."""
        settler, m = self._settler, self._measured
        if not settler.active:
            settler.begin(self._path.command)
        outcome = settler.step(m.dq, m.pelvis_gyro)
        self._path.set_command(settler.command)
        if outcome is not None:
            self._inputs.stops += (self._stops.settled(outcome),)
            self.sm.settled(t, outcome.reason)

    def _policy_action(self, t: float) -> np.ndarray | None:
        """Observation → ONNX → raw action (n,), or None after a fault (non-finite, beyond bound)."""
        path, bound = self._path, self.spec.max_abs_action
        obs = path.observe()
        if not math.isfinite(peak_abs(obs)):
            self.monitor.fault(t, "nan_action", "non-finite observation")
            return None
        t_inf = time.perf_counter()
        action = path.infer(obs)
        self.inference.add(time.perf_counter() - t_inf)
        peak = peak_abs(action)
        if not math.isfinite(peak):
            self.monitor.fault(t, "nan_action", "non-finite action")
            return None
        self.max_abs_action = max(self.max_abs_action, peak)
        if peak > bound:
            self.monitor.fault(t, "action_bound", f"|action| {peak:.3g} > {bound:g} (the policy ran away)")
            return None
        if self.hooks:
            self._inputs.obs, self._inputs.action = obs.copy(), action.copy()
        return action

    def _control_tick(self, t: float, fresh: bool) -> None:
        """One 50 Hz step, in order: inputs → faults → state machine → command → targets → clamps.

        The hot path (`self._path`, `hot_path.py`) computes the numbers; this decides which.
        """
        sm, path = self.sm, self._path
        inputs = self._inputs = TickInputs(faults_before=len(self.faults), imu_fresh=self.intake.take_torso_imu())
        entered_with = len(sm.transitions)
        self.monitor.check(t, fresh, inputs.imu_fresh, self._measured)
        inputs.events = self._operator.take(t, self._measured.remote, fresh)
        sm.update(t)
        self._take_command(t)
        inputs.stops += tuple(self._stops.note(sm.transitions))
        if sm.state is State.SETTLE:
            self._settle(t)
        if len(sm.transitions) != entered_with:  # what a newly entered state blends from
            if sm.state is State.RAMP:
                path.enter_ramp(self._measured.q)
            elif sm.state is State.HOLD:
                target = self._exit_posture if sm.exit_requested else self.spec.default_q_motor
                path.enter_hold(target, after_policy=sm.transitions[entered_with].source in DRIVEN)
            elif sm.state is State.POLICY:
                path.enter_policy()
        state, progress = sm.state, sm.progress(t)
        if state in DRIVEN:
            action = self._policy_action(t)
            state = sm.state  # a fault above went to DAMPING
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
        inputs.clamps = (report.joint_limit, report.effort, report.step)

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
        if self.physics_rate is not None:
            self.physics_rate.tick(self._measured if fresh else None, self.ticks)
        self.ticks += 1
        if self.hooks:
            record = tick_record(
                t,
                state=self.sm.state,
                measured=self._measured,
                inputs=self._inputs,
                intake=self.intake,
                path=self._path,
                compute_us=(t_end - t_start) * 1e6,
                period_err_us=self._pacer.period_err.last * 1e6,
                inference_us=self.inference.last * 1e6,
                faults=self.faults,
                fresh=fresh,
            )
            for hook in self.hooks:
                hook(record)

    # ---------------------------------------------------------------------------------- running
    def start(self) -> None:
        """Take the first fresh, plausible state (LoopError otherwise; nothing is sent before it)."""
        take_first_state(
            self.transport,
            self.intake,
            timeout_s=self.config.first_state_timeout_s,
            max_tilt_rad=self.config.safety.max_tilt_rad,
            needs_torso_imu=self.spec.needs_torso_imu,
            clock=self._clock,
            aborted=lambda: self._abort_reason,
        )

    def run(self) -> None:
        """Run until EXIT. Raises LoopError if it cannot start; re-raises a tick's exception at the end."""
        self.start()
        self._pacer.run()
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

    def rehearse(self) -> None:
        """The real-time loop's warm-up before a tick, on the data in hand (benchmarks, tests)."""
        self._pacer.rehearse()

    def resend(self) -> None:
        """Re-send the current command (what the real-time loop does between control ticks)."""
        self._send()

    def step(self, t: float) -> None:
        """One control tick at loop time `t` on what the transport holds now (`g1replay`): the path of
        `run`'s ticks; an exception is recorded and damped as there, and kept in `error`."""
        t_start = time.perf_counter()  # as in `run`: the tick compute includes taking the state
        fresh = self.intake.take_state()
        self._guarded_tick(t, fresh, t_start)

    @property
    def error(self) -> BaseException | None:
        """The first exception a tick raised (re-raised by `run` at its end)."""
        return self._error

    def summary(self) -> dict:
        """The run summary (`--summary PATH.json`; `run_summary`)."""
        self._stops.note(self.sm.transitions)  # an abort ends the run outside a tick
        return run_summary(
            self,
            pacer=self._pacer,
            commands_clamped_ticks=self._commands.clamped_ticks,
            max_tilt_rad=self.monitor.max_tilt_rad,
            hot_path=self._path.name,
        )
