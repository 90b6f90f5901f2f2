"""What an actor earns in the trainer's own env, as PPO sees it: mean reward per step of its mean,
of its stochastic version at chosen stds, and of sitting still (zero actions), on one task.

    python -m g1runtime.train.probe --actor policies/seated.onnx --dr --lin-vel-max 1.0 --range 0.63 \
        --std 0.5 --std 0.2 [--envs 64] [--seconds 12] [--json out.json]

Why: PPO optimises the stochastic policy. A gait whose noisy version earns less than sitting still
is walked to stationary by any learning rate (measured: the shipped actor, DR at ±0.63 m/s, 0.077
per step at std 0.5 vs 0.086 sitting still; 0.105 at std 0.2). Probe a start before a stage.
`--actor` takes a policy `.onnx` (as exported) or a trainer checkpoint `.pt`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from g1runtime.commandline.options import CliParser, configure_logging, number
from g1runtime.train.checkpoint import (
    actor_state_from_onnx,
    build_models,
    dummy_observations,
    load_checkpoint_file,
    set_action_std,
)
from g1runtime.train.config import TrainConfig
from g1runtime.train.env import SeatedLocomotionEnv

ZERO = "zero"
MEAN = "mean"


@dataclass(frozen=True, kw_only=True)
class ProbeConfig:
    """The task and how long to look at it."""

    actor: Path | None = None
    """Policy .onnx or trainer checkpoint .pt; None probes only the zero-action baseline."""
    stds: tuple[float, ...] = ()
    """Action stds at which the stochastic actor is probed."""
    domain_randomization: bool = False
    lin_vel_max_mps: float = 0.6
    range_fraction: float = 1.0
    """Fraction of lin_vel_max_mps the commands are drawn from (the curriculum's current range)."""
    envs: int = 64
    seconds: float = 12.0
    score_from_s: float = 2.0
    """Steps before this are not scored (the reset's settling)."""
    seed: int = 777

    def __post_init__(self) -> None:
        if not (
            self.envs >= 1
            and self.seconds > self.score_from_s >= 0.0
            and 0.0 < self.range_fraction <= 1.0
            and self.lin_vel_max_mps > 0.0
            and all(s > 0.0 for s in self.stds)
        ):
            raise ValueError(
                f"ProbeConfig: {self}; expected envs >= 1, seconds > score_from_s >= 0, "
                "0 < range_fraction <= 1, lin_vel_max_mps > 0, stds > 0"
            )
        if self.stds and self.actor is None:
            raise ValueError("ProbeConfig: stds need an actor")


def _env(cfg: ProbeConfig) -> SeatedLocomotionEnv:
    base = TrainConfig().env
    commands = dataclasses.replace(
        base.commands,
        lin_vel_max_mps=cfg.lin_vel_max_mps,
        curriculum=True,
        curriculum_start_fraction=cfg.range_fraction,
    )
    dr = dataclasses.replace(base.domain_randomization, enabled=cfg.domain_randomization)
    env_cfg = dataclasses.replace(base, commands=commands, domain_randomization=dr)
    return SeatedLocomotionEnv(env_cfg, num_envs=cfg.envs, num_threads=1, seed=cfg.seed)


def load_actor(path: Path):
    """An actor MLP (as the trainer builds it) with the weights of a policy .onnx or a checkpoint .pt."""
    actor, _ = build_models(dummy_observations(), TrainConfig().ppo, 29)
    if Path(path).suffix == ".onnx":
        actor.load_state_dict(actor_state_from_onnx(Path(path), actor))
    else:
        actor.load_state_dict(load_checkpoint_file(Path(path))["actor_state_dict"])
    actor.eval()
    return actor


def _episode(cfg: ProbeConfig, policy) -> float:
    """Mean reward per env and scored step of `policy(obs) -> actions` on a fresh env (same seed)."""
    env = _env(cfg)
    try:
        obs = env.get_observations()
        steps, start = round(cfg.seconds / env.dt_s), round(cfg.score_from_s / env.dt_s)
        total = 0.0
        with torch.inference_mode():
            for k in range(steps):
                obs, reward, _, _ = env.step(policy(obs, env))
                if k >= start:
                    total += float(reward.mean())
        return total / (steps - start)
    finally:
        env.close()


def run(cfg: ProbeConfig) -> dict[str, float]:
    """{"zero": ..., "mean": ..., "std 0.2": ...}: mean reward per step of each way of acting."""
    out = {ZERO: _episode(cfg, lambda obs, env: torch.zeros(env.num_envs, env.num_actions))}
    if cfg.actor is None:
        return out
    actor = load_actor(cfg.actor)
    out[MEAN] = _episode(cfg, lambda obs, env: actor(obs))
    for std in cfg.stds:
        set_action_std(actor, std)
        torch.manual_seed(cfg.seed)
        out[f"std {std:g}"] = _episode(cfg, lambda obs, env: actor(obs, stochastic_output=True))
    return out


def main(argv: list[str] | None = None) -> int:
    p = CliParser("python -m g1runtime.train.probe", __doc__)
    d = ProbeConfig()
    p.add_argument("--actor", type=Path, help="policy .onnx or checkpoint .pt (default: only the zero baseline)")
    p.add_argument(
        "--std",
        type=number(lo=0.0, lo_open=True, hi=5.0),
        action="append",
        default=[],
        help="probe the stochastic actor at this std (repeatable)",
    )
    p.add_argument("--dr", action="store_true", help="Table III domain randomisation and pushes")
    p.add_argument("--lin-vel-max", type=number(lo=0.0, lo_open=True, hi=5.0, unit="m/s"), default=d.lin_vel_max_mps)
    p.add_argument(
        "--range",
        type=number(lo=0.0, lo_open=True, hi=1.0),
        default=d.range_fraction,
        help="fraction of --lin-vel-max the commands are drawn from",
    )
    p.add_argument("--envs", type=number(lo=1, hi=4096, integer=True), default=d.envs)
    p.add_argument("--seconds", type=number(lo=0.1, hi=600.0, unit="s"), default=d.seconds)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--json", type=Path, help="also write the result here")
    args = p.parse_args(argv)
    configure_logging(quiet=True)
    try:
        cfg = ProbeConfig(
            actor=args.actor,
            stds=tuple(args.std),
            domain_randomization=args.dr,
            lin_vel_max_mps=args.lin_vel_max,
            range_fraction=args.range,
            envs=args.envs,
            seconds=args.seconds,
            seed=args.seed,
        )
    except ValueError as exc:
        p.error(str(exc))
    torch.set_num_threads(1)
    result = run(cfg)
    for name, value in result.items():
        print(f"{name:>10s}  {value:.4f} reward per step")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    logging.captureWarnings(True)
    raise SystemExit(main())
