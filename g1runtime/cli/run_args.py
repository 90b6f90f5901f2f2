"""g1run's command line: every option, checked, into a frozen `RunConfig` (cli/run.py runs it).

Apart from the session so that each module has one job: what g1run was asked (here), and how a
session runs it (run.py).
"""

from __future__ import annotations

import argparse
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

from g1runtime.backends import BackendConfig, MirrorConfig, RealConfig, SupervisorConfig, WireConfig
from g1runtime.cli import peer_args, realtime_args
from g1runtime.commandline.options import (
    PRIVATE_DOMAINS,
    CliParser,
    add_verbose,
    add_wire_options,
    configure_logging,
    number,
)
from g1runtime.policy import DEFAULT_POLICY
from g1runtime.policy.observations import ImuSource
from g1runtime.runtime.commands import (
    DEFAULT_COMMAND_ENDPOINT,
    DEFAULT_COMMAND_KEY,
    CommandSchedule,
    FixedCommand,
    Segments,
)
from g1runtime.runtime.estop import DEFAULT_ESTOP_ENDPOINT
from g1runtime.runtime.loop import LoopConfig
from g1runtime.runtime.safety import SafetyConfig
from g1runtime.runtime.settle import MAX_EXIT_LEAN_RAD, SettleConfig
from g1runtime.runtime.state_machine import StateMachineConfig
from g1runtime.telemetry import parse_spec

log = logging.getLogger("g1run")

STALE_PERIODS = {"real": (3, 10), "mujoco": (25, 500)}
"""--stale-periods (default, maximum) per backend. The mirror shares this machine's CPUs with
everything else: a starved mirror is not a dead robot, so a dry run's watchdog is wider (0.5 s at
50 Hz, stated in the log). On the robot, more than 10 periods would leave it unwatched too long."""


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """Everything `g1run` was asked to do."""

    policy: Path = DEFAULT_POLICY
    spec: Path | None = None
    backend: BackendConfig = field(default_factory=MirrorConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    command: FixedCommand | None = None
    """A fixed command; None takes the remote's sticks and the keyboard."""
    schedule: Segments | None = None
    """A command schedule timed from the moment the policy drives; the run stops in order at its end."""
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
    estop_zenoh_key: str | None = None
    """Remote e-stop: a keep-alive on this zenoh key; silence → DAMPING."""
    estop_zenoh_listen: tuple[str, ...] = (DEFAULT_ESTOP_ENDPOINT,)


def _command(text: str) -> FixedCommand:
    try:
        return FixedCommand.parse(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: three values vx,vy,wz expected (m/s, m/s, rad/s), e.g. --command 0.3,0,0"
        ) from None


def _schedule(text: str) -> Segments:
    try:
        return CommandSchedule.parse(text).segments
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--command-schedule: ")) from None


def _check_rerun(spec: str) -> str | None:
    """Why a --rerun spec cannot work, checked before anything is opened (no directory is created)."""
    try:
        parsed = parse_spec(spec)
    except ValueError as exc:
        return f"--rerun: {exc}"
    if parsed.path is not None:  # save: and live+save:
        parent = parsed.path.resolve().parent
        if not parent.is_dir():
            return f"--rerun {spec}: directory '{parent}' does not exist; create it first (g1run does not)"
        if not os.access(parent, os.W_OK):
            return f"--rerun {spec}: directory '{parent}' is not writable"
    return None


def parse_args(argv: list[str] | None, doc: str | None) -> RunConfig:
    """The g1run command line (`doc`: its help text, the module docstring of cli/run.py) → RunConfig."""
    p = CliParser("g1run", doc)
    p.add_argument("--policy", type=Path, default=DEFAULT_POLICY, help="ONNX actor (default: the seated-hold policy)")
    p.add_argument("--spec", type=Path, help="policy spec TOML (default: beside the ONNX, or embedded in it)")
    p.add_argument("--backend", choices=("real", "mujoco"), default="mujoco", help="the robot, or its MuJoCo mirror")
    add_wire_options(
        p,
        own_mirror=True,
        zenoh_mode=False,
        iface_default=None,
        iface_help="DDS network interface (default: lo for the mirror; --backend real needs the "
        "robot's NIC on 192.168.123.x, never picked for you)",
        domain_help=f"DDS domain id (default: 0 for --backend real; for the mirror a private one in "
        f"{PRIVATE_DOMAINS[0]}..{PRIVATE_DOMAINS[1]})",
    )
    p.add_argument(
        "--duration",
        type=number(lo=0.0, hi=1e7, lo_open=True, unit="s"),
        help="seconds, then an orderly stop (default: until stopped)",
    )
    p.add_argument("--headless", action="store_true", help="mirror without a viewer window")
    p.add_argument("--autostart", action="store_true", help="ramp in and engage the policy without operator input")
    p.add_argument("--yes", action="store_true", help="real robot: skip the typed confirmation")
    p.add_argument("--release", action="store_true", help="real robot: release an active built-in controller")
    p.add_argument(
        "--debug-mode",
        action="store_true",
        help="real robot: I put it in debug mode (L2+R2, yellow head LED), so a silent motion switcher is "
        "expected; without it a silent switcher refuses the start",
    )
    p.add_argument(
        "--command",
        type=_command,
        help="fixed velocity command vx,vy,wz (m/s, m/s, rad/s); clamped to the policy's ranges (logged)",
    )
    p.add_argument(
        "--command-schedule",
        type=_schedule,
        metavar="SPEC",
        help="commands in segments from the moment the policy drives, 'SECONDS@vx,vy,wz …' or 'tour' "
        "(the demo's); at its end the run stops in order (the chair settles first)",
    )
    p.add_argument(
        "--command-zenoh",
        metavar="KEY",
        help=f"take the command from a zenoh key (e.g. {DEFAULT_COMMAND_KEY}; the payload "
        f"'stop' ends the run in order); listens on {DEFAULT_COMMAND_ENDPOINT} unless --command-zenoh-listen is given",
    )
    p.add_argument("--command-zenoh-listen", action="append", default=[], help="endpoint for --command-zenoh")
    p.add_argument(
        "--lockstep", action="store_true", help="mirror: one control period per command, faster than real time"
    )
    p.add_argument(
        "--ramp-s",
        type=number(lo=0.5, hi=60.0, unit="s"),
        help=f"ramp from the measured posture to the seated default (0.5..60 s; default "
        f"{StateMachineConfig().ramp_s:g}, or the robot profile's)",
    )
    p.add_argument(
        "--exit-lean",
        type=number(lo=0.0, hi=MAX_EXIT_LEAN_RAD, unit="rad"),
        default=SettleConfig().exit_lean_rad,
        help="the hold before damping at the end of a run raises both hip pitch targets this much, tipping the "
        "pelvis back on the seat so damping does not fold the robot forward over its knees (default %(default)s; "
        "0: the seated default)",
    )
    p.add_argument(
        "--max-tilt-deg",
        type=number(lo=0.0, hi=70.0, unit="°", lo_open=True),
        default=45.0,
        help="pelvis tilt that trips damping, and the most a start may show (0..70°)",
    )
    p.add_argument(
        "--stale-periods",
        type=number(lo=1, hi=STALE_PERIODS["mujoco"][1], unit="", integer=True),
        help="control periods the loop ran without a fresh LowState_ that trip damping "
        "(default: 3 on the robot, at most 10; 25 for the mirror)",
    )
    p.add_argument(
        "--send-rate-hz",
        type=number(lo=10.0, hi=2000.0, unit="Hz"),
        default=500.0,
        help="LowCmd_ re-send rate (10..2000 Hz)",
    )
    p.add_argument(
        "--on-fault",
        choices=("exit", "stay"),
        help="after a fault: exit (after 1 s of damping) or stay damped for the operator to re-arm "
        "(default: stay on the robot, exit for the mirror and with --autostart)",
    )
    p.add_argument(
        "--estop-zenoh",
        metavar="KEY",
        help="remote e-stop: keep-alives on this zenoh key; none for "
        f"--estop-timeout-s → damping, payload 'stop' → damping; listens on {DEFAULT_ESTOP_ENDPOINT}",
    )
    p.add_argument("--estop-zenoh-listen", action="append", default=[], help="endpoint for --estop-zenoh")
    p.add_argument(
        "--estop-timeout-s",
        type=number(lo=0.05, hi=10.0, unit="s"),
        default=0.5,
        help="keep-alive lapse that trips damping (0.05..10 s, default 0.5)",
    )
    p.add_argument("--sim-arg", action="append", default=[], help="extra argument for g1sim (repeatable)")
    peer_args.add_arguments(p, number)
    p.add_argument(
        "--rt-priority",
        type=number(lo=1, hi=99, unit="", integer=True),
        metavar="N",
        help="run the loop under SCHED_FIFO priority N (1..99; needs root or CAP_SYS_NICE)",
    )
    realtime_args.add_arguments(p, number)
    p.add_argument(
        "--rerun",
        default="off",
        metavar="live|save:PATH.rrd|live+save:PATH.rrd|off",
        help="telemetry in Rerun: a viewer on loopback (live, live:web, live:native; falls back to the "
        "web viewer), a file, both, or off",
    )
    p.add_argument("--summary", type=Path, help="write a JSON summary of the run here")
    p.add_argument(
        "--record",
        type=Path,
        metavar="PATH.mcap",
        help="record every LowState_/IMU/BMS/LowCmd_ sample and every control tick (g1replay re-runs it)",
    )
    add_verbose(p)
    args = p.parse_args(argv)
    stale_default, stale_max = peer_args.stale_periods(args) or STALE_PERIODS[args.backend]
    if args.stale_periods is not None and args.stale_periods > stale_max:
        p.error(
            f"--stale-periods {args.stale_periods}: expected an integer in [1, {stale_max}] for --backend "
            f"{args.backend}" + (" (a longer watchdog leaves the robot unwatched)" if args.backend == "real" else "")
        )
    rerun_problem = _check_rerun(args.rerun)
    if rerun_problem:
        p.error(rerun_problem)
    if args.backend == "real" and args.transport == "dds" and not args.iface:
        p.error(
            "--iface: the real robot needs the network interface on its subnet (192.168.123.x), e.g. "
            "--iface enp3s0; g1run never picks one for you"
        )
    configure_logging(args.verbose)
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
    if sum(x is not None for x in (args.command, args.command_schedule, args.command_zenoh)) > 1:
        p.error("--command, --command-schedule and --command-zenoh: choose one command source")
    peer = peer_args.settings(args, p)
    try:
        sup = SupervisorConfig(damping_s=args.supervisor_damping_s)
        backend: BackendConfig = (
            RealConfig(
                wire=wire,
                release=args.release,
                assume_yes=args.yes,
                supervisor=sup,
                debug_mode=args.debug_mode,
                profile=peer.profile,
            )
            if args.backend == "real"
            else MirrorConfig(
                wire=wire, headless=args.headless, sim_args=tuple(args.sim_arg), lockstep=args.lockstep, supervisor=sup
            )
        )
    except ValueError as exc:
        p.error(str(exc))
    stale_periods = args.stale_periods if args.stale_periods is not None else stale_default
    if args.backend == "mujoco" and args.stale_periods is None:
        log.info(
            "dry run: the stale-state watchdog trips after %d control periods without a fresh state (the mirror "
            "shares this machine's CPUs; the robot's default is %d; --stale-periods)",
            stale_periods,
            STALE_PERIODS["real"][0],
        )
    on_fault = args.on_fault or ("stay" if args.backend == "real" and not args.autostart else "exit")
    loop = LoopConfig(
        duration_s=args.duration,
        send_rate_hz=args.send_rate_hz,
        lockstep=args.lockstep,
        autostart=args.autostart,
        exit_on_fault=on_fault == "exit",
        estop_timeout_s=args.estop_timeout_s,
        state_machine=StateMachineConfig(ramp_s=peer.ramp_s if args.ramp_s is None else args.ramp_s),
        settle=SettleConfig(exit_lean_rad=args.exit_lean),
        safety=SafetyConfig(
            max_tilt_rad=float(np.deg2rad(args.max_tilt_deg)),
            stale_control_periods=stale_periods,
            damping_kd=peer.damping_kd,
            passive_kd=peer.passive_kd,
        ),
        robot_profile=peer.profile,
        **realtime_args.loop_fields(p, args),
    )
    return RunConfig(
        policy=args.policy,
        spec=args.spec,
        backend=backend,
        loop=loop,
        command=args.command,
        schedule=args.command_schedule,
        command_zenoh_key=args.command_zenoh,
        command_zenoh_listen=tuple(args.command_zenoh_listen) or (DEFAULT_COMMAND_ENDPOINT,),
        imu_source=ImuSource(args.imu_source) if args.imu_source else None,
        rt_priority=args.rt_priority,
        rerun=args.rerun,
        summary_path=args.summary,
        record=args.record,
        estop_zenoh_key=args.estop_zenoh,
        estop_zenoh_listen=tuple(args.estop_zenoh_listen) or (DEFAULT_ESTOP_ENDPOINT,),
    )
