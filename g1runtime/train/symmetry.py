"""Left/right mirror of observations and actions, for rsl_rl's symmetry extension (paper: SY).

Mirroring about the robot's sagittal (x–z) plane is, for every quantity we observe, a permutation
with signs: `mirrored = x[..., perm] * sign`. A layout — a tuple of (name, kind, size) segments —
says which rule applies where, and `mirror_table(layout)` turns it into one (perm, sign) pair, so
mirroring a whole observation is one gather and one multiply.

Rules (y is the robot's left): a polar vector (velocity, gravity, force, position) maps to
(x, −y, z); an axial vector (angular velocity) to (−x, y, −z); a command [vx, vy, wz] to
(vx, −vy, −wz); joint vectors swap left and right twins and flip roll and yaw joints
(`firmware_msgs.g1_joints.mirror_permutation`); left/right pairs swap; the chair's five casters
(legs at 36° + k·72°) map k → 4 − k; a rotation matrix R maps to S·R·S with S = diag(1, −1, 1), so
its first column is polar and its second column flips like an axial vector.
"""

from __future__ import annotations

import enum

import numpy as np

from firmware_msgs.g1_joints import mirror_permutation
from g1runtime.policy.observations import TERMS, TermSpec, canonical_term


class Mirror(str, enum.Enum):
    """How one segment of an observation maps under the left/right mirror."""

    IDENTITY = "identity"
    NEGATE = "negate"
    POLAR = "polar"
    """(x, y, z) → (x, −y, z)."""
    AXIAL = "axial"
    """(x, y, z) → (−x, y, −z)."""
    PLANAR = "planar"
    """(x, y) → (x, −y)."""
    COMMAND = "command"
    """(vx, vy, wz) → (vx, −vy, −wz)."""
    JOINTS = "joints"
    """A joint vector in policy order."""
    LR_PAIR = "lr_pair"
    """(left, right) → (right, left)."""
    LR_POLAR_PAIR = "lr_polar_pair"
    """(left xyz, right xyz) → (right (x, −y, z), left (x, −y, z))."""
    CASTERS = "casters"
    """Five per-caster values, caster k ↔ caster 4 − k."""


Segment = tuple[str, Mirror, int]
"""(name, rule, width)."""

_FIXED_WIDTH = {
    Mirror.POLAR: 3,
    Mirror.AXIAL: 3,
    Mirror.PLANAR: 2,
    Mirror.COMMAND: 3,
    Mirror.LR_PAIR: 2,
    Mirror.LR_POLAR_PAIR: 6,
    Mirror.CASTERS: 5,
}


def joint_mirror(joint_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(perm, sign), each (n,), mirroring a joint vector in policy order (`joint_index` (n,) motor ids).

    Raises ValueError if a joint's left/right twin is not among the policy's joints.
    """
    motor_perm, motor_sign = mirror_permutation()
    position = {int(m): k for k, m in enumerate(joint_index)}
    try:
        perm = np.array([position[int(motor_perm[m])] for m in joint_index], dtype=np.int64)
    except KeyError as exc:
        raise ValueError(f"joint_mirror: the mirror twin of motor {exc} is not a policy joint") from None
    return perm, motor_sign[joint_index].astype(np.float64)


def _segment_table(kind: Mirror, width: int, joint_index: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if kind in _FIXED_WIDTH and width != _FIXED_WIDTH[kind]:
        raise ValueError(f"mirror segment of kind {kind.value} must be {_FIXED_WIDTH[kind]} wide, got {width}")
    if kind is Mirror.IDENTITY:
        return np.arange(width), np.ones(width)
    if kind is Mirror.NEGATE:
        return np.arange(width), -np.ones(width)
    if kind is Mirror.POLAR:
        return np.arange(3), np.array([1.0, -1.0, 1.0])
    if kind is Mirror.AXIAL:
        return np.arange(3), np.array([-1.0, 1.0, -1.0])
    if kind is Mirror.PLANAR:
        return np.arange(2), np.array([1.0, -1.0])
    if kind is Mirror.COMMAND:
        return np.arange(3), np.array([1.0, -1.0, -1.0])
    if kind is Mirror.LR_PAIR:
        return np.array([1, 0]), np.ones(2)
    if kind is Mirror.LR_POLAR_PAIR:
        return np.array([3, 4, 5, 0, 1, 2]), np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0])
    if kind is Mirror.CASTERS:
        return np.array([4, 3, 2, 1, 0]), np.ones(5)
    if kind is Mirror.JOINTS:
        if joint_index is None or len(joint_index) != width:
            raise ValueError(f"a joints mirror segment of width {width} needs the policy's {width} joint indices")
        return joint_mirror(joint_index)
    raise ValueError(f"unknown mirror kind {kind!r}")


def mirror_table(layout: tuple[Segment, ...], joint_index: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(perm (D,), sign (D,)) for an observation made of `layout`'s segments, in order."""
    perms, signs, offset = [], [], 0
    for _name, kind, width in layout:
        perm, sign = _segment_table(Mirror(kind), width, joint_index)
        perms.append(perm + offset)
        signs.append(sign)
        offset += width
    return np.concatenate(perms).astype(np.int64), np.concatenate(signs).astype(np.float32)


_TERM_MIRROR = {
    "base_ang_vel": Mirror.AXIAL,
    "projected_gravity": Mirror.POLAR,
    "joint_pos": Mirror.JOINTS,
    "joint_vel": Mirror.JOINTS,
    "actions": Mirror.JOINTS,
    "command": Mirror.COMMAND,
}


def actor_layout(terms: tuple[TermSpec, ...], n_joints: int) -> tuple[Segment, ...]:
    """Mirror layout of the actor observation built by ObservationBuilder from `terms` (history: per frame)."""
    layout: list[Segment] = []
    for term in terms:
        canonical = canonical_term(term.name)
        width = TERMS[canonical].size(n_joints)
        layout.extend((f"{term.name}[{k}]", _TERM_MIRROR[canonical], width) for k in range(term.frames()))
    return tuple(layout)


def mirror(x: np.ndarray, table: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """x (..., D) mirrored with a (perm, sign) table."""
    perm, sign = table
    return x[..., perm] * sign


def is_involution(table: tuple[np.ndarray, np.ndarray]) -> bool:
    """Mirroring twice is the identity: perm∘perm = id and sign·sign[perm] = 1."""
    perm, sign = table
    return bool(np.array_equal(perm[perm], np.arange(perm.size)) and np.all(sign * sign[perm] == 1.0))


def augment(env, obs=None, actions=None):
    """rsl_rl's `data_augmentation_func`: originals first, then their mirror images (batch doubled).

    `env.mirror_tables` maps each observation group ("actor", "critic") and "actions" to a
    (perm, sign) pair of torch tensors. obs: TensorDict (B, ...) or None; actions (B, n) or None.
    """
    import torch
    from tensordict import TensorDict

    tables = env.mirror_tables
    obs_out = None
    if obs is not None:
        groups = {}
        for key in obs.keys():  # noqa: SIM118 (a TensorDict, not a dict)
            perm, sign = tables[key]
            value = obs[key]
            groups[key] = torch.cat([value, value[:, perm] * sign], dim=0)
        obs_out = TensorDict(groups, batch_size=[2 * obs.batch_size[0]], device=obs.device)
    actions_out = None
    if actions is not None:
        perm, sign = tables["actions"]
        actions_out = torch.cat([actions, actions[:, perm] * sign], dim=0)
    return obs_out, actions_out
