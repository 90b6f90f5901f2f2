#!/usr/bin/env python3
"""Soak test (not part of CI): the real loop against the mirror process for a long time.

    .venv/bin/python tools/soak.py --minutes 60 [--policy policies/seated.onnx] [--transport zenoh]

Runs g1run's own path (mirror as a separate process on loopback, the loop on absolute deadlines)
and reports, every `--report-s` and at the end: resident memory of this process and of the mirror
(growth over the run), control ticks, missed deadlines, faults, state-machine state, mirror
stalls. A growing RSS or a fault is what to look for; the VM's own stalls show up as missed
deadlines, counted, not hidden. The stale-state window can be widened (`--stale-periods`) so a
long run measures leaks and drift instead of ending at the first VM hiccup in damping.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from g1runtime.backends import MirrorConfig, WireConfig, make_backend
from g1runtime.commandline.signals import terminate_as_interrupt
from g1runtime.policy import DEFAULT_POLICY, load_policy
from g1runtime.runtime.commands import FixedCommand
from g1runtime.runtime.loop import ControlLoop, LoopConfig
from g1runtime.runtime.safety import SafetyConfig
from g1runtime.runtime.stop_signals import loop_stop_signals


def rss_mb(pid: int | str = "self") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--policy", type=Path, default=DEFAULT_POLICY)
    p.add_argument("--transport", choices=("dds", "zenoh"), default="dds")
    p.add_argument("--command", type=FixedCommand.parse, default=FixedCommand())
    p.add_argument("--stale-periods", type=int, default=3)
    p.add_argument("--report-s", type=float, default=60.0)
    p.add_argument("--json", type=Path)
    args = p.parse_args()

    policy = load_policy(args.policy)
    samples: list[dict] = []
    with (
        terminate_as_interrupt(),
        make_backend(MirrorConfig(wire=WireConfig(transport=args.transport), headless=True)) as backend,
    ):
        wire = backend.open()
        backend.preflight(wire, confirm=lambda _: True)
        mirror_pid = backend.mirror_process.pid
        loop = ControlLoop(
            transport=wire,
            policy=policy,
            commands=args.command,
            config=LoopConfig(
                autostart=True,
                duration_s=args.minutes * 60.0,
                safety=SafetyConfig(stale_control_periods=args.stale_periods),
            ),
        )
        next_report = {"t": 0.0}

        def hook(record):
            if record.t < next_report["t"]:
                return
            next_report["t"] += args.report_s
            sample = {
                "t_s": round(record.t, 1),
                "state": record.state,
                "ticks": loop.ticks,
                "missed_deadlines": loop.missed_deadlines,
                "faults": len(loop.faults),
                "rss_mb": round(rss_mb(), 1),
                "mirror_rss_mb": round(rss_mb(mirror_pid), 1),
            }
            samples.append(sample)
            print(json.dumps(sample), flush=True)

        loop.hooks = (hook,)
        t0 = time.monotonic()
        with loop_stop_signals(lambda: loop):  # SIGINT/SIGTERM: settle and an orderly end; twice: damping
            loop.run()
        wall = time.monotonic() - t0
        final_mirror_rss = rss_mb(mirror_pid)
    s = loop.summary()
    result = {
        "minutes": round(wall / 60.0, 2),
        "final_state": s["final_state"],
        "faults": s["faults"],
        "ticks": s["ticks"],
        "missed_deadlines": s["loop"]["missed_deadlines"],
        "period_err_us": {k: s["loop"][k] for k in ("period_err_p50_us", "period_err_p99_us", "period_err_max_us")},
        "rss_growth_mb": round(rss_mb() - samples[0]["rss_mb"], 1) if samples else None,
        "mirror_rss_growth_mb": round(final_mirror_rss - samples[0]["mirror_rss_mb"], 1) if samples else None,
        "samples": samples,
    }
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0 if not s["faults"] else 1


if __name__ == "__main__":
    sys.exit(main())
