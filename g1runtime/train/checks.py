"""The trainer's deterministic checks: the exported actor (the Gaussian mean) on issue #8's ±0.3
single-axis commands and a zero-command hold, one env each, noise off; and their score."""

from __future__ import annotations

import numpy as np
import torch
from rsl_rl.models import MLPModel

from g1runtime.runtime.settle import SettleConfig
from g1runtime.train.env import SeatedLocomotionEnv

CHECK_COMMANDS: dict[str, tuple[float, float, float]] = {
    "+vx": (0.3, 0.0, 0.0),
    "-vx": (-0.3, 0.0, 0.0),
    "+vy": (0.0, 0.3, 0.0),
    "-vy": (0.0, -0.3, 0.0),
    "+wz": (0.0, 0.0, 0.3),
    "-wz": (0.0, 0.0, -0.3),
    "zero": (0.0, 0.0, 0.0),
}
"""Issue #8's directional checks (±0.3 on each axis alone, 10 s, scored over the last 8 s) plus a hold."""
REST_JOINT_VEL_RADPS = SettleConfig().rest_joint_vel_radps
"""The hold's joints are judged by the soft stop's at-rest limit (`joints_at_rest`)."""


def run_checks(actor: MLPModel, env: SeatedLocomotionEnv, *, hold_s: float = 10.0, score_from_s: float = 2.0) -> dict:
    """The deterministic actor (the Gaussian mean, as exported) on CHECK_COMMANDS, one env each, noise off.

    Returns {name: {"rmse": on the commanded axis (for "zero": the worst axis), "mean": mean response on
    that axis, "right_direction": bool, "seated": no termination}}; "zero" also has "joints_at_rest",
    the share of its scored steps with every |q̇| ≤ REST_JOINT_VEL_RADPS (a hold that taps its feet never
    lets a soft stop settle). `env` must have len(CHECK_COMMANDS) envs.
    """
    names = list(CHECK_COMMANDS)
    cmds = np.array([CHECK_COMMANDS[n] for n in names])
    obs = env.start_fixed_commands(cmds)
    steps, start = round(hold_s / env.dt_s), round(score_from_s / env.dt_s)
    failed = np.zeros(len(names), dtype=bool)
    measured, joint_speed = [], []
    was_training = actor.training
    actor.eval()
    try:
        with torch.inference_mode():
            for k in range(steps):
                obs, _, done, extras = env.step(actor(obs))
                failed |= (done & ~extras["time_outs"]).numpy()
                if k >= start:
                    measured.append(env.last_twist.copy())
                    joint_speed.append(env.last_joint_speed_max.copy())
    finally:
        actor.train(was_training)
        env.pop_metrics()
    twist, speed = np.array(measured), np.array(joint_speed)  # (T, n, 3), (T, n)
    out = {}
    for i, name in enumerate(names):
        axis = int(np.argmax(np.abs(cmds[i]))) if np.any(cmds[i]) else None
        if axis is None:  # a zero command: the robot must keep still on every axis (no slow spin)
            rmse = float(np.sqrt(np.mean(np.square(twist[:, i]), axis=0)).max())
            mean, right = float(np.abs(twist[:, i]).mean()), True
        else:
            rmse = float(np.sqrt(np.mean(np.square(twist[:, i, axis] - cmds[i, axis]))))
            mean = float(twist[:, i, axis].mean())
            right = bool(mean * cmds[i, axis] > 0.0 and abs(mean) > 0.1 * abs(cmds[i, axis]))
        out[name] = {
            "rmse": round(rmse, 4),
            "mean": round(mean, 4),
            "right_direction": right,
            "seated": not bool(failed[i]),
        }
        if axis is None:
            out[name]["joints_at_rest"] = round(float(np.mean(speed[:, i] <= REST_JOINT_VEL_RADPS)), 4)
    return out


def check_score(checks: dict) -> float:
    """Worst RMSE over the six directional checks and the zero-command hold (lower is better); inf if
    any run fell off the seat. The hold counts: a policy that turns slowly when told to keep still
    is not an improvement, however well it tracks."""
    if not all(v["seated"] for v in checks.values()):
        return float("inf")
    return max(v["rmse"] for v in checks.values())
