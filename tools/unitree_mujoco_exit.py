#!/usr/bin/env python3
"""How the end of a run goes on Unitree's own G1 model: a hold, then damping, in lockstep.

    .venv/bin/python tools/unitree_mujoco_exit.py ~/src/unitree_mujoco [--lean 0.15] [--before-lean -0.02]

Their G1 (`unitree_robots/g1/g1_29dof.xml`, the robot's pelvis mesh and joint friction) on the
project's chair, as `g1scene --unitree-mujoco` writes it, stepped at their `SIMULATE_DT` (5 ms) with
their motor law (the PD torque computed once per step from the joint sensors, as their bridge does
for each LowCmd_). Three phases from the seated start: `--before-s` of a hold whose hips are
`--before-lean` off the default (negative: more hip flexion, the pelvis starts tipped forward; positive:
tipped back), then the exit hold (`--lean`, blended in over 0.5 s) for `--hold-s`, then damping (kp 0,
`--kd`) for 4 s. Prints the pelvis pitch every 0.5 s (positive: leaning *forward*, towards the knees:
the robot faces +x and the backrest is behind it) and the largest |pitch| after the first phase. The
joint sensors are computed (mj_forward) before the first torque, as their viewer does before their
physics starts. No viewer, no DDS, no real-time question: the physics alone.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from firmware_msgs import g1_joints as gj  # noqa: E402
from g1runtime.policy import DEFAULT_POLICY, load_policy  # noqa: E402
from g1runtime.runtime.settle import SettleConfig, exit_posture  # noqa: E402
from g1runtime.sim.unitree_scene import G1_XML, g1_dir, seated_scene  # noqa: E402

STEP_S = 0.005
BLEND_S = 0.5
DAMPING_S = 4.0


def pelvis_pitch_deg(data: mujoco.MjData) -> float:
    w, x, y, z = data.qpos[3:7]
    return float(np.degrees(np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("unitree_mujoco", type=Path, help="a unitree_mujoco checkout")
    p.add_argument("--lean", type=float, default=SettleConfig().exit_lean_rad, help="the exit posture's lean (rad)")
    p.add_argument("--before-lean", type=float, default=0.0, help="hip offset of the first hold (rad)")
    p.add_argument("--before-s", type=float, default=1.0, help="length of the first hold (s)")
    p.add_argument("--hold-s", type=float, default=2.0, help="length of the exit hold (s)")
    p.add_argument("--kd", type=float, default=1.0, help="damping kd (g1run's unitree_mujoco profile: 1)")
    args = p.parse_args()
    model = seated_scene(g1_dir(args.unitree_mujoco) / G1_XML).compile()
    model.opt.timestep = STEP_S
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # the sensors of the seated start (zeros would kick every joint once)
    default = load_policy(DEFAULT_POLICY).spec.default_q_motor
    before, leaned = exit_posture(default, 0.0), exit_posture(default, args.lean)
    before[[0, 6]] += args.before_lean
    kp, kd, n = gj.KP_MJLAB, gj.KD_MJLAB, gj.NUM_JOINTS
    hold_end = args.before_s + args.hold_s
    trace, worst = [], 0.0
    for k in range(int(round((hold_end + DAMPING_S) / STEP_S))):
        t = k * STEP_S
        q, dq = data.sensordata[:n], data.sensordata[n : 2 * n]
        if t < hold_end:
            a = min(1.0, max(0.0, (t - args.before_s) / BLEND_S))
            tau = kp * (before + a * (leaned - before) - q) - kd * dq
        else:
            tau = -args.kd * dq
        data.ctrl[:n] = tau
        mujoco.mj_step(model, data)
        if t >= args.before_s:
            worst = max(worst, abs(pelvis_pitch_deg(data)))
        if (k + 1) % int(round(0.5 / STEP_S)) == 0:
            trace.append(f"{t + STEP_S:.1f} s {pelvis_pitch_deg(data):+.1f}°")
    print(" | ".join(trace))
    print(f"lean {args.lean} rad, exit hold {args.hold_s} s, damping kd {args.kd}: largest |pelvis pitch| {worst:.1f}°")
    return 0


if __name__ == "__main__":
    sys.exit(main())
