"""One training run: the env, rsl_rl's PPO and the run directory (checkpoints, metrics, checks).

Why not rsl_rl's OnPolicyRunner: its loop is the same, but we need (1) the KL-adaptive learning
rate adapted once per iteration with a floor (`IterationKlPPO`), (2) the curriculum/metrics hooks
of our env between iterations, (3) checkpoints that carry the env's random stream and curriculum,
and (4) a signal-safe stop. A resume restores networks, optimizer, normalizers, learning rate,
iteration, curriculum and every RNG; the simulators themselves start fresh episodes.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from g1runtime.train.checkpoint import (
    CONFIG_FILE,
    LATEST_CHECKPOINT,
    actor_state_from_onnx,
    load_checkpoint_file,
    set_action_std,
)
from g1runtime.train.checks import CHECK_COMMANDS, check_score, run_checks
from g1runtime.train.config import TrainConfig, to_dict
from g1runtime.train.env import SeatedLocomotionEnv
from g1runtime.train.ppo import build_algorithm
from g1runtime.train.run_record import CHECKS_FILE, METRICS_FILE, read_checks, unpack_metrics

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

            export_actor(self.alg.actor, self.run_dir / LATEST_POLICY, env_cfg=self.cfg.env, run_path=str(self.run_dir))
        except Exception:  # an export problem must not lose the training run; it is logged loudly
            log.exception("exporting %s failed (the checkpoint was written)", LATEST_POLICY)
        log.info("checkpoint at iteration %d (%d steps) → %s", self.iteration, self.total_steps, path)
        if self.cfg.run_checks:
            self.checks()
        return path

    def checks(self) -> dict:
        """Run the deterministic checks (run_checks) now; appended to checks.jsonl and logged."""
        if self._check_env is None:
            env_cfg = dataclasses.replace(
                self.cfg.env,
                noise=dataclasses.replace(self.cfg.env.noise, enabled=False),
                random_initial_episode_time=False,
                domain_randomization=dataclasses.replace(self.cfg.env.domain_randomization, enabled=False),
            )
            self._check_env = SeatedLocomotionEnv(
                env_cfg, num_envs=len(CHECK_COMMANDS), num_threads=self.cfg.num_threads, seed=self.cfg.seed + 1
            )
        t0 = time.monotonic()
        result = run_checks(self.alg.actor, self._check_env)
        record = {
            "iteration": self.iteration,
            "total_steps": self.total_steps,
            "wall_time_s": round(self.wall_time_s, 1),
            "checks": result,
        }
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
        log.info(
            "checks at iteration %d (%.1f s): %s",
            self.iteration,
            time.monotonic() - t0,
            "  ".join(
                f"{k} {v['mean']:+.2f}/{v['rmse']:.2f}{'' if v['seated'] else ' FELL'}"
                + (f" joints at rest {v['joints_at_rest']:.0%}" if "joints_at_rest" in v else "")
                for k, v in result.items()
            ),
        )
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
        log.info(
            "initialised the networks from %s (iteration %d of that run), action std %.3g (this run's --init-std)",
            path,
            state["iteration"],
            self.cfg.ppo.init_noise_std,
        )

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
        unpack_metrics(self.run_dir)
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
        bad = [
            name
            for net in ("actor", "critic")
            for name, p in getattr(self.alg, net).named_parameters()
            if not torch.isfinite(p).all()
        ]
        if bad:
            raise FloatingPointError(
                f"the PPO update of iteration {self.iteration + 1} left non-finite weights ({', '.join(bad[:4])}"
                f"{', …' if len(bad) > 4 else ''}); nothing was saved: resume from "
                f"{self.run_dir / LATEST_CHECKPOINT} (the last checkpoint) after changing what "
                "diverged (metrics.jsonl's last surrogate losses show it)"
            ) from cause

    def close(self) -> None:
        self.env.close()
        if self._check_env is not None:
            self._check_env.close()


def _log_progress(r: dict) -> None:
    rmse = r["tracking_rmse"]
    first_s = r["tracking_rmse_transient"]
    log.info(
        "it %d  steps %.2fM  %.0f steps/s  reward/step %.4f  ep %.1f s  timeout %s  rmse vx %.3f vy %.3f wz %.3f  "
        "(first 1 s: %.3f %.3f %.3f)  lr %.1e  std %.2f",
        r["iteration"],
        r["total_steps"] / 1e6,
        r["steps_per_s"],
        r["mean_step_reward"],
        r["mean_episode_length_s"] or 0.0,
        "-" if r["timeout_fraction"] is None else f"{r['timeout_fraction']:.2f}",
        rmse["vx"],
        rmse["vy"],
        rmse["wz"],
        first_s["vx"],
        first_s["vy"],
        first_s["wz"],
        r["learning_rate"],
        r["action_std"],
    )


# ------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------
