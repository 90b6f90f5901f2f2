"""`g1replay`: re-run a `g1run --record` file through observation builder, policy and safety, offline.

    g1replay run.mcap                           # the recorded policy: every command bit-exact?
    g1replay run.mcap --policy other.onnx       # another policy on the same states: how far, where clamped
    g1replay run.mcap --rerun save:run.rrd      # and the ticks as a Rerun file

Exit status: 0 when the replay matched (or, with another policy, ran to the end), 1 at the first
difference (named by tick and joint), 2 when the file or the policy cannot be used.
"""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from g1runtime.commandline.options import CliParser, add_verbose, configure_logging
from g1runtime.policy import PolicyError
from g1runtime.policy.observations import ImuSource
from g1runtime.record import RecordingError, ReplayResult, read_recording, replay

log = logging.getLogger("g1replay")

EXIT_OK, EXIT_MISMATCH, EXIT_BAD_INPUT = 0, 1, 2


@dataclass(frozen=True, kw_only=True)
class ReplayConfig:
    """What `g1replay` was asked to do."""

    recording: Path
    policy: Path | None = None
    """Replay with this policy instead of the recorded one (None: the one attached to the file)."""
    spec: Path | None = None
    """Spec TOML for `policy` (default: beside it, or embedded in it)."""
    imu_source: ImuSource | None = None
    """Which IMU feeds `policy`'s base_ang_vel (as g1run --imu-source; default: its contract)."""
    rerun: str = "off"
    """save:PATH.rrd writes the replayed ticks as telemetry; off does not."""
    report_path: Path | None = None
    """Write the result as JSON here."""


def parse_args(argv: list[str] | None = None) -> ReplayConfig:
    p = CliParser("g1replay", __doc__)
    p.add_argument("recording", type=Path, help="a file written by g1run --record")
    p.add_argument("--policy", type=Path, help="another ONNX policy to run over the recorded states")
    p.add_argument("--spec", type=Path, help="spec TOML for --policy")
    p.add_argument("--imu-source", choices=[s.value for s in ImuSource], help="as g1run --imu-source, for --policy")
    p.add_argument(
        "--rerun", default="off", metavar="save:PATH.rrd|off", help="write the replayed ticks to a Rerun file"
    )
    p.add_argument("--report", type=Path, help="write the result as JSON here")
    add_verbose(p)
    args = p.parse_args(argv)
    configure_logging(args.verbose, quiet=True)
    if (args.spec is not None or args.imu_source is not None) and args.policy is None:
        p.error("--spec and --imu-source go with --policy (the recorded policy replays as it ran)")
    return ReplayConfig(
        recording=args.recording,
        policy=args.policy,
        spec=args.spec,
        rerun=args.rerun,
        report_path=args.report,
        imu_source=ImuSource(args.imu_source) if args.imu_source else None,
    )


def _as_dict(result: ReplayResult) -> dict:
    return {
        "mode": result.mode,
        "bit_exact": result.bit_exact,
        "ticks_recorded": result.ticks_recorded,
        "ticks_replayed": result.ticks_replayed,
        "commands_compared": result.commands_compared,
        "mismatch": None if result.mismatch is None else {**result.mismatch.__dict__, "text": str(result.mismatch)},
        "faults": result.faults,
        "recorded_faults": result.recorded_faults,
        "interventions": len(result.interventions),
        "first_interventions": result.interventions[:20],
        "joint_stats": result.joint_stats,
        "first_state_difference": result.first_state_difference,
    }


def _print_other(result: ReplayResult) -> None:
    print(f"another policy over {result.ticks_replayed} recorded ticks (open loop: the states are the recorded ones)")
    print("                               vs the recorded targets        safety changed its targets")
    print("joint                          max |Δ| rad  rms rad  at tick   in ticks  by at most rad")
    for name, s in sorted(result.joint_stats.items(), key=lambda kv: -kv[1]["max_abs_rad"]):
        print(
            f"  {name:<28} {s['max_abs_rad']:>10.4f} {s['rms_rad']:>8.4f} {s['tick_of_max']:>8}"
            f"   {s['safety_ticks']:>8}  {s['safety_max_rad']:>13.4f}"
        )
    print(f"safety clamps would have changed targets in {len(result.interventions)} ticks", end="")
    if result.interventions:
        k, t, (lim, eff, step) = result.interventions[0]
        print(f", first at tick {k} (t={t:.3f} s: {lim} joint-limit, {eff} effort, {step} step)", end="")
    print()
    print(f"faults: replayed {result.faults or 'none'}; recorded {result.recorded_faults or 'none'}")
    if result.first_state_difference is not None:
        k, was, now = result.first_state_difference
        print(f"state machines first differ at tick {k}: recorded {was}, replayed {now}")


def main_with(config: ReplayConfig) -> int:
    telemetry = None
    try:
        rec = read_recording(config.recording)
        if not rec.complete:
            print(f"warning: {config.recording}: {rec.problem}", file=sys.stderr)
        sink = None
        if config.rerun != "off":
            from g1runtime.telemetry import TelemetryConfig, TelemetryError, open_telemetry, parse_spec

            spec = parse_spec(config.rerun)
            if spec.mode != "save":
                raise ValueError(f"--rerun {config.rerun!r}: g1replay writes files only (save:PATH.rrd)")
            try:  # room for every tick: a replay outruns the worker, and nothing may be dropped
                telemetry = open_telemetry(spec, config=TelemetryConfig(queue_size=len(rec.ticks) + 16))
            except TelemetryError as exc:
                raise ValueError(str(exc)) from exc
            sink = telemetry.submit
        result = replay(rec, policy_path=config.policy, spec_path=config.spec, imu_source=config.imu_source, sink=sink)
    except (RecordingError, PolicyError, ValueError) as exc:
        print(f"g1replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        if telemetry is not None:
            telemetry.close()
    if telemetry is not None:
        stats = telemetry.stats()
        print(f"rerun: {stats['logged_ticks']} ticks written ({config.rerun}), {stats['dropped']['ticks']} dropped")
    if config.report_path is not None:
        config.report_path.write_text(json.dumps(_as_dict(result), indent=2, default=str))
    if result.mode == "other":
        _print_other(result)
        return EXIT_OK
    if result.mismatch is not None:
        print(f"g1replay: NOT bit-exact: {result.mismatch}", file=sys.stderr)
        return EXIT_MISMATCH
    print(
        f"bit-exact: {result.ticks_replayed} ticks, {result.commands_compared} LowCmd_ messages identical "
        f"(targets, gains, states and faults too); faults {result.faults or 'none'}"
    )
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    return main_with(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
