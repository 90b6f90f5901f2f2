"""The critic's privileged observation: every term of `layout.PRIVILEGED_LAYOUT`, by name, from one
snapshot of the batch (the asymmetric critic sees what the robot cannot measure: Table I)."""

from __future__ import annotations

import numpy as np

from g1runtime.train.layout import BASE, PELVIS, SEAT
from g1runtime.train.snapshot import Snapshot, to_heading


def critic_terms(
    snap: Snapshot, kin: dict[str, np.ndarray], *, twist_filtered: np.ndarray, air_time: np.ndarray
) -> dict[str, np.ndarray]:
    """{PRIVILEGED_LAYOUT name: (B, width) array}; `kin` is the env's kinematics of `snap`,
    `twist_filtered` the reward's low-passed twist (B, 3), `air_time` each foot's (B, 2) s."""
    yaw = kin["yaw"]
    seat_rot = snap.rot[:, SEAT]
    base_rot = snap.rot[:, BASE]
    rel_rot = np.einsum("bji,bjk->bik", seat_rot, snap.rot[:, PELVIS])
    rel_vel = np.einsum("bji,bj->bi", seat_rot, snap.pelvis_vel - snap.chair_vel)
    rel_omega = np.einsum("bji,bj->bi", seat_rot, snap.pelvis_omega - snap.chair_omega)
    foot_force = to_heading(snap.foot_force, yaw[:, None]).reshape(-1, 6) / 100.0
    seat_flags = np.stack([kin["seat_contact"], snap.pelvis_seat, snap.seat_touch_n / 100.0], axis=1)
    return {
        "pelvis_lin_vel_heading": kin["lin_vel_heading"],
        "twist_filtered": twist_filtered,
        "foot_height": kin["foot_height"],
        "foot_air_time": np.minimum(air_time, 2.0),
        "foot_contact": snap.foot_contact,
        "foot_force_heading": foot_force,
        "pelvis_pos_in_seat": kin["pelvis_in_seat"],
        "pelvis_rot_in_seat_col0": rel_rot[:, :, 0],
        "pelvis_rot_in_seat_col1": rel_rot[:, :, 1],
        "pelvis_rel_lin_vel_seat": rel_vel,
        "pelvis_rel_ang_vel_seat": rel_omega,
        "chair_gravity": kin["chair_gravity"],
        "caster_contact": snap.caster_contact,
        "seat_flags": seat_flags,
        "seat_force_seat": np.einsum("bji,bj->bi", seat_rot, snap.seat_force) / 100.0,
        "pelvis_seat_force_seat": np.einsum("bji,bj->bi", seat_rot, snap.pelvis_seat_force) / 100.0,
        "chair_lin_vel_base": np.einsum("bji,bj->bi", base_rot, snap.chair_vel),
        "chair_ang_vel_base": np.einsum("bji,bj->bi", base_rot, snap.chair_omega),
        "seat_swivel": snap.seat_swivel[:, None],
    }
