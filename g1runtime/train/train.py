"""Train the seated-locomotion policy with rsl_rl's PPO on SeatedLocomotionEnv; resumable; the CLI.

    python -m g1runtime.train.train --run-dir runs/NAME [--resume] [--iterations N] [--envs N]
        [--threads N] [--sy] [--fs] [--cc] [--dr] [--seed S] [--lin-vel-max V] [--init-from CKPT]
        [--export policies/seated.onnx]
    python -m g1runtime.train.train --run-dir runs/NAME --report      # plot + record only

The run directory holds `config.json` (what a resume uses; flags that change the MDP are ignored
on resume), `metrics.jsonl` (one line per iteration), `checkpoint_latest.pt` (every
`checkpoint_interval_iterations`, on SIGTERM/SIGINT and at the end; written atomically),
`checkpoint_<it>.pt` (every `keep_every_iterations`), `policy_latest.onnx` (exported with each
checkpoint), `checks.jsonl` (the deterministic ±0.3 directional checks after each checkpoint),
`checkpoint_best.pt` / `policy_best.onnx` (the checkpoint with the best checks so far),
`learning_curve.png` and `training_record.json`.

The run itself (env, PPO, checkpoints, checks) is `trainer.Trainer`; this module is its command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import signal
import sys
from pathlib import Path

from g1runtime.commandline.options import CliParser, configure_logging
from g1runtime.train.checkpoint import CONFIG_FILE, LATEST_CHECKPOINT
from g1runtime.train.compat import check_rsl_rl
from g1runtime.train.config import DEFAULT_SPEC_PATH, TrainConfig, from_dict
from g1runtime.train.run_record import write_report
from g1runtime.train.trainer import Trainer

log = logging.getLogger(__name__)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    base = TrainConfig()
    env = base.env
    command_overrides = {
        k: v
        for k, v in (
            ("lin_vel_max_mps", args.lin_vel_max),
            ("curriculum_start_fraction", args.cc_start),
            ("curriculum_ramp_iterations", args.cc_ramp),
        )
        if v is not None
    }
    commands = dataclasses.replace(env.commands, curriculum=args.cc, **command_overrides)
    rewards = dataclasses.replace(env.rewards, foot_slip=0.25 if args.fs else 0.0)
    dr = dataclasses.replace(env.domain_randomization, enabled=args.dr)
    env = dataclasses.replace(env, commands=commands, rewards=rewards, domain_randomization=dr)
    ppo_overrides = {
        k: v
        for k, v in (
            ("init_noise_std", args.init_std),
            ("learning_rate_max", args.lr_max),
            ("learning_rate_min", args.lr_min),
            ("desired_kl", args.desired_kl),
        )
        if v is not None
    }
    if args.lr_max is not None and base.ppo.learning_rate > args.lr_max:
        ppo_overrides["learning_rate"] = args.lr_max
    ppo = dataclasses.replace(base.ppo, symmetry=args.sy, freeze_normalizer=args.freeze_normalizer, **ppo_overrides)
    overrides = {
        k: v
        for k, v in (
            ("num_envs", args.envs),
            ("num_threads", args.threads),
            ("seed", args.seed),
            ("iterations", args.iterations),
            ("num_steps_per_env", args.steps_per_env),
            ("checkpoint_interval_iterations", args.checkpoint_every),
            ("critic_warmup_iterations", args.critic_warmup),
            ("torch_threads", args.torch_threads),
        )
        if v is not None
    }
    return dataclasses.replace(base, env=env, ppo=ppo, run_checks=not args.no_checks, **overrides)


def portable(cfg: TrainConfig) -> TrainConfig:
    """A saved run moved to another checkout: its contract path (absolute where it was made) is
    replaced by this checkout's file of the same name, when the old one is gone."""
    spec = Path(cfg.env.spec_path)
    if spec.is_file():
        return cfg
    here = DEFAULT_SPEC_PATH.parent / spec.name
    if not here.is_file():
        raise FileNotFoundError(
            f"the run's policy contract {spec} does not exist, nor {here}; "
            "copy the contract TOML there or edit env.spec_path in config.json"
        )
    log.warning("contract %s not found; using %s (same name, this checkout)", spec, here)
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, spec_path=here))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = CliParser("g1train", __doc__)
    p.add_argument("--run-dir", type=Path, required=True, help="where config, metrics and checkpoints live")
    p.add_argument("--resume", action="store_true", help="continue from <run-dir>/checkpoint_latest.pt with its config")
    p.add_argument("--iterations", type=int, help="total PPO iterations (a resume may raise it)")
    p.add_argument("--envs", type=int, help="parallel environments")
    p.add_argument("--threads", type=int, help="simulator/torch threads")
    p.add_argument("--steps-per-env", type=int, help="rollout length")
    p.add_argument("--checkpoint-every", type=int, help="iterations between checkpoints")
    p.add_argument("--seed", type=int)
    p.add_argument("--sy", action="store_true", help="symmetry augmentation + mirror loss")
    p.add_argument("--fs", action="store_true", help="foot-slip penalty w_slip = 0.25")
    p.add_argument("--cc", action="store_true", help="command curriculum")
    p.add_argument("--cc-start", type=float, help="CC: fraction of --lin-vel-max at iteration 0 (default 0.5)")
    p.add_argument("--cc-ramp", type=int, help="CC: iterations to widen to the full range (default 1500)")
    p.add_argument("--dr", action="store_true", help="domain randomization (model + pushes)")
    p.add_argument("--lin-vel-max", type=float, help="largest |vx|, |vy| command, m/s (default 0.6; paper 1.0)")
    p.add_argument("--init-from", type=Path, help="a checkpoint whose networks start this new run (staged training)")
    p.add_argument(
        "--critic-warmup",
        type=int,
        help="iterations at the start in which only the critic learns "
        "(use with --init-from a policy .onnx, whose critic is fresh)",
    )
    p.add_argument("--init-std", type=float, help="initial action std (default 0.5)")
    p.add_argument(
        "--freeze-normalizer",
        action="store_true",
        help="keep the observation normalizers fixed (staged training from a trained policy)",
    )
    p.add_argument("--lr-max", type=float, help="upper bound of the KL-adaptive learning rate (default 1e-2)")
    p.add_argument("--lr-min", type=float, help="lower bound of the KL-adaptive learning rate (default 1e-4)")
    p.add_argument("--desired-kl", type=float, help="KL target of the adaptive learning rate (default 0.01)")
    p.add_argument("--torch-threads", type=int, help="torch threads (default: --threads)")
    p.add_argument("--no-checks", action="store_true", help="skip the deterministic checks after each checkpoint")
    p.add_argument("--export", type=Path, help="write the final actor to this ONNX path")
    p.add_argument("--report", action="store_true", help="only (re)write learning_curve.png and training_record.json")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_logging()
    if args.report:
        record = write_report(args.run_dir)
        print(json.dumps(record["final_metrics_last_20_iterations"], indent=2))
        return 0
    check_rsl_rl()
    if args.resume:
        saved = json.loads((args.run_dir / CONFIG_FILE).read_text())
        cfg = portable(from_dict(TrainConfig, saved))
        if args.iterations is not None:
            cfg = dataclasses.replace(cfg, iterations=args.iterations)
        print(f"resuming {args.run_dir} with its saved config (MDP/PPO flags on the command line are ignored)")
    else:
        if (args.run_dir / LATEST_CHECKPOINT).exists():
            print(
                f"{args.run_dir} already holds a run; pass --resume to continue it or choose another --run-dir",
                file=sys.stderr,
            )
            return 2
        cfg = config_from_args(args)
    trainer = Trainer(cfg, args.run_dir, resume=args.resume)
    if args.init_from is not None and not args.resume:
        trainer.init_from(args.init_from)

    def request_stop(signum, _frame):
        log.warning("signal %d: stopping after this iteration and writing a checkpoint", signum)
        trainer.stop_requested = True

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    try:
        trainer.run()
    finally:
        trainer.close()
    write_report(args.run_dir)
    if args.export is not None and trainer.iteration >= cfg.iterations:
        from g1runtime.train.export import export_actor

        export_actor(trainer.alg.actor, args.export, env_cfg=cfg.env, run_path=str(args.run_dir))
        print(f"exported {args.export}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
