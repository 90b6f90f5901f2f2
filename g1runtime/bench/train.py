"""The trainer's speed, reference stepping vs batched stepping side by side in one run; prints, never asserts.

    g1bench train [--envs 256] [--threads 2] [--steps 24] [--repeats 3] [--iterations 3] [--json out.json]

Two figures per stepping mode (g1runtime.train.sims), on the same machine in the same run, the
modes interleaved repeat by repeat so that a noisy neighbour hits both alike:

* env      — control steps/s of `SeatedLocomotionEnv.step` alone (physics, observations, rewards,
             resets) with small random actions, `--steps` steps per repeat, best and median repeat;
* trainer  — end-to-end control steps/s of whole PPO iterations (rollout with the actor, the update
             with symmetry augmentation), the median of `--iterations` iterations after a warm-up one.

"reference" is the trainer as it was when issue #19 was filed: the motor law in Python before each
physics step on a thread pool over the simulators, and rsl_rl's update as it comes (a second actor
pass for the mirror loss; mirrored samples repeat the original's old log-probability). "batched" is
today's: one `mujoco.rollout` call per control step with the law inside MuJoCo and the mirror loss
from the update's own forward (the trainer's defaults otherwise). The
speed-up is batched / reference; the trainer figure also splits each iteration into collect
(rollout) and learn (update) seconds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MODES = ("reference", "batched")


@dataclass(frozen=True, kw_only=True)
class TrainBenchConfig:
    """What to measure."""

    envs: int = 256
    """Parallel environments (the trainer's default)."""
    threads: int = 2
    """Simulator and torch threads."""
    steps: int = 24
    """Control steps per timed env repeat (one rollout's worth)."""
    repeats: int = 3
    """Timed env repeats per mode."""
    iterations: int = 3
    """Timed PPO iterations per mode (after one warm-up iteration); 0 skips the trainer figure."""
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.envs, self.threads, self.steps, self.repeats) < 1 or self.iterations < 0:
            raise ValueError(f"TrainBenchConfig: {self}; expected envs, threads, steps, repeats >= 1, iterations >= 0")


def _env_config(stepping: str):
    from g1runtime.train.config import DomainRandomizationConfig, EnvConfig

    # DR on: the paper's task, per-env models and pushes (the stepping paths differ most there).
    return dataclasses.replace(
        EnvConfig(), stepping=stepping, domain_randomization=DomainRandomizationConfig(enabled=True)
    )


def env_rates(cfg: TrainBenchConfig) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """({mode: [control steps per wall second]}, {mode: [control steps per process CPU second]}) per
    repeat, for SeatedLocomotionEnv.step alone."""
    import torch

    from g1runtime.train.env import SeatedLocomotionEnv

    torch.set_num_threads(cfg.threads)
    envs = {
        m: SeatedLocomotionEnv(_env_config(m), num_envs=cfg.envs, num_threads=cfg.threads, seed=cfg.seed) for m in MODES
    }
    rng = np.random.default_rng(cfg.seed)
    rates: dict[str, list[float]] = {m: [] for m in MODES}
    cpu_rates: dict[str, list[float]] = {m: [] for m in MODES}
    try:
        for _ in range(cfg.repeats):
            for mode, env in envs.items():
                actions = [
                    torch.from_numpy(rng.normal(0, 0.2, (cfg.envs, 29)).astype(np.float32)) for _ in range(cfg.steps)
                ]
                t0, c0 = time.perf_counter(), time.process_time()
                for a in actions:
                    env.step(a)
                steps = cfg.envs * cfg.steps
                rates[mode].append(steps / (time.perf_counter() - t0))
                cpu_rates[mode].append(steps / max(time.process_time() - c0, 1e-9))
    finally:
        for env in envs.values():
            env.close()
    return rates, cpu_rates


def _ppo_config(base, mode: str):
    """SY on; the reference takes rsl_rl's update as it comes (see the module docstring)."""
    if mode == "reference":
        return dataclasses.replace(base, symmetry=True, mirrored_old_log_prob=False, single_pass_mirror_loss=False)
    return dataclasses.replace(base, symmetry=True)


def trainer_rates(cfg: TrainBenchConfig) -> tuple[dict[str, list[float]], dict[str, list[float]], dict[str, dict]]:
    """({mode: [end-to-end control steps per wall second]}, {mode: [... per CPU second]},
    {mode: {"collect_s": median, "learn_s": median}}) per timed PPO iteration (SY on, checks off)."""
    from g1runtime.train.config import TrainConfig
    from g1runtime.train.run_record import read_metrics
    from g1runtime.train.trainer import Trainer

    base = TrainConfig()
    rates: dict[str, list[float]] = {}
    cpu_rates: dict[str, list[float]] = {}
    split: dict[str, dict] = {}
    for mode in MODES:
        tc = dataclasses.replace(
            base,
            num_envs=cfg.envs,
            num_threads=cfg.threads,
            seed=cfg.seed,
            iterations=cfg.iterations + 1,
            checkpoint_interval_iterations=10_000,
            run_checks=False,
            env=_env_config(mode),
            ppo=_ppo_config(base.ppo, mode),
        )
        with tempfile.TemporaryDirectory(prefix=f"g1bench-train-{mode}-") as run_dir:
            trainer = Trainer(tc, Path(run_dir))
            try:
                trainer.run()
            finally:
                trainer.close()
            records = read_metrics(Path(run_dir))[1:]
        rates[mode] = [r["steps_per_s"] for r in records]
        cpu_rates[mode] = [r["steps_per_cpu_s"] for r in records]
        split[mode] = {k: round(float(np.median([r[k] for r in records])), 3) for k in ("collect_s", "learn_s")}
    return rates, cpu_rates, split


def _summary(values: list[float]) -> dict:
    return {
        "best": round(max(values), 1),
        "median": round(float(np.median(values)), 1),
        "all": [round(v, 1) for v in values],
    }


def run(cfg: TrainBenchConfig | None = None) -> dict:
    """Both figures for both modes, and the speed-ups (median batched / median reference)."""
    cfg = cfg or TrainBenchConfig()
    out: dict = {"config": dataclasses.asdict(cfg)}

    def record(name: str, wall: dict, cpu: dict) -> None:
        out[f"{name}_steps_per_s"] = {m: _summary(v) for m, v in wall.items()}
        out[f"{name}_steps_per_cpu_s"] = {m: _summary(v) for m, v in cpu.items()}
        out[f"{name}_speedup"] = round(np.median(wall["batched"]) / np.median(wall["reference"]), 2)
        out[f"{name}_cpu_speedup"] = round(np.median(cpu["batched"]) / np.median(cpu["reference"]), 2)

    record("env", *env_rates(cfg))
    if cfg.iterations:
        wall, cpu, split = trainer_rates(cfg)
        record("trainer", wall, cpu)
        out["trainer_iteration_split_s"] = split
    return out


def print_report(result: dict) -> None:
    cfg = result["config"]
    print(
        f"trainer speed, {cfg['envs']} envs, {cfg['threads']} threads, DR on; control steps per wall second "
        "and per process CPU second (the CPU figure is what a crowded machine cannot distort)"
    )
    print(f"{'':34s}{'reference':>22s}{'batched':>22s}{'speed-up':>10s}")
    for name, label in (("env", "env.step alone"), ("trainer", "PPO iterations end to end")):
        for unit, suffix in (("s", ""), ("cpu_s", "_cpu")):
            row = result.get(f"{name}_steps_per_{unit}")
            if not row:
                continue
            cells = "".join(f"{row[m]['median']:>10.0f} (best {row[m]['best']:>5.0f})" for m in MODES)
            title = label + (" / CPU s" if unit == "cpu_s" else " / s")
            print(f"{title:34s}{cells}{result[f'{name}{suffix}_speedup']:>9.2f}x")
    split = result.get("trainer_iteration_split_s")
    if split:
        cells = "".join(f"{split[m]['collect_s']:>9.2f} + {split[m]['learn_s']:<10.2f}  " for m in MODES)
        print(f"{'iteration s, collect + learn':34s}{cells}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="g1bench train", description=__doc__.splitlines()[0])
    d = TrainBenchConfig()
    p.add_argument("--envs", type=int, default=d.envs)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--repeats", type=int, default=d.repeats)
    p.add_argument("--iterations", type=int, default=d.iterations)
    p.add_argument("--json", type=Path, help="also write the result here")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    result = run(
        TrainBenchConfig(
            envs=args.envs, threads=args.threads, steps=args.steps, repeats=args.repeats, iterations=args.iterations
        )
    )
    print_report(result)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
