"""Actor observations built from term names, shared by the runtime, the evaluator and the trainer.

The ONNX policy's input is a concatenation of named terms (mjlab's `observation_names`), each
computed → clipped → scaled → stacked over history. Building it from names, never from hard-coded
indices, is what keeps a 96-dim seated actor from silently receiving a 99-dim standing layout.
The trainer calls the very same `ObservationBuilder` on batched simulator state, so training and
deployment cannot drift apart: every term is a pure numpy function over arrays with any leading
batch shape.

Conventions (mjlab 1.6): joint terms are in the *policy's* joint order (its `joint_names`),
relative to the policy's default pose; `actions` is the previous *raw* policy output; `command` is
[vx, vy, wz] in the base frame; projected gravity is world (0, 0, −1) in the IMU body frame.
History: `history_length` 0 or 1 means one frame; H > 1 stacks H frames oldest → newest per term
(term-major), and after a reset every slot holds the first frame.
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from firmware_msgs.g1_joints import J
from g1runtime.geometry.rotations import axis_quat, projected_gravity, quat_mul, rotate_inv

_WAIST_YAW, _WAIST_ROLL, _WAIST_PITCH = int(J.WAIST_YAW), int(J.WAIST_ROLL), int(J.WAIST_PITCH)


class ImuSource(str, enum.Enum):
    """Which IMU a term reads."""

    PELVIS = "pelvis"
    """The pelvis IMU in rt/lowstate."""
    TORSO = "torso"
    """The torso IMU on rt/secondary_imu."""
    TORSO_FROM_PELVIS = "torso_from_pelvis"
    """The torso IMU computed from the pelvis IMU and the waist joints (no rt/secondary_imu needed)."""


@dataclass(frozen=True, slots=True)
class Proprioception:
    """What the robot measures, in motor order. Leading batch dimensions are allowed.

    Shapes: q, dq (..., 29) rad, rad/s; quaternions (..., 4) w,x,y,z; gyros (..., 3) rad/s in the
    IMU's body frame. The torso fields are None when rt/secondary_imu is not used.
    """

    q: np.ndarray
    dq: np.ndarray
    pelvis_quat: np.ndarray
    pelvis_gyro: np.ndarray
    torso_quat: np.ndarray | None = None
    torso_gyro: np.ndarray | None = None

    def quat(self, source: ImuSource) -> np.ndarray:
        if source is ImuSource.PELVIS:
            return self.pelvis_quat
        if source is ImuSource.TORSO_FROM_PELVIS:
            return torso_from_pelvis(self.pelvis_quat, self.pelvis_gyro, self.q, self.dq)[0]
        return _need(self.torso_quat, "torso quaternion")

    def gyro(self, source: ImuSource) -> np.ndarray:
        if source is ImuSource.PELVIS:
            return self.pelvis_gyro
        if source is ImuSource.TORSO_FROM_PELVIS:
            return torso_from_pelvis(self.pelvis_quat, self.pelvis_gyro, self.q, self.dq)[1]
        return _need(self.torso_gyro, "torso gyroscope")


def _need(value: np.ndarray | None, what: str) -> np.ndarray:
    if value is None:
        raise ValueError(f"the observation needs the {what} (rt/secondary_imu), which is not available")
    return value


def torso_from_pelvis(pelvis_quat, pelvis_gyro, q, dq) -> tuple[np.ndarray, np.ndarray]:
    """Torso orientation (w,x,y,z) and body-frame angular velocity from the pelvis IMU and the waist.

    The G1's waist is a yaw (z) → roll (x) → pitch (y) chain with no fixed rotation between its
    links, and both IMU sites are aligned with their bodies (mjlab's / our MJCF), so
    q_torso = q_pelvis ⊗ q_z(yaw) ⊗ q_x(roll) ⊗ q_y(pitch) and, in the torso frame,
    ω_t = Rᵀ ω_p + (R_x R_y)ᵀ e_z ẏaw + R_yᵀ e_x ṙoll + e_y ṗitch with R = R_z R_x R_y.
    """
    yaw, roll, pitch = (np.asarray(q)[..., i] for i in (_WAIST_YAW, _WAIST_ROLL, _WAIST_PITCH))
    d_yaw, d_roll, d_pitch = (np.asarray(dq)[..., i] for i in (_WAIST_YAW, _WAIST_ROLL, _WAIST_PITCH))
    qz, qx, qy = axis_quat(yaw, 2), axis_quat(roll, 0), axis_quat(pitch, 1)
    q_xy = quat_mul(qx, qy)
    q_rel = quat_mul(qz, q_xy)
    torso_quat = quat_mul(np.asarray(pelvis_quat, dtype=np.float64), q_rel)
    e = np.eye(3)
    shape = np.shape(yaw)
    omega = rotate_inv(q_rel, np.asarray(pelvis_gyro, dtype=np.float64))
    omega = omega + rotate_inv(q_xy, np.broadcast_to(e[2], shape + (3,))) * np.asarray(d_yaw)[..., None]
    omega = omega + rotate_inv(qy, np.broadcast_to(e[0], shape + (3,))) * np.asarray(d_roll)[..., None]
    omega = omega + e[1] * np.asarray(d_pitch)[..., None]
    return torso_quat, omega


@dataclass(frozen=True, kw_only=True)
class TermContext:
    """What term functions need besides the measured state (fixed per policy)."""

    joint_index: np.ndarray
    """(n,) motor index of each policy joint, in policy order."""
    default_q: np.ndarray
    """(n,) default joint positions in policy order, rad."""
    ang_vel_source: ImuSource
    gravity_source: ImuSource


TermFn = Callable[[Proprioception, np.ndarray, np.ndarray, TermContext], np.ndarray]
"""(proprioception, last_action (..., n), command (..., 3), context) → (..., size)."""


@dataclass(frozen=True)
class TermDef:
    size: Callable[[int], int]
    """Term width given the number of policy joints."""
    fn: TermFn
    needs_torso_imu: Callable[[TermContext], bool] = lambda ctx: False


def _ang_vel(p, a, c, ctx):
    return p.gyro(ctx.ang_vel_source)


def _gravity(p, a, c, ctx):
    return projected_gravity(p.quat(ctx.gravity_source))


def _joint_pos(p, a, c, ctx):
    return p.q[..., ctx.joint_index] - ctx.default_q


def _joint_vel(p, a, c, ctx):
    return p.dq[..., ctx.joint_index]


def _last_action(p, a, c, ctx):
    return a


def _command(p, a, c, ctx):
    return c


def _three(n: int) -> int:
    return 3


def _per_joint(n: int) -> int:
    return n


TERMS: dict[str, TermDef] = {
    "base_ang_vel": TermDef(_three, _ang_vel, lambda ctx: ctx.ang_vel_source is ImuSource.TORSO),
    "projected_gravity": TermDef(_three, _gravity, lambda ctx: ctx.gravity_source is ImuSource.TORSO),
    "joint_pos": TermDef(_per_joint, _joint_pos),
    "joint_vel": TermDef(_per_joint, _joint_vel),
    "actions": TermDef(_per_joint, _last_action),
    "command": TermDef(_three, _command),
}
"""The terms a real G1 can provide, under mjlab's names."""

ALIASES: dict[str, str] = {
    "ang_vel": "base_ang_vel",
    "torso_ang_vel": "base_ang_vel",
    "gravity": "projected_gravity",
    "joint_pos_rel": "joint_pos",
    "joint_vel_rel": "joint_vel",
    "last_action": "actions",
    "velocity_command": "command",
    "twist": "command",
    "generated_commands": "command",
    "velocity_commands": "command",  # Isaac Lab's velocity task
}

UNAVAILABLE: dict[str, str] = {
    "base_lin_vel": "the base linear velocity, which the real G1 cannot measure (stock mjlab "
    "Flat-G1 actors include it; retrain without it)",
    "height_scan": "a terrain height scan, which this runtime has no sensor for",
}


def canonical_term(name: str) -> str:
    """mjlab's name for an observation term, or a ValueError saying why it cannot be built."""
    if name in UNAVAILABLE:
        raise ValueError(f"observation term '{name}' needs {UNAVAILABLE[name]}")
    canonical = ALIASES.get(name, name)
    if canonical not in TERMS:
        known = ", ".join(sorted(TERMS))
        raise ValueError(f"unknown observation term '{name}'; this runtime can build: {known}")
    return canonical


@dataclass(frozen=True, kw_only=True)
class TermSpec:
    """One observation term as the policy expects it."""

    name: str
    scale: float | tuple[float, ...] = 1.0
    clip: tuple[float, float] = (-np.inf, np.inf)
    history_length: int = 0
    """0 or 1: one frame; H > 1: H frames stacked oldest → newest."""

    def frames(self) -> int:
        return max(self.history_length, 1)


def observation_width(terms: tuple[TermSpec, ...], n_joints: int) -> int:
    return sum(TERMS[canonical_term(t.name)].size(n_joints) * t.frames() for t in terms)


class ObservationBuilder:
    """Builds the actor input from proprioception, last action and command.

    Keeps per-term history buffers (the only state); call `reset()` at the start of an episode
    or whenever the policy (re)starts. Works on a single robot (batch_shape=()) or a batch.
    """

    def __init__(self, terms: tuple[TermSpec, ...], ctx: TermContext, batch_shape: tuple[int, ...] = ()):
        self.ctx = ctx
        self.batch_shape = batch_shape
        n = len(ctx.joint_index)
        self._terms = []
        for term in terms:
            canonical = canonical_term(term.name)
            definition = TERMS[canonical]
            size = definition.size(n)
            scale = np.broadcast_to(np.asarray(term.scale, dtype=np.float32), (size,)).copy()
            if np.size(term.scale) not in (1, size):
                raise ValueError(f"term '{term.name}': {np.size(term.scale)} scales for {size} values")
            lo, hi = term.clip
            if not lo < hi:
                raise ValueError(f"term '{term.name}': clip {term.clip} is empty")
            self._terms.append(
                (term, definition, size, scale, bool(np.isfinite(lo) or np.isfinite(hi)), bool(np.any(scale != 1)))
            )
        self.needs_torso_imu = any(d.needs_torso_imu(ctx) for _, d, _, _, _, _ in self._terms)
        self.width = sum(size * t.frames() for t, _, size, _, _, _ in self._terms)
        self._history: list[np.ndarray | None] = [None] * len(self._terms)
        self._refill = np.ones(batch_shape, dtype=bool)
        self._out = np.zeros(batch_shape + (self.width,), dtype=np.float32)

    @property
    def names(self) -> list[str]:
        return [t.name for t, _, _, _, _, _ in self._terms]

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget history (all, or where `mask` (batch_shape) bool is True): refill from the next frame."""
        if mask is None:
            self._refill[...] = True
        else:
            self._refill[mask] = True

    def build(self, proprio: Proprioception, last_action: np.ndarray, command: np.ndarray) -> np.ndarray:
        """The observation (batch_shape + (width,)) float32. Returns an internal buffer: copy to keep."""
        col = 0
        for k, (term, definition, size, scale, clipped, scaled) in enumerate(self._terms):
            value = definition.fn(proprio, last_action, command, self.ctx)
            if clipped:
                value = np.minimum(np.maximum(value, term.clip[0]), term.clip[1])
            if scaled:
                value = value * scale
            frames = term.frames()
            if frames == 1:
                self._out[..., col : col + size] = value
            else:
                hist = self._history[k]
                if hist is None:
                    hist = np.zeros(self.batch_shape + (frames, size), dtype=np.float32)
                    self._history[k] = hist
                hist[..., :-1, :] = hist[..., 1:, :]
                hist[..., -1, :] = value
                if self._refill.any():
                    hist[self._refill] = hist[self._refill][..., -1:, :]
                self._out[..., col : col + size * frames] = hist.reshape(hist.shape[:-2] + (size * frames,))
            col += size * frames
        self._refill[...] = False
        return self._out


class ObservationWriter:
    """One robot's observation, written in place from fixed source arrays (the hot path).

    Bound once to the arrays the loop updates in place (the decoded state's views, the last
    action, the command) and to `out` (the ONNX input buffer), `write()` takes no arguments and
    creates no arrays on the usual terms. Same numbers as `ObservationBuilder.build`, bit for bit
    (tested): each term is computed into a scratch of the very dtype the builder's term function
    returns, then clipped, scaled and stored by the same numpy operations. History frames live
    in `out` itself (term-major, oldest → newest, refilled from the next frame after `reset()`).
    """

    def __init__(
        self,
        terms: tuple[TermSpec, ...],
        ctx: TermContext,
        *,
        sources: Proprioception,
        last_action: np.ndarray,
        command: np.ndarray,
        out: np.ndarray,
    ):
        builder = ObservationBuilder(terms, ctx)  # validates names, scales and clips
        if out.shape != (builder.width,) or out.dtype != np.float32:
            raise ValueError(f"observation buffer is {out.dtype}{out.shape}; expected float32 ({builder.width},)")
        self.width, self.out = builder.width, out
        self._steps = []
        col = 0
        for term, definition, size, scale, clipped, scaled in builder._terms:
            reference = definition.fn(sources, last_action, command, ctx)
            scratch = np.empty(size, dtype=reference.dtype)
            fill = _in_place_term(canonical_term(term.name), sources, last_action, command, ctx, scratch)
            frames = term.frames()
            window = out[col : col + size * frames].reshape(frames, size)
            history = window if frames > 1 else None
            self._steps.append(
                (fill, scratch, term.clip if clipped else None, scale if scaled else None, history, window[-1])
            )
            col += size * frames
        self._refill = True

    def reset(self) -> None:
        """Forget history: every frame is refilled from the next `write()`."""
        self._refill = True

    def write(self, *, store: bool = True) -> np.ndarray:
        """Compute the observation into `out` and return it.

        `store=False` computes every term but leaves `out` and the history untouched: a rehearsal
        that brings the code and data into cache without changing anything.
        """
        refill = self._refill
        for fill, scratch, clip, scale, history, newest in self._steps:
            fill()
            if clip is not None:
                np.maximum(scratch, clip[0], out=scratch)
                np.minimum(scratch, clip[1], out=scratch)
            if scale is not None:
                np.multiply(scratch, scale, out=scratch)
            if not store:
                continue
            if history is not None:
                history[:-1] = history[1:]
            newest[...] = scratch
            if refill and history is not None:
                history[:-1] = newest
        self._refill = self._refill and not store
        return self.out


def _copy_into(out: np.ndarray, source: np.ndarray) -> Callable[[], object]:
    """`out[...] = source` as a no-argument call (a C-level partial: a third of np.copyto's cost)."""
    return functools.partial(out.__setitem__, Ellipsis, source)


def _in_place_term(
    name: str, p: Proprioception, last_action: np.ndarray, command: np.ndarray, ctx: TermContext, out: np.ndarray
) -> Callable[[], object]:
    """A no-argument function that computes term `name` into `out` from the bound arrays."""
    if name == "joint_pos":
        gathered = np.empty(len(ctx.joint_index), dtype=p.q.dtype)
        return lambda: np.subtract(p.q.take(ctx.joint_index, out=gathered, mode="clip"), ctx.default_q, out=out)
    if name == "joint_vel":
        return lambda: p.dq.take(ctx.joint_index, out=out, mode="clip")
    if name == "actions":
        return _copy_into(out, last_action)
    if name == "command":
        return _copy_into(out, command)
    if name == "projected_gravity" and ctx.gravity_source is not ImuSource.TORSO_FROM_PELVIS:
        quat = p.quat(ctx.gravity_source)
        return lambda: projected_gravity(quat, out)
    if name == "base_ang_vel" and ctx.ang_vel_source is not ImuSource.TORSO_FROM_PELVIS:
        gyro = p.gyro(ctx.ang_vel_source)
        return _copy_into(out, gyro)
    # torso_from_pelvis: computed (allocating) by the builder's own term function.
    fn = TERMS[name].fn
    return lambda: np.copyto(out, fn(p, last_action, command, ctx))
