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

Why not rsl_rl's OnPolicyRunner: its loop is the same, but we need (1) the KL-adaptive learning
rate adapted once per iteration with a floor (`IterationKlPPO`), (2) the curriculum/metrics hooks
of our env between iterations, (3) checkpoints that carry the env's random stream and curriculum,
and (4) a signal-safe stop. A resume restores networks, optimizer, normalizers, learning rate,
iteration, curriculum and every RNG; the simulators themselves start fresh episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import signal
import sys
import time
from pathlib import Path

import numpy as np
import torch

from g1runtime.cli.common import CliParser, configure_logging
from g1runtime.train.checkpoint import (
    CONFIG_FILE,
    LATEST_CHECKPOINT,
    actor_state_from_onnx,
    load_checkpoint_file,
    set_action_std,
)
from g1runtime.train.checks import CHECK_COMMANDS, check_score, run_checks
from g1runtime.train.compat import check_rsl_rl
from g1runtime.train.config import DEFAULT_SPEC_PATH, TrainConfig, from_dict, to_dict
from g1runtime.train.env import SeatedLocomotionEnv
from g1runtime.train.ppo import build_algorithm
from g1runtime.train.run_record import CHECKS_FILE, METRICS_FILE, read_checks, read_metrics, write_report

log = logging.getLogger(__name__)

LATEST_POLICY = "policy_latest.onnx"
BEST_CHECKPOINT = "checkpoint_best.pt"
BEST_POLICY = "policy_best.onnx"


class Trainer:
    """One run: env + PPO + run directory. `run()` trains until `cfg.iterations` or a stop request."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, *, resume: bool = False) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        torch.set_num_threads(cfg.torch_threads or cfg.num_threads)
        self.env = SeatedLocomotionEnv(cfg.env, num_envs=cfg.num_envs, num_threads=cfg.num_threads, seed=cfg.seed)
        self.alg = build_algorithm(self.env, cfg)
        self.iteration = 0
        self.total_steps = 0
        self.wall_time_s = 0.0
        self.stop_requested = False
        self._check_env: SeatedLocomotionEnv | None = None
        if resume:
            self.load(self.run_dir / LATEST_CHECKPOINT)
        else:
            (self.run_dir / CONFIG_FILE).write_text(json.dumps(to_dict(cfg), indent=2))

    # ---------------------------------------------------------------- checkpoints

    def state(self) -> dict:
        alg = self.alg
        return {
            "iteration": self.iteration,
            "total_steps": self.total_steps,
            "wall_time_s": self.wall_time_s,
            "actor_state_dict": alg.actor.state_dict(),
            "critic_state_dict": alg.critic.state_dict(),
            "optimizer_state_dict": alg.optimizer.state_dict(),
            "learning_rate": alg.learning_rate,
            "env_state": self.env.state_dict(),
            "torch_rng_state": torch.get_rng_state(),
            "config": to_dict(self.cfg),
        }

    def save(self, path: Path | None = None) -> Path:
        """Atomic write of the full training state (and an ONNX of the current actor beside it)."""
        path = Path(path) if path is not None else self.run_dir / LATEST_CHECKPOINT
        tmp = path.with_suffix(".tmp")
        torch.save(self.state(), tmp)
        os.replace(tmp, path)
        if self.iteration % self.cfg.keep_every_iterations == 0 and path.name == LATEST_CHECKPOINT:
            shutil.copyfile(path, self.run_dir / f"checkpoint_{self.iteration}.pt")
        try:
            from g1runtime.train.export import export_actor

            export_actor(self.alg.actor, self.run_dir / LATEST_POLICY, env_cfg=self.cfg.env,
                         run_path=str(self.run_dir))
        except Exception:  # an export problem must not lose the training run; it is logged loudly
            log.exception("exporting %s failed (the checkpoint was written)", LATEST_POLICY)
        log.info("checkpoint at iteration %d (%d steps) → %s", self.iteration, self.total_steps, path)
        if self.cfg.run_checks:
            self.checks()
        return path

    def checks(self) -> dict:
        """Run the deterministic checks (run_checks) now; appended to checks.jsonl and logged."""
        if self._check_env is None:
            env_cfg = dataclasses.replace(self.cfg.env, noise=dataclasses.replace(self.cfg.env.noise, enabled=False),
                                          random_initial_episode_time=False,
                                          domain_randomization=dataclasses.replace(
                                              self.cfg.env.domain_randomization, enabled=False))
            self._check_env = SeatedLocomotionEnv(env_cfg, num_envs=len(CHECK_COMMANDS),
                                                  num_threads=self.cfg.num_threads, seed=self.cfg.seed + 1)
        t0 = time.monotonic()
        result = run_checks(self.alg.actor, self._check_env)
        record = {"iteration": self.iteration, "total_steps": self.total_steps, "wall_time_s": round(self.wall_time_s, 1),
                  "checks": result}
        best = min((check_score(c["checks"]) for c in read_checks(self.run_dir)), default=float("inf"))
        with (self.run_dir / CHECKS_FILE).open("a") as f:
            f.write(json.dumps(record) + "\n")
        score = check_score(result)
        if score < best and (self.run_dir / LATEST_CHECKPOINT).is_file():
            # The deterministic gait can flip between checkpoints early on: keep the best one seen.
            shutil.copyfile(self.run_dir / LATEST_CHECKPOINT, self.run_dir / BEST_CHECKPOINT)
            if (self.run_dir / LATEST_POLICY).is_file():
                shutil.copyfile(self.run_dir / LATEST_POLICY, self.run_dir / BEST_POLICY)
            log.info("best deterministic checks so far (worst-direction RMSE %.3f) → %s", score, BEST_CHECKPOINT)
        log.info("checks at iteration %d (%.1f s): %s", self.iteration, time.monotonic() - t0,
                 "  ".join(f"{k} {v['mean']:+.2f}/{v['rmse']:.2f}{'' if v['seated'] else ' FELL'}"
                           for k, v in result.items()))
        return record

    def init_from(self, path: Path) -> None:
        """Start from another run's networks and normalizers (fresh optimizer, iteration 0): staged training,
        e.g. a nominal run continued with --dr and a wider command range. A `.onnx` (a shipped policy)
        gives the actor only; the critic starts fresh, so use --critic-warmup with it."""
        path = Path(path)
        if path.suffix == ".onnx":
            self.alg.actor.load_state_dict(actor_state_from_onnx(path, self.alg.actor))
            log.info("initialised the actor from %s (critic fresh)", path)
            return
        state = load_checkpoint_file(path)
        self.alg.actor.load_state_dict(state["actor_state_dict"])
        self.alg.critic.load_state_dict(state["critic_state_dict"])
        # A new stage explores with its own std, not the one its source ended with: the std decides what
        # PPO optimises (the shipped actor earns less than sitting still at std 0.5; see train.probe).
        set_action_std(self.alg.actor, self.cfg.ppo.init_noise_std)
        log.info("initialised the networks from %s (iteration %d of that run), action std %.3g (this run's "
                 "--init-std)", path, state["iteration"], self.cfg.ppo.init_noise_std)

    def load(self, path: Path) -> None:
        state = load_checkpoint_file(path)
        alg = self.alg
        alg.actor.load_state_dict(state["actor_state_dict"])
        alg.critic.load_state_dict(state["critic_state_dict"])
        alg.optimizer.load_state_dict(state["optimizer_state_dict"])
        alg.learning_rate = float(state["learning_rate"])
        for group in alg.optimizer.param_groups:
            group["lr"] = alg.learning_rate
        self.env.load_state_dict(state["env_state"])
        torch.set_rng_state(state["torch_rng_state"])
        self.iteration = int(state["iteration"])
        self.total_steps = int(state["total_steps"])
        self.wall_time_s = float(state["wall_time_s"])
        log.info("resumed from %s at iteration %d (%d steps)", path, self.iteration, self.total_steps)

    # ---------------------------------------------------------------- loop

    def run(self) -> None:
        cfg, env, alg = self.cfg, self.env, self.alg
        obs = env.get_observations()
        alg.train_mode()
        metrics_path = self.run_dir / METRICS_FILE
        with metrics_path.open("a") as metrics_file:
            while self.iteration < cfg.iterations and not self.stop_requested:
                env.set_iteration(self.iteration)
                t0, c0 = time.monotonic(), time.process_time()
                with torch.inference_mode():
                    for _ in range(cfg.num_steps_per_env):
                        actions = alg.act(obs)
                        obs, rewards, dones, extras = env.step(actions)
                        alg.process_env_step(obs, rewards, dones, extras)
                    alg.compute_returns(obs)
                t1 = time.monotonic()
                warming_up = self.iteration < cfg.critic_warmup_iterations
                frozen = {k: v.clone() for k, v in alg.actor.state_dict().items()} if warming_up else None
                try:
                    losses = alg.update(adapt_lr=not warming_up)
                except RuntimeError as exc:  # torch refuses to sample from NaN parameters mid-update
                    self._require_finite_networks(exc)
                    raise
                self._require_finite_networks()
                if frozen is not None:  # critic warm-up: the value function learns, the actor stays as it was
                    alg.actor.load_state_dict(frozen)
                t2, c2 = time.monotonic(), time.process_time()
                steps = cfg.num_envs * cfg.num_steps_per_env
                self.iteration += 1
                self.total_steps += steps
                self.wall_time_s += t2 - t0
                record = {
                    "iteration": self.iteration,
                    "total_steps": self.total_steps,
                    "wall_time_s": round(self.wall_time_s, 2),
                    "iteration_s": round(t2 - t0, 3),
                    "collect_s": round(t1 - t0, 3),
                    "learn_s": round(t2 - t1, 3),
                    "steps_per_s": round(steps / (t2 - t0), 1),
                    "cpu_s": round(c2 - c0, 3),
                    "steps_per_cpu_s": round(steps / max(c2 - c0, 1e-9), 1),
                    "learning_rate": alg.learning_rate,
                    "action_std": float(alg.actor.output_std.mean()),
                    "losses": {k: float(v) for k, v in losses.items()},
                    **env.pop_metrics(),
                }
                if not all(np.isfinite(v) for v in record["losses"].values()):
                    raise FloatingPointError(f"non-finite PPO losses at iteration {self.iteration}: {record['losses']}")
                metrics_file.write(json.dumps(record) + "\n")
                metrics_file.flush()
                if self.iteration % 10 == 0 or self.iteration == 1:
                    _log_progress(record)
                if self.iteration % cfg.checkpoint_interval_iterations == 0:
                    self.save()
        self.save()

    def _require_finite_networks(self, cause: BaseException | None = None) -> None:
        """Stop with what happened, and without checkpointing, if the update left a non-finite weight."""
        bad = [name for net in ("actor", "critic") for name, p in getattr(self.alg, net).named_parameters()
               if not torch.isfinite(p).all()]
        if bad:
            raise FloatingPointError(
                f"the PPO update of iteration {self.iteration + 1} left non-finite weights ({', '.join(bad[:4])}"
                f"{', …' if len(bad) > 4 else ''}); nothing was saved: resume from "
                f"{self.run_dir / LATEST_CHECKPOINT} (the last checkpoint) after changing what "
                "diverged (metrics.jsonl's last surrogate losses show it)") from cause

    def close(self) -> None:
        self.env.close()
        if self._check_env is not None:
            self._check_env.close()


def _log_progress(r: dict) -> None:
    rmse = r["tracking_rmse"]
    log.info("it %d  steps %.2fM  %.0f steps/s  reward/step %.4f  ep %.1f s  timeout %s  rmse vx %.3f vy %.3f wz %.3f  "
             "lr %.1e  std %.2f", r["iteration"], r["total_steps"] / 1e6, r["steps_per_s"], r["mean_step_reward"],
             r["mean_episode_length_s"] or 0.0, "-" if r["timeout_fraction"] is None else f"{r['timeout_fraction']:.2f}",
             rmse["vx"], rmse["vy"], rmse["wz"], r["learning_rate"], r["action_std"])


# ------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    base = TrainConfig()
    env = base.env
    command_overrides = {k: v for k, v in (("lin_vel_max_mps", args.lin_vel_max),
                                           ("curriculum_start_fraction", args.cc_start),
                                           ("curriculum_ramp_iterations", args.cc_ramp)) if v is not None}
    commands = dataclasses.replace(env.commands, curriculum=args.cc, **command_overrides)
    rewards = dataclasses.replace(env.rewards, foot_slip=0.25 if args.fs else 0.0)
    dr = dataclasses.replace(env.domain_randomization, enabled=args.dr)
    env = dataclasses.replace(env, commands=commands, rewards=rewards, domain_randomization=dr)
    ppo_overrides = {k: v for k, v in (("init_noise_std", args.init_std), ("learning_rate_max", args.lr_max),
                                       ("learning_rate_min", args.lr_min), ("desired_kl", args.desired_kl))
                     if v is not None}
    if args.lr_max is not None and base.ppo.learning_rate > args.lr_max:
        ppo_overrides["learning_rate"] = args.lr_max
    ppo = dataclasses.replace(base.ppo, symmetry=args.sy, freeze_normalizer=args.freeze_normalizer, **ppo_overrides)
    if args.stepping is not None:
        env = dataclasses.replace(env, stepping=args.stepping)
    overrides = {k: v for k, v in (("num_envs", args.envs), ("num_threads", args.threads), ("seed", args.seed),
                                   ("iterations", args.iterations), ("num_steps_per_env", args.steps_per_env),
                                   ("checkpoint_interval_iterations", args.checkpoint_every),
                                   ("critic_warmup_iterations", args.critic_warmup),
                                   ("torch_threads", args.torch_threads)) if v is not None}
    return dataclasses.replace(base, env=env, ppo=ppo, run_checks=not args.no_checks, **overrides)


def portable(cfg: TrainConfig) -> TrainConfig:
    """A saved run moved to another checkout: its contract path (absolute where it was made) is
    replaced by this checkout's file of the same name, when the old one is gone."""
    spec = Path(cfg.env.spec_path)
    if spec.is_file():
        return cfg
    here = DEFAULT_SPEC_PATH.parent / spec.name
    if not here.is_file():
        raise FileNotFoundError(f"the run's policy contract {spec} does not exist, nor {here}; "
                                "copy the contract TOML there or edit env.spec_path in config.json")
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
    p.add_argument("--critic-warmup", type=int, help="iterations at the start in which only the critic learns "
                   "(use with --init-from a policy .onnx, whose critic is fresh)")
    p.add_argument("--init-std", type=float, help="initial action std (default 0.5)")
    p.add_argument("--freeze-normalizer", action="store_true",
                   help="keep the observation normalizers fixed (staged training from a trained policy)")
    p.add_argument("--lr-max", type=float, help="upper bound of the KL-adaptive learning rate (default 1e-2)")
    p.add_argument("--lr-min", type=float, help="lower bound of the KL-adaptive learning rate (default 1e-4)")
    p.add_argument("--desired-kl", type=float, help="KL target of the adaptive learning rate (default 0.01)")
    p.add_argument("--torch-threads", type=int, help="torch threads (default: --threads)")
    p.add_argument("--stepping", choices=("batched", "reference"), help="simulator stepping (default batched)")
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
            print(f"{args.run_dir} already holds a run; pass --resume to continue it or choose another --run-dir",
                  file=sys.stderr)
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
