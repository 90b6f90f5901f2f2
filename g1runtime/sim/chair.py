"""A passive five-caster office chair with a swivel seat, added to an `mujoco.MjSpec`.

No simulator ships one, so this is ours. The paper (Sec. III) models each caster as a sphere on
a ball joint at a leg tip and the seat as rotating; everything here is passive.

Structure (body frames, nominal numbers; all are `ChairConfig` fields):

* ``chair_base`` — free body (the chair rolls and can tip). Frame origin on the floor under the
  hub axis, z up. Hub, five legs and the lower gas-lift column; 3.5 kg. Its inertia is computed
  here from the part boxes/cylinders so that the centre of mass can be offset for domain
  randomization without changing the geometry.
* ``chair_caster{0..4}`` — a 0.025 m sphere (0.15 kg) on a ball joint at its centre, 0.30 m from
  the hub axis. A sphere on a ball joint rolls in every direction and needs no swivel: it is the
  paper's caster model. Ball-joint damping 0.002 N·m·s/rad is the rolling resistance
  (3.2 N per m/s per caster, ≈ 16 N for the chair at 1 m/s); armature 0.0002 kg·m² stands for
  the wheel and swivel inertia (0.32 kg of rolling mass per caster). The caster's inertial must
  sit exactly at the sphere centre (set explicitly here; MjSpec does not put it there by
  itself): off-centre, each caster is a pendulum that drags the chair and keeps swinging. With
  it centred no caster spins up even at zero damping, so the values an earlier experiment
  needed against a 4–8 rad/s spin (armature 0.002, damping 0.005) are not used: they add
  16 kg of rolling mass and 40 N per m/s of drag to a 9.75 kg chair.
* ``chair_seat`` — on a vertical hinge (``chair_seat_hinge``) at the column top: seat plate,
  cushion 0.38 m deep × 0.40 m wide × 0.05 m, backrest behind it; 5.5 kg. Hinge damping
  1.8 N·m·s/rad (the middle of the paper's chair-hinge DR range 1.4–2.2, read as N·m·s/rad).

Total mass 3.5 + 5 × 0.15 + 5.5 = 9.75 kg (the value of an earlier scene that held).

Seat height. Seat top 0.305 m above the floor. In the seated default posture (model.SEATED) the
lowest points of the pelvis underside are 0.150 m below the pelvis origin and the soles
0.4545 m below it, so with the pelvis resting on the cushion the soles are 0.5 mm above the
floor and settle onto it: feet flat, each carrying ≈ 45 N (lower leg and part of the thigh), the
seat ≈ 236 N. (An earlier scene used 0.302 m with the pelvis 0.452 m high: the same geometry
with 2.5 mm of foot preload.) On a lower, randomized seat model.set_pose raises the thighs a
little so the soles do not start in the floor; on a higher one the feet first hang and settle.

Layout. The legs point at 36° + k·72° from the chair's +x (the direction the seated robot faces),
so the two front casters sit at (0.243, ±0.176) m, clear of the feet (which start 0.30 m ahead
of the hub), and one leg points straight back.

Contact. Casters and base geoms are priority 1 with friction `base_friction` (so the floor's
friction does not matter and DR of it is exact) and solref time constant 0.01 s (hard wheels;
MuJoCo's default 0.02 s lets the loaded casters sink 5 mm). Seat geoms are priority 1, condim 3, friction
`seat_friction`: robot geoms are condim 1 (frictionless among themselves, as in mjlab), and a
higher priority makes the seat's condim and friction govern robot–seat contact.
A box site ``chair_seat_top`` covers the cushion top (±1 cm) for a touch sensor: contact
anywhere on the seat top counts, not only under the pelvis (a pelvis-only signal "loses" the seat
whenever the weight shifts to the thighs).

Domain randomization (paper Table: chair-base CoM ±(0.02, 0.02, 0.01) m, base height ±0.02 m,
caster position ±0.015 m, base friction 0.8–1.4, caster damping ×0.6–1.4, hinge damping 1.4–2.2)
maps onto `base_com_offset_m`, `base_height_offset_m`, `caster_offsets_m`, `base_friction`,
`caster_damping_nms_per_rad` and `seat_hinge_damping_nms_per_rad`; `with_randomization`
draws them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from g1runtime.geometry.rotations import quat_to_matrix, yaw_quat

NUM_CASTERS = 5

BASE_BODY = "chair_base"
BASE_FREEJOINT = "chair_base_joint"
SEAT_BODY = "chair_seat"
SEAT_HINGE = "chair_seat_hinge"
SEAT_CUSHION_GEOM = "chair_seat_cushion"
SEAT_TOP_SITE = "chair_seat_top"
CASTER_BODIES = tuple(f"chair_caster{k}" for k in range(NUM_CASTERS))
CASTER_JOINTS = tuple(f"chair_caster{k}_joint" for k in range(NUM_CASTERS))
CASTER_GEOMS = tuple(f"chair_caster{k}_wheel" for k in range(NUM_CASTERS))

# Collision bits: scene geoms (floor, chair) use 3/3 so they meet every robot geom whether or not
# the robot's self-collision is enabled (see model.py).
SCENE_CONTYPE = 3
SCENE_CONAFFINITY = 3

_LEG_HALF_WIDTH_M = 0.018
_LEG_HALF_THICKNESS_M = 0.012
_HUB_RADIUS_M = 0.04
_HUB_HALF_HEIGHT_M = 0.03
_COLUMN_RADIUS_M = 0.025
_SEAT_PLATE_HALF_M = (0.12, 0.12, 0.01)
_BACKREST_HALF_M = (0.02, 0.19, 0.17)
_BACKREST_BOTTOM_ABOVE_SEAT_M = 0.08
_CHAIR_RGBA = (0.12, 0.12, 0.14, 1.0)
_CUSHION_RGBA = (0.25, 0.32, 0.45, 1.0)


@dataclass(frozen=True, kw_only=True)
class ChairConfig:
    """Geometry, masses and passive dynamics of the chair (defaults: the nominal chair)."""

    seat_top_height_m: float = 0.305
    """Height of the cushion top above the floor with the chair upright, before base_height_offset_m."""
    seat_depth_m: float = 0.38
    """Cushion size front-to-back (along the seat's x)."""
    seat_width_m: float = 0.40
    """Cushion size side-to-side (along the seat's y)."""
    seat_thickness_m: float = 0.05
    """Cushion thickness."""
    seat_mass_kg: float = 3.5
    """Seat plate + cushion + swivel mechanism (everything on the hinge except the backrest)."""
    backrest_mass_kg: float = 2.0
    """Backrest and its post."""
    seat_friction: float = 0.8
    """Sliding friction coefficient of seat and backrest against the robot."""
    seat_hinge_damping_nms_per_rad: float = 1.8
    """Viscous damping of the seat swivel (paper DR 1.4–2.2)."""
    base_mass_kg: float = 3.5
    """Hub, legs and lower gas-lift column (not the casters)."""
    base_com_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Shift of the base centre of mass from its geometric value, base frame (paper DR ±0.02/±0.02/±0.01)."""
    base_height_offset_m: float = 0.0
    """Extra gas-lift column length: raises hinge and seat (paper DR ±0.02); legs stay on the floor."""
    base_friction: float = 1.0
    """Sliding friction coefficient of casters and base against anything (paper DR 0.8–1.4)."""
    leg_reach_m: float = 0.30
    """Horizontal distance from the hub axis to each caster centre."""
    first_leg_yaw_rad: float = math.pi / 5.0
    """Direction of leg 0 from the chair's +x; the others follow every 72°."""
    caster_radius_m: float = 0.025
    """Radius of each caster sphere."""
    caster_mass_kg: float = 0.15
    """Mass of each caster (wheel + fork)."""
    caster_damping_nms_per_rad: float = 0.002
    """Viscous damping of each caster ball joint (paper DR ×0.6–1.4)."""
    caster_armature_kgm2: float = 0.0002
    """Armature of each caster ball joint; keeps light casters from spinning up."""
    caster_offsets_m: tuple[tuple[float, float], ...] = ((0.0, 0.0),) * NUM_CASTERS
    """Per-caster (dx, dy) shift from its nominal leg-tip position, base frame (paper DR ±0.015)."""
    caster_fork_height_m: float = 0.05
    """Height of the leg-tip underside above the caster centre (the fork)."""
    caster_contact_timeconst_s: float = 0.01
    """MuJoCo solref time constant of caster/base contacts (hard wheels; default 0.02 lets them sink 5 mm)."""
    seat_contact_timeconst_s: float = 0.02
    """MuJoCo solref time constant of seat contacts (MuJoCo's default; the cushion may give a little)."""

    def __post_init__(self) -> None:
        positive = {
            "seat_top_height_m": self.seat_top_height_m,
            "seat_depth_m": self.seat_depth_m,
            "seat_width_m": self.seat_width_m,
            "seat_thickness_m": self.seat_thickness_m,
            "seat_mass_kg": self.seat_mass_kg,
            "backrest_mass_kg": self.backrest_mass_kg,
            "base_mass_kg": self.base_mass_kg,
            "leg_reach_m": self.leg_reach_m,
            "caster_radius_m": self.caster_radius_m,
            "caster_mass_kg": self.caster_mass_kg,
            "caster_fork_height_m": self.caster_fork_height_m,
            "caster_contact_timeconst_s": self.caster_contact_timeconst_s,
            "seat_contact_timeconst_s": self.seat_contact_timeconst_s,
        }
        bad = [f"{k}={v}" for k, v in positive.items() if not (math.isfinite(v) and v > 0.0)]
        non_negative = {
            "seat_friction": self.seat_friction,
            "base_friction": self.base_friction,
            "seat_hinge_damping_nms_per_rad": self.seat_hinge_damping_nms_per_rad,
            "caster_damping_nms_per_rad": self.caster_damping_nms_per_rad,
            "caster_armature_kgm2": self.caster_armature_kgm2,
        }
        bad += [f"{k}={v}" for k, v in non_negative.items() if not (math.isfinite(v) and v >= 0.0)]
        if bad:
            raise ValueError(
                f"ChairConfig: expected positive sizes/masses and non-negative coefficients, got {', '.join(bad)}"
            )
        if len(self.base_com_offset_m) != 3:
            raise ValueError(
                f"ChairConfig.base_com_offset_m: expected 3 values (x, y, z), got {self.base_com_offset_m!r}"
            )
        if len(self.caster_offsets_m) != NUM_CASTERS or any(len(o) != 2 for o in self.caster_offsets_m):
            raise ValueError(
                f"ChairConfig.caster_offsets_m: expected {NUM_CASTERS} (dx, dy) pairs, got {self.caster_offsets_m!r}"
            )
        if self.hinge_height_m <= self.leg_top_height_m + 2 * _HUB_HALF_HEIGHT_M:
            raise ValueError(
                f"ChairConfig: seat top {self.seat_top_height_m + self.base_height_offset_m:.3f} m leaves no room for "
                f"the column above the base (hinge at {self.hinge_height_m:.3f} m); raise seat_top_height_m"
            )

    @property
    def hinge_height_m(self) -> float:
        """Height of the swivel hinge (column top) above the floor, base frame."""
        return self.seat_top_height_m + self.base_height_offset_m - self.seat_thickness_m - 2 * _SEAT_PLATE_HALF_M[2]

    @property
    def leg_top_height_m(self) -> float:
        """Height of the legs' upper face above the floor."""
        return self.caster_radius_m + self.caster_fork_height_m + 2 * _LEG_HALF_THICKNESS_M

    @property
    def total_mass_kg(self) -> float:
        return self.base_mass_kg + NUM_CASTERS * self.caster_mass_kg + self.seat_mass_kg + self.backrest_mass_kg

    def caster_positions_m(self) -> np.ndarray:
        """(5, 3) caster centres in the base frame, m."""
        out = np.empty((NUM_CASTERS, 3))
        for k in range(NUM_CASTERS):
            yaw = self.first_leg_yaw_rad + k * 2.0 * math.pi / NUM_CASTERS
            dx, dy = self.caster_offsets_m[k]
            out[k] = (
                self.leg_reach_m * math.cos(yaw) + dx,
                self.leg_reach_m * math.sin(yaw) + dy,
                self.caster_radius_m,
            )
        return out


def with_randomization(cfg: ChairConfig, rng: np.random.Generator) -> ChairConfig:
    """A copy of `cfg` with the paper's chair domain randomization drawn from `rng`.

    Ranges (paper, Table "Domain randomization ranges"): base CoM ±0.02/±0.02/±0.01 m, base height
    ±0.02 m, caster position ±0.015 m (each axis), base friction U(0.8, 1.4), caster damping
    ×U(0.6, 1.4) of `cfg`'s value, hinge damping U(1.4, 2.2) N·m·s/rad.
    """
    com_x, com_y, com_z = (float(v) for v in rng.uniform(-1, 1, 3) * np.array([0.02, 0.02, 0.01]))
    return dataclasses.replace(
        cfg,
        base_com_offset_m=(com_x, com_y, com_z),
        base_height_offset_m=float(rng.uniform(-0.02, 0.02)),
        caster_offsets_m=tuple((float(a), float(b)) for a, b in rng.uniform(-0.015, 0.015, (NUM_CASTERS, 2))),
        base_friction=float(rng.uniform(0.8, 1.4)),
        caster_damping_nms_per_rad=cfg.caster_damping_nms_per_rad * float(rng.uniform(0.6, 1.4)),
        seat_hinge_damping_nms_per_rad=float(rng.uniform(1.4, 2.2)),
    )


def _box_inertia(mass: float, half: np.ndarray) -> np.ndarray:
    a, b, c = (2 * np.asarray(half)) ** 2
    return mass / 12.0 * np.diag([b + c, a + c, a + b])


def _cylinder_inertia(mass: float, radius: float, half_height: float) -> np.ndarray:
    side = mass * (3 * radius**2 + (2 * half_height) ** 2) / 12.0
    return np.diag([side, side, 0.5 * mass * radius**2])


def _combine(parts: list[tuple[float, np.ndarray, np.ndarray]]) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass (3,) and inertia about it (3, 3) of rigid parts (mass, centre, inertia)."""
    mass = float(sum(p[0] for p in parts))
    com = np.sum([p[0] * p[1] for p in parts], axis=0) / mass
    inertia = np.zeros((3, 3))
    for m, c, i in parts:
        r = c - com
        inertia += i + m * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


def _set_inertial(body: mujoco.MjsBody, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
    body.explicitinertial = True
    body.mass = mass
    body.ipos = com  # set every field: MjSpec does not default ipos to the body origin
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]


def _add_geom(
    body: mujoco.MjsBody,
    *,
    name: str,
    kind: mujoco.mjtGeom,
    size: Sequence[float],
    pos: Sequence[float],
    friction: float,
    timeconst_s: float,
    rgba: Sequence[float] = _CHAIR_RGBA,
    quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    collide: bool = True,
) -> mujoco.MjsGeom:
    geom = body.add_geom(name=name, type=kind, pos=list(pos), quat=list(quat), rgba=list(rgba))
    geom.size = list(size) + [0.0] * (3 - len(size))
    geom.mass = 0.0  # the body inertial is explicit
    geom.contype = SCENE_CONTYPE if collide else 0
    geom.conaffinity = SCENE_CONAFFINITY if collide else 0
    geom.condim = 3
    geom.priority = 1
    geom.friction = [friction, 0.005, 0.0001]
    geom.solref = [timeconst_s, 1.0]
    return geom


def add_chair(
    spec: mujoco.MjSpec, cfg: ChairConfig, *, pos_xy_m: tuple[float, float] = (0.0, 0.0), yaw_rad: float = 0.0
) -> mujoco.MjsBody:
    """Add the chair to `spec`'s world body, upright with casters on the floor (z = 0).

    The chair's +x (where the seated robot faces) points at `yaw_rad` in the world.
    Returns the free base body.
    """
    box, cylinder, sphere = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_SPHERE
    base = spec.worldbody.add_body(name=BASE_BODY, pos=[pos_xy_m[0], pos_xy_m[1], 0.0], quat=yaw_quat(yaw_rad).tolist())
    base.add_freejoint(name=BASE_FREEJOINT)

    def base_geom(body: mujoco.MjsBody, **kwargs: Any) -> mujoco.MjsGeom:
        return _add_geom(body, friction=cfg.base_friction, timeconst_s=cfg.caster_contact_timeconst_s, **kwargs)

    def seat_geom(body: mujoco.MjsBody, **kwargs: Any) -> mujoco.MjsGeom:
        return _add_geom(body, friction=cfg.seat_friction, timeconst_s=cfg.seat_contact_timeconst_s, **kwargs)

    # ---- base: hub, lower column, five legs (mass split 15 / 25 / 60 %) ----
    hub_z = cfg.caster_radius_m + cfg.caster_fork_height_m + _LEG_HALF_THICKNESS_M  # legs at hub height
    column_bottom = hub_z + _HUB_HALF_HEIGHT_M
    column_half = 0.5 * (cfg.hinge_height_m - column_bottom)
    column_z = column_bottom + column_half
    hub_mass, column_mass = 0.15 * cfg.base_mass_kg, 0.25 * cfg.base_mass_kg
    leg_mass = 0.6 * cfg.base_mass_kg / NUM_CASTERS
    parts = [
        (hub_mass, np.array([0.0, 0.0, hub_z]), _cylinder_inertia(hub_mass, _HUB_RADIUS_M, _HUB_HALF_HEIGHT_M)),
        (column_mass, np.array([0.0, 0.0, column_z]), _cylinder_inertia(column_mass, _COLUMN_RADIUS_M, column_half)),
    ]
    base_geom(base, name="chair_hub", kind=cylinder, size=(_HUB_RADIUS_M, _HUB_HALF_HEIGHT_M), pos=(0, 0, hub_z))
    base_geom(base, name="chair_column", kind=cylinder, size=(_COLUMN_RADIUS_M, column_half), pos=(0, 0, column_z))

    for k, tip in enumerate(cfg.caster_positions_m()):
        yaw = math.atan2(tip[1], tip[0])
        inner = 0.5 * _HUB_RADIUS_M
        half = np.array([0.5 * (math.hypot(tip[0], tip[1]) - inner), _LEG_HALF_WIDTH_M, _LEG_HALF_THICKNESS_M])
        centre = np.array([math.cos(yaw) * (inner + half[0]), math.sin(yaw) * (inner + half[0]), hub_z])
        rot = quat_to_matrix(yaw_quat(yaw))
        parts.append((leg_mass, centre, rot @ _box_inertia(leg_mass, half) @ rot.T))
        base_geom(base, name=f"chair_leg{k}", kind=box, size=tuple(half), pos=centre, quat=yaw_quat(yaw).tolist())
        # The fork is drawn only; the wheel sphere carries the contact.
        base_geom(
            base,
            name=f"chair_caster{k}_fork",
            kind=cylinder,
            size=(0.012, 0.5 * cfg.caster_fork_height_m),
            pos=(tip[0], tip[1], cfg.caster_radius_m + 0.5 * cfg.caster_fork_height_m),
            collide=False,
        )

        caster = base.add_body(name=CASTER_BODIES[k], pos=list(tip))
        caster.add_joint(
            name=CASTER_JOINTS[k],
            type=mujoco.mjtJoint.mjJNT_BALL,
            damping=cfg.caster_damping_nms_per_rad,
            armature=cfg.caster_armature_kgm2,
        )
        base_geom(
            caster,
            name=CASTER_GEOMS[k],
            kind=sphere,
            size=(cfg.caster_radius_m,),
            pos=(0, 0, 0),
            rgba=(0.05, 0.05, 0.05, 1.0),
        )
        sphere_inertia = 0.4 * cfg.caster_mass_kg * cfg.caster_radius_m**2
        _set_inertial(caster, cfg.caster_mass_kg, np.zeros(3), np.eye(3) * sphere_inertia)

    mass, com, inertia = _combine(parts)
    _set_inertial(base, mass, com + np.asarray(cfg.base_com_offset_m, dtype=float), inertia)

    # ---- seat on the swivel hinge (frame at the column top, on the hub axis) ----
    seat = base.add_body(name=SEAT_BODY, pos=[0.0, 0.0, cfg.hinge_height_m])
    seat.add_joint(
        name=SEAT_HINGE,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0.0, 0.0, 1.0],
        damping=cfg.seat_hinge_damping_nms_per_rad,
    )
    plate_half = np.array(_SEAT_PLATE_HALF_M)
    cushion_half = np.array([0.5 * cfg.seat_depth_m, 0.5 * cfg.seat_width_m, 0.5 * cfg.seat_thickness_m])
    cushion_z = 2 * plate_half[2] + cushion_half[2]
    seat_top_z = cushion_z + cushion_half[2]
    back_half = np.array(_BACKREST_HALF_M)
    back_x = -cushion_half[0] - back_half[0]
    back_z = seat_top_z + _BACKREST_BOTTOM_ABOVE_SEAT_M + back_half[2]
    post_half = np.array([back_half[0], 0.03, 0.5 * (back_z - back_half[2] - 2 * plate_half[2])])
    post_z = 2 * plate_half[2] + post_half[2]

    plate_mass = 0.4 * cfg.seat_mass_kg
    cushion_mass = cfg.seat_mass_kg - plate_mass
    post_mass = 0.3 * cfg.backrest_mass_kg
    back_mass = cfg.backrest_mass_kg - post_mass
    seat_parts = [
        (plate_mass, np.array([0.0, 0.0, plate_half[2]]), _box_inertia(plate_mass, plate_half)),
        (cushion_mass, np.array([0.0, 0.0, cushion_z]), _box_inertia(cushion_mass, cushion_half)),
        (post_mass, np.array([back_x, 0.0, post_z]), _box_inertia(post_mass, post_half)),
        (back_mass, np.array([back_x, 0.0, back_z]), _box_inertia(back_mass, back_half)),
    ]
    _set_inertial(seat, *_combine(seat_parts))
    seat_geom(seat, name="chair_seat_plate", kind=box, size=tuple(plate_half), pos=(0, 0, plate_half[2]))
    seat_geom(
        seat, name=SEAT_CUSHION_GEOM, kind=box, size=tuple(cushion_half), pos=(0, 0, cushion_z), rgba=_CUSHION_RGBA
    )
    seat_geom(seat, name="chair_backrest_post", kind=box, size=tuple(post_half), pos=(back_x, 0, post_z))
    seat_geom(seat, name="chair_backrest", kind=box, size=tuple(back_half), pos=(back_x, 0, back_z), rgba=_CUSHION_RGBA)
    seat.add_site(
        name=SEAT_TOP_SITE,
        type=box,
        size=[cushion_half[0], cushion_half[1], 0.01],
        pos=[0.0, 0.0, seat_top_z],
        rgba=[0.0, 1.0, 0.0, 0.2],
        group=5,
    )
    return base
