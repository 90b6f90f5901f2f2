"""`g1sim`: the MuJoCo mirror of the seated G1 as a robot on the wire (real time or lockstep).

    g1sim                                       # DDS domain 1 on lo, viewer if a display exists
    g1sim --headless --duration 30 --remote "start@1,A@3"
    g1sim --lockstep --transport zenoh --zenoh-listen tcp/127.0.0.1:7447
    g1sim --builtin-mode ai                     # CheckMode says "ai" until ReleaseMode
    g1sim --peer-profile unitree_mujoco         # play Unitree's Python simulator (crc/tick/mode_machine 0, 200 Hz)

Defaults follow Unitree's simulator convention (domain 1 on lo); the real robot is domain 0 on
its own NIC, so the two never meet by accident. SIGINT/SIGTERM or --duration stop it cleanly.
Exit status: 0 after a normal end, 1 after an error while running, 2 when it could not start.
"""

from __future__ import annotations

import logging
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

from g1runtime.commandline.options import (
    EXIT_ERROR,
    EXIT_OK,
    EXIT_USAGE,
    POSITIVE_S,
    CliParser,
    WireOptions,
    add_joint_friction,
    add_verbose,
    add_wire_options,
    configure_logging,
    number,
    wire_options,
)
from g1runtime.mirror.node import Mirror, MirrorConfig
from g1runtime.mirror.peer_profile import PEER_PROFILES, ROBOT_QUIRKS
from g1runtime.sim.model import POSES, SceneConfig
from g1runtime.system.process import watch_lifeline
from g1runtime.transport.base import Role, TransportError

log = logging.getLogger("g1sim")


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Everything `g1sim` needs."""

    wire: WireOptions = field(default_factory=WireOptions)
    """Transport, interface, domain (default 1 on lo), zenoh endpoints (the mirror listens)."""
    robot_xml: Path | None = None
    """Robot MJCF instead of the built-in one."""
    joint_friction_nm: float = 0.0
    """Coulomb friction on every robot joint (`SceneConfig.joint_friction_nm`)."""
    duration_s: float | None = None
    """Stop after this much wall time; None runs until SIGINT/SIGTERM."""
    verbose: bool = False
    mirror: MirrorConfig = field(default_factory=MirrorConfig)

    def __post_init__(self) -> None:
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"--duration {self.duration_s}: expected a positive number of seconds")


def parse_args(argv: list[str] | None = None) -> SimConfig:
    ap = CliParser("g1sim", __doc__)
    add_wire_options(ap)
    ap.add_argument("--headless", action="store_true", help="no viewer window")
    ap.add_argument(
        "--duration",
        type=POSITIVE_S,
        default=None,
        metavar="S",
        help="stop after S seconds of wall time (default: until SIGINT/SIGTERM)",
    )
    ap.add_argument(
        "--state-rate-hz",
        type=number(lo=1.0, hi=2000.0, unit="Hz"),
        default=None,
        help="LowState_ rate in real time (default 500, or the peer profile's)",
    )
    ap.add_argument(
        "--seed",
        type=number(lo=0, integer=True),
        default=None,
        help="seed for the starting joint noise (default: none)",
    )
    ap.add_argument(
        "--lockstep",
        action="store_true",
        help="advance one control period per LowCmd_ (evaluation, faster than real time)",
    )
    ap.add_argument("--pose", choices=sorted(POSES), default="seated", help="starting pose")
    ap.add_argument(
        "--start-limp",
        action="store_true",
        help="motors disabled until the first LowCmd_ (default: they hold the start pose)",
    )
    ap.add_argument(
        "--remote",
        default="",
        metavar="SCRIPT",
        help='scripted remote, e.g. "start@1,A@3,select@10" (KEY[+KEY]@T[:DUR], lx|ly|rx|ry=V@T)',
    )
    ap.add_argument(
        "--builtin-mode",
        default="",
        metavar="NAME",
        help="pretend built-in motion mode NAME owns the robot until ReleaseMode (DDS only)",
    )
    ap.add_argument(
        "--mode-machine",
        type=number(lo=0, hi=255, integer=True),
        default=None,
        help="LowState_.mode_machine to report (default 5, or the peer profile's)",
    )
    ap.add_argument(
        "--peer-profile",
        choices=sorted(PEER_PROFILES),
        help="play another peer than the G1: unitree_mujoco = crc, tick and mode_machine 0, 200 Hz, no "
        "rt/secondary_imu, no motion-switcher answer, PD torque computed once per LowCmd_ and held",
    )
    ap.add_argument(
        "--gamepad", default="/dev/input/js0", metavar="DEV", help="joystick device for the remote, 'none' to disable"
    )
    ap.add_argument("--robot-xml", type=Path, default=None, metavar="PATH", help="robot MJCF instead of the built-in")
    add_joint_friction(ap, "")
    add_verbose(ap)
    args = ap.parse_args(argv)
    quirks, peer = PEER_PROFILES[args.peer_profile] if args.peer_profile else (ROBOT_QUIRKS, {})
    if args.peer_profile:
        logging.getLogger("g1sim").warning("playing %s, not the G1: %s, %s", args.peer_profile, quirks, peer)
    state_rate_hz = args.state_rate_hz if args.state_rate_hz is not None else peer.get("state_rate_hz", 500.0)
    mode_machine = args.mode_machine if args.mode_machine is not None else peer.get("mode_machine", 5)
    try:
        mirror = MirrorConfig(
            quirks=quirks,
            state_rate_hz=state_rate_hz,
            mode_machine=mode_machine,
            lockstep=args.lockstep,
            pose=args.pose,
            hold_start_pose=not args.start_limp,
            seed=args.seed,
            remote_script=args.remote,
            builtin_mode=args.builtin_mode,
            headless=args.headless,
            gamepad_device=None if args.gamepad == "none" else args.gamepad,
        )
        return SimConfig(
            wire=wire_options(args),
            robot_xml=args.robot_xml,
            joint_friction_nm=args.joint_friction,
            duration_s=args.duration,
            verbose=args.verbose,
            mirror=mirror,
        )
    except ValueError as exc:
        ap.error(str(exc))
        raise  # unreachable: ap.error exits


def _open_wire(config: SimConfig):
    from g1runtime.transport import open_transport

    return open_transport(config.wire.transport, Role.ROBOT, **config.wire.transport_options())


def run(config: SimConfig) -> int:
    """Run the mirror until stopped; returns the exit status."""
    configure_logging(config.verbose)
    # started by g1run / a tool: end with it, however it ends; a mirror whose controller died has
    # nothing to finish, so it is gone within a second even when its clean stop is slow (a busy host)
    watch_lifeline(grace_s=1.0)
    from g1runtime.sim.physics import SeatedG1Sim

    try:
        sim = SeatedG1Sim.from_config(
            SceneConfig(robot_xml=config.robot_xml, joint_friction_nm=config.joint_friction_nm)
        )
        wire = _open_wire(config)
    except (ValueError, TransportError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    status = EXIT_OK
    try:
        with wire, Mirror(sim, wire, config.mirror) as mirror:

            def stop(signum, _frame):
                log.info("%s: stopping", signal.Signals(signum).name)
                mirror.request_stop()

            previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
            try:
                stats = mirror.run(duration_s=config.duration_s)
            finally:
                for s, handler in previous.items():
                    signal.signal(s, handler)
            log.info(
                "stopped after %.1f s simulated: %d states, %d commands applied, %d ignored or rejected; "
                "at most %d controller(s) wrote rt/lowcmd at once",
                stats.sim_time_s,
                stats.states_published,
                stats.commands_applied,
                stats.commands_received - stats.commands_applied,
                stats.lowcmd_controllers_max,
            )
    except (ValueError, TransportError) as exc:
        log.error("%s", exc)
        status = EXIT_USAGE
    except Exception:
        log.exception("the mirror failed")
        status = EXIT_ERROR
    return status


def main(argv: list[str] | None = None) -> int:
    """The console-script entry point: parse → SimConfig → run."""
    return run(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
