"""`g1demo` (`python3 tools/dev.py demo`): the shipped seated policy drives the chair through a tour.

    g1demo                     # the tour in the MuJoCo mirror; files in runs/demo/
    g1demo --out DIR --policy P.onnx

It is `g1run` as it runs the robot — the same control loop, safety checks and state machine, real
CycloneDDS on loopback — against the mirror of the robot and the chair: forward, backward, left,
right, turn left, turn right, each from a stop, then the run's own stop (the chair settles at rest
before the hold and damping). It writes a Rerun recording and the run summary, and prints what
happened in words: how far the chair rolled, how well it followed each command, faults, files.
The mirror opens its viewer when there is a display (headless otherwise).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from g1runtime.cli import run
from g1runtime.commandline.options import EXIT_USAGE, CliParser
from g1runtime.policy import POLICIES_DIR

DEFAULT_OUT = Path("runs/demo")
AXIS_NAMES = (("forward", "backward"), ("left", "right"), ("turn left", "turn right"))
UNITS = ("m/s", "m/s", "rad/s")
AXES = ("vx", "vy", "wz")


def _leg_name(command: list[float]) -> tuple[str, int | None]:
    axis = max(range(3), key=lambda k: abs(command[k]))
    if command[axis] == 0.0:
        return "keep still", None
    return AXIS_NAMES[axis][0 if command[axis] > 0 else 1], axis


def report(summary: dict, out: Path, policy: Path) -> str:
    """The run in words, for someone who has never seen the project."""
    sim = summary.get("sim", {})
    lines = [
        f"g1demo: {policy} drove the seated G1's chair in the MuJoCo mirror, through the same loop, wire",
        "(CycloneDDS on loopback) and safety checks as on the robot.",
        "",
        f"  {'leg':<12}{'asked':>16}{'the chair did (mean)':>24}{'error (RMSE)':>15}",
    ]
    for leg in sim.get("legs", []):
        name, axis = _leg_name(leg["command"])
        if leg["mean_twist"] is None:
            continue
        k = axis if axis is not None else 2
        asked = "0" if axis is None else f"{AXES[k]} {leg['command'][k]:+.2f} {UNITS[k]}"
        if axis is None:
            did = f"|v| {max(abs(v) for v in leg['mean_twist'][:2]):.2f} m/s, |wz| {abs(leg['mean_twist'][2]):.2f}"
            err = max(leg["rmse"])
        else:
            did, err = f"{AXES[k]} {leg['mean_twist'][k]:+.2f} {UNITS[k]}", leg["rmse"][k]
        lines.append(f"  {name:<12}{asked:>16}{did:>24}{err:>15.2f}")
    lines.append("  (after 1 s of each leg; the policy was trained for ±0.6 m/s: see the README's policy section)")
    lines.append("")
    if "chair_path_m" in sim:
        lines.append(
            f"  The chair rolled {sim['chair_path_m']:.1f} m in all and ended {sim['chair_net_m']:.1f} m from "
            f"where it started; the robot stayed seated (the pelvis moved at most "
            f"{1000 * sim['pelvis_seat_dist_max_m']:.0f} mm on the seat, tilted at most "
            f"{sim['pelvis_tilt_max_deg']:.1f}°)."
        )
    for stop in summary.get("stops", []):
        settle = (
            f"settled {stop['outcome']} in {stop['settle_s']:.1f} s with the policy, then the hold and damping"
            if stop["kind"] == "settle"
            else "was cut to damping"
        )
        lines.append(f"  Stop ({stop['reason']}): the chair {settle} — the same stop as remote B or Ctrl-C.")
    faults = summary.get("faults", [])
    lines.append(
        "  Faults: none."
        if not faults
        else "  Faults: " + "; ".join(f"{f['kind']} at {f['t']:.1f} s ({f['detail']})" for f in faults)
    )
    lines += [
        "",
        f"  Telemetry: {out / 'demo.rrd'}  (open it: .venv/bin/g1view {out / 'demo.rrd'})",
        f"  Summary:   {out / 'summary.json'}",
        "  Next: the README's 'Before the real robot'; g1eval --protocol checks for a policy of your own.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = CliParser("g1demo", __doc__)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="where the recording and the summary go")
    p.add_argument("--policy", type=Path, default=POLICIES_DIR / "seated.onnx", help="the policy that drives")
    args = p.parse_args(argv)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"g1demo: error: --out {args.out}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    summary_path = args.out / "summary.json"
    summary_path.unlink(missing_ok=True)
    status = run.main_with(
        run.parse_args(
            [
                "--backend",
                "mujoco",
                "--policy",
                str(args.policy),
                "--autostart",
                "--command-schedule",
                "tour",
                "--rerun",
                f"save:{args.out / 'demo.rrd'}",
                "--summary",
                str(summary_path),
            ]
        )
    )
    if summary_path.is_file():
        shown = Path(os.path.relpath(args.policy)) if args.policy.is_absolute() else args.policy
        print(report(json.loads(summary_path.read_text()), args.out, shown), flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
