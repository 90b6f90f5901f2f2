"""`g1run`: run a seated-locomotion policy on the G1 (`--backend real`) or its MuJoCo mirror.

    g1run                                       # dry run: mirror + seated-hold policy, until stopped
    g1run --policy policies/seated.onnx --command 0.3,0,0 --autostart --duration 20
    g1run --policy seated.onnx --backend real --iface enp3s0

Operator inputs: Unitree remote (start = ramp in, A = policy, B = settle the chair then hold,
select = damping now) and the keyboard (r = ramp in, p = policy, h = settle then hold, space =
damping now, q = settle, then stop and exit; w/s a/d j/l = ±vx ±vy ±wz, z = zero command). After
a fault the robot stays damped; r or start re-arms (ramp from the measured posture) once fresh,
plausible state has flowed for 1 s — never automatically; a dry run or an --autostart run ends
instead (--on-fault). Ctrl-C: the chair settles, then hold, damping, exit; a second Ctrl-C damps
at once; a third ends at once after 0.25 s of damping.
Exit status: 0 after a normal end, 1 after a fault, 2 when the start was refused (nothing sent)
or an argument is invalid.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from pathlib import Path

from g1runtime.backends import PreflightError, make_backend
from g1runtime.cli import run_args
from g1runtime.cli.keyboard import KeyReader
from g1runtime.cli.run_args import RunConfig
from g1runtime.policy import PolicyError, load_policy
from g1runtime.runtime.commands import CommandSchedule, CommandSource, KeyboardCommand, RemoteSticks, ZenohCommand
from g1runtime.runtime.estop import ZenohEstop
from g1runtime.runtime.loop import ControlLoop, LoopError
from g1runtime.runtime.physics_rate import SLOW_PHYSICS
from g1runtime.runtime.state_machine import Event
from g1runtime.runtime.stop_signals import loop_stop_signals
from g1runtime.system.process import watch_lifeline
from g1runtime.telemetry import TelemetryError, open_telemetry
from g1runtime.transport import TransportError

log = logging.getLogger("g1run")

KEY_EVENTS = {"r": Event.START, "p": Event.ENGAGE, "h": Event.DISENGAGE, " ": Event.ESTOP, "q": Event.EXIT}

EXIT_OK, EXIT_FAULT, EXIT_REFUSED = 0, 1, 2


def parse_args(argv: list[str] | None = None) -> RunConfig:
    """The command line → RunConfig (run_args.py holds the options)."""
    return run_args.parse_args(argv, __doc__)


def _set_rt_priority(priority: int) -> None:
    """SCHED_FIFO for this process, or a warning saying why not (the loop still runs)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        log.info("running under SCHED_FIFO priority %d", priority)
    except (AttributeError, PermissionError, OSError) as exc:
        log.warning("could not set SCHED_FIFO priority %d (%s); run as root or grant CAP_SYS_NICE", priority, exc)


def _confirm(prompt: str) -> bool:
    try:
        return input(prompt).strip().lower() == "seated"
    except EOFError:
        return False


def _write_summary(path: Path | None, summary: dict) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2))
        log.info("summary written to %s", path)


class _CombinedCommand:
    """Remote sticks when they are deflected, else the keyboard's command."""

    def __init__(self, remote: RemoteSticks, keyboard: KeyboardCommand):
        self.remote, self.keyboard = remote, keyboard

    def command(self, t, remote_state):
        sticks = self.remote.command(t, remote_state)
        return sticks if sticks.any() else self.keyboard.command(t, remote_state)


def _first_command_after(preflight_done: float, summary: dict):
    """A loop hook: how long after the pre-flight the first command went out (the robot waits unpowered)."""

    def hook(record) -> None:
        if "first_command_after_preflight_ms" not in summary:
            summary["first_command_after_preflight_ms"] = ms = round(1000.0 * (time.monotonic() - preflight_done), 1)
            log.info("first command %.0f ms after the pre-flight", ms)

    return hook


def _stop_at_the_end_of(schedule: CommandSchedule, loop: ControlLoop):
    """A loop hook: the orderly stop (EXIT: the chair settles first) once the schedule is over."""
    asked: list[float] = []

    def hook(record) -> None:
        if not asked and schedule.finished(record.t):
            asked.append(record.t)
            loop.events.put((Event.EXIT, f"command schedule done ({schedule.duration_s:g} s)"))

    return hook


def _request_exit(loop_ref: dict, reason: str) -> None:
    """An orderly stop from another thread (the command channel): settle, hold, damp, exit."""
    loop = loop_ref.get("loop")
    if loop is not None:
        loop.events.put((Event.EXIT, reason))


def _log_outcome(summary: dict) -> None:
    """The summary line; after a fault, the fault and what tunes it come last."""
    log.info(
        "ended in %s after %.1f s: %d ticks, %d faults, %d missed deadlines, tick p99 %s µs",
        summary["final_state"],
        summary["duration_s"],
        summary["ticks"],
        len(summary["faults"]),
        summary["loop"]["missed_deadlines"],
        summary["tick_compute_us"]["p99"],
    )
    rate = summary.get("physics_rate")
    if rate is not None and rate < SLOW_PHYSICS:
        log.warning(
            "the simulator's physics ran at %.2f× real time (from the joints' motion): the policy drove a "
            "slowed world, so this run says little about it; free the machine's cores and run again",
            rate,
        )
    if summary["faults"]:
        first = summary["faults"][0]
        log.error("run ended by a fault at %.2f s: %s (%s)", first["t"], first["kind"], first["detail"])


def main_with(config: RunConfig) -> int:
    """Run one session; returns the exit status. SIGINT/SIGTERM stop it as an operator means each
    press (`stop_signals.loop_stop_handler`: settle, then cut, then end now)."""
    loop_ref: dict = {}
    with loop_stop_signals(lambda: loop_ref.get("loop")):
        return _session(config, loop_ref)


def _session(config: RunConfig, loop_ref: dict) -> int:
    backend = make_backend(config.backend)
    summary: dict = {"backend": backend.name, "policy": str(config.policy)}

    def refuse(message: str) -> int:
        log.error("refusing to start: %s", message)
        _write_summary(config.summary_path, {**summary, "final_state": "REFUSED", "error": message})
        return EXIT_REFUSED

    try:
        policy = load_policy(config.policy, config.spec, imu_source=config.imu_source)
    except PolicyError as exc:
        return refuse(str(exc))
    spec = policy.spec
    if config.rt_priority is not None:
        _set_rt_priority(config.rt_priority)
    log.info(
        "policy %s: %d obs → %d actions, %s (%s)",
        spec.name,
        spec.obs_width,
        spec.n_actions,
        ", ".join(t.name for t in spec.terms),
        ", ".join(spec.sources),
    )
    log.info(
        "IMU: base_ang_vel ← %s, projected_gravity ← %s (%s)",
        spec.ang_vel_source.value,
        spec.gravity_source.value,
        spec.imu_origin,
    )
    keyboard = KeyboardCommand()
    zenoh_command = None
    estop = None
    keys: KeyReader | None = None
    recorder = None
    loop: ControlLoop | None = None
    extras = None
    telemetry = None
    try:
        try:
            if config.command_zenoh_key:
                zenoh_command = ZenohCommand(
                    config.command_zenoh_key,
                    listen=config.command_zenoh_listen,
                    on_stop=lambda: _request_exit(loop_ref, f"stop on zenoh key {config.command_zenoh_key}"),
                )
                log.info(
                    "command from zenoh key %s (%s)", config.command_zenoh_key, ", ".join(config.command_zenoh_listen)
                )
            if config.estop_zenoh_key:
                estop = ZenohEstop(config.estop_zenoh_key, listen=config.estop_zenoh_listen)
                log.info(
                    "remote e-stop on zenoh key %s (%s): keep-alive within %.2f s, or damping",
                    config.estop_zenoh_key,
                    ", ".join(config.estop_zenoh_listen),
                    config.loop.estop_timeout_s,
                )
            transport = backend.open()
            facts = backend.preflight(
                transport,
                confirm=_confirm,
                needs_torso_imu=spec.needs_torso_imu,
                max_tilt_rad=config.loop.safety.max_tilt_rad,
            )
            summary["preflight"] = facts
            preflight_done = time.monotonic()
            extras = backend.extras(transport)
            try:
                telemetry = open_telemetry(config.rerun, monitor=extras.telemetry_source, sim_scene=extras.sim_scene)
            except (TelemetryError, ValueError) as exc:
                return refuse(f"telemetry: {exc}")
        except (PreflightError, TransportError, ValueError) as exc:
            return refuse(str(exc))
        except KeyboardInterrupt:
            return refuse("interrupted during pre-flight; nothing was sent")
        schedule = CommandSchedule(config.schedule) if config.schedule is not None else None
        commands: CommandSource = (
            config.command
            or schedule
            or zenoh_command
            or _CombinedCommand(RemoteSticks(ranges=spec.commands), keyboard)
        )
        if telemetry.viewer_url:
            log.info("Rerun viewer: %s", telemetry.viewer_url)
        hooks = (telemetry.submit, *extras.hooks)
        if config.record is not None:
            from g1runtime.record import Recorder, RecordError, SessionInfo

            try:
                recorder = Recorder(
                    config.record,
                    session=SessionInfo(
                        backend=backend.name,
                        policy_path=Path(config.policy),
                        spec_path=config.spec,
                        policy=policy,
                        loop=config.loop,
                        imu_source=config.imu_source,
                        preflight=summary.get("preflight", {}),
                    ),
                )
            except (RecordError, OSError) as exc:
                return refuse(str(exc))
            transport, hooks = recorder.wrap(transport), (*hooks, recorder.on_tick)
        loop = ControlLoop(
            transport=transport,
            policy=policy,
            commands=commands,
            config=config.loop,
            hooks=hooks,
            estop=estop,
            guards=extras.guards,
        )
        loop_ref["loop"] = loop
        loop.hooks = (*loop.hooks, _first_command_after(preflight_done, summary))
        if schedule is not None:
            schedule.bind(loop.sm)
            loop.hooks = (*loop.hooks, _stop_at_the_end_of(schedule, loop))

        def on_key(ch: str) -> None:
            if ch in KEY_EVENTS:
                loop.events.put((KEY_EVENTS[ch], f"key '{ch}'"))
            else:
                keyboard.key(ch)

        keys = KeyReader(on_key)
        keyboard_on = keys.start()
        if keyboard_on:
            log.info(
                "keys: r ramp in (or re-arm after a fault), p policy, h hold, space damping, q quit; "
                "w/s a/d j/l command, z zero"
            )
        if not config.loop.autostart:
            log.info(
                "waiting in PASSIVE: press start on the remote%s to ramp in, then A%s to engage the policy "
                "(--autostart does both)",
                " (or key r)" if keyboard_on else "",
                " (or key p)" if keyboard_on else "",
            )
        try:
            loop.run()
        except LoopError as exc:
            log.error("refusing to start: %s", exc)
            _write_summary(
                config.summary_path, {**summary, **loop.summary(), "final_state": "REFUSED", "error": str(exc)}
            )
            return EXIT_REFUSED
        except KeyboardInterrupt:
            log.warning("interrupted four times: exiting at once (damping was sent)")
    finally:
        if keys is not None:
            keys.stop()
        if recorder is not None:
            recorder.close()
            summary["record"] = recorder.stats()
        if telemetry is not None:
            telemetry.close()
            summary["telemetry"] = telemetry.stats()
        for source in (zenoh_command, estop):
            if source is not None:
                source.close()
        backend.close()
    summary.update(loop.summary())
    if extras is not None and extras.summary is not None:
        summary["sim"] = extras.summary()
    _write_summary(config.summary_path, summary)
    _log_outcome(summary)
    return EXIT_FAULT if summary["faults"] or summary["final_state"] != "EXIT" else EXIT_OK


def main(argv: list[str] | None = None) -> int:
    watch_lifeline()  # started by a tool: end with it
    return main_with(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
