"""`g1eval`: the paper's evaluation of a policy, through the real runtime loop against the mirror.

    g1eval --policy policies/seated.onnx --protocol checks
    g1eval --policy policies/seated.onnx --protocol random --n 100 --max-speed 0.5
    g1eval --policy policies/seated.onnx --protocol all --out runs/eval
    g1eval --protocol random --conditions paper --n 200      # DR, pushes and actor noise kept (Sec. IV)

Rollouts run in lockstep (faster than real time) on a process pool, one worker per core by
default. Writes `eval.json`, `eval.md` and, for grids, heatmap PNGs into `--out`.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import sys
import time
from pathlib import Path

import numpy as np

from g1runtime.eval import protocols, report
from g1runtime.eval.conditions import CONDITIONS
from g1runtime.eval.rollout import RolloutResult, RolloutSpec, run_rollout
from g1runtime.policy import DEFAULT_POLICY, PolicyError, load_policy
from g1runtime.cli.stop_signals import terminate_as_interrupt
from g1runtime.system.process import die_with_parent

log = logging.getLogger("g1eval")

PROTOCOLS = ("checks", "random", "grid", "direction", "all")


def _progress(done: int, total: int, t0: float, label: str) -> None:
    width = 30
    filled = int(width * done / max(total, 1))
    rate = done / max(time.perf_counter() - t0, 1e-9)
    sys.stderr.write(f"\r{label:10} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}  {rate:.2f} rollouts/s")
    sys.stderr.flush()
    if done == total:
        sys.stderr.write("\n")


def run_all(specs: list[RolloutSpec], *, workers: int, label: str) -> list[RolloutResult]:
    """Run rollouts on `workers` processes (1: in this process), with a progress bar."""
    t0 = time.perf_counter()
    results: list[RolloutResult] = []
    _progress(0, len(specs), t0, label)
    if workers <= 1:
        for spec in specs:
            results.append(run_rollout(spec))
            _progress(len(results), len(specs), t0, label)
        return results
    ctx = multiprocessing.get_context("spawn")
    # Workers are forked by this (main) thread: PDEATHSIG ends them when g1eval dies, whatever kills it.
    with ctx.Pool(workers, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
        for result in pool.imap_unordered(run_rollout, specs):
            results.append(result)
            _progress(len(results), len(specs), t0, label)
    order = {s.label: k for k, s in enumerate(specs)}
    return sorted(results, key=lambda r: order[r.spec.label])


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (0 rollouts or 0 workers would evaluate nothing and report NaN)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    try:
        with terminate_as_interrupt():  # SIGTERM unwinds like Ctrl-C: the pool's workers are stopped
            return _main(argv)
    except KeyboardInterrupt as exc:
        print(f"g1eval: interrupted ({exc or 'SIGINT'})", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    p = argparse.ArgumentParser(prog="g1eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, default=DEFAULT_POLICY)
    p.add_argument("--spec", type=Path)
    p.add_argument("--protocol", choices=PROTOCOLS, default="checks")
    p.add_argument("--n", type=_positive_int, default=20, help="random-command rollouts (>= 1)")
    p.add_argument("--max-speed", type=float, help="limit |vx|,|vy| (m/s) of random commands and grids")
    p.add_argument("--check-magnitude", type=float, default=0.3, help="command of the directional checks")
    p.add_argument("--grid-step", type=float, default=0.25)
    p.add_argument("--speeds", default="0.5,1.0", help="direction/speed protocol speeds (m/s)")
    p.add_argument("--randomize-chair", action="store_true",
                   help="chair parameters from the paper's DR ranges, per rollout seed (every protocol)")
    p.add_argument("--conditions", choices=CONDITIONS, default="nominal",
                   help="nominal, or paper: Table III scene, velocity pushes and actor observation noise kept, "
                        "as the paper's random-command evaluation (every protocol)")
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1, help="worker processes (>= 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/eval"))
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s")
    try:
        spec = load_policy(args.policy, args.spec).spec
    except PolicyError as exc:
        print(f"g1eval: {exc}", file=sys.stderr)
        return 2
    policy, spec_path = str(args.policy), str(args.spec) if args.spec else None
    lower, upper = spec.commands.lower(), spec.commands.upper()
    if args.max_speed is not None:
        lower[:2] = np.maximum(lower[:2], -args.max_speed)
        upper[:2] = np.minimum(upper[:2], args.max_speed)
    wanted = PROTOCOLS[:-1] if args.protocol == "all" else (args.protocol,)
    summary: dict = {"policy": policy, "ranges": {"lower": lower.tolist(), "upper": upper.tolist()},
                     "conditions": args.conditions, "randomize_chair": args.randomize_chair}
    scene = {"randomize_chair": args.randomize_chair, "conditions": args.conditions}
    args.out.mkdir(parents=True, exist_ok=True)
    t0, sim_s, wall_s = time.perf_counter(), 0.0, 0.0

    def run(specs, label):
        nonlocal sim_s, wall_s
        results = run_all(specs, workers=min(args.workers, len(specs)), label=label)
        sim_s += sum(r.series.t[-1] + r.dt_s if len(r.series) else 0.0 for r in results) + 0.6 * len(results)
        wall_s += sum(r.wall_s for r in results)
        return results

    if "checks" in wanted:
        summary["checks"] = report.checks(run(protocols.checks(policy, spec_path, magnitude=args.check_magnitude, seed=args.seed, **scene), "checks"))
    if "random" in wanted:
        specs = protocols.random_command(policy, spec_path, n=args.n, lower=lower, upper=upper, seed=args.seed, **scene)
        summary["random_command"] = report.random_command(run(specs, "random"))
    if "grid" in wanted:
        vx = np.arange(lower[0], upper[0] + 1e-9, args.grid_step)
        for plane, second in (("vx-vy", np.arange(lower[1], upper[1] + 1e-9, args.grid_step)),
                              ("vx-wz", np.linspace(lower[2], upper[2], 5))):
            specs = protocols.fixed_grid(policy, spec_path, plane=plane, values_x=vx, values_y=second, seed=args.seed,
                                         **scene)
            g = report.grid(run(specs, f"grid {plane}"), plane=plane, values_x=vx, values_y=second)
            summary[f"grid_{plane}"] = g
            report.plot_grid(g, args.out / f"grid_{plane}.png")
    if "direction" in wanted:
        speeds = tuple(float(s) for s in args.speeds.split(","))
        summary["direction_speed"] = report.direction_speed(run(protocols.direction_speed(policy, spec_path, speeds=speeds, seed=args.seed, **scene), "direction"))
    summary["speed"] = {
        "wall_s": round(time.perf_counter() - t0, 1),
        "workers": args.workers,
        "realtime_factor_per_worker": round(sim_s / max(wall_s, 1e-9), 1),
    }
    (args.out / "eval.json").write_text(json.dumps(summary, indent=2))
    md = report.markdown(summary)
    (args.out / "eval.md").write_text(md)
    print(md)
    print(f"wrote {args.out / 'eval.json'} and {args.out / 'eval.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
