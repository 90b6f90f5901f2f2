"""The paper's evaluation protocols (Sec. IV) as lists of `RolloutSpec`s, plus a directional check.

- random-command: N rollouts of 20 s, command resampled once after 10 s, uniform in the ranges;
- fixed-command grid: a grid in the vx–vy or vx–wz plane, each command held for 10 s;
- direction/speed: forward, backward, left, right at given speeds (paper: 0.5 and 1.0 m/s),
  20 s each, the first 5 s a warm-up;
- checks: ±`magnitude` on each axis alone for 10 s (issue #8's acceptance test: does the chair
  move where it is told to?) and a 10 s zero-command hold (does it keep still?), scored over the
  last 8 s;
- stops: each axis alone at speed, then an operator stop on each path (the run's end, remote B),
  scored by the worst tilt until the run ended (does stopping a moving chair keep the robot up?).
"""

from __future__ import annotations

import numpy as np

from g1runtime.eval.rollout import RolloutSpec

AXES = ("vx", "vy", "wz")


def random_command(
    policy: str,
    spec: str | None,
    *,
    n: int,
    lower: np.ndarray,
    upper: np.ndarray,
    seed: int = 0,
    segment_s: float = 10.0,
    randomize_chair: bool = False,
    conditions: str = "nominal",
) -> list[RolloutSpec]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        cmds = rng.uniform(lower, upper, size=(2, 3))
        out.append(
            RolloutSpec(
                policy=policy,
                spec=spec,
                seed=seed * 100_003 + k,
                randomize_chair=randomize_chair,
                conditions=conditions,
                segments=tuple((segment_s, (float(c[0]), float(c[1]), float(c[2]))) for c in cmds),
                label=f"random/{k}",
            )
        )
    return out


def fixed_grid(
    policy: str,
    spec: str | None,
    *,
    plane: str,
    values_x: np.ndarray,
    values_y: np.ndarray,
    hold_s: float = 10.0,
    repeats: int = 1,
    seed: int = 0,
    randomize_chair: bool = False,
    conditions: str = "nominal",
) -> list[RolloutSpec]:
    """Commands on a grid; `plane` is "vx-vy" or "vx-wz"."""
    if plane not in ("vx-vy", "vx-wz"):
        raise ValueError(f"plane must be 'vx-vy' or 'vx-wz', got '{plane}'")
    second = 1 if plane == "vx-vy" else 2
    out = []
    for i, x in enumerate(values_x):
        for j, y in enumerate(values_y):
            cmd = [float(x), 0.0, 0.0]
            cmd[second] = float(y)
            for r in range(repeats):
                out.append(
                    RolloutSpec(
                        policy=policy,
                        spec=spec,
                        seed=seed + 1000 * r + i * len(values_y) + j,
                        randomize_chair=randomize_chair,
                        conditions=conditions,
                        segments=((hold_s, (cmd[0], cmd[1], cmd[2])),),
                        label=f"grid/{plane}/{i}/{j}/{r}",
                    )
                )
    return out


DIRECTIONS = {"forward": (1.0, 0.0), "backward": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}


def direction_speed(
    policy: str,
    spec: str | None,
    *,
    speeds=(0.5, 1.0),
    hold_s: float = 20.0,
    repeats: int = 1,
    seed: int = 0,
    randomize_chair: bool = False,
    conditions: str = "nominal",
) -> list[RolloutSpec]:
    out = []
    for name, (ux, uy) in DIRECTIONS.items():
        for speed in speeds:
            for r in range(repeats):
                out.append(
                    RolloutSpec(
                        policy=policy,
                        spec=spec,
                        seed=seed + r,
                        randomize_chair=randomize_chair,
                        conditions=conditions,
                        segments=((hold_s, (ux * speed, uy * speed, 0.0)),),
                        label=f"direction/{name}/{speed:g}/{r}",
                    )
                )
    return out


def checks(
    policy: str,
    spec: str | None,
    *,
    magnitude: float = 0.3,
    hold_s: float = 10.0,
    seed: int = 0,
    randomize_chair: bool = False,
    conditions: str = "nominal",
) -> list[RolloutSpec]:
    """±`magnitude` on each axis alone, then a zero-command hold (a policy that creeps or turns when
    told to keep still is not better, however well it tracks)."""
    out = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            cmd = [0.0, 0.0, 0.0]
            cmd[axis] = sign * magnitude
            out.append(
                RolloutSpec(
                    policy=policy,
                    spec=spec,
                    seed=seed,
                    randomize_chair=randomize_chair,
                    conditions=conditions,
                    segments=((hold_s, (cmd[0], cmd[1], cmd[2])),),
                    label=f"check/{'+' if sign > 0 else '-'}{AXES[axis]}",
                )
            )
    out.append(
        RolloutSpec(
            policy=policy,
            spec=spec,
            seed=seed,
            randomize_chair=randomize_chair,
            conditions=conditions,
            segments=((hold_s, (0.0, 0.0, 0.0)),),
            label="check/zero",
        )
    )
    return out


STOP_DIRECTIONS = {
    "+vx": (1.0, 0.0, 0.0),
    "-vx": (-1.0, 0.0, 0.0),
    "+vy": (0.0, 1.0, 0.0),
    "-vy": (0.0, -1.0, 0.0),
    "+wz": (0.0, 0.0, 1.0),
    "-wz": (0.0, 0.0, -1.0),
}


def stops(
    policy: str,
    spec: str | None,
    *,
    speed: float = 0.5,
    yaw_rate: float = 0.5,
    drive_s: float = 5.0,
    paths: tuple[str, ...] = ("exit", "disengage"),
    seed: int = 0,
    randomize_chair: bool = False,
    conditions: str = "nominal",
) -> list[RolloutSpec]:
    """Drive `drive_s` along one axis (`speed` m/s or `yaw_rate` rad/s), then stop on each of `paths`
    (rollout.STOP_PATHS): every stop path from every direction."""
    out = []
    for name, unit in STOP_DIRECTIONS.items():
        cmd = (unit[0] * speed, unit[1] * speed, unit[2] * yaw_rate)
        for path in paths:
            out.append(
                RolloutSpec(
                    policy=policy,
                    spec=spec,
                    seed=seed,
                    randomize_chair=randomize_chair,
                    conditions=conditions,
                    segments=((drive_s, cmd),),
                    stop=path,
                    label=f"stop/{path}/{name}",
                )
            )
    return out
