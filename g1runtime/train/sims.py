"""The trainer's B simulators, built (with Table III randomisation), reset, pushed and stepped as one batch.

`SimBatch` is what the environment asks of them: the seam where another simulator (MuJoCo Warp on
a GPU) would plug in. Two steppers stand behind it today, chosen by `EnvConfig.stepping`:

* `RolloutSims` (``"batched"``, the trainer's): the drivers' law runs inside MuJoCo's step (the
  scene's actuators, see g1runtime.sim.motors) and one `mujoco.rollout` call on a persistent pool
  of C threads advances all B envs by CONTROL_DECIMATION physics steps: no Python per env or per
  physics step. Between calls the envs live as rows of a (B, nstate) MuJoCo state array; the poses
  the MDP needs come from the scene's frame sensors (model.FRAME_BODIES), so nothing else of MjData
  is read. A row whose rollout met a bad state (MuJoCo resets the data: its time jumps back) is
  flagged diverged.
* `ThreadedSims` (``"reference"``): the trainer as it was, for `g1bench train`'s side-by-side
  figure and the environment tests that read each env's MjData: a Python thread pool walks
  SeatedG1Sim instances with the law evaluated in Python before each physics step
  (`explicit=True`). No command line selects it.

Both fill the same raw buffers (`sens`, `qv_robot`, `qv_chair`): the sensors of the snapshot the
last physics step started from and the free-joint velocities after it (g1runtime.sim.physics).
Resets go through one SeatedG1Sim per env in both (set_pose, hold command, noise).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Protocol

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from g1runtime.sim.model import (
    CONTROL_DECIMATION,
    FRAME_BODIES,
    SEATED,
    SceneConfig,
    SceneIndex,
    build_model,
)
from g1runtime.sim.motors import MotorCommand, MotorDriver, integration_gain_caps
from g1runtime.sim.physics import SeatedG1Sim, SimulationDivergedError
from g1runtime.sim.randomization import randomized_model
from g1runtime.train.config import EnvConfig

log = logging.getLogger(__name__)

STEPPING_MODES = ("batched", "reference")
_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


def build_models(cfg: EnvConfig, num_envs: int, seed: int) -> tuple[list[mujoco.MjModel], np.ndarray]:
    """(models, encoder_bias (B, 29)): one shared model, or (DR) one randomised model per env drawn
    from a seed-derived stream (chair, foot friction, torso CoM; encoder biases)."""
    dr = cfg.domain_randomization
    if not dr.enabled:
        return [build_model(SceneConfig(), with_keyframes=False)] * num_envs, np.zeros((num_envs, 29))
    dr_rng = np.random.default_rng([seed, 0xD0])
    models = [randomized_model(dr, dr_rng) for _ in range(num_envs)]
    bias = dr_rng.uniform(-dr.encoder_bias_rad, dr.encoder_bias_rad, (num_envs, 29))
    return models, bias


def frame_sensor_slices(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(pos (6, 3), quat (6, 4)) sensordata addresses of the FRAME_BODIES frame sensors."""
    pos = [model.sensor(f"{b}_frame_pos").adr[0] + np.arange(3) for b in FRAME_BODIES]
    quat = [model.sensor(f"{b}_frame_quat").adr[0] + np.arange(4) for b in FRAME_BODIES]
    return np.array(pos), np.array(quat)


class SimBatch(Protocol):
    """B seated G1s that step together. `hold` is the command every env resets to; stepping then
    replaces its position targets only (gains, feed-forward and modes stay the hold's)."""

    num_envs: int
    models: list[mujoco.MjModel]
    """One per env (shared when DR is off)."""
    encoder_bias: np.ndarray
    """(B, 29) rad, the DR encoder offsets the observation adds."""
    index: SceneIndex
    sens: np.ndarray
    """(B, nsensordata) the sensors of the snapshot the last physics step started from."""
    qv_robot: np.ndarray
    """(B, 6) the robot's free-joint velocity after the step."""
    qv_chair: np.ndarray
    """(B, 6) the chair base's free-joint velocity after the step."""

    @property
    def xpos(self) -> np.ndarray: ...
    @property
    def xquat(self) -> np.ndarray: ...
    def reset(self, ids: np.ndarray, rng: np.random.Generator, *, joint_noise_rad: float) -> None: ...
    def push(self, ids: np.ndarray, kicks: np.ndarray) -> None: ...
    def step(self, q_target: np.ndarray) -> np.ndarray: ...
    def close(self) -> None: ...


def make_sim_batch(
    cfg: EnvConfig, *, num_envs: int, num_threads: int, seed: int, hold: MotorCommand, stepping: str = "batched"
) -> SimBatch:
    """The stepper called `stepping` (one of `STEPPING_MODES`)."""
    steppers: dict[str, Callable[..., SimBatch]] = {"batched": RolloutSims, "reference": ThreadedSims}
    if stepping not in steppers:
        raise ValueError(f"stepping={stepping!r}; expected one of {STEPPING_MODES}")
    return steppers[stepping](cfg, num_envs=num_envs, num_threads=num_threads, seed=seed, hold=hold)


class _SeatedRows:
    """What both steppers hold: the models, one SeatedG1Sim per env for resets, the raw buffers."""

    stepping: str
    explicit = False

    def __init__(self, cfg: EnvConfig, *, num_envs: int, num_threads: int, seed: int, hold: MotorCommand) -> None:
        self.num_envs = num_envs
        self.models, self.encoder_bias = build_models(cfg, num_envs, seed)
        self.index = ix = SceneIndex.from_model(self.models[0])
        self.sims = []
        for model in self.models:
            if model.nsensordata != self.models[0].nsensordata:
                raise ValueError("randomized models differ in layout; DR must only change parameters")
            index = ix if model is self.models[0] else SceneIndex.from_model(model)
            self.sims.append(SeatedG1Sim(model, index, explicit=self.explicit))
        self._hold = hold
        kp_cap, kd_cap = integration_gain_caps(self.models[0].dof_armature[ix.joint_dof], ix.timestep_s)
        driver = MotorDriver(kp_cap=kp_cap, kd_cap=kd_cap)
        if not driver.submit(hold):
            raise ValueError(f"hold command rejected: {driver.last_rejection}")
        self._kp = driver.active.kp.copy()
        self._feedforward = driver.active.feedforward.copy()
        self._frame_pos, self._frame_quat = frame_sensor_slices(self.models[0])
        self.sens = np.zeros((num_envs, self.models[0].nsensordata))
        self.qv_robot = np.zeros((num_envs, 6))
        self.qv_chair = np.zeros((num_envs, 6))
        self.diverged = np.zeros(num_envs, dtype=bool)

    @property
    def xpos(self) -> np.ndarray:
        """(B, 6, 3) FRAME_BODIES origins, world (from the frame sensors)."""
        return self.sens[:, self._frame_pos]

    @property
    def xquat(self) -> np.ndarray:
        """(B, 6, 4) FRAME_BODIES orientations, w, x, y, z."""
        return self.sens[:, self._frame_quat]

    def _read_sim(self, i: int) -> None:
        data = self.sims[i].data
        self.sens[i] = data.sensordata
        self.qv_robot[i] = data.qvel[self.index.robot_dof]
        self.qv_chair[i] = data.qvel[self.index.chair_dof]

    def reset(self, ids: np.ndarray, rng: np.random.Generator, *, joint_noise_rad: float) -> None:
        """Seat envs `ids` in the default posture (± joint noise from `rng`) running the hold."""
        for i in ids:
            self.sims[i].reset(SEATED, rng, joint_noise_rad=joint_noise_rad, command=self._hold)
            self._read_sim(i)
            self._after_reset(i)

    def _after_reset(self, i: int) -> None:
        """Hook: carry env `i`'s fresh MjData into the stepper's own state."""


class RolloutSims(_SeatedRows):
    """All envs stepped by one `mujoco.rollout` call per control step (the trainer's stepper)."""

    stepping = "batched"

    def __init__(self, cfg: EnvConfig, *, num_envs: int, num_threads: int, seed: int, hold: MotorCommand) -> None:
        super().__init__(cfg, num_envs=num_envs, num_threads=num_threads, seed=seed, hold=hold)
        m0, b = self.models[0], num_envs
        self._nstate = mujoco.mj_stateSize(m0, _STATE_SPEC)
        self._qvel_adr = 1 + m0.nq  # FULLPHYSICS: time, qpos, qvel, ...
        self.state = np.zeros((b, self._nstate))
        self._control = np.zeros((b, CONTROL_DECIMATION, m0.nu))
        self._state_out = np.zeros((b, CONTROL_DECIMATION, self._nstate))
        self._sens_out = np.zeros((b, CONTROL_DECIMATION, m0.nsensordata))
        self._rollout: mj_rollout.Rollout | None = mj_rollout.Rollout(nthread=num_threads if num_threads > 1 else 0)
        self._thread_data = [mujoco.MjData(m0) for _ in range(max(num_threads, 1))]
        self._rollout_models = list(self.models)  # one per row (DR: each its own; same size signature)

    def close(self) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None

    def _after_reset(self, i: int) -> None:
        sim = self.sims[i]
        mujoco.mj_getState(sim.model, sim.data, self.state[i], _STATE_SPEC)

    def push(self, ids: np.ndarray, kicks: np.ndarray) -> None:
        """Add (n, 6) velocity kicks (world linear, body angular) to the robots' free joints."""
        dof = self.index.robot_dof
        self.state[ids, self._qvel_adr + dof.start : self._qvel_adr + dof.stop] += kicks

    def step(self, q_target: np.ndarray) -> np.ndarray:
        """One control step with joint targets `q_target` (B, 29) motor order; returns diverged (B,) bool."""
        if self._rollout is None:
            raise RuntimeError("step after close")
        self.diverged[:] = False
        ctrl = self._control[:, 0, :29]
        np.multiply(q_target, self._kp, out=ctrl)
        ctrl += self._feedforward
        self._control[:, 1:, :29] = ctrl[:, None, :]  # held over the control step
        expected_time = self.state[:, 0] + CONTROL_DECIMATION * self.index.timestep_s
        self._rollout.rollout(
            self._rollout_models,
            self._thread_data,
            self.state,
            self._control,
            nstep=CONTROL_DECIMATION,
            state=self._state_out,
            sensordata=self._sens_out,
            skip_checks=True,
        )
        self.state[:] = self._state_out[:, -1]
        self.sens[:] = self._sens_out[:, -1]
        qvel = self.state[:, self._qvel_adr :]
        ix = self.index
        self.qv_robot[:] = qvel[:, ix.robot_dof]
        self.qv_chair[:] = qvel[:, ix.chair_dof]
        bad_time = np.abs(self.state[:, 0] - expected_time) > 0.5 * ix.timestep_s
        self.diverged[:] = bad_time | ~np.isfinite(self.state).all(axis=1)
        return self.diverged


class ThreadedSims(_SeatedRows):
    """SeatedG1Sim per env walked by a Python thread pool, the law in Python (the reference stepper)."""

    stepping = "reference"
    explicit = True

    def __init__(self, cfg: EnvConfig, *, num_envs: int, num_threads: int, seed: int, hold: MotorCommand) -> None:
        super().__init__(cfg, num_envs=num_envs, num_threads=num_threads, seed=seed, hold=hold)
        self._pool = ThreadPoolExecutor(max_workers=num_threads, thread_name_prefix="sim")
        self._chunks = [c for c in np.array_split(np.arange(num_envs), num_threads) if c.size]
        self._q_target = np.zeros((num_envs, 29))

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    def push(self, ids: np.ndarray, kicks: np.ndarray) -> None:
        """Add (n, 6) velocity kicks (world linear, body angular) to the robots' free joints."""
        for i, kick in zip(ids, kicks):
            self.sims[i].data.qvel[self.index.robot_dof] += kick

    def step(self, q_target: np.ndarray) -> np.ndarray:
        """One control step with joint targets `q_target` (B, 29) motor order; returns diverged (B,) bool."""
        self.diverged[:] = False
        self._q_target[:] = q_target
        list(self._pool.map(self._step_chunk, self._chunks))
        return self.diverged

    def _step_chunk(self, ids: np.ndarray) -> None:
        """Step and read back the envs `ids` (a pool thread; mj_step drops the GIL)."""
        for i in ids:
            sim = self.sims[i]
            sim.driver.set_position_targets(self._q_target[i])
            try:
                sim.step(CONTROL_DECIMATION)
            except SimulationDivergedError:
                self.diverged[i] = True
            self._read_sim(i)
