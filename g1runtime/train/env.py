"""The seated-locomotion MDP as a vectorized environment (rsl_rl `VecEnv`) over SeatedG1Sim instances.

Why this shape. The simulator is the bottleneck on this machine (the learner is < 10 % of wall
time), and MuJoCo releases the GIL inside mj_step, so environments are stepped by a small thread
pool, each thread walking its own slice of simulators. After stepping, each thread copies the few
MjData rows the MDP needs (sensordata, two free-joint velocities, six body poses) into batched
arrays; everything else — observations, rewards, terminations, commands — is numpy over the whole
batch in the main thread. One numpy Generator draws every random number (resets, commands,
noise, pushes), so a checkpoint of its state resumes the same stream.

Step (one 50 Hz control step, as the runtime): raw action a (B, 29) → q_target = q_default +
scale ⊙ a (minus the encoder bias under DR) held for 4 physics steps with the PD law evaluated on
every physics step (`SeatedG1Sim.step`). Observations are read from the snapshot the simulator
reports (see g1runtime.sim.physics), with the runtime's `ObservationBuilder`, so the actor input is
exactly what `g1run` builds on the robot; Table III noise is added to the actor copy only.

Frames: commands and tracked velocities are in the pelvis *heading* frame (world rotated by the
pelvis yaw), which is the pelvis frame for a pelvis sitting upright; the yaw rate is the pelvis's
world-z angular velocity — the twist g1runtime.eval scores (`heading_twist` of the mirror). The
tracking kernels see that twist low-pass filtered (RewardConfig.tracking_filter_time_s); the
filter state is part of the critic's observation so the value stays Markov.
"""

from __future__ import annotations

import logging
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from g1runtime.runtime.observations import (
    TERMS,
    ObservationBuilder,
    Proprioception,
    TermContext,
    canonical_term,
    projected_gravity,
)
from g1runtime.policy.spec import PolicySpec, SpecFile, resolve
from g1runtime.sim.chair import ChairConfig, with_randomization
from g1runtime.sim.model import (
    CONTROL_DECIMATION,
    SEATED,
    SceneConfig,
    SceneIndex,
    build_model,
    with_chair,
)
from g1runtime.sim.motors import MotorCommand
from g1runtime.sim.physics import SeatedG1Sim, SimulationDivergedError
from g1runtime.train import rewards as rw
from g1runtime.train import symmetry as sym
from g1runtime.train.config import EnvConfig

log = logging.getLogger(__name__)

ACTOR_WIDTH = 96
"""The paper's actor observation width."""

_BODIES = ("pelvis", "torso", "chair_base", "seat", "left_foot", "right_foot")
_PELVIS, _TORSO, _BASE, _SEAT, _LFOOT, _RFOOT = range(len(_BODIES))
_CONTACT_FORCE_N = 1.0
"""Net normal force above which a foot counts as on the floor (as g1runtime.sim.physics)."""
_SEAT_TOUCH_N = 1.0
"""Touch force above which the robot counts as seated (as g1runtime.sim.physics)."""

M = sym.Mirror
PRIVILEGED_LAYOUT: tuple[sym.Segment, ...] = (
    ("pelvis_lin_vel_heading", M.POLAR, 3),
    ("twist_filtered", M.COMMAND, 3),
    ("foot_height", M.LR_PAIR, 2),
    ("foot_air_time", M.LR_PAIR, 2),
    ("foot_contact", M.LR_PAIR, 2),
    ("foot_force_heading", M.LR_POLAR_PAIR, 6),
    ("pelvis_pos_in_seat", M.POLAR, 3),
    ("pelvis_rot_in_seat_col0", M.POLAR, 3),
    ("pelvis_rot_in_seat_col1", M.AXIAL, 3),
    ("pelvis_rel_lin_vel_seat", M.POLAR, 3),
    ("pelvis_rel_ang_vel_seat", M.AXIAL, 3),
    ("chair_gravity", M.POLAR, 3),
    ("caster_contact", M.CASTERS, 5),
    ("seat_flags", M.IDENTITY, 3),
    ("seat_force_seat", M.POLAR, 3),
    ("pelvis_seat_force_seat", M.POLAR, 3),
    ("chair_lin_vel_base", M.POLAR, 3),
    ("chair_ang_vel_base", M.AXIAL, 3),
    ("seat_swivel", M.NEGATE, 1),
)
"""Critic-only terms (Table I's privileged block, as far as this scene has sensors for them):
torso(pelvis) linear velocity, the filtered twist the reward tracks (reward state), foot heights / air times / contacts / forces, pelvis pose and
velocity relative to the chair, chair gravity, caster contacts, seat contact flags
(touch, pelvis-on-cushion, touch force/100 N) and forces, chair velocity, seat swivel angle.
Chair–leg contacts and per-caster forces have no sensor in the scene and are left out."""
PRIVILEGED_WIDTH = sum(w for _, _, w in PRIVILEGED_LAYOUT)

# Command modes
_ZERO, _AXIS, _BOX = 0, 1, 2
DIRECTIONS = ("+vx", "-vx", "+vy", "-vy", "+wz", "-wz")
"""The six single-axis command directions whose tracking is followed (and emphasised)."""


# ------------------------------------------------------------------------------------------
# Batched rotation helpers (pure)
# ------------------------------------------------------------------------------------------


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) w, x, y, z unit quaternions → (..., 3, 3) rotation matrices (body → world)."""
    w, x, y, z = (q[..., i] for i in range(4))
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def yaw_of(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions → (...,) heading angle (ZYX yaw), rad."""
    w, x, y, z = (q[..., i] for i in range(4))
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def to_heading(v_world: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(..., 3) world vectors rotated by −yaw (...,) into the heading frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty_like(v_world)
    out[..., 0] = c * v_world[..., 0] + s * v_world[..., 1]
    out[..., 1] = -s * v_world[..., 0] + c * v_world[..., 1]
    out[..., 2] = v_world[..., 2]
    return out


def tilt_of(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) → (...,) angle between the body's z axis and the world vertical, rad."""
    return np.arccos(np.clip(rot[..., 2, 2], -1.0, 1.0))


# ------------------------------------------------------------------------------------------
# Policy contract
# ------------------------------------------------------------------------------------------


def load_contract(spec_path) -> tuple[PolicySpec, str]:
    """(PolicySpec, spec TOML text) of the paper's 96-dim actor contract."""
    text = Path(spec_path).read_text()
    spec = resolve(metadata=None, spec=SpecFile.parse(text, origin=str(spec_path)),
                   onnx_input_width=ACTOR_WIDTH, onnx_output_width=29, origin=str(spec_path))
    return spec, text


def noise_amplitudes(spec: PolicySpec, cfg) -> np.ndarray:
    """(actor width,) ± amplitude of the uniform actor noise per column (Table III)."""
    per_term = {"base_ang_vel": cfg.ang_vel_radps, "projected_gravity": cfg.gravity,
                "joint_pos": cfg.joint_pos_rad, "joint_vel": cfg.joint_vel_radps}
    cols = []
    for term in spec.terms:
        canonical = canonical_term(term.name)
        width = TERMS[canonical].size(spec.n_actions) * term.frames()
        cols.append(np.full(width, per_term.get(canonical, 0.0)))
    return np.concatenate(cols).astype(np.float32)


# ------------------------------------------------------------------------------------------
# The environment
# ------------------------------------------------------------------------------------------


def termination_flags(*, torso_tilt: np.ndarray, chair_tilt: np.ndarray, seat_contact: np.ndarray,
                      no_seat_steps: np.ndarray, episode_length: np.ndarray, diverged: np.ndarray,
                      max_tilt_rad: float, seat_loss_steps: int, max_episode_length: int):
    """The paper's episode end rules, all (B,) arrays.

    Failure (`terminated`): torso or chair tilted beyond `max_tilt_rad`, seat contact lost for
    `seat_loss_steps` consecutive steps, or the simulation diverged. Truncation (`time_out`): the
    episode reached `max_episode_length` steps (bootstrapped by PPO, not a failure).
    Returns (terminated, time_out, updated no_seat_steps, {reason: (B,) bool}).
    """
    no_seat = np.where(seat_contact, 0, no_seat_steps + 1)
    with np.errstate(invalid="ignore"):  # NaN tilts of a diverged env compare False; `diverged` covers them
        tilted = (torso_tilt > max_tilt_rad) | (chair_tilt > max_tilt_rad)
    seat_lost = no_seat >= seat_loss_steps
    terminated = tilted | seat_lost | diverged
    time_out = episode_length >= max_episode_length
    return terminated, time_out, no_seat, {"tilt": tilted, "seat_lost": seat_lost, "diverged": diverged.copy()}


@dataclass(frozen=True, kw_only=True)
class _Snapshot:
    """What the MDP reads at one control step, batched (B = num_envs)."""

    q: np.ndarray
    """(B, 29) true joint positions, motor order."""
    dq: np.ndarray
    pelvis_quat: np.ndarray
    """(B, 4) pelvis IMU orientation."""
    pelvis_gyro: np.ndarray
    torso_quat: np.ndarray
    """(B, 4) torso IMU orientation."""
    torso_gyro: np.ndarray
    pos: np.ndarray
    """(B, 6, 3) body origins (_BODIES), world."""
    rot: np.ndarray
    """(B, 6, 3, 3) body orientations, world."""
    pelvis_vel: np.ndarray
    """(B, 3) pelvis origin velocity, world."""
    pelvis_omega: np.ndarray
    """(B, 3) pelvis angular velocity, world."""
    chair_vel: np.ndarray
    chair_omega: np.ndarray
    seat_touch_n: np.ndarray
    """(B,) summed normal force on the seat top."""
    seat_force: np.ndarray
    """(B, 3) force of the cushion on the robot, world."""
    pelvis_seat: np.ndarray
    """(B,) bool, pelvis body on the cushion."""
    pelvis_seat_force: np.ndarray
    foot_force: np.ndarray
    """(B, 2, 3) floor force on each foot, world."""
    foot_contact: np.ndarray
    """(B, 2) bool."""
    caster_contact: np.ndarray
    """(B, 5) bool."""
    seat_swivel: np.ndarray
    """(B,) rad."""


class SeatedLocomotionEnv:
    """B seated G1s on caster chairs, stepped in parallel; rsl_rl VecEnv interface (torch on CPU).

    Observation groups: "actor" (B, 96) noisy, "critic" (B, 96 + PRIVILEGED_WIDTH) clean.
    `pop_metrics()` returns and clears the statistics gathered since the last call.
    """

    device = "cpu"

    def __init__(self, cfg: EnvConfig, *, num_envs: int, num_threads: int = 2, seed: int = 0) -> None:
        if num_envs < 1 or num_threads < 1:
            raise ValueError(f"SeatedLocomotionEnv: num_envs={num_envs}, num_threads={num_threads}; expected >= 1")
        self.cfg = cfg
        self.num_envs = num_envs
        self.spec, self.spec_text = load_contract(cfg.spec_path)
        self.num_actions = self.spec.n_actions
        self._rng = np.random.default_rng(seed)
        self._build_sims(seed)
        ix = self.index
        self.dt_s = ix.timestep_s * CONTROL_DECIMATION
        if abs(self.dt_s - self.spec.control_period_s) > 1e-9:
            raise ValueError(f"control period {self.dt_s} s of the scene differs from the contract's "
                             f"{self.spec.control_period_s} s")
        self.max_episode_length = round(cfg.episode_length_s / self.dt_s)
        self._seat_loss_steps = round(cfg.seat_loss_timeout_s / self.dt_s)

        spec = self.spec
        self._jidx = spec.joint_index
        self._q0_motor = spec.default_q_motor.copy()
        self._q0 = spec.default_q.copy()
        self._scale = spec.action_scale.copy()
        self._hold = MotorCommand.hold(self._q0_motor, kp=spec.kp_motor, kd=spec.kd_motor)
        self._q_lower = ix.joint_range_rad[self._jidx, 0].copy()
        self._q_upper = ix.joint_range_rad[self._jidx, 1].copy()
        self._posture_std = rw.posture_std_rad(spec.joint_names)
        ctx = TermContext(joint_index=spec.joint_index, default_q=spec.default_q,
                          ang_vel_source=spec.ang_vel_source, gravity_source=spec.gravity_source)
        self._actor_builder = ObservationBuilder(spec.terms, ctx, batch_shape=(num_envs,))
        self._clean_builder = ObservationBuilder(spec.terms, ctx, batch_shape=(num_envs,))
        if self._actor_builder.width != ACTOR_WIDTH:
            raise ValueError(f"the contract's observation is {self._actor_builder.width} wide; expected {ACTOR_WIDTH}")
        self._noise = noise_amplitudes(spec, cfg.noise) if cfg.noise.enabled else None
        self.critic_width = ACTOR_WIDTH + PRIVILEGED_WIDTH

        actor_table = sym.mirror_table(sym.actor_layout(spec.terms, spec.n_actions), spec.joint_index)
        critic_table = sym.mirror_table(sym.actor_layout(spec.terms, spec.n_actions) + PRIVILEGED_LAYOUT,
                                        spec.joint_index)
        action_table = sym.joint_mirror(spec.joint_index)
        self.mirror_tables_np = {"actor": actor_table, "critic": critic_table, "actions": action_table}
        self.mirror_tables = {k: (torch.as_tensor(p), torch.as_tensor(s, dtype=torch.float32))
                              for k, (p, s) in self.mirror_tables_np.items()}

        # Raw per-env buffers written by the worker threads.
        b = num_envs
        self._sens = np.zeros((b, self.models[0].nsensordata))
        self._qv_robot = np.zeros((b, 6))
        self._qv_chair = np.zeros((b, 6))
        self._xpos = np.zeros((b, len(_BODIES), 3))
        self._xquat = np.zeros((b, len(_BODIES), 4))
        self._diverged = np.zeros(b, dtype=bool)
        self._q_target = np.tile(self._q0_motor, (b, 1))

        # MDP state.
        n = self.num_actions
        self.episode_length = np.zeros(b, dtype=np.int64)
        self.command = np.zeros((b, 3))
        self._cmd_mode = np.zeros(b, dtype=np.int64)
        self._cmd_dir = np.full(b, -1, dtype=np.int64)
        self._cmd_timer = np.zeros(b, dtype=np.int64)
        self._cmd_age = np.zeros(b, dtype=np.int64)
        self._push_timer = np.zeros(b, dtype=np.int64)
        self.last_action = np.zeros((b, n), dtype=np.float32)
        self._prev_action = np.zeros((b, n), dtype=np.float32)
        self._prev2_action = np.zeros((b, n), dtype=np.float32)
        self._prev_dq = np.zeros((b, n))
        self._prev_foot_pos = np.zeros((b, 2, 3))
        self._prev_foot_contact = np.zeros((b, 2), dtype=bool)
        self._air_time = np.zeros((b, 2))
        self._no_seat_steps = np.zeros(b, dtype=np.int64)
        self._twist_filtered = np.zeros((b, 3))
        self.last_twist = np.zeros((b, 3))
        """(B, 3) pelvis twist [vx, vy, wz] at the last step, before any reset (what g1eval measures)."""
        self.direction_difficulty = np.ones(len(DIRECTIONS))
        self.range_fraction = cfg.commands.curriculum_start_fraction if cfg.commands.curriculum else 1.0
        self._reset_metrics()

        self._pool = ThreadPoolExecutor(max_workers=num_threads, thread_name_prefix="sim")
        self._chunks = [c for c in np.array_split(np.arange(b), num_threads) if c.size]
        self._reset_envs(np.arange(b))
        self._snap = self._snapshot()
        self._foot_rest_z = float(np.median(self._snap.pos[:, _LFOOT:_RFOOT + 1, 2]))
        self._after_reset(np.arange(b), self._snap)
        self._update_commands()
        if cfg.random_initial_episode_time:
            self.episode_length[:] = self._rng.integers(0, self.max_episode_length, b)
        self._obs = self._observe(self._snap)

    # -------------------------------------------------------------- construction

    def _build_sims(self, seed: int) -> None:
        """One shared model, or (DR) one randomized model per env drawn from a seed-derived stream."""
        dr = self.cfg.domain_randomization
        self.encoder_bias = np.zeros((self.num_envs, 29))
        if not dr.enabled:
            model = build_model(SceneConfig(), with_keyframes=False)
            self.models = [model] * self.num_envs
        else:
            dr_rng = np.random.default_rng([seed, 0xD0])
            self.models = []
            for _ in range(self.num_envs):
                chair = with_randomization(ChairConfig(), dr_rng) if dr.chair else ChairConfig()
                model = build_model(with_chair(SceneConfig(), chair), with_keyframes=False)
                ix = SceneIndex.from_model(model)
                lo, hi = dr.foot_friction
                model.geom_friction[ix.sole_geoms, 0] = dr_rng.uniform(lo, hi)
                model.body_ipos[ix.torso_body] += dr_rng.uniform(-1, 1, 3) * np.asarray(dr.torso_com_offset_m)
                self.models.append(model)
            self.encoder_bias = dr_rng.uniform(-dr.encoder_bias_rad, dr.encoder_bias_rad, (self.num_envs, 29))
        self.index = SceneIndex.from_model(self.models[0])
        ix = self.index
        self.sims = []
        for model in self.models:
            index = ix if model is self.models[0] else SceneIndex.from_model(model)
            if model.nsensordata != self.models[0].nsensordata:
                raise ValueError("randomized models differ in layout; DR must only change parameters")
            self.sims.append(SeatedG1Sim(model, index))
        self._body_ids = np.array([ix.pelvis_body, ix.torso_body, ix.chair_base_body, ix.chair_seat_body,
                                   ix.foot_bodies[0], ix.foot_bodies[1]])

    def close(self) -> None:
        """Stop the worker threads."""
        self._pool.shutdown(wait=True)

    # -------------------------------------------------------------- VecEnv

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return torch.from_numpy(self.episode_length)

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.episode_length[:] = np.asarray(value)

    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """One control step for all envs. actions (B, 29) raw policy output."""
        a = actions.detach().cpu().numpy().astype(np.float32)
        if not np.isfinite(a).all():
            raise ValueError("SeatedLocomotionEnv.step: non-finite actions from the policy")
        self._prev2_action[:] = self._prev_action
        self._prev_action[:] = self.last_action
        self.last_action[:] = a
        self._q_target[:] = self._q0_motor
        self._q_target[:, self._jidx] = self._q0 + self._scale * a
        self._q_target -= self.encoder_bias
        self._apply_pushes()
        self._diverged[:] = False
        list(self._pool.map(self._step_chunk, self._chunks))
        self.episode_length += 1
        self._cmd_age += 1

        snap = self._snapshot()
        kin = self._kinematics(snap)
        self._twist_filtered = rw.low_pass(self._twist_filtered, kin["twist"], self.dt_s,
                                           self.cfg.rewards.tracking_filter_time_s)
        self.last_twist = kin["twist"]
        reward, terms = self._reward(snap, kin)
        terminated, time_out = self._terminations(snap, kin)
        reward = np.where(terminated, reward + self.cfg.rewards.termination, reward)
        reward = np.where(self._diverged, 0.0, reward)
        self._accumulate(reward, terms, kin, terminated, time_out)
        self._advance_state(snap)

        done = terminated | time_out
        ids = np.flatnonzero(done)
        if ids.size:
            self._reset_envs(ids)
            fresh = self._snapshot()
            self._after_reset(ids, fresh)
            snap = fresh
        self._update_commands()
        self._snap = snap
        self._obs = self._observe(snap)
        extras = {"time_outs": torch.from_numpy(time_out & ~terminated)}
        return self._obs, torch.from_numpy(reward.astype(np.float32)), torch.from_numpy(done), extras

    # -------------------------------------------------------------- stepping

    def _step_chunk(self, ids: np.ndarray) -> None:
        """Worker: step and read back the envs `ids` (runs in a pool thread; mj_step drops the GIL)."""
        for i in ids:
            sim = self.sims[i]
            sim.driver.set_position_targets(self._q_target[i])
            try:
                sim.step(CONTROL_DECIMATION)
            except SimulationDivergedError:
                self._diverged[i] = True
            self._read(i)

    def _read(self, i: int) -> None:
        data = self.sims[i].data
        ix = self.index
        self._sens[i] = data.sensordata
        self._qv_robot[i] = data.qvel[ix.robot_dof]
        self._qv_chair[i] = data.qvel[ix.chair_dof]
        self._xpos[i] = data.xpos[self._body_ids]
        self._xquat[i] = data.xquat[self._body_ids]

    def _apply_pushes(self) -> None:
        """DR: add a random velocity to the pelvis of envs whose push timer ran out (Table III)."""
        dr = self.cfg.domain_randomization
        if not dr.enabled:
            return
        self._push_timer -= 1
        due = np.flatnonzero(self._push_timer <= 0)
        if not due.size:
            return
        amp = np.concatenate([dr.push_lin_vel_mps, dr.push_ang_vel_radps])
        kicks = self._rng.uniform(-1.0, 1.0, (due.size, 6)) * amp
        for i, kick in zip(due, kicks):
            self.sims[i].data.qvel[self.index.robot_dof] += kick
        lo, hi = dr.push_interval_s
        self._push_timer[due] = np.round(self._rng.uniform(lo, hi, due.size) / self.dt_s).astype(np.int64)

    def _snapshot(self) -> _Snapshot:
        ix = self.index
        s = self._sens
        rot = quat_to_mat(self._xquat)
        pelvis_rot, chair_rot = rot[:, _PELVIS], rot[:, _BASE]
        feet = np.stack([s[:, sl] for sl in ix.foot_contacts], axis=1)  # (B, 2, 4) count, force by the foot
        foot_force = -feet[:, :, 1:4]
        robot_seat = s[:, ix.robot_seat_contact]
        pelvis_seat = s[:, ix.pelvis_seat_contact]
        return _Snapshot(
            q=s[:, ix.joint_pos_sensor].copy(),
            dq=s[:, ix.joint_vel_sensor].copy(),
            pelvis_quat=s[:, ix.pelvis_imu_quat].copy(),
            pelvis_gyro=s[:, ix.pelvis_imu_gyro].copy(),
            torso_quat=s[:, ix.torso_imu_quat].copy(),
            torso_gyro=s[:, ix.torso_imu_gyro].copy(),
            pos=self._xpos.copy(),
            rot=rot,
            pelvis_vel=self._qv_robot[:, :3].copy(),
            pelvis_omega=np.einsum("bij,bj->bi", pelvis_rot, self._qv_robot[:, 3:6]),
            chair_vel=self._qv_chair[:, :3].copy(),
            chair_omega=np.einsum("bij,bj->bi", chair_rot, self._qv_chair[:, 3:6]),
            seat_touch_n=s[:, ix.seat_touch][:, 0].copy(),
            seat_force=-robot_seat[:, 1:4],
            pelvis_seat=(pelvis_seat[:, 0] > 0) & (np.linalg.norm(pelvis_seat[:, 1:4], axis=1) > _CONTACT_FORCE_N),
            pelvis_seat_force=-pelvis_seat[:, 1:4],
            foot_force=foot_force,
            foot_contact=(feet[:, :, 0] > 0) & (foot_force[:, :, 2] > _CONTACT_FORCE_N),
            caster_contact=np.stack([s[:, sl][:, 0] > 0 for sl in ix.caster_contacts], axis=1),
            seat_swivel=s[:, ix.seat_hinge_sensor][:, 0].copy(),
        )

    # -------------------------------------------------------------- MDP pieces

    def _kinematics(self, snap: _Snapshot) -> dict[str, np.ndarray]:
        """Derived quantities shared by reward, termination, critic and metrics."""
        yaw = yaw_of(self._xquat[:, _PELVIS])
        seat_rot = snap.rot[:, _SEAT]
        offset = snap.pos[:, _PELVIS] - snap.pos[:, _SEAT]
        pelvis_in_seat = np.einsum("bji,bj->bi", seat_rot, offset)
        foot_pos = snap.pos[:, _LFOOT:_RFOOT + 1]
        return {
            "yaw": yaw,
            "lin_vel_heading": to_heading(snap.pelvis_vel, yaw),
            "yaw_rate": snap.pelvis_omega[:, 2],
            "twist": np.column_stack([to_heading(snap.pelvis_vel, yaw)[:, :2], snap.pelvis_omega[:, 2]]),
            "torso_gravity": projected_gravity(snap.torso_quat),
            "chair_gravity": -snap.rot[:, _BASE, 2, :],
            "torso_tilt": tilt_of(snap.rot[:, _TORSO]),
            "chair_tilt": tilt_of(snap.rot[:, _BASE]),
            "pelvis_in_seat": pelvis_in_seat,
            "seat_offset_xy": pelvis_in_seat[:, :2] - np.asarray(SEATED.pelvis_xy_m),
            "seat_contact": snap.seat_touch_n > _SEAT_TOUCH_N,
            "foot_height": foot_pos[:, :, 2] - self._foot_rest_z,
            "foot_vel_xy": (foot_pos[:, :, :2] - self._prev_foot_pos[:, :, :2]) / self.dt_s,
            "first_contact": snap.foot_contact & ~self._prev_foot_contact,
        }

    def _reward(self, snap: _Snapshot, kin: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        q = snap.q[:, self._jidx]
        inputs = rw.RewardInputs(
            command=self.command, twist=kin["twist"], twist_filtered=self._twist_filtered,
            torso_gravity=kin["torso_gravity"], chair_gravity=kin["chair_gravity"], joint_dev=q - self._q0,
            posture_std=self._posture_std, seat_offset_xy=kin["seat_offset_xy"], seat_contact=kin["seat_contact"],
            foot_height=kin["foot_height"], foot_vel_xy=kin["foot_vel_xy"], foot_contact=snap.foot_contact,
            foot_first_contact=kin["first_contact"], foot_normal_force=snap.foot_force[:, :, 2],
            torso_ang_vel=snap.torso_gyro, action=self.last_action, prev_action=self._prev_action,
            prev2_action=self._prev2_action, dq=snap.dq[:, self._jidx], prev_dq=self._prev_dq, q=q,
            q_lower=self._q_lower, q_upper=self._q_upper, dt_s=self.dt_s,
        )
        terms = rw.weighted_terms(inputs, self.cfg.rewards)
        total = np.sum(np.stack(list(terms.values())), axis=0)
        bad = ~np.isfinite(total)
        if bad.any():
            self._diverged |= bad
            total = np.where(bad, 0.0, total)
        return total, terms

    def _terminations(self, snap: _Snapshot, kin: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(terminated, time_out), (B,) bool; see `termination_flags`."""
        terminated, time_out, self._no_seat_steps, self._last_termination = termination_flags(
            torso_tilt=kin["torso_tilt"], chair_tilt=kin["chair_tilt"], seat_contact=kin["seat_contact"],
            no_seat_steps=self._no_seat_steps, episode_length=self.episode_length, diverged=self._diverged,
            max_tilt_rad=self.cfg.max_tilt_rad, seat_loss_steps=self._seat_loss_steps,
            max_episode_length=self.max_episode_length)
        return terminated, time_out

    def _advance_state(self, snap: _Snapshot) -> None:
        self._prev_dq[:] = snap.dq[:, self._jidx]
        self._prev_foot_pos[:] = snap.pos[:, _LFOOT:_RFOOT + 1]
        self._air_time = np.where(snap.foot_contact, 0.0, self._air_time + self.dt_s)
        self._prev_foot_contact[:] = snap.foot_contact

    def _reset_envs(self, ids: np.ndarray) -> None:
        """Seat envs `ids` in the default posture (with joint noise) holding it; state and commands fresh."""
        for i in ids:
            sim = self.sims[i]
            sim.reset(SEATED, self._rng, joint_noise_rad=self.cfg.reset_joint_noise_rad, command=self._hold)
            self._read(i)
        self.episode_length[ids] = 0
        self.last_action[ids] = 0.0
        self._prev_action[ids] = 0.0
        self._prev2_action[ids] = 0.0
        self._no_seat_steps[ids] = 0
        self._air_time[ids] = 0.0
        self._twist_filtered[ids] = 0.0
        self._q_target[ids] = self._q0_motor
        self._cmd_timer[ids] = 0
        dr = self.cfg.domain_randomization
        if dr.enabled:
            lo, hi = dr.push_interval_s
            self._push_timer[ids] = np.round(self._rng.uniform(lo, hi, ids.size) / self.dt_s).astype(np.int64)
        self._actor_builder.reset(_mask(self.num_envs, ids))
        self._clean_builder.reset(_mask(self.num_envs, ids))

    def _after_reset(self, ids: np.ndarray, snap: _Snapshot) -> None:
        self._prev_dq[ids] = snap.dq[ids][:, self._jidx]
        self._prev_foot_pos[ids] = snap.pos[ids, _LFOOT:_RFOOT + 1]
        self._prev_foot_contact[ids] = snap.foot_contact[ids]

    # -------------------------------------------------------------- commands

    def current_limits(self) -> np.ndarray:
        """(3,) current max |vx|, |vy|, |wz| (the curriculum scales the linear ones, optionally yaw)."""
        c = self.cfg.commands
        yaw_fraction = self.range_fraction if c.curriculum and c.curriculum_yaw else 1.0
        lin = c.lin_vel_max_mps * self.range_fraction
        return np.array([lin, lin, c.yaw_rate_max_radps * yaw_fraction])

    def _update_commands(self) -> None:
        self._cmd_timer -= 1
        due = np.flatnonzero(self._cmd_timer <= 0)
        if due.size:
            self._draw_commands(due)

    def _draw_commands(self, ids: np.ndarray) -> None:
        """New commands for `ids`: zero, one weak-direction-weighted axis, or uniform over the box."""
        c = self.cfg.commands
        rng = self._rng
        n = ids.size
        limits = self.current_limits()
        u = rng.uniform(size=n)
        mode = np.where(u < c.zero_fraction, _ZERO, np.where(u < c.zero_fraction + c.axis_fraction, _AXIS, _BOX))
        cmd = rng.uniform(-1.0, 1.0, (n, 3)) * limits
        weights = self.direction_difficulty + c.difficulty_floor
        direction = rng.choice(len(DIRECTIONS), size=n, p=weights / weights.sum())
        axis, sign = direction // 2, np.where(direction % 2 == 0, 1.0, -1.0)
        magnitude = rng.uniform(c.axis_min_speed_fraction, 1.0, n) * limits[axis]
        axis_cmd = np.zeros((n, 3))
        axis_cmd[np.arange(n), axis] = sign * magnitude
        cmd = np.where((mode == _AXIS)[:, None], axis_cmd, cmd)
        cmd = np.where((mode == _ZERO)[:, None], 0.0, cmd)
        self.command[ids] = cmd
        self._cmd_mode[ids] = mode
        self._cmd_dir[ids] = np.where(mode == _AXIS, direction, -1)
        lo, hi = c.resample_interval_s
        self._cmd_timer[ids] = np.round(rng.uniform(lo, hi, n) / self.dt_s).astype(np.int64)
        self._cmd_age[ids] = 0

    def start_fixed_commands(self, commands: np.ndarray) -> TensorDict:
        """Reset every env and hold `commands` (B, 3) from now on (deterministic checks); first observation.

        An env that terminates is reset and draws commands as usual again; the caller notices from `done`.
        """
        ids = np.arange(self.num_envs)
        self._reset_envs(ids)
        snap = self._snapshot()
        self._after_reset(ids, snap)
        self.command[:] = np.asarray(commands, dtype=np.float64)
        self._cmd_mode[:] = _BOX
        self._cmd_dir[:] = -1
        self._cmd_timer[:] = np.iinfo(np.int64).max // 2
        self._cmd_age[:] = 0
        self._snap = snap
        self._obs = self._observe(snap)
        return self._obs

    def set_iteration(self, iteration: int) -> None:
        """CC: the command range for `iteration` (linear widening from the start fraction)."""
        c = self.cfg.commands
        if c.curriculum:
            ramp = min(1.0, iteration / c.curriculum_ramp_iterations)
            self.range_fraction = c.curriculum_start_fraction + (1.0 - c.curriculum_start_fraction) * ramp
        else:
            self.range_fraction = 1.0

    # -------------------------------------------------------------- observations

    def _observe(self, snap: _Snapshot) -> TensorDict:
        cmd = self.command.astype(np.float32)
        measured = snap.q + self.encoder_bias
        proprio = Proprioception(q=measured, dq=snap.dq, pelvis_quat=snap.pelvis_quat, pelvis_gyro=snap.pelvis_gyro,
                                 torso_quat=snap.torso_quat, torso_gyro=snap.torso_gyro)
        actor = self._actor_builder.build(proprio, self.last_action, cmd).copy()
        clean_proprio = Proprioception(q=snap.q, dq=snap.dq, pelvis_quat=snap.pelvis_quat,
                                       pelvis_gyro=snap.pelvis_gyro, torso_quat=snap.torso_quat,
                                       torso_gyro=snap.torso_gyro)
        clean = self._clean_builder.build(clean_proprio, self.last_action, cmd).copy()
        if self._noise is not None:
            actor += (self._rng.uniform(-1.0, 1.0, actor.shape) * self._noise).astype(np.float32)
        critic = np.concatenate([clean, self._privileged(snap)], axis=1).astype(np.float32)
        actor, critic = _finite(actor), _finite(critic)
        return TensorDict({"actor": torch.from_numpy(actor), "critic": torch.from_numpy(critic)},
                          batch_size=[self.num_envs])

    def _privileged(self, snap: _Snapshot) -> np.ndarray:
        """(B, PRIVILEGED_WIDTH) critic-only terms in PRIVILEGED_LAYOUT order."""
        kin = self._kinematics(snap)
        yaw = kin["yaw"]
        seat_rot = snap.rot[:, _SEAT]
        base_rot = snap.rot[:, _BASE]
        rel_rot = np.einsum("bji,bjk->bik", seat_rot, snap.rot[:, _PELVIS])
        rel_vel = np.einsum("bji,bj->bi", seat_rot, snap.pelvis_vel - snap.chair_vel)
        rel_omega = np.einsum("bji,bj->bi", seat_rot, snap.pelvis_omega - snap.chair_omega)
        foot_force = to_heading(snap.foot_force, yaw[:, None]).reshape(-1, 6) / 100.0
        seat_flags = np.stack([kin["seat_contact"], snap.pelvis_seat, snap.seat_touch_n / 100.0], axis=1)
        parts = [
            kin["lin_vel_heading"],
            self._twist_filtered,
            kin["foot_height"],
            np.minimum(self._air_time, 2.0),
            snap.foot_contact,
            foot_force,
            kin["pelvis_in_seat"],
            rel_rot[:, :, 0],
            rel_rot[:, :, 1],
            rel_vel,
            rel_omega,
            kin["chair_gravity"],
            snap.caster_contact,
            seat_flags,
            np.einsum("bji,bj->bi", seat_rot, snap.seat_force) / 100.0,
            np.einsum("bji,bj->bi", seat_rot, snap.pelvis_seat_force) / 100.0,
            np.einsum("bji,bj->bi", base_rot, snap.chair_vel),
            np.einsum("bji,bj->bi", base_rot, snap.chair_omega),
            snap.seat_swivel[:, None],
        ]
        return np.concatenate([np.asarray(p, dtype=np.float64).reshape(self.num_envs, -1) for p in parts], axis=1)

    # -------------------------------------------------------------- metrics and curriculum state

    def _reset_metrics(self) -> None:
        self._m = {"steps": 0, "reward": 0.0, "terms": {}, "episodes": 0, "timeouts": 0, "length_sum": 0,
                   "tilt": 0, "seat_lost": 0, "diverged": 0, "sq_err": np.zeros(3), "sq_err_n": 0, "cmd_sq": np.zeros(3),
                   "sq_err_filtered": np.zeros(3),
                   "dir_err": np.zeros(len(DIRECTIONS)), "dir_n": np.zeros(len(DIRECTIONS)),
                   "seat_sq": 0.0, "zero_sq": np.zeros(3), "zero_n": 0}

    def _accumulate(self, reward, terms, kin, terminated, time_out) -> None:
        m = self._m
        b = self.num_envs
        m["steps"] += b
        m["reward"] += float(reward.sum())
        for k, v in terms.items():
            m["terms"][k] = m["terms"].get(k, 0.0) + float(v.sum())
        done = terminated | time_out
        m["episodes"] += int(done.sum())
        m["timeouts"] += int((time_out & ~terminated).sum())
        m["length_sum"] += int(self.episode_length[done].sum())
        for key in ("tilt", "seat_lost", "diverged"):
            m[key] += int((self._last_termination[key] & terminated).sum())
        actual = kin["twist"]
        smooth = self._twist_filtered
        settled = self._cmd_age >= round(1.0 / self.dt_s)
        err = actual - self.command
        nonzero = settled & (self._cmd_mode != _ZERO)
        m["sq_err"] += np.sum(np.square(err[nonzero]), axis=0)
        m["sq_err_filtered"] += np.sum(np.square(smooth[nonzero] - self.command[nonzero]), axis=0)
        m["sq_err_n"] += int(nonzero.sum())
        m["cmd_sq"] += np.sum(np.square(self.command[nonzero]), axis=0)
        zero = settled & (self._cmd_mode == _ZERO)
        m["zero_sq"] += np.sum(np.square(err[zero]), axis=0)
        m["zero_n"] += int(zero.sum())
        m["seat_sq"] += float(np.sum(np.square(kin["seat_offset_xy"])))
        axis_env = settled & (self._cmd_mode == _AXIS)
        if axis_env.any():
            d = self._cmd_dir[axis_env]
            ax = d // 2
            cmd = self.command[axis_env, ax]
            rel = np.minimum(np.abs(smooth[axis_env, ax] - cmd) / np.maximum(np.abs(cmd), 1e-3), 2.0)
            np.add.at(m["dir_err"], d, rel)
            np.add.at(m["dir_n"], d, 1)

    def pop_metrics(self) -> dict:
        """Statistics since the last call; also advances the weak-direction emphasis (an EMA per direction)."""
        m = self._m
        out = {
            "env_steps": m["steps"],
            "mean_step_reward": m["reward"] / max(m["steps"], 1),
            "episodes": m["episodes"],
            "timeout_fraction": m["timeouts"] / m["episodes"] if m["episodes"] else None,
            "mean_episode_length_s": m["length_sum"] * self.dt_s / m["episodes"] if m["episodes"] else None,
            "terminations": {k: m[k] for k in ("tilt", "seat_lost", "diverged")},
            "tracking_rmse": dict(zip(("vx", "vy", "wz"),
                                      np.sqrt(m["sq_err"] / max(m["sq_err_n"], 1)).round(4).tolist())),
            "tracking_rmse_filtered": dict(zip(("vx", "vy", "wz"),
                                               np.sqrt(m["sq_err_filtered"] / max(m["sq_err_n"], 1)).round(4).tolist())),
            "still_baseline_rmse": dict(zip(("vx", "vy", "wz"),
                                            np.sqrt(m["cmd_sq"] / max(m["sq_err_n"], 1)).round(4).tolist())),
            "zero_command_rmse": dict(zip(("vx", "vy", "wz"),
                                          np.sqrt(m["zero_sq"] / max(m["zero_n"], 1)).round(4).tolist())),
            "seat_offset_rms_m": math.sqrt(m["seat_sq"] / max(m["steps"], 1)),
            "reward_terms": {k: v / max(m["steps"], 1) for k, v in m["terms"].items()},
        }
        seen = m["dir_n"] > 0
        rel = np.where(seen, m["dir_err"] / np.maximum(m["dir_n"], 1), np.nan)
        alpha = self.cfg.commands.difficulty_smoothing
        self.direction_difficulty = np.where(seen, (1 - alpha) * self.direction_difficulty + alpha * np.nan_to_num(rel),
                                             self.direction_difficulty)
        out["direction_rel_error"] = {d: (None if np.isnan(v) else round(float(v), 4)) for d, v in zip(DIRECTIONS, rel)}
        out["direction_difficulty"] = dict(zip(DIRECTIONS, self.direction_difficulty.round(4).tolist()))
        out["command_range_fraction"] = self.range_fraction
        self._reset_metrics()
        return out

    def state_dict(self) -> dict:
        """What a checkpoint needs to continue the same random stream and curriculum."""
        return {"rng": self._rng.bit_generator.state, "direction_difficulty": self.direction_difficulty.tolist(),
                "range_fraction": self.range_fraction}

    def load_state_dict(self, state: dict) -> None:
        self._rng.bit_generator.state = state["rng"]
        self.direction_difficulty = np.array(state["direction_difficulty"], dtype=np.float64)
        self.range_fraction = float(state["range_fraction"])


def _mask(n: int, ids: np.ndarray) -> np.ndarray:
    m = np.zeros(n, dtype=bool)
    m[ids] = True
    return m


def _finite(x: np.ndarray) -> np.ndarray:
    """Replace NaN/inf (a diverged env's last frame) so the learner never sees them; the env is reset anyway."""
    if np.isfinite(x).all():
        return x
    return np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
