"""g1run's real-time options: which hot path computes a tick, and how the loop waits for it.

Defaults are what `g1bench` measures as "after": the lean path, a 1 ms rehearsal and a 0.5 ms spin
(`g1runtime/system/rt.py` says why); `--spin-us 0 --rehearse-us 0 --hot-path reference` is the
earlier loop. SCHED_FIFO stays `--rt-priority` (it needs privileges).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from g1runtime.system.rt import RealtimeConfig


def _cpu_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(c) for c in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected CPU indices such as 3 or 2,3") from None


def add_arguments(p: argparse.ArgumentParser, ranged: Callable[..., Callable[[str], float]]) -> None:
    """--spin-us, --rehearse-us, --cpus, --supervisor-damping-s (`ranged`: g1run's
    checked-number type)."""
    p.add_argument(
        "--spin-us",
        type=ranged(lo=0, hi=5000, unit="µs", integer=True),
        default=500,
        help="spin (GIL released each turn) this long before each state window and poll inside it, "
        "instead of sleeping and blocking (0..5000 µs, default 500; 0: sleep)",
    )
    p.add_argument(
        "--rehearse-us",
        type=ranged(lo=0, hi=10000, unit="µs", integer=True),
        default=1000,
        help="run the tick's heavy steps once, results discarded, this long before each state window, "
        "so the tick finds them in cache (0..10000 µs, default 1000; 0: off)",
    )
    p.add_argument(
        "--cpus",
        type=_cpu_list,
        metavar="N[,N...]",
        help="pin the control loop to these CPUs (e.g. 3 on the robot's computer, away from the DDS threads)",
    )
    p.add_argument(
        "--supervisor-damping-s",
        type=ranged(lo=0.05, hi=30.0, unit="s"),
        default=2.0,
        metavar="S",
        help="after g1run dies or hangs, its supervisor process damps the robot this long (0.05..30 s, default 2)",
    )


def loop_fields(p: argparse.ArgumentParser, args: argparse.Namespace) -> dict:
    """`LoopConfig` fields of the parsed arguments (realtime); an unavailable CPU is a
    one-line error (exit 2)."""
    try:
        realtime = RealtimeConfig(spin_s=args.spin_us * 1e-6, rehearse_s=args.rehearse_us * 1e-6, cpus=args.cpus)
    except ValueError as exc:
        p.error(f"--cpus: {exc}")
        raise
    return {"realtime": realtime}
