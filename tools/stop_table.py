#!/usr/bin/env python3
"""The README's stop table: g1eval's `stops` protocol, and the same stops without the settle.

    .venv/bin/python tools/stop_table.py [--policy policies/seated.onnx] [--workers 2]

Prints markdown rows: per direction and stop path, the chair's speed when the stop came, how the
settle ended, how far the chair rolled after, the worst pelvis and torso tilt until 3 s after the
run ended — and, last, the worst pelvis tilt of the same stop with the hold at once (the settle
switched off): with the seated default as the hold (what every stop did before the settle and the
exit posture existed), and with the exit posture's lean alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from g1runtime.eval import protocols, report  # noqa: E402
from g1runtime.eval.runner import run_all  # noqa: E402
from g1runtime.policy import POLICIES_DIR  # noqa: E402
from g1runtime.runtime.settle import SettleConfig  # noqa: E402

HOLD_AT_ONCE = SettleConfig(rest_s=0.0, timeout_s=0.0, exit_lean_rad=0.0)
LEAN_AT_ONCE = SettleConfig(rest_s=0.0, timeout_s=0.0)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, default=POLICIES_DIR / "seated.onnx")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    specs = protocols.stops(str(args.policy.resolve()), None)
    settled = report.stops(run_all(specs, workers=args.workers, label="with the settle"))["rows"]
    at_once, lean_only = (
        report.stops(
            run_all([dataclasses.replace(s, settle=settle) for s in specs], workers=args.workers, label=label)
        )["rows"]
        for settle, label in ((HOLD_AT_ONCE, "hold at once"), (LEAN_AT_ONCE, "the exit posture at once"))
    )
    for row, before, lean in zip(settled, at_once, lean_only):
        speed = (
            f"{row['yaw_rate_at_stop_radps']:+.2f} rad/s"
            if row["direction"].endswith("wz")
            else f"{row['speed_at_stop_mps']:.2f} m/s"
        )
        path = {"exit": "end of run / Ctrl-C / command channel", "disengage": "remote B"}[row["path"]]
        fell = " (fell)" if before["max_pelvis_tilt_deg"] > 45 else ""
        print(
            f"| {row['direction']} | {path} | {speed} | {row['outcome']}, {row['settle_s']:.2f} s | "
            f"{row['rolled_m']:.2f} m | {row['max_pelvis_tilt_deg']:.1f}° | {row['max_torso_tilt_deg']:.1f}° | "
            f"{before['max_pelvis_tilt_deg']:.1f}°{fell} | {lean['max_pelvis_tilt_deg']:.1f}° |"
        )
    return 0 if all(row["ok"] for row in settled) else 1


if __name__ == "__main__":
    sys.exit(main())
