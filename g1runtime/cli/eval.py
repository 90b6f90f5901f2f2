"""`g1eval`: the paper's evaluation of a policy, through the real runtime loop against the mirror.

    g1eval --policy policies/seated.onnx --protocol checks
    g1eval --policy policies/seated.onnx --protocol random --n 100 --max-speed 0.5
    g1eval --policy policies/seated.onnx --protocol stops   # every stop path from every direction: does it stay up?
    g1eval --policy policies/seated.onnx --protocol all --out runs/eval
    g1eval --protocol random --conditions paper --n 200      # DR, pushes and actor noise kept (Sec. IV)
    g1eval --protocol random --conditions paper --n 1000 --ray HEAD:6379   # on a Ray cluster

Rollouts run in lockstep (faster than real time) on a process pool, one worker per core by
default, or as Ray tasks with `--ray`: alone, a Ray of its own on this machine (loopback only,
shut down with g1eval); with an address, that cluster's (g1runtime.eval.ray_backend). With
`--ray`, `--workers N` caps the rollouts in flight at once (and sizes the local Ray); without it,
every CPU Ray has. Writes `eval.json`, `eval.md` and, for grids, heatmap PNGs into `--out`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from g1runtime.commandline.options import (
    EXIT_ERROR,
    EXIT_OK,
    EXIT_USAGE,
    CliParser,
    add_joint_friction,
    add_verbose,
    configure_logging,
    number,
)
from g1runtime.commandline.signals import terminate_as_interrupt
from g1runtime.eval import protocols, report
from g1runtime.eval.conditions import CONDITIONS
from g1runtime.eval.ray_backend import (
    LOCAL,
    RayAuthError,
    RayBackendError,
    RayNotInstalled,
    RaySession,
    RolloutFailed,
    ray_session,
)
from g1runtime.eval.runner import run_all
from g1runtime.policy import DEFAULT_POLICY, PolicyError, load_policy

log = logging.getLogger("g1eval")

PROTOCOLS = ("checks", "random", "grid", "direction", "stops", "all")


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """What `g1eval` evaluates and where it writes the report."""

    policy: Path = DEFAULT_POLICY
    spec: Path | None = None
    """Policy spec TOML (default: beside the ONNX, or embedded in it)."""
    protocol: str = "checks"
    """One of PROTOCOLS."""
    n: int = 20
    """Random-command rollouts."""
    max_speed: float | None = None
    """Limit |vx|, |vy| (m/s) of random commands and grids; None: the policy's ranges."""
    check_magnitude: float = 0.3
    """Command of the directional checks (m/s, rad/s)."""
    grid_step: float = 0.25
    """Grid spacing of vx and vy (m/s)."""
    speeds: tuple[float, ...] = (0.5, 1.0)
    """Speeds of the direction/speed protocol (m/s)."""
    randomize_chair: bool = False
    """Chair parameters from the paper's DR ranges, per rollout seed (every protocol)."""
    conditions: str = "nominal"
    """One of eval.conditions.CONDITIONS (paper: Table III scene, pushes and actor noise kept)."""
    joint_friction_nm: float = 0.0
    """Coulomb friction on every robot joint (N·m) in every rollout: how the policy copes with the
    drives' gear friction (unitree_mujoco's G1: 0.2)."""
    workers: int | None = 1
    """Rollout processes (None: one per core); with `ray`, the most rollouts in flight (None: no cap)."""
    ray: str | None = None
    """None: the process pool; ray_backend.LOCAL: a Ray of our own on loopback; else a cluster's address."""
    seed: int = 0
    out: Path = Path("runs/eval")
    verbose: bool = False


def _speeds(text: str) -> tuple[float, ...]:
    parse = number(lo=0.0, lo_open=True, hi=5.0, unit="m/s")
    try:
        return tuple(parse(part) for part in text.split(","))
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: comma-separated speeds, e.g. 0.5,1.0 ({exc})") from None


def parse_args(argv: list[str] | None = None) -> EvalConfig:
    p = CliParser("g1eval", __doc__)
    p.add_argument("--policy", type=Path, default=DEFAULT_POLICY, help="ONNX actor")
    p.add_argument("--spec", type=Path, help="policy spec TOML (default: beside the ONNX, or embedded in it)")
    p.add_argument("--protocol", choices=PROTOCOLS, default="checks", help="what to run")
    p.add_argument("--n", type=number(lo=1, hi=100000, integer=True), default=20, help="random-command rollouts")
    p.add_argument(
        "--max-speed",
        type=number(lo=0.0, lo_open=True, hi=5.0, unit="m/s"),
        help="|vx|,|vy| range of random commands and grids (default: the policy's ranges); beyond "
        "the policy's contract the loop clamps what it sends, and random commands are scored against "
        "what was requested (e.g. 1.0: the paper's full range for any policy)",
    )
    p.add_argument(
        "--check-magnitude",
        type=number(lo=0.0, lo_open=True, hi=5.0),
        default=0.3,
        help="command of the directional checks (m/s, rad/s)",
    )
    p.add_argument("--grid-step", type=number(lo=0.01, hi=5.0, unit="m/s"), default=0.25, help="grid spacing")
    p.add_argument(
        "--speeds", type=_speeds, default=(0.5, 1.0), help="direction/speed protocol speeds, m/s, comma-separated"
    )
    p.add_argument(
        "--randomize-chair",
        action="store_true",
        help="chair parameters from the paper's DR ranges, per rollout seed (every protocol)",
    )
    p.add_argument(
        "--conditions",
        choices=CONDITIONS,
        default="nominal",
        help="nominal, or paper: Table III scene, velocity pushes and actor observation noise kept, "
        "as the paper's random-command evaluation (every protocol)",
    )
    add_joint_friction(p, " in every rollout")
    p.add_argument(
        "--workers",
        type=number(lo=1, hi=256, integer=True),
        help="rollout processes (default: one per core); with --ray, the most rollouts in flight at "
        "once, and the local Ray's CPUs (default: every CPU Ray has)",
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const=LOCAL,
        metavar="ADDRESS",
        help="run rollouts as Ray tasks: alone, on a Ray started on this machine (loopback only, stopped "
        "with g1eval); with ADDRESS (host:port, auto), on that cluster (pip install 'g1runtime[ray]')",
    )
    p.add_argument("--seed", type=number(lo=0, integer=True), default=0, help="seed of commands and noise")
    p.add_argument("--out", type=Path, default=Path("runs/eval"), help="report folder")
    add_verbose(p)
    a = p.parse_args(argv)
    workers = a.workers if a.workers is not None or a.ray else os.cpu_count() or 1
    return EvalConfig(
        policy=a.policy,
        spec=a.spec,
        protocol=a.protocol,
        n=a.n,
        max_speed=a.max_speed,
        check_magnitude=a.check_magnitude,
        grid_step=a.grid_step,
        speeds=tuple(a.speeds),
        randomize_chair=a.randomize_chair,
        conditions=a.conditions,
        joint_friction_nm=a.joint_friction,
        workers=workers,
        ray=a.ray,
        seed=a.seed,
        out=a.out,
        verbose=a.verbose,
    )


def run(cfg: EvalConfig) -> int:
    """Run the protocols, write eval.json / eval.md (and heatmaps); returns the exit status."""
    configure_logging(cfg.verbose, quiet=not cfg.verbose)
    try:
        spec = load_policy(cfg.policy, cfg.spec).spec
    except PolicyError as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    lower, upper = spec.commands.lower(), spec.commands.upper()
    if cfg.max_speed is not None:
        if cfg.max_speed > min(-lower[0], upper[0], -lower[1], upper[1]):
            log.warning(
                "--max-speed %.2f exceeds the policy's contract (vx %s, vy %s): the loop clamps what it "
                "sends; random commands are scored against what was requested",
                cfg.max_speed,
                spec.commands.vx_mps,
                spec.commands.vy_mps,
            )
        lower[:2], upper[:2] = -cfg.max_speed, cfg.max_speed
    cfg.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    backend = (
        ray_session(cfg.ray, num_cpus=cfg.workers if cfg.ray == LOCAL else None, verbose=cfg.verbose)
        if cfg.ray
        else contextlib.nullcontext()
    )
    try:
        with backend as session:
            summary = _evaluate(cfg, session, lower, upper)
    except (RayNotInstalled, RayAuthError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    except (RayBackendError, RolloutFailed) as exc:
        log.error("%s", exc)
        return EXIT_ERROR
    summary["speed"]["wall_s"] = round(time.perf_counter() - t0, 1)
    (cfg.out / "eval.json").write_text(json.dumps(summary, indent=2))
    md = report.markdown(summary)
    (cfg.out / "eval.md").write_text(md)
    print(md)
    print(f"wrote {cfg.out / 'eval.json'} and {cfg.out / 'eval.md'}")
    return EXIT_OK


def _evaluate(cfg: EvalConfig, ray: RaySession | None, lower: np.ndarray, upper: np.ndarray) -> dict:
    """The protocols `cfg` asks for, on the pool or on `ray`: the summary eval.json holds."""
    # Absolute paths in the specs: a Ray worker need not start in this directory (on a cluster, the
    # files must be at the same path on every node).
    policy, spec_path = str(cfg.policy.resolve()), str(cfg.spec.resolve()) if cfg.spec else None
    wanted = PROTOCOLS[:-1] if cfg.protocol == "all" else (cfg.protocol,)
    summary: dict = {
        "policy": str(cfg.policy),
        "ranges": {"lower": lower.tolist(), "upper": upper.tolist()},
        "conditions": cfg.conditions,
        "randomize_chair": cfg.randomize_chair,
        "joint_friction_nm": cfg.joint_friction_nm,
    }
    scene: dict[str, Any] = {"randomize_chair": cfg.randomize_chair, "conditions": cfg.conditions}
    sim_s, wall_s = 0.0, 0.0

    def rollouts(specs, label):
        nonlocal sim_s, wall_s
        if cfg.joint_friction_nm:
            specs = [dataclasses.replace(s, joint_friction_nm=cfg.joint_friction_nm) for s in specs]
        workers = cfg.workers if cfg.workers is None else min(cfg.workers, len(specs))
        results = run_all(specs, workers=workers, label=label, ray=ray)
        sim_s += sum(r.sim_s for r in results)
        wall_s += sum(r.wall_s for r in results)
        return results

    if "checks" in wanted:
        summary["checks"] = report.checks(
            rollouts(
                protocols.checks(policy, spec_path, magnitude=cfg.check_magnitude, seed=cfg.seed, **scene), "checks"
            )
        )
    if "random" in wanted:
        specs = protocols.random_command(policy, spec_path, n=cfg.n, lower=lower, upper=upper, seed=cfg.seed, **scene)
        summary["random_command"] = report.random_command(rollouts(specs, "random"))
    if "grid" in wanted:
        vx = np.arange(lower[0], upper[0] + 1e-9, cfg.grid_step)
        for plane, second in (
            ("vx-vy", np.arange(lower[1], upper[1] + 1e-9, cfg.grid_step)),
            ("vx-wz", np.linspace(lower[2], upper[2], 5)),
        ):
            specs = protocols.fixed_grid(
                policy, spec_path, plane=plane, values_x=vx, values_y=second, seed=cfg.seed, **scene
            )
            g = report.grid(rollouts(specs, f"grid {plane}"), plane=plane, values_x=vx, values_y=second)
            summary[f"grid_{plane}"] = g
            report.plot_grid(g, cfg.out / f"grid_{plane}.png")
    if "direction" in wanted:
        summary["direction_speed"] = report.direction_speed(
            rollouts(
                protocols.direction_speed(policy, spec_path, speeds=cfg.speeds, seed=cfg.seed, **scene), "direction"
            )
        )
    if "stops" in wanted:
        speed = min(0.5, -lower[0], upper[0], -lower[1], upper[1])
        summary["stops"] = report.stops(
            rollouts(
                protocols.stops(
                    policy, spec_path, speed=speed, yaw_rate=min(0.5, -lower[2], upper[2]), seed=cfg.seed, **scene
                ),
                "stops",
            )
        )
    summary["speed"] = {
        "backend": "pool" if ray is None else f"ray {ray.address}",
        "workers": cfg.workers,
        "realtime_factor_per_worker": round(sim_s / max(wall_s, 1e-9), 1),
    }
    return summary


def main(argv: list[str] | None = None) -> int:
    config = parse_args(argv)
    try:
        with terminate_as_interrupt():  # SIGTERM unwinds like Ctrl-C: the pool's workers (or Ray) are stopped
            return run(config)
    except KeyboardInterrupt as exc:
        # The signal's name, where the KeyboardInterrupt still carries it (Ray's wait raises a bare one).
        print(f"g1eval: interrupted ({exc})" if str(exc) else "g1eval: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
