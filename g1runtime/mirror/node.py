"""The MuJoCo mirror: a simulated G1 on its chair that looks like the real robot on the wire.

Why this module is long: the mirror's two clocks (real time and lockstep) share its command
intake, publishing order and counters, and read best side by side; what could go has gone
(mirror_config, command_filter, wire, virtual_remote, writer_report, truth_stats).

`g1run --backend mujoco` is the dry run before hardware, so the mirror behaves like the robot
where a controller can tell: it reads `rt/lowcmd` and publishes `rt/lowstate` (500 Hz, valid
CRC, tick, mode_machine, rpy, remote), `rt/secondary_imu` (torso IMU, same rate), `rt/lf/bmsstate`
(battery model, ~10 Hz) and answers the motion switcher RPC on DDS. Its own `sim/truth` carries
what only a simulator knows.

Every LowCmd_ sample (a listener: none missed) goes through `CommandFilter`, which accepts what the
robot would (motors run on the last good one); `peer_profile` plays other peers (unitree_mujoco).

Two ways to run:

* **Real-time** (default). Physics advances with the monotonic clock: 5 ms steps, the motor law
  every step, simulated time kept just ahead of wall time. LowState_ (+ torso IMU) goes out on
  absolute deadlines at `state_rate_hz` with the latest physics snapshot; Truth_ and BmsState_
  on their own grids of simulated time. When the process falls behind (this VM stalls ~150 ms
  every ~9 s) physics catches up in one go — simulated time keeps tracking wall time — but the
  missed state deadlines are counted and skipped, never sent as a burst of stale states; a loop
  gap above `stall_threshold_s` counts as a stall. Real-time factor, missed deadlines and stalls
  are logged every `log_every_s`.
* **Lockstep** (evaluation). Each LowCmd_ sample advances exactly one control period
  (`control_decimation` = 4 physics steps) and publishes BmsState_ (when due by simulated time),
  Truth_, the torso IMU and then the LowState_ — the state last, so a controller woken by it
  finds the matching truth already there. Over `InprocBus` this all happens inside the
  controller's `publish` call, so one thread runs the real control loop against the mirror
  faster than real time; over DDS it runs on the transport's receive thread. An initial state
  is published by `start()` (create the controller's endpoint first on an InprocBus), and
  re-published every `lockstep_heartbeat_s` until the first command arrives, for a DDS peer
  that matched late. Every received sample advances time, rejected or not: the robot's clock
  does not stop for a bad command.

`tick` is 1 + the simulated ms of the state deadline served (real time: +2 at 500 Hz, skipped
deadlines jumped) or of the physics (lockstep) — never 0 (unitree_rl_gym's deploy waits for one).
Motor temperatures: `MotorThermal`, from the battery model's copper losses (plausible, not measured).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from firmware_msgs.g1_joints import NUM_JOINTS
from g1runtime.mirror.command_filter import CommandFilter
from g1runtime.mirror.config import MirrorConfig, MirrorCounts, MirrorStats, StatusLog
from g1runtime.mirror.peer_profile import held_torque_of
from g1runtime.mirror.viewer import MirrorViewer
from g1runtime.mirror.virtual_remote import GamepadRemote, VirtualRemote, parse_remote_script
from g1runtime.mirror.wire import StateWriter
from g1runtime.mirror.writer_report import WriterReport
from g1runtime.sim.battery import Battery, BatteryReading
from g1runtime.sim.model import POSES
from g1runtime.sim.motors import MotorCommand
from g1runtime.sim.physics import SeatedG1Sim, SimulationDivergedError
from g1runtime.sim.thermal import MotorThermal
from g1runtime.transport.base import Role, Sample, Topic, Transport
from g1runtime.transport.motion_switcher import MotionSwitcherServer

logger = logging.getLogger(__name__)

__all__ = ["Mirror", "MirrorConfig", "MirrorStats", "MotorThermal"]


class Mirror:
    """The simulated robot on a transport (see the module docstring).

        sim = SeatedG1Sim.from_config()
        with open_transport("dds", Role.ROBOT, iface="lo", domain=1) as wire, \\
                Mirror(sim, wire, MirrorConfig()) as mirror:
            mirror.run(duration_s=60)          # real time; Ctrl-C → request_stop()

    Lockstep in one thread over an InprocBus:

        bus = InprocBus(); ctrl = bus.endpoint(Role.CONTROLLER)
        mirror = Mirror(sim, bus.endpoint(Role.ROBOT), MirrorConfig(lockstep=True))
        mirror.start()                          # publishes the initial state to ctrl
        ctrl.publish(Topic.LOWCMD, cmd)         # → 4 physics steps, one LowState_, before it returns
    """

    def __init__(
        self,
        sim: SeatedG1Sim,
        transport: Transport,
        config: MirrorConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] | None = None,
    ):
        """`clock` (monotonic seconds) and `sleep` pace the real-time loop; pass fakes to test its timing.

        The default sleep returns early on `request_stop()`.
        """
        self.config = config or MirrorConfig()
        cfg = self.config
        if getattr(transport, "role", None) is not Role.ROBOT:
            raise ValueError(
                f"Mirror needs a transport opened as Role.ROBOT, got "
                f"{getattr(transport, 'role', transport)!r}; open it with "
                f"open_transport(kind, Role.ROBOT, ...)"
            )
        if cfg.builtin_mode and not getattr(transport, "supports_rpc", False):
            raise ValueError(
                f"builtin_mode={cfg.builtin_mode!r} needs the motion switcher RPC, which "
                f"only exists on DDS; use --transport dds or leave --builtin-mode out"
            )
        self.sim = sim
        self.transport = transport
        self._clock = clock
        self._sleep = sleep if sleep is not None else self._stop_wait
        self._writer = StateWriter(sim, mode_machine=cfg.mode_machine, quirks=cfg.quirks)
        self._battery = Battery(cfg.battery)
        self._thermal = MotorThermal(
            cfg.battery.copper_coefficients(),
            ambient_c=cfg.battery.ambient_temperature_c,
            resistance_k_per_w=cfg.motor_thermal_resistance_k_per_w,
            time_constant_s=cfg.motor_thermal_time_constant_s,
        )
        self.remote = VirtualRemote(parse_remote_script(cfg.remote_script))
        ix = sim.index
        self._tau = sim.data.actuator_force[ix.actuators]
        self._dq = sim.data.sensordata[ix.joint_vel_sensor]
        self._dt = sim.timestep_s
        self._power = np.zeros(NUM_JOINTS)
        self._work_per_motor = np.zeros(NUM_JOINTS)
        """Σ over physics steps of max(τ·q̇, 0), W·step, per motor (× dt = Truth_.positive_work_j)."""
        self._lock = threading.RLock()  # physics + records; taken by whoever steps or publishes
        self._stop = threading.Event()
        self._counts = MirrorCounts()
        self._switcher = MotionSwitcherServer(cfg.builtin_mode)
        self._filter = CommandFilter(
            sim.driver,
            self._counts,
            mode_machine=cfg.mode_machine,
            builtin_mode=lambda: self._switcher.mode_name,
            transform=held_torque_of(sim, cfg.quirks),
        )
        self._writers = WriterReport(transport)
        self._started = False
        self._closed = False
        self._got_command = False
        self._error: BaseException | None = None
        self._viewer: MirrorViewer | None = None
        self._t_start = 0.0
        self._sim_t0 = 0.0
        self._battery_due_s = 0.0
        self._next_bms_s = 0.0
        self._next_truth_s = 0.0
        self._status = StatusLog(
            self._counts, lockstep=cfg.lockstep, control_period_s=cfg.control_decimation * self._dt
        )

    # ---------------------------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Reset the sim to the pose, listen on rt/lowcmd, serve RPC, publish the first state."""
        if self._started:
            return
        if self._closed:
            raise RuntimeError("Mirror.start after close; make a new Mirror")
        cfg = self.config
        rng = np.random.default_rng(cfg.seed) if cfg.seed is not None else None
        with self._lock:
            self._reset(rng)
            self._started = True
            self._t_start = self._clock()
            self._sim_t0 = self.sim.time_s
            self._status.mark(self._t_start, self._sim_t0)
            handler = self._on_command_lockstep if cfg.lockstep else self._on_command_realtime
            self.transport.add_listener(Topic.LOWCMD, handler)
            if self.transport.supports_rpc and cfg.quirks.motion_switcher:
                self._switcher.serve(self.transport)
            else:
                logger.debug("no motion switcher RPC on %r (DDS only)", self.transport)
            self.remote.gamepad = GamepadRemote.open(cfg.gamepad_device)
            self._viewer = MirrorViewer.open(
                self.sim.model,
                self.sim.data,
                headless=cfg.headless,
                key_callback=self.remote.keyboard.on_key,
                lock=self._lock,
            )
            self._publish_bms()
            self._publish_truth()
            self.publish_state()
        logger.info(
            "mirror started: %s, mode_machine %d, pose %s, %s%s",
            "lockstep" if cfg.lockstep else f"real time, state {cfg.state_rate_hz:g} Hz",
            cfg.mode_machine,
            cfg.pose,
            getattr(self.transport, "name", type(self.transport).__name__),
            f", built-in mode {self.mode_name!r} active" if self.mode_name else "",
        )

    def _reset(self, rng: np.random.Generator | None, *, battery: bool = True) -> None:
        """Sim back to the pose, motors holding it (or disabled); battery and motor temperatures too unless told not."""
        cfg = self.config
        pose = POSES[cfg.pose]
        start = MotorCommand.hold(pose.joint_array()) if cfg.hold_start_pose else None
        self.sim.reset(pose, rng, joint_noise_rad=cfg.joint_noise_rad, command=start)
        self._filter.reset()
        if battery:
            self._battery.reset()
            self._thermal.reset()
        self._battery_due_s = 0.0
        self._update_slow_fields()
        t = self.sim.time_s
        self._next_bms_s = t
        self._next_truth_s = t

    def request_stop(self) -> None:
        """Ask `run()` to return (safe from a signal handler or another thread)."""
        self._stop.set()

    def run(self, duration_s: float | None = None) -> MirrorStats:
        """Start if needed and run until `request_stop()`, `duration_s` of wall time, or the viewer closes.

        Re-raises an exception the lockstep handler met on the transport's thread.
        """
        if duration_s is not None and not duration_s > 0:
            raise ValueError(f"duration_s={duration_s}; expected > 0 or None")
        self.start()
        try:
            if self.config.lockstep:
                self._idle_lockstep(duration_s)
            else:
                self._run_realtime(duration_s)
        finally:
            self._log_status(final=True)
        self.check()
        return self.stats()

    def check(self) -> None:
        """Raise the error the command handler met (lockstep runs on another thread), if any."""
        if self._error is not None:
            raise RuntimeError(f"the mirror stopped on an error: {self._error!r}") from self._error

    def close(self) -> None:
        """Stop serving; idempotent. The transport stays open (its owner closes it)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        with self._lock:
            self._switcher.close()
            self.remote.close()
            if self._viewer is not None:
                self._viewer.close()
                self._viewer = None

    def __enter__(self) -> Mirror:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------------------------- state
    @property
    def mode_name(self) -> str:
        """The built-in motion mode the motion switcher reports ("" = released / debug mode)."""
        return self._switcher.mode_name

    def stats(self) -> MirrorStats:
        c = self._counts
        wall = max(self._clock() - self._t_start, 1e-9) if self._started else 0.0
        sim_elapsed = self.sim.time_s - self._sim_t0
        return MirrorStats(
            sim_time_s=self.sim.time_s,
            physics_steps=c.steps,
            wall_time_s=wall,
            real_time_factor=sim_elapsed / wall if wall > 0 else 0.0,
            commands_received=c.received,
            commands_applied=c.applied,
            commands_malformed=c.malformed,
            commands_bad_crc=c.bad_crc,
            commands_ab_mode=c.ab_mode,
            commands_wrong_mode_machine=c.wrong_mode_machine,
            commands_builtin_mode=c.builtin_mode,
            commands_rejected=c.rejected,
            last_rejection=self.sim.driver.last_rejection,
            states_published=c.states,
            imu_published=c.imu,
            bms_published=c.bms,
            truth_published=c.truth,
            missed_state_deadlines=c.missed,
            stalls=c.stalls,
            catchup_steps=c.catchup,
            divergences=c.divergences,
            lowcmd_writers=self._writers.writers,
            lowcmd_controllers_max=self._writers.max_controllers,
        )

    @property
    def positive_work_j(self) -> float:
        """Σ max(τ·q̇, 0)·dt over all motors and physics steps since start (divergence resets included)."""
        return float(self._work_per_motor.sum()) * self._dt

    def battery_reading(self) -> BatteryReading:
        return self._battery.reading()

    # ---------------------------------------------------------------------------------- commands
    def _on_command_realtime(self, sample: Sample) -> None:
        if self._closed:
            return
        # No lock: the driver swaps its coefficients atomically (motors.py), the physics thread
        # never waits for a command.
        self._filter.handle(sample.data)

    def _on_command_lockstep(self, sample: Sample) -> None:
        if self._closed or self._error is not None:
            return
        try:
            with self._lock:
                if not self._got_command:  # rates in the status line count from the first command
                    self._got_command = True
                    self._status.mark(self._clock(), self.sim.time_s)
                self._filter.handle(sample.data)
                self.advance(self.config.control_decimation)
                self._publish_truth()
                self.publish_state()
        except Exception as exc:  # noqa: BLE001 - kept and re-raised by run()/check(), never lost
            self._error = exc
            self._stop.set()
            logger.exception("lockstep step failed; the mirror stops answering")

    # ---------------------------------------------------------------------------------- physics
    def advance(self, n_steps: int) -> None:
        """`n_steps` physics steps (motor law every step), then battery/temperature and BMS/truth when due.

        Call with the lock held or from the only thread that steps (run() and the lockstep
        handler do).
        """
        sim, tau, dq, power, work = self.sim, self._tau, self._dq, self._power, self._work_per_motor
        try:
            for _ in range(n_steps):  # one at a time: Truth_.positive_work_j sums every step
                sim.step(1)
                # After a step, actuator_force holds the driver torque at the state the step started
                # from and the jointvel sensor that state's velocity: the step's power, per motor.
                np.multiply(tau, dq, out=power)
                np.maximum(power, 0.0, out=power)
                np.add(work, power, out=work)
        except SimulationDivergedError as exc:
            self._counts.divergences += 1
            logger.error("%s; resetting the mirror to the %s pose", exc, self.config.pose)
            self._reset(None, battery=False)  # a blow-up does not recharge the battery
            return
        self._counts.steps += n_steps
        self._battery_due_s += n_steps * self._dt
        if self._battery_due_s >= self.config.battery_period_s - 1e-9:
            dt, self._battery_due_s = self._battery_due_s, 0.0
            self._battery.step(self._tau, self._dq, dt)
            self._thermal.step(self._tau, dt)
            self._update_slow_fields()
        t = self.sim.time_s
        if t >= self._next_bms_s - 1e-9:
            self._publish_bms()
        if not self.config.lockstep and t >= self._next_truth_s - 1e-9:
            self._publish_truth()

    def _update_slow_fields(self) -> None:
        self._writer.set_slow_fields(
            motor_mode=self.sim.driver.command.mode,
            winding_c=self._thermal.winding_c,
            case_c=self._thermal.case_c,
            bus_voltage_v=self._battery.reading().pack_voltage_v,
        )

    @staticmethod
    def _next_on_grid(now_s: float, period_s: float, previous_s: float) -> float:
        """The first grid point previous + k·period after now (skips, never bursts)."""
        k = max(1, math.floor((now_s - previous_s) / period_s + 1e-9) + 1)
        return previous_s + k * period_s

    # ---------------------------------------------------------------------------------- publishing
    @staticmethod
    def tick_ms(sim_time_s: float) -> int:
        """LowState_.tick for a simulated time: 1 + milliseconds (never 0)."""
        return 1 + int(round(sim_time_s * 1000.0))

    def publish_state(self, tick_time_s: float | None = None) -> None:
        """Torso IMU, then LowState_, of the latest snapshot; tick from `tick_time_s` (default: physics time)."""
        tick = self.tick_ms(self.sim.time_s if tick_time_s is None else tick_time_s)
        w, quirks = self._writer, self.config.quirks
        if quirks.torso_imu:
            self.transport.publish(Topic.SECONDARY_IMU, w.torso_imu_bytes())
            self._counts.imu += 1
        # The remote is sampled at the tick's millisecond, so scripted times compare exactly.
        self.transport.publish(Topic.LOWSTATE, w.lowstate_bytes(tick, self.remote.sample((tick - 1) / 1000.0)))
        self._counts.states += 1

    def _publish_truth(self) -> None:
        data = self._writer.truth_bytes(
            self.sim.truth(), battery_power_w=self._battery.reading().power_w, positive_work_j=self.positive_work_j
        )
        self.transport.publish(Topic.SIM_TRUTH, data)
        self._counts.truth += 1
        self._next_truth_s = self._next_on_grid(self.sim.time_s, 1.0 / self.config.truth_rate_hz, self._next_truth_s)

    def _publish_bms(self) -> None:
        data = self._writer.bms_bytes(self._battery.reading(), cycle=self.config.battery_cycles)
        self.transport.publish(Topic.BMS, data)
        self._counts.bms += 1
        self._next_bms_s = self._next_on_grid(self.sim.time_s, 1.0 / self.config.bms_rate_hz, self._next_bms_s)

    # ---------------------------------------------------------------------------------- loops
    def _run_realtime(self, duration_s: float | None) -> None:
        cfg = self.config
        clock, dt = self._clock, self._dt
        period = 1.0 / cfg.state_rate_hz
        viewer_period = 1.0 / cfg.viewer_rate_hz
        with self._lock:  # pace from now, not from start(): nothing to catch up for the time in between
            t0 = self._t_start = clock()
            sim0 = self._sim_t0 = self.sim.time_s
            self._status.mark(t0, sim0)
        steps_run = 0  # physics steps this loop owes to wall time (a divergence reset included)
        next_state = t0 + period  # the initial state went out in start()
        next_viewer = t0
        next_log = t0 + cfg.log_every_s
        last_loop = clock()
        while not self._stop.is_set():
            now = clock()
            if duration_s is not None and now - t0 >= duration_s:
                break
            gap = now - last_loop
            last_loop = now
            if gap > cfg.stall_threshold_s:
                self._counts.stalls += 1
                logger.info("real-time loop stalled %.0f ms; catching physics up, skipping missed states", gap * 1e3)
            busy0 = clock()
            # Physics: keep data.time just ahead of wall time (the snapshot lags it by one step).
            due = math.floor((now - t0) / dt) + 1 - steps_run
            if due > 1 and cfg.quirks.held_torque:  # a held torque must not span a burst: fall behind instead
                steps_run, due = steps_run + due - 1, 1
            if due > 0:
                if due > 1:
                    self._counts.catchup += due - 1
                with self._lock:
                    self.advance(due)
                steps_run += due
            # State: one per deadline, the latest snapshot; missed deadlines are skipped.
            if now >= next_state:
                skipped = math.floor((now - next_state) / period)
                self._counts.missed += skipped
                next_state += skipped * period  # the latest deadline passed: its time is the tick
                with self._lock:
                    self.publish_state(tick_time_s=sim0 + (next_state - t0))
                next_state += period
            self._status.busy_s += clock() - busy0
            if self._viewer is not None and now >= next_viewer:
                next_viewer = now + viewer_period
                if not self._viewer.sync():
                    break
            if now >= next_log:
                next_log += cfg.log_every_s * max(1, math.ceil((now - next_log) / cfg.log_every_s))
                self._log_status()
            self._writers.poll()
            delay = min(next_state, t0 + steps_run * dt) - clock()
            if delay > 0:
                self._sleep(delay)

    def _stop_wait(self, seconds: float) -> None:
        self._stop.wait(seconds)

    def _idle_lockstep(self, duration_s: float | None) -> None:
        cfg = self.config
        t0 = self._t_start
        next_heartbeat = t0 + cfg.lockstep_heartbeat_s
        next_log = t0 + cfg.log_every_s
        tick = min(cfg.lockstep_heartbeat_s, 1.0 / cfg.viewer_rate_hz)
        while not self._stop.wait(tick):
            now = self._clock()
            if duration_s is not None and now - t0 >= duration_s:
                break
            if not self._got_command and now >= next_heartbeat:
                next_heartbeat = now + cfg.lockstep_heartbeat_s
                with self._lock:
                    if not self._got_command:
                        self.publish_state()
            if self._viewer is not None and not self._viewer.sync():
                break
            if now >= next_log:
                next_log = now + cfg.log_every_s
                self._log_status()
            self._writers.poll()

    def _log_status(self, final: bool = False) -> None:
        if self._started:
            self._writers.poll()
            self._status.log(
                self._clock(),
                self.sim.time_s,
                final=final,
                extra=f", rt/lowcmd writers {self._writers.writers} ({self._writers.controllers} controller(s))",
            )
