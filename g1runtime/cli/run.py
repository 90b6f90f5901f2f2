"""`g1run`: run a seated-locomotion policy on the G1 (`--backend real`) or its MuJoCo mirror.

    g1run                                       # dry run: mirror + seated-hold policy, until stopped
    g1run --policy policies/seated.onnx --command 0.3,0,0 --autostart --duration 20
    g1run --policy seated.onnx --backend real --iface enp3s0

Operator inputs: Unitree remote (start = ramp in, A = policy, B = back to hold, select = damping)
and the keyboard (r = ramp in, p = policy, h = hold, space = damping, q = stop and exit;
w/s a/d j/l = ±vx ±vy ±wz, z = zero command). Ctrl-C damps and exits; a second Ctrl-C exits at once.
Exit status: 0 after a normal end, 1 after a fault, 2 when the start was refused (nothing sent).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

from g1runtime.backends import BackendConfig, MirrorConfig, PreflightError, RealConfig, WireConfig, make_backend
from g1runtime.cli.keyboard import KeyReader
from g1runtime.runtime.commands import (
    DEFAULT_COMMAND_ENDPOINT,
    DEFAULT_COMMAND_KEY,
    CommandSource,
    FixedCommand,
    KeyboardCommand,
    RemoteSticks,
    ZenohCommand,
)
from g1runtime.runtime.loop import ControlLoop, LoopConfig, LoopError
from g1runtime.runtime.observations import ImuSource
from g1runtime.policy import DEFAULT_POLICY, PolicyError, load_policy
from g1runtime.runtime.safety import SafetyConfig
from g1runtime.runtime.state_machine import Event, StateMachineConfig
from g1runtime.telemetry import TelemetryError, open_telemetry, parse_spec
from g1runtime.transport import TransportError

log = logging.getLogger("g1run")

KEY_EVENTS = {"r": Event.START, "p": Event.ENGAGE, "h": Event.DISENGAGE, " ": Event.ESTOP, "q": Event.EXIT}

EXIT_OK, EXIT_FAULT, EXIT_REFUSED = 0, 1, 2


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """Everything `g1run` was asked to do."""

    policy: Path = DEFAULT_POLICY
    spec: Path | None = None
    backend: BackendConfig = field(default_factory=MirrorConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    command: FixedCommand | None = None
    """A fixed command; None takes the remote's sticks and the keyboard."""
    command_zenoh_key: str | None = None
    """Take the command from this zenoh key instead."""
    command_zenoh_listen: tuple[str, ...] = (DEFAULT_COMMAND_ENDPOINT,)
    imu_source: ImuSource | None = None
    """Override which IMU feeds base_ang_vel (torso ↔ torso_from_pelvis, or settle an unstated one)."""
    rt_priority: int | None = None
    """SCHED_FIFO priority for this process (less jitter from other processes)."""
    rerun: str = "off"
    """Telemetry spec: live[:web|:native], save:PATH.rrd or off."""
    summary_path: Path | None = None
    record: Path | None = None
    """Record every wire sample and control tick to this MCAP file (`g1replay` re-runs it)."""


def parse_args(argv: list[str] | None = None) -> RunConfig:
    p = argparse.ArgumentParser(prog="g1run", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, default=DEFAULT_POLICY, help="ONNX actor (default: the seated-hold policy)")
    p.add_argument("--spec", type=Path, help="policy spec TOML (default: beside the ONNX, or embedded in it)")
    p.add_argument("--backend", choices=("real", "mujoco"), default="mujoco")
    p.add_argument("--transport", choices=("dds", "zenoh"), default="dds")
    p.add_argument("--iface", help="DDS network interface (real robot: the NIC on 192.168.123.x; mirror: lo)")
    p.add_argument("--domain", type=int, help="DDS domain id (real robot: 0; mirror: a private one)")
    p.add_argument("--zenoh-connect", action="append", default=[], help="zenoh endpoint to connect to, e.g. tcp/192.168.123.164:7447")
    p.add_argument("--zenoh-listen", action="append", default=[], help="zenoh endpoint to listen on (default: none)")
    p.add_argument("--duration", type=float, help="seconds, then an orderly stop (default: until stopped)")
    p.add_argument("--headless", action="store_true", help="mirror without a viewer window")
    p.add_argument("--autostart", action="store_true", help="ramp in and engage the policy without operator input")
    p.add_argument("--yes", action="store_true", help="real robot: skip the typed confirmation")
    p.add_argument("--release", action="store_true", help="real robot: release an active built-in controller")
    p.add_argument("--command", type=FixedCommand.parse, help="fixed velocity command vx,vy,wz (m/s, m/s, rad/s)")
    p.add_argument("--command-zenoh", metavar="KEY", help=f"take the command from a zenoh key (e.g. {DEFAULT_COMMAND_KEY}); "
                   f"listens on {DEFAULT_COMMAND_ENDPOINT} unless --command-zenoh-listen is given")
    p.add_argument("--command-zenoh-listen", action="append", default=[], help="endpoint for --command-zenoh")
    p.add_argument("--lockstep", action="store_true", help="mirror: one control period per command, faster than real time")
    p.add_argument("--ramp-s", type=float, default=3.0, help="ramp from the measured posture to the seated default")
    p.add_argument("--max-tilt-deg", type=float, default=45.0, help="pelvis tilt that trips damping")
    p.add_argument("--stale-periods", type=int, default=3,
                   help="control periods without a fresh LowState_ that trip damping (default 3)")
    p.add_argument("--send-rate-hz", type=float, default=500.0, help="LowCmd_ re-send rate")
    p.add_argument("--sim-arg", action="append", default=[], help="extra argument for g1sim (repeatable)")
    p.add_argument("--imu-source", choices=[s.value for s in ImuSource],
                   help="which IMU feeds base_ang_vel: 'torso_from_pelvis' computes the torso IMU from the pelvis IMU "
                        "and the waist (for robots/simulators without rt/secondary_imu); default: the policy's contract")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run the loop under SCHED_FIFO priority N (1..99; needs root or CAP_SYS_NICE)")
    p.add_argument("--rerun", default="off", metavar="live|save:PATH.rrd|off",
                   help="telemetry in Rerun: a viewer on loopback (live, live:web, live:native), a file, or off")
    p.add_argument("--summary", type=Path, help="write a JSON summary of the run here")
    p.add_argument("--record", type=Path, metavar="PATH.mcap",
                   help="record every LowState_/IMU/BMS/LowCmd_ sample and every control tick (g1replay re-runs it)")
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )
    import numpy as np

    wire = WireConfig(
        transport=args.transport,
        iface=args.iface,
        domain=args.domain,
        zenoh_connect=tuple(args.zenoh_connect),
        zenoh_listen=tuple(args.zenoh_listen),
        zenoh_mode="client" if args.backend == "real" and args.zenoh_connect else "peer",
    )
    if args.backend == "real" and args.lockstep:
        p.error("--lockstep is only for the MuJoCo mirror")
    backend: BackendConfig
    try:
        if args.backend == "real":
            backend = RealConfig(wire=wire, release=args.release, assume_yes=args.yes)
        else:
            backend = MirrorConfig(wire=wire, headless=args.headless, sim_args=tuple(args.sim_arg), lockstep=args.lockstep)
    except ValueError as exc:
        p.error(str(exc))
    loop = LoopConfig(
        duration_s=args.duration,
        send_rate_hz=args.send_rate_hz,
        lockstep=args.lockstep,
        autostart=args.autostart,
        state_machine=StateMachineConfig(ramp_s=args.ramp_s),
        safety=SafetyConfig(max_tilt_rad=float(np.deg2rad(args.max_tilt_deg)), stale_control_periods=args.stale_periods),
    )
    return RunConfig(
        policy=args.policy,
        spec=args.spec,
        backend=backend,
        loop=loop,
        command=args.command,
        command_zenoh_key=args.command_zenoh,
        command_zenoh_listen=tuple(args.command_zenoh_listen) or (DEFAULT_COMMAND_ENDPOINT,),
        imu_source=ImuSource(args.imu_source) if args.imu_source else None,
        rt_priority=args.rt_priority,
        rerun=args.rerun,
        summary_path=args.summary,
        record=args.record,
    )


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


def main_with(config: RunConfig) -> int:
    """Run one session; returns the exit status."""
    backend = make_backend(config.backend)
    summary: dict = {"backend": backend.name, "policy": str(config.policy)}
    try:
        policy = load_policy(config.policy, config.spec, imu_source=config.imu_source)
    except PolicyError as exc:
        log.error("refusing to start: %s", exc)
        _write_summary(config.summary_path, {**summary, "final_state": "REFUSED", "error": str(exc)})
        return EXIT_REFUSED
    spec = policy.spec
    if config.rt_priority is not None:
        _set_rt_priority(config.rt_priority)
    log.info("policy %s: %d obs → %d actions, %s (%s)", spec.name, spec.obs_width, spec.n_actions,
             ", ".join(t.name for t in spec.terms), ", ".join(spec.sources))
    log.info("IMU: base_ang_vel ← %s, projected_gravity ← %s (%s)", spec.ang_vel_source.value,
             spec.gravity_source.value, spec.imu_origin)

    try:
        parse_spec(config.rerun)
    except ValueError as exc:
        log.error("refusing to start: --rerun: %s", exc)
        return EXIT_REFUSED
    keyboard = KeyboardCommand()
    zenoh_command = None
    if config.command_zenoh_key:
        zenoh_command = ZenohCommand(config.command_zenoh_key, listen=config.command_zenoh_listen)
        log.info("command from zenoh key %s (%s)", config.command_zenoh_key, ", ".join(config.command_zenoh_listen))
    commands: CommandSource = (
        config.command or zenoh_command or _CombinedCommand(RemoteSticks(ranges=spec.commands), keyboard)
    )
    keys: KeyReader | None = None
    recorder = None
    loop: ControlLoop | None = None
    extras = None
    telemetry = None
    previous_handlers = {}
    try:
        try:
            transport = backend.open()
            facts = backend.preflight(transport, confirm=_confirm, needs_torso_imu=spec.needs_torso_imu)
        except (PreflightError, TransportError, ValueError) as exc:
            log.error("refusing to start: %s", exc)
            _write_summary(config.summary_path, {**summary, "final_state": "REFUSED", "error": str(exc)})
            return EXIT_REFUSED
        summary["preflight"] = facts
        extras = backend.extras(transport)
        try:
            telemetry = open_telemetry(config.rerun, monitor=extras.telemetry_source, sim_scene=extras.sim_scene)
        except (TelemetryError, ValueError) as exc:
            log.error("refusing to start: telemetry: %s", exc)
            _write_summary(config.summary_path, {**summary, "final_state": "REFUSED", "error": str(exc)})
            return EXIT_REFUSED
        if telemetry.viewer_url:
            log.info("Rerun viewer: %s", telemetry.viewer_url)
        hooks = (telemetry.submit,)
        if config.record is not None:
            from g1runtime.record import Recorder, RecordError, SessionInfo

            try:
                recorder = Recorder(config.record, session=SessionInfo(
                    backend=backend.name, policy_path=Path(config.policy), spec_path=config.spec, policy=policy,
                    loop=config.loop, imu_source=config.imu_source))
            except (RecordError, OSError) as exc:
                log.error("refusing to start: %s", exc)
                _write_summary(config.summary_path, {**summary, "final_state": "REFUSED", "error": str(exc)})
                return EXIT_REFUSED
            transport, hooks = recorder.wrap(transport), (*hooks, recorder.on_tick)
        loop = ControlLoop(transport=transport, policy=policy, commands=commands, config=config.loop, hooks=hooks)

        def on_key(ch: str) -> None:
            if ch in KEY_EVENTS:
                loop.events.put((KEY_EVENTS[ch], f"key '{ch}'"))
            else:
                keyboard.key(ch)

        interrupts = {"n": 0}

        def on_signal(signum, frame):
            interrupts["n"] += 1
            name = signal.Signals(signum).name
            if interrupts["n"] > 1:
                raise KeyboardInterrupt
            loop.events.put((Event.ESTOP, name))
            loop.events.put((Event.EXIT, name))

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous_handlers[sig] = signal.signal(sig, on_signal)
        keys = KeyReader(on_key)
        if keys.start():
            log.info("keys: r ramp in, p policy, h hold, space damping, q quit; w/s a/d j/l command, z zero")
        try:
            loop.run()
        except LoopError as exc:
            log.error("refusing to start: %s", exc)
            _write_summary(config.summary_path, {**summary, **loop.summary(), "final_state": "REFUSED", "error": str(exc)})
            return EXIT_REFUSED
        except KeyboardInterrupt:
            log.warning("interrupted twice: exiting at once (damping was sent)")
    finally:
        if keys is not None:
            keys.stop()
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
        if recorder is not None:
            recorder.close()
            summary["record"] = recorder.stats()
        if telemetry is not None:
            telemetry.close()
            summary["telemetry"] = telemetry.stats()
        if zenoh_command is not None:
            zenoh_command.close()
        backend.close()
    summary.update(loop.summary())
    if extras is not None and extras.summary is not None:
        summary["sim"] = extras.summary()
    _write_summary(config.summary_path, summary)
    log.info(
        "ended in %s after %.1f s: %d ticks, %d faults, %d missed deadlines, tick p99 %s µs",
        summary["final_state"], summary["duration_s"], summary["ticks"], len(summary["faults"]),
        summary["loop"]["missed_deadlines"], summary["tick_compute_us"]["p99"],
    )
    return EXIT_FAULT if summary["faults"] or summary["final_state"] != "EXIT" else EXIT_OK


def main(argv: list[str] | None = None) -> int:
    return main_with(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
