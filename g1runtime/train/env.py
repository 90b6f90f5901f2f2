"""The seated-locomotion MDP as a vectorized environment (rsl_rl `VecEnv`) over a batch of simulators.

Why this shape. The simulator is the bottleneck on this machine, so the B simulators step as one
batch (g1runtime.train.sims: by default one `mujoco.rollout` call per control step with the motor
law inside MuJoCo, no Python per env or physics step) and everything else — observations,
rewards, terminations, commands, metrics — is numpy over the whole batch. One numpy Generator
draws every random number (resets, commands, noise, pushes), so a checkpoint of its state resumes
the same stream.

Step (one 50 Hz control step, as the runtime): raw action a (B, 29) → q_target = q_default +
scale ⊙ a (minus the encoder bias under DR) held for 4 physics steps with the PD law evaluated on
every physics step. Observations are read from the snapshot the simulator reports (see
g1runtime.sim.physics), with the runtime's `ObservationBuilder`, so the actor input is exactly what
`g1run` builds on the robot; Table III noise is added to the actor copy only.

Frames: commands and tracked velocities are in the pelvis *heading* frame (world rotated by the
pelvis yaw), which is the pelvis frame for a pelvis sitting upright; the yaw rate is the pelvis's
world-z angular velocity — the twist g1runtime.eval scores (`heading_twist` of the mirror). The
tracking kernels see that twist low-pass filtered (RewardConfig.tracking_filter_time_s); the
filter state is part of the critic's observation so the value stays Markov.

Why this module is long: one step of the MDP — pushes, physics, kinematics, reward inputs,
terminations, resets, observations — reads as one story over the env's own per-env state (the
filters, previous actions and contacts, timers); the pure pieces live beside it (rewards,
terminations, critic, commands, metrics, snapshot).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import torch
from tensordict import TensorDict

from g1runtime.geometry.rotations import projected_gravity, tilt_of_matrix, yaw_of
from g1runtime.policy.observations import ObservationBuilder, Proprioception, TermContext
from g1runtime.sim.model import CONTROL_DECIMATION, SEATED
from g1runtime.sim.motors import MotorCommand
from g1runtime.train import rewards as rw
from g1runtime.train import symmetry as sym
from g1runtime.train.commands import CommandSampler
from g1runtime.train.config import EnvConfig
from g1runtime.train.contract import ACTOR_WIDTH, load_contract, noise_amplitudes
from g1runtime.train.critic import critic_terms
from g1runtime.train.layout import (
    BASE,
    DIRECTIONS,
    LFOOT,
    PELVIS,
    PRIVILEGED_LAYOUT,
    PRIVILEGED_WIDTH,
    RFOOT,
    SEAT,
    TORSO,
    privileged_block,
)
from g1runtime.train.metrics import TrainingMetrics
from g1runtime.train.sims import SimBatch, make_sim_batch
from g1runtime.train.snapshot import Snapshot, snapshot_of, to_heading
from g1runtime.train.terminations import termination_flags

log = logging.getLogger(__name__)

__all__ = [
    "ACTOR_WIDTH",
    "DIRECTIONS",
    "PRIVILEGED_LAYOUT",
    "PRIVILEGED_WIDTH",
    "SeatedLocomotionEnv",
    "termination_flags",
]


class SeatedLocomotionEnv:
    """B seated G1s on caster chairs, stepped as one batch; rsl_rl VecEnv interface (torch on CPU).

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
        spec = self.spec
        self.num_actions = spec.n_actions
        self._rng = np.random.default_rng(seed)
        self._hold = MotorCommand.hold(spec.default_q_motor, kp=spec.kp_motor, kd=spec.kd_motor)
        self.sims: SimBatch = make_sim_batch(
            cfg, num_envs=num_envs, num_threads=num_threads, seed=seed, hold=self._hold, stepping=cfg.stepping
        )
        self.index = ix = self.sims.index
        self.encoder_bias = self.sims.encoder_bias
        self.dt_s = ix.timestep_s * CONTROL_DECIMATION
        if abs(self.dt_s - spec.control_period_s) > 1e-9:
            raise ValueError(
                f"control period {self.dt_s} s of the scene differs from the contract's {spec.control_period_s} s"
            )
        self.max_episode_length = round(cfg.episode_length_s / self.dt_s)
        self._seat_loss_steps = round(cfg.seat_loss_timeout_s / self.dt_s)

        self._jidx = spec.joint_index
        self._q0_motor = spec.default_q_motor.copy()
        self._q0 = spec.default_q.copy()
        self._scale = spec.action_scale.copy()
        self._q_lower = ix.joint_range_rad[self._jidx, 0].copy()
        self._q_upper = ix.joint_range_rad[self._jidx, 1].copy()
        self._posture_std = rw.posture_std_rad(spec.joint_names)
        ctx = TermContext(
            joint_index=spec.joint_index,
            default_q=spec.default_q,
            ang_vel_source=spec.ang_vel_source,
            gravity_source=spec.gravity_source,
        )
        self._actor_builder = ObservationBuilder(spec.terms, ctx, batch_shape=(num_envs,))
        self._clean_builder = ObservationBuilder(spec.terms, ctx, batch_shape=(num_envs,))
        if self._actor_builder.width != ACTOR_WIDTH:
            raise ValueError(f"the contract's observation is {self._actor_builder.width} wide; expected {ACTOR_WIDTH}")
        self._noise = noise_amplitudes(spec, cfg.noise) if cfg.noise.enabled else None
        self.critic_width = ACTOR_WIDTH + PRIVILEGED_WIDTH

        actor_table = sym.mirror_table(sym.actor_layout(spec.terms, spec.n_actions), spec.joint_index)
        critic_table = sym.mirror_table(
            sym.actor_layout(spec.terms, spec.n_actions) + PRIVILEGED_LAYOUT, spec.joint_index
        )
        action_table = sym.joint_mirror(spec.joint_index)
        self.mirror_tables_np = {"actor": actor_table, "critic": critic_table, "actions": action_table}
        self.mirror_tables = {
            k: (torch.as_tensor(p), torch.as_tensor(s, dtype=torch.float32))
            for k, (p, s) in self.mirror_tables_np.items()
        }

        # MDP state.
        b, n = num_envs, self.num_actions
        self._q_target = np.tile(self._q0_motor, (b, 1))
        self.episode_length = np.zeros(b, dtype=np.int64)
        self.commands = CommandSampler(cfg.commands, num_envs=b, dt_s=self.dt_s, rng=self._rng)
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
        self.last_joint_speed_max = np.zeros(b)
        """(B,) the largest |q̇| of the 29 joints at the last step, before any reset (the soft stop's test)."""
        self.metrics = TrainingMetrics(self.dt_s)

        self._reset_envs(np.arange(b))
        self._snap = self._snapshot()
        self._foot_rest_z = float(np.median(self._snap.pos[:, LFOOT : RFOOT + 1, 2]))
        self._after_reset(np.arange(b), self._snap)
        self.commands.resample_due()
        if cfg.random_initial_episode_time:
            self.episode_length[:] = self._rng.integers(0, self.max_episode_length, b)
        self._obs = self._observe(self._snap)

    def close(self) -> None:
        """Stop the simulators' worker threads."""
        self.sims.close()

    # -------------------------------------------------------------- compatibility views

    @property
    def command(self) -> np.ndarray:
        """(B, 3) current commands [vx, vy, wz]."""
        return self.commands.command

    @property
    def range_fraction(self) -> float:
        return self.commands.range_fraction

    @property
    def direction_difficulty(self) -> np.ndarray:
        return self.commands.direction_difficulty

    def current_limits(self) -> np.ndarray:
        return self.commands.current_limits()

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
        diverged = self.sims.step(self._q_target).copy()
        self.episode_length += 1
        self.commands.age += 1

        snap = self._snapshot()
        kin = self._kinematics(snap)
        self._twist_filtered = rw.low_pass(
            self._twist_filtered, kin["twist"], self.dt_s, self.cfg.rewards.tracking_filter_time_s
        )
        self.last_twist = kin["twist"]
        self.last_joint_speed_max = np.max(np.abs(snap.dq), axis=1)
        reward, terms = self._reward(snap, kin, diverged)
        terminated, time_out, reasons = self._terminations(kin, diverged)
        reward = np.where(terminated, reward + self.cfg.rewards.termination, reward)
        reward = np.where(diverged, 0.0, reward)
        self.metrics.add(
            reward=reward,
            terms=terms,
            twist=kin["twist"],
            twist_filtered=self._twist_filtered,
            seat_offset_xy=kin["seat_offset_xy"],
            commands=self.commands,
            episode_length=self.episode_length,
            terminated=terminated,
            time_out=time_out,
            reasons=reasons,
        )
        self._advance_state(snap)

        done = terminated | time_out
        ids = np.flatnonzero(done)
        if ids.size:
            self._reset_envs(ids)
            fresh = self._snapshot()
            self._after_reset(ids, fresh)
            snap = fresh
        self.commands.resample_due()
        self._snap = snap
        self._obs = self._observe(snap)
        extras = {"time_outs": torch.from_numpy(time_out & ~terminated)}
        return self._obs, torch.from_numpy(reward.astype(np.float32)), torch.from_numpy(done), extras

    # -------------------------------------------------------------- stepping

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
        self.sims.push(due, self._rng.uniform(-1.0, 1.0, (due.size, 6)) * amp)
        lo, hi = dr.push_interval_s
        self._push_timer[due] = np.round(self._rng.uniform(lo, hi, due.size) / self.dt_s).astype(np.int64)

    def _snapshot(self) -> Snapshot:
        s = self.sims
        return snapshot_of(self.index, s.sens, s.xpos, s.xquat, s.qv_robot, s.qv_chair)

    # -------------------------------------------------------------- MDP pieces

    def _kinematics(self, snap: Snapshot) -> dict[str, np.ndarray]:
        """Derived quantities shared by reward, termination, critic and metrics."""
        yaw = yaw_of(snap.quat[:, PELVIS])
        seat_rot = snap.rot[:, SEAT]
        offset = snap.pos[:, PELVIS] - snap.pos[:, SEAT]
        pelvis_in_seat = np.einsum("bji,bj->bi", seat_rot, offset)
        foot_pos = snap.pos[:, LFOOT : RFOOT + 1]
        lin_vel_heading = to_heading(snap.pelvis_vel, yaw)
        return {
            "yaw": yaw,
            "lin_vel_heading": lin_vel_heading,
            "yaw_rate": snap.pelvis_omega[:, 2],
            "twist": np.column_stack([lin_vel_heading[:, :2], snap.pelvis_omega[:, 2]]),
            "torso_gravity": projected_gravity(snap.torso_quat),
            "chair_gravity": -snap.rot[:, BASE, 2, :],
            "torso_tilt": tilt_of_matrix(snap.rot[:, TORSO]),
            "chair_tilt": tilt_of_matrix(snap.rot[:, BASE]),
            "pelvis_in_seat": pelvis_in_seat,
            "seat_offset_xy": pelvis_in_seat[:, :2] - np.asarray(SEATED.pelvis_xy_m),
            "seat_contact": snap.seat_contact,
            "foot_height": foot_pos[:, :, 2] - self._foot_rest_z,
            "foot_vel_xy": (foot_pos[:, :, :2] - self._prev_foot_pos[:, :, :2]) / self.dt_s,
            "first_contact": snap.foot_contact & ~self._prev_foot_contact,
        }

    def _reward(
        self, snap: Snapshot, kin: dict[str, np.ndarray], diverged: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        q = snap.q[:, self._jidx]
        inputs = rw.RewardInputs(
            command=self.commands.command,
            twist=kin["twist"],
            twist_filtered=self._twist_filtered,
            torso_gravity=kin["torso_gravity"],
            chair_gravity=kin["chair_gravity"],
            joint_dev=q - self._q0,
            posture_std=self._posture_std,
            seat_offset_xy=kin["seat_offset_xy"],
            seat_contact=kin["seat_contact"],
            foot_height=kin["foot_height"],
            foot_vel_xy=kin["foot_vel_xy"],
            foot_contact=snap.foot_contact,
            foot_first_contact=kin["first_contact"],
            foot_normal_force=snap.foot_force[:, :, 2],
            torso_ang_vel=snap.torso_gyro,
            action=self.last_action,
            prev_action=self._prev_action,
            prev2_action=self._prev2_action,
            dq=snap.dq[:, self._jidx],
            prev_dq=self._prev_dq,
            q=q,
            q_lower=self._q_lower,
            q_upper=self._q_upper,
            dt_s=self.dt_s,
        )
        terms = rw.weighted_terms(inputs, self.cfg.rewards)
        total = np.sum(np.stack(list(terms.values())), axis=0)
        bad = ~np.isfinite(total)
        if bad.any():
            diverged |= bad
            total = np.where(bad, 0.0, total)
        return total, terms

    def _terminations(self, kin: dict[str, np.ndarray], diverged: np.ndarray):
        """(terminated, time_out, reasons), (B,) bool; see `termination_flags`."""
        terminated, time_out, self._no_seat_steps, reasons = termination_flags(
            torso_tilt=kin["torso_tilt"],
            chair_tilt=kin["chair_tilt"],
            seat_contact=kin["seat_contact"],
            no_seat_steps=self._no_seat_steps,
            episode_length=self.episode_length,
            diverged=diverged,
            max_tilt_rad=self.cfg.max_tilt_rad,
            seat_loss_steps=self._seat_loss_steps,
            max_episode_length=self.max_episode_length,
        )
        return terminated, time_out, reasons

    def _advance_state(self, snap: Snapshot) -> None:
        self._prev_dq[:] = snap.dq[:, self._jidx]
        self._prev_foot_pos[:] = snap.pos[:, LFOOT : RFOOT + 1]
        self._air_time = np.where(snap.foot_contact, 0.0, self._air_time + self.dt_s)
        self._prev_foot_contact[:] = snap.foot_contact

    def _reset_envs(self, ids: np.ndarray) -> None:
        """Seat envs `ids` in the default posture (with joint noise) holding it; state and commands fresh."""
        self.sims.reset(ids, self._rng, joint_noise_rad=self.cfg.reset_joint_noise_rad)
        self.episode_length[ids] = 0
        self.last_action[ids] = 0.0
        self._prev_action[ids] = 0.0
        self._prev2_action[ids] = 0.0
        self._no_seat_steps[ids] = 0
        self._air_time[ids] = 0.0
        self._twist_filtered[ids] = 0.0
        self._q_target[ids] = self._q0_motor
        self.commands.expire(ids)
        dr = self.cfg.domain_randomization
        if dr.enabled:
            lo, hi = dr.push_interval_s
            self._push_timer[ids] = np.round(self._rng.uniform(lo, hi, ids.size) / self.dt_s).astype(np.int64)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[ids] = True
        self._actor_builder.reset(mask)
        self._clean_builder.reset(mask)

    def _after_reset(self, ids: np.ndarray, snap: Snapshot) -> None:
        self._prev_dq[ids] = snap.dq[ids][:, self._jidx]
        self._prev_foot_pos[ids] = snap.pos[ids, LFOOT : RFOOT + 1]
        self._prev_foot_contact[ids] = snap.foot_contact[ids]

    # -------------------------------------------------------------- commands

    def start_fixed_commands(self, commands: np.ndarray) -> TensorDict:
        """Reset every env and hold `commands` (B, 3) from now on (deterministic checks); first observation.

        An env that terminates is reset and draws commands as usual again; the caller notices from `done`.
        """
        ids = np.arange(self.num_envs)
        self._reset_envs(ids)
        snap = self._snapshot()
        self._after_reset(ids, snap)
        self.commands.hold_fixed(commands)
        self._snap = snap
        self._obs = self._observe(snap)
        return self._obs

    def set_iteration(self, iteration: int) -> None:
        """CC: the command range for `iteration` (linear widening from the start fraction)."""
        self.commands.set_iteration(iteration)

    # -------------------------------------------------------------- observations

    def _observe(self, snap: Snapshot) -> TensorDict:
        cmd = self.commands.command.astype(np.float32)
        measured = snap.q + self.encoder_bias
        proprio = Proprioception(
            q=measured,
            dq=snap.dq,
            pelvis_quat=snap.pelvis_quat,
            pelvis_gyro=snap.pelvis_gyro,
            torso_quat=snap.torso_quat,
            torso_gyro=snap.torso_gyro,
        )
        actor = self._actor_builder.build(proprio, self.last_action, cmd).copy()
        clean = self._clean_builder.build(dataclasses.replace(proprio, q=snap.q), self.last_action, cmd).copy()
        if self._noise is not None:
            actor += (self._rng.uniform(-1.0, 1.0, actor.shape) * self._noise).astype(np.float32)
        critic = np.concatenate([clean, self._privileged(snap)], axis=1).astype(np.float32)
        actor, critic = _finite(actor), _finite(critic)
        return TensorDict(
            {"actor": torch.from_numpy(actor), "critic": torch.from_numpy(critic)}, batch_size=[self.num_envs]
        )

    def _privileged(self, snap: Snapshot) -> np.ndarray:
        """(B, PRIVILEGED_WIDTH) critic-only terms in PRIVILEGED_LAYOUT order (`critic.critic_terms`)."""
        terms = critic_terms(snap, self._kinematics(snap), twist_filtered=self._twist_filtered, air_time=self._air_time)
        return privileged_block(terms, self.num_envs)

    # -------------------------------------------------------------- metrics and curriculum state

    def pop_metrics(self) -> dict:
        """Statistics since the last call; also advances the weak-direction emphasis (an EMA per direction)."""
        out, rel, seen = self.metrics.pop()
        self.commands.update_difficulty(rel, seen)
        out["direction_difficulty"] = dict(zip(DIRECTIONS, self.commands.direction_difficulty.round(4).tolist()))
        out["command_range_fraction"] = self.commands.range_fraction
        return out

    def state_dict(self) -> dict:
        """What a checkpoint needs to continue the same random stream and curriculum."""
        return {
            "rng": self._rng.bit_generator.state,
            "direction_difficulty": self.commands.direction_difficulty.tolist(),
            "range_fraction": self.commands.range_fraction,
        }

    def load_state_dict(self, state: dict) -> None:
        self._rng.bit_generator.state = state["rng"]
        self.commands.direction_difficulty = np.array(state["direction_difficulty"], dtype=np.float64)
        self.commands.range_fraction = float(state["range_fraction"])


def _finite(x: np.ndarray) -> np.ndarray:
    """Replace NaN/inf (a diverged env's last frame) so the learner never sees them; the env is reset anyway."""
    if np.isfinite(x).all():
        return x
    return np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
