"""Headless real-time factor of the seated G1 + chair simulation; prints, never asserts.

    g1bench sim [--cone elliptic|pyramidal] [--jacobian sparse|dense] [--steps 200] [--repeats 20]

Cases, all on one core, from the same settled seated state (the robot holding the seated default
with mjlab's gains on the chair, ~42 contacts):

* raw        — `mujoco.mj_step` alone (the hold command's actuators, law inside MuJoCo);
* pd         — `SeatedG1Sim.step(1)`: the same through the simulator (command write, divergence check);
* pd+state   — the same plus `robot_state()` after every step (the mirror publishes LowState_
               at 500 Hz, i.e. about every 5 ms physics step);
* control    — `step(4)` + `truth()` per 50 Hz policy step (what an evaluator/trainer does).

Each repeat restores the settled state and runs `--steps` steps, so the robot never drifts away
from the seated contact set; the best and median repeat are reported (the VM stalls ~100–150 ms
every ~9 s, which lands in single repeats). Real-time factor = simulated time / wall time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from g1runtime.bench.timing import time_repeats
from g1runtime.commandline.options import CliParser
from g1runtime.sim.model import CONTROL_DECIMATION, SEATED, SceneConfig, SolverConfig
from g1runtime.sim.motors import MotorCommand
from g1runtime.sim.physics import SeatedG1Sim


@dataclass(frozen=True, kw_only=True)
class BenchConfig:
    """What to measure."""

    cone: str = "elliptic"
    """Friction cone of the scene."""
    jacobian: str = "sparse"
    """Constraint Jacobian layout."""
    steps: int = 200
    """Physics steps per timed repeat."""
    repeats: int = 20
    """Timed repeats per case."""
    settle_s: float = 2.0
    """Simulated seconds of seated hold before timing."""


def settle(sim: SeatedG1Sim, seconds: float) -> Callable[[], None]:
    """Step `seconds` of simulated time from now; return what puts the sim back to that settled state."""
    sim.step(int(round(seconds / sim.timestep_s)))
    model, data = sim.model, sim.data
    settled = mujoco.MjData(model)
    mujoco.mj_copyData(settled, model, data)

    def restore() -> None:
        mujoco.mj_copyData(data, model, settled)

    return restore


def physics_cases(sim: SeatedG1Sim, n: int) -> tuple[Callable[[], None], Callable[[], None], Callable[[], None]]:
    """(raw mj_step, PD every step, PD + robot_state every step), `n` physics steps each."""
    model, data = sim.model, sim.data

    def raw() -> None:
        for _ in range(n):
            mujoco.mj_step(model, data)

    def pd() -> None:
        for _ in range(n):
            sim.step(1)

    def pd_state() -> None:
        for _ in range(n):
            sim.step(1)
            sim.robot_state()

    return raw, pd, pd_state


def run(cfg: BenchConfig) -> None:
    sim = SeatedG1Sim.from_config(SceneConfig(solver=SolverConfig(cone=cfg.cone, jacobian=cfg.jacobian)))
    sim.reset(command=MotorCommand.hold(SEATED.joint_array()))
    restore = settle(sim, cfg.settle_s)
    model, data = sim.model, sim.data
    n = cfg.steps
    n_control = max(1, n // CONTROL_DECIMATION)
    raw, pd, pd_state = physics_cases(sim, n)

    def control() -> None:
        for _ in range(n_control):
            sim.step(CONTROL_DECIMATION)
            sim.truth()

    cases = (
        ("raw mj_step", raw, n),
        ("pd every step", pd, n),
        ("pd + robot_state every step", pd_state, n),
        ("step(4) + truth() per policy step", control, n_control * CONTROL_DECIMATION),
    )
    print(
        f"scene: nq={model.nq} nv={model.nv} nu={model.nu} ngeom={model.ngeom}, "
        f"contacts when seated={data.ncon}, cone={cfg.cone}, jacobian={cfg.jacobian}, "
        f"dt={sim.timestep_s * 1e3:.1f} ms, mujoco {mujoco.__version__}"
    )
    for name, body, steps in cases:
        walls = time_repeats(restore, body, cfg.repeats)
        sim_s = steps * sim.timestep_s
        best, median = sim_s / walls.min(), sim_s / np.median(walls)
        print(
            f"{name:36s} real-time factor best {best:6.1f}x  median {median:6.1f}x  "
            f"({np.median(walls) / steps * 1e6:6.1f} us per physics step, median)"
        )


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="g1bench sim", description=__doc__.splitlines()[0])
    parser.add_argument("--cone", default=BenchConfig.cone, choices=("elliptic", "pyramidal"))
    parser.add_argument("--jacobian", default=BenchConfig.jacobian, choices=("sparse", "dense"))
    parser.add_argument("--steps", type=int, default=BenchConfig.steps)
    parser.add_argument("--repeats", type=int, default=BenchConfig.repeats)
    args = parser.parse_args(argv)
    run(BenchConfig(cone=args.cone, jacobian=args.jacobian, steps=args.steps, repeats=args.repeats))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
