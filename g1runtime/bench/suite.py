"""`g1bench`: the runtime's speed, measured and printed (never asserted: these VMs are noisy).

    g1bench                    # the default set below, ~1 min
    g1bench --duration 30 --json bench.json
    g1bench SECTION [--help]   # one deeper benchmark: codec, sim, mirror, transport, telemetry, train, hotpath

The default set:
- codec: LowCmd_ encode + CRC and LowState_ decode + CRC check, fast numpy codec vs cyclonedds'
  generic IdlStruct path;
- lockstep: the real ControlLoop with the seated-hold policy against the in-process mirror — tick
  compute (state decode → observation → ONNX → safety → encode + CRC), inference, and the
  closed-loop real-time factor (loop + policy + mirror physics, one core) — for each hot path;
- mirror: the mirror alone in lockstep over an InprocBus (unpaced physics + state on the wire);
- realtime dds / zenoh: `g1run`'s path exactly (mirror as a separate process on loopback, loop
  on absolute deadlines): state-received → command-published latency, 50 Hz period error,
  missed deadlines and tick compute over `--duration` s.

Each of lockstep and realtime runs twice in the same invocation: "before" (the reference hot
path, plain sleeps, a blocking wait for the state: the earlier loop) and "after" (the lean hot
path with the rehearsal and the spin, `AFTER_REALTIME`). A `StallMonitor` thread runs throughout
and reports the machine's own stalls (sleep overshoots > 20 ms) apart, so a reader can tell the
VM from the code. `--json` holds everything printed, the goals of issue 14 under "goals".

Sections (each its own module in g1runtime/bench/, with its own options):
- codec: the default set's codec part alone;
- sim: real-time factor of the seated scene (raw mj_step, PD, robot_state, per policy step);
- mirror: what each layer of the mirror costs per physics step, and the wire part per state;
- transport: two-process ping-pong at the control rate over dds / zenoh, and a stalled reader;
- telemetry: the hook on the control thread, the worker's throughput, Rerun call styles;
- train: the trainer's control steps/s, reference vs batched stepping side by side (env alone
  and whole PPO iterations), JSON with both figures;
- hotpath: where a real-time tick loses its time — one recorded tick sequence under hot, cache-swept,
  sleeping, re-sending, spinning, rehearsed and DDS-receiving surroundings, per hot path.
"""

from __future__ import annotations

import importlib
import logging
import sys
import time

import numpy as np

from g1runtime.bench import codec as codec_bench
from g1runtime.bench.timing import print_and_save
from g1runtime.commandline.options import DEFAULT_IFACE, POSITIVE_S, CliParser, add_dds_options, configure_logging
from g1runtime.commandline.signals import terminate_as_interrupt

log = logging.getLogger("g1bench")

SECTIONS = ("codec", "sim", "mirror", "transport", "telemetry", "train", "hotpath")
"""`g1bench SECTION`: the module g1runtime.bench.SECTION, whose `main(argv)` takes the rest of the line."""


BEFORE: dict = {"hot_path": "reference"}
"""The earlier loop: reference numbers, plain sleeps, blocking wait for the state."""
AFTER_REALTIME = {"spin_s": 0.0005, "rehearse_s": 0.001}
"""`RealtimeConfig` of the "after" real-time runs."""


def _after() -> dict:
    from g1runtime.system.rt import RealtimeConfig

    return {
        "hot_path": "lean",
        "realtime": RealtimeConfig(spin_s=AFTER_REALTIME["spin_s"], rehearse_s=AFTER_REALTIME["rehearse_s"]),
    }


def lockstep(seconds: float = 20.0, hot_path: str = "lean", **loop_kw) -> dict:
    """Closed loop in one process: the numbers of the loop itself, free of OS scheduling."""
    from g1runtime.bench.reference_path import HOT_PATHS
    from g1runtime.mirror.node import Mirror, MirrorConfig
    from g1runtime.policy import DEFAULT_POLICY, load_policy
    from g1runtime.runtime.commands import FixedCommand
    from g1runtime.runtime.loop import ControlLoop, LoopConfig
    from g1runtime.runtime.state_machine import StateMachineConfig
    from g1runtime.sim.physics import SeatedG1Sim
    from g1runtime.transport import InprocBus, Role

    sim = SeatedG1Sim.from_config()
    bus = InprocBus()
    ctrl = bus.endpoint(Role.CONTROLLER)
    mirror = Mirror(sim, bus.endpoint(Role.ROBOT), MirrorConfig(lockstep=True))
    loop = ControlLoop(
        transport=ctrl,
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand((0.3, 0.0, 0.0)),
        config=LoopConfig(
            lockstep=True,
            autostart=True,
            duration_s=seconds,
            **loop_kw,
            state_machine=StateMachineConfig(ramp_s=0.5, blend_s=0.1, stop_hold_s=0.1, damping_exit_s=0.0),
        ),
        hot_path=HOT_PATHS[hot_path],
    )
    mirror.start()
    t0 = time.perf_counter()
    loop.run()
    wall = time.perf_counter() - t0
    mirror.close()
    s = loop.summary()
    return {
        "tick_compute_us": s["tick_compute_us"],
        "inference_us": s["inference_us"],
        "closed_loop_realtime_factor": round(loop.duration_s / wall, 1),
        "ticks": s["ticks"],
    }


def mirror_lockstep(steps: int = 2000) -> dict:
    """Mirror physics + wire per control period, driven by raw commands (no loop, no policy)."""
    from firmware_msgs import g1_joints as gj
    from firmware_msgs.codec import LowCmdEncoder
    from g1runtime.mirror.node import Mirror, MirrorConfig
    from g1runtime.sim.model import SEATED
    from g1runtime.sim.physics import SeatedG1Sim
    from g1runtime.transport import InprocBus, Role, Topic

    sim = SeatedG1Sim.from_config()
    bus = InprocBus()
    ctrl = bus.endpoint(Role.CONTROLLER)
    mirror = Mirror(sim, bus.endpoint(Role.ROBOT), MirrorConfig(lockstep=True))
    mirror.start()
    z = np.zeros(29)
    data = LowCmdEncoder().encode(q=SEATED.joint_array(), dq=z, tau=z, kp=gj.KP_MJLAB, kd=gj.KD_MJLAB, mode_machine=5)
    t0 = time.perf_counter()
    for _ in range(steps):
        ctrl.publish(Topic.LOWCMD, data)
    wall = time.perf_counter() - t0
    mirror.close()
    return {"control_periods_per_s": round(steps / wall, 1), "realtime_factor": round(steps * 0.02 / wall, 1)}


def realtime(
    transport: str,
    seconds: float,
    *,
    iface: str = DEFAULT_IFACE,
    domain: int | None = None,
    hot_path: str = "lean",
    **loop_kw,
) -> dict:
    """g1run's own path against a g1sim subprocess on loopback (DDS: `domain`, None = a private one)."""
    from g1runtime.backends import MirrorConfig, WireConfig, make_backend
    from g1runtime.bench.reference_path import HOT_PATHS
    from g1runtime.policy import DEFAULT_POLICY, load_policy
    from g1runtime.runtime.commands import FixedCommand
    from g1runtime.runtime.loop import ControlLoop, LoopConfig

    policy = load_policy(DEFAULT_POLICY)
    wire_config = (
        WireConfig(transport=transport, iface=iface, domain=domain)
        if transport == "dds"
        else WireConfig(transport=transport)
    )
    with make_backend(MirrorConfig(wire=wire_config, headless=True)) as backend:
        wire = backend.open()
        backend.preflight(wire, confirm=lambda _: True)
        loop = ControlLoop(
            transport=wire,
            policy=policy,
            commands=FixedCommand(),
            config=LoopConfig(autostart=True, duration_s=seconds, **loop_kw),
            hot_path=HOT_PATHS[hot_path],
        )
        loop.run()
    s = loop.summary()
    return {
        "state_to_command_us": s["state_to_command_us"],
        "period_err_us": {
            k.removeprefix("period_err_").removesuffix("_us"): v
            for k, v in s["loop"].items()
            if k.startswith("period_err")
        },
        "missed_deadlines": s["loop"]["missed_deadlines"],
        "tick_compute_us": s["tick_compute_us"],
        "control_ticks": s["ticks"],
        "faults": [f["kind"] for f in s["faults"]],
        "duration_s": s["duration_s"],
    }


def _fmt(d: dict | None, keys=("p50", "p99", "max")) -> str:
    if not d:
        return "-"
    return " / ".join(f"{d[k]:.0f}" if d.get(k) is not None else "-" for k in keys if k in d)


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 2) if a is not None and b else None


def goals(results: dict) -> dict:
    """Issue 14's goals read off this run, before and after."""
    out = {}
    for when in ("before", "after"):
        ls = results.get("lockstep", {}).get(when)
        if ls is None:
            continue
        ls_p99 = ls["tick_compute_us"]["p99"]
        row = {"lockstep_tick_p99_us": ls_p99}
        rt = results.get("realtime_dds", {}).get(when)
        if rt is not None:
            row["realtime_tick_p99_us"] = rt["tick_compute_us"]["p99"]
            row["realtime_over_lockstep_p99"] = _ratio(rt["tick_compute_us"]["p99"], ls_p99)
            row["state_to_command_p99_us"] = rt["state_to_command_us"]["p99"]
        out[when] = row
    return out


def report(results: dict) -> str:
    lines = [codec_bench.report(results["codec"]), ""]
    for when, ls in results.get("lockstep", {}).items():
        lines += [
            f"lockstep, {when} (real loop + seated-hold policy + in-process mirror, one core)",
            f"  tick compute p50/p99/max  {_fmt(ls['tick_compute_us'])} µs   (goal p99 ≤ 100 µs)",
            f"  inference p50/p99         {_fmt(ls['inference_us'], ('p50', 'p99'))} µs",
            f"  closed-loop speed         {ls['closed_loop_realtime_factor']:.1f}× real time   (goal ≥ 20×)",
            "",
        ]
    if "mirror" in results:
        mi = results["mirror"]
        lines += [
            f"mirror alone, lockstep: {mi['control_periods_per_s']:.0f} control periods/s = "
            f"{mi['realtime_factor']:.1f}× real time",
            "",
        ]
    for kind in ("dds", "zenoh"):
        for when, r in results.get(f"realtime_{kind}", {}).items():
            lines += [
                f"real time over {kind}, {when} (g1run + g1sim on loopback, {r['duration_s']:.0f} s, "
                f"{r['control_ticks']} ticks)",
                f"  state → command p50/p99/max  {_fmt(r['state_to_command_us'])} µs   (goal p99 ≤ 1000 µs)",
                f"  50 Hz period error p50/p99/max {_fmt(r['period_err_us'])} µs   (goal p99 ≤ 500 µs idle)",
                f"  missed deadlines {r['missed_deadlines']}, faults {r['faults'] or 'none'}",
                f"  tick compute p50/p99/max  {_fmt(r['tick_compute_us'])} µs   (goal p99 ≤ 1.5× lockstep)",
                "",
            ]
    for when, g in results.get("goals", {}).items():
        lines.append(
            f"goals, {when}: lockstep tick p99 {g['lockstep_tick_p99_us']} µs; real-time tick p99 "
            f"{g.get('realtime_tick_p99_us')} µs = {g.get('realtime_over_lockstep_p99')}× lockstep; "
            f"state → command p99 {g.get('state_to_command_p99_us')} µs"
        )
    if "stalls" in results:
        st = results["stalls"]
        lines.append(
            f"machine stalls (sleep overshoot > {st['threshold_ms']:.0f} ms, measured apart): "
            f"{st['stall_share_pct']}% of {st['wall_s']} s, {st['stalls']} stalls, largest "
            f"{st['largest_stall_ms']} ms; 1 ms sleep overshoot p50/p99 "
            f"{st['wakeup_overshoot_us']['p50']}/{st['wakeup_overshoot_us']['p99']} µs"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in SECTIONS:
        section = importlib.import_module(f"g1runtime.bench.{argv[0]}")
        configure_logging(quiet=True)
        return int(section.main(argv[1:]) or 0)
    p = CliParser("g1bench", __doc__)
    p.add_argument(
        "--duration", type=POSITIVE_S, default=30.0, help="seconds of each real-time DDS run (before, after)"
    )
    p.add_argument("--zenoh-duration", type=POSITIVE_S, default=10.0, help="seconds of each real-time zenoh run")
    p.add_argument("--skip-realtime", action="store_true", help="only the in-process sections")
    add_dds_options(p.add_argument_group("wire of the real-time DDS run (it starts its own mirror)"), own_mirror=True)
    p.add_argument("--json", help="also write the numbers here")
    if argv and not argv[0].startswith("-"):
        p.error(
            f"unknown section {argv[0]!r}; expected one of {', '.join(SECTIONS)}, or options only for the default set"
        )
    args = p.parse_args(argv)
    configure_logging(quiet=True)
    try:
        with terminate_as_interrupt():  # SIGTERM unwinds like Ctrl-C: the mirror is stopped on the way out
            return _run(args)
    except KeyboardInterrupt as exc:
        print(f"g1bench: interrupted ({exc or 'SIGINT'})", file=sys.stderr)
        return 130


def _run(args) -> int:
    from g1runtime.system.rt import StallMonitor

    results: dict = {"codec": codec_bench.run()}
    print(codec_bench.report(results["codec"]), flush=True)
    with StallMonitor() as stalls:
        results["lockstep"] = {"before": lockstep(**BEFORE), "after": lockstep(**_after())}
        results["mirror"] = mirror_lockstep()
        if not args.skip_realtime:
            wire = {"iface": args.iface, "domain": args.domain}
            for kind, seconds in (("dds", args.duration), ("zenoh", args.zenoh_duration)):
                results[f"realtime_{kind}"] = {
                    "before": realtime(kind, seconds, **wire, **BEFORE),
                    "after": realtime(kind, seconds, **wire, **_after()),
                }
    results["stalls"] = stalls.summary()
    results["goals"] = goals(results)
    results["after_config"] = {"hot_path": "lean", "realtime": AFTER_REALTIME}
    print()
    return print_and_save(report(results), results, args.json)


if __name__ == "__main__":
    sys.exit(main())
