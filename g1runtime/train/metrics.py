"""Per-iteration training statistics of the seated MDP (what metrics.jsonl and the learning curve show)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from g1runtime.train.commands import AXIS, ZERO
from g1runtime.train.layout import DIRECTIONS

TERMINATION_REASONS = ("tilt", "seat_lost", "diverged")


class TrainingMetrics:
    """Accumulates one control step at a time (`add`); `pop` returns the summary and starts afresh."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self._settle_steps = round(1.0 / dt_s)
        self.clear()

    def clear(self) -> None:
        self._m: dict[str, Any] = {
            "steps": 0,
            "reward": 0.0,
            "terms": {},
            "episodes": 0,
            "timeouts": 0,
            "length_sum": 0,
            **{k: 0 for k in TERMINATION_REASONS},
            "sq_err": np.zeros(3),
            "sq_err_n": 0,
            "cmd_sq": np.zeros(3),
            "sq_err_filtered": np.zeros(3),
            "transient_sq": np.zeros(3),
            "transient_n": 0,
            "dir_err": np.zeros(len(DIRECTIONS)),
            "dir_n": np.zeros(len(DIRECTIONS)),
            "seat_sq": 0.0,
            "zero_sq": np.zeros(3),
            "zero_n": 0,
        }

    def add(
        self,
        *,
        reward,
        terms,
        twist,
        twist_filtered,
        seat_offset_xy,
        commands,
        episode_length,
        terminated,
        time_out,
        reasons,
    ) -> None:
        """One step of all envs; `commands` is the CommandSampler (command, mode, direction, age)."""
        m = self._m
        m["steps"] += reward.shape[0]
        m["reward"] += float(reward.sum())
        for k, v in terms.items():
            m["terms"][k] = m["terms"].get(k, 0.0) + float(v.sum())
        done = terminated | time_out
        m["episodes"] += int(done.sum())
        m["timeouts"] += int((time_out & ~terminated).sum())
        m["length_sum"] += int(episode_length[done].sum())
        for key in TERMINATION_REASONS:
            m[key] += int((reasons[key] & terminated).sum())
        cmd = commands.command
        settled = commands.age >= self._settle_steps
        err = twist - cmd
        nonzero = settled & (commands.mode != ZERO)
        m["sq_err"] += np.sum(np.square(err[nonzero]), axis=0)
        m["sq_err_filtered"] += np.sum(np.square(twist_filtered[nonzero] - cmd[nonzero]), axis=0)
        m["sq_err_n"] += int(nonzero.sum())
        m["cmd_sq"] += np.sum(np.square(cmd[nonzero]), axis=0)
        m["transient_sq"] += np.sum(np.square(err[~settled]), axis=0)
        m["transient_n"] += int((~settled).sum())
        zero = settled & (commands.mode == ZERO)
        m["zero_sq"] += np.sum(np.square(err[zero]), axis=0)
        m["zero_n"] += int(zero.sum())
        m["seat_sq"] += float(np.sum(np.square(seat_offset_xy)))
        axis_env = settled & (commands.mode == AXIS)
        if axis_env.any():
            d = commands.direction[axis_env]
            ax = d // 2
            target = cmd[axis_env, ax]
            rel = np.minimum(np.abs(twist_filtered[axis_env, ax] - target) / np.maximum(np.abs(target), 1e-3), 2.0)
            np.add.at(m["dir_err"], d, rel)
            np.add.at(m["dir_n"], d, 1)

    def pop(self) -> tuple[dict, np.ndarray, np.ndarray]:
        """(summary, per-direction relative error (6,), seen (6,) bool) since the last pop; clears."""
        m = self._m
        n = max(m["sq_err_n"], 1)

        def axes(values) -> dict:
            return dict(zip(("vx", "vy", "wz"), np.asarray(values).round(4).tolist()))

        out = {
            "env_steps": m["steps"],
            "mean_step_reward": m["reward"] / max(m["steps"], 1),
            "episodes": m["episodes"],
            "timeout_fraction": m["timeouts"] / m["episodes"] if m["episodes"] else None,
            "mean_episode_length_s": m["length_sum"] * self.dt_s / m["episodes"] if m["episodes"] else None,
            "terminations": {k: m[k] for k in TERMINATION_REASONS},
            "tracking_rmse": axes(np.sqrt(m["sq_err"] / n)),
            "tracking_rmse_filtered": axes(np.sqrt(m["sq_err_filtered"] / n)),
            "tracking_rmse_transient": axes(np.sqrt(m["transient_sq"] / max(m["transient_n"], 1))),
            "still_baseline_rmse": axes(np.sqrt(m["cmd_sq"] / n)),
            "zero_command_rmse": axes(np.sqrt(m["zero_sq"] / max(m["zero_n"], 1))),
            "seat_offset_rms_m": math.sqrt(m["seat_sq"] / max(m["steps"], 1)),
            "reward_terms": {k: v / max(m["steps"], 1) for k, v in m["terms"].items()},
        }
        seen = m["dir_n"] > 0
        rel = np.where(seen, m["dir_err"] / np.maximum(m["dir_n"], 1), np.nan)
        out["direction_rel_error"] = {d: (None if np.isnan(v) else round(float(v), 4)) for d, v in zip(DIRECTIONS, rel)}
        self.clear()
        return out, rel, seen
