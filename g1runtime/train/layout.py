"""The critic's privileged block and the names the trainer's modules share (bodies, directions)."""

from __future__ import annotations

import numpy as np

from g1runtime.train import symmetry as sym

BODIES = ("pelvis", "torso", "chair_base", "seat", "left_foot", "right_foot")
"""The bodies whose poses the MDP reads, in g1runtime.sim.model.FRAME_BODIES order."""
PELVIS, TORSO, BASE, SEAT, LFOOT, RFOOT = range(len(BODIES))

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
torso(pelvis) linear velocity, the filtered twist the reward tracks (reward state), foot heights /
air times / contacts / forces, pelvis pose and velocity relative to the chair, chair gravity, caster
contacts, seat contact flags (touch, pelvis-on-cushion, touch force/100 N) and forces, chair velocity,
seat swivel angle.
Chair–leg contacts and per-caster forces have no sensor in the scene and are left out."""
PRIVILEGED_WIDTH = sum(w for _, _, w in PRIVILEGED_LAYOUT)


def privileged_block(terms: dict[str, np.ndarray], num_envs: int) -> np.ndarray:
    """(B, PRIVILEGED_WIDTH) float64: the critic-only terms, matched to PRIVILEGED_LAYOUT **by name**
    (order, width and mirror rule are declared once, above); ValueError for a missing, extra or
    wrongly sized term."""
    names = [name for name, _, _ in PRIVILEGED_LAYOUT]
    if set(terms) != set(names):
        raise ValueError(
            f"privileged terms: missing {sorted(set(names) - set(terms))}, "
            f"undeclared {sorted(set(terms) - set(names))} (declare them in PRIVILEGED_LAYOUT)"
        )
    parts = []
    for name, _, width in PRIVILEGED_LAYOUT:
        part = np.asarray(terms[name], dtype=np.float64).reshape(num_envs, -1)
        if part.shape[1] != width:
            raise ValueError(f"privileged term {name!r} is {part.shape[1]} wide, PRIVILEGED_LAYOUT says {width}")
        parts.append(part)
    return np.concatenate(parts, axis=1)


DIRECTIONS = ("+vx", "-vx", "+vy", "-vy", "+wz", "-wz")
"""The six single-axis command directions whose tracking is followed (and emphasised)."""
