"""The Rerun side of telemetry: what is logged where, as long columns (see columns.py).

Each multi-valued signal is ONE entity holding all its values per row, named once by a static
`SeriesLines`; single-valued plots are named by their entity path. Every batch is turned into
`Rows` and handed to each `Output` (a live viewer sends them at once, a file holds them 30 s).

Entities (timelines `loop_time` and `wall_time`; the blueprint in blueprint.py lays them out):

    joints/{legs, waist, arms}/q        rad, per group (12, 3, 14), motor order within the group
    joints/{legs, waist, arms}/tau_est  N·m, per group
    joints/{q_target, dq}               (29,) rad, rad/s, motor order
    base/velocity/{vx, vy, wz}/{command, measured}   m/s, rad/s; measured = mirror truth (heading frame)
    base/gravity (3,) pelvis IMU        base/tilt_deg
    loop/timing_us  [period error, tick compute, inference] µs          loop/faults  fault count
    state/machine   StateChange (PASSIVE, RAMP, ...)   state/faults  StateChange   state/log  TextLog
    battery/{power_w, soc_pct, voltage_v, current_a}   from BmsState_ (power_fields convention)
    telemetry/dropped                   items the hand-off dropped so far
    world/{capsules, spheres, boxes, cylinders}   the mirror's scene, ~10 Hz (scene.py)
    world/chair     the chair's pose (Transform3D; the 3D view follows it), world/chair/heading an arrow
    world/floor     a floor that grows to cover where the chair has been
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike

from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.runtime.loop_types import TickRecord
from g1runtime.telemetry.columns import LOOP_TIME, WALL_TIME, Archetype, Output, Rows
from g1runtime.telemetry.pipeline import Batch, BatteryPoint, TruthPoint
from g1runtime.telemetry.scene import SceneGeometry, ScenePose, capsule_base

log = logging.getLogger(__name__)

__all__ = ["JOINT_GROUPS", "LOOP_TIME", "WALL_TIME", "Output", "RerunSink", "short_joint_name"]

JOINT_GROUPS = {"legs": slice(0, 12), "waist": slice(12, 15), "arms": slice(15, 29)}
"""Group → motor indices (firmware_msgs.g1_joints: 6 left leg, 6 right leg, 3 waist, 7 + 7 arms)."""
GROUPED_FIELDS = ("q", "tau_est")
"""TickRecord fields logged per joint group (what the layout plots)."""
FULL_FIELDS = ("q_target", "dq")
"""TickRecord fields logged as one 29-wide entity each."""
AXES = ("vx", "vy", "wz")
FLOOR_STEP_M = 2.0
"""The floor grows in whole steps, so it is re-logged only every metre or two of travel."""
FLOOR_MARGIN_M = 4.0
"""Floor laid beyond the chair whenever it is laid (an 8 × 8 m floor at the start)."""
FLOOR_TRIGGER_M = 2.0
"""The floor grows when the chair comes this close to its edge."""
_SOLID = rr.components.FillMode.Solid
_FLOOR_RGBA = np.array([[150, 150, 140, 255]], dtype=np.uint8)
_Point = TypeVar("_Point", BatteryPoint, TruthPoint)


def short_joint_name(name: str) -> str:
    """`left_hip_pitch_joint` → `L hip pitch` (legends stay narrow)."""
    stem = name.removesuffix("_joint")
    for side, tag in (("left_", "L "), ("right_", "R ")):
        if stem.startswith(side):
            stem = tag + stem[len(side) :]
    return stem.replace("_", " ")


class RerunSink:
    """Writes telemetry batches to every output (a recording already connected or saving).

    `outputs` is one RecordingStream (sent every batch) or a sequence of `Output`s.
    """

    def __init__(self, outputs: rr.RecordingStream | Sequence[Output], *, scene: SceneGeometry | None = None):
        self.outputs = [Output(outputs)] if isinstance(outputs, rr.RecordingStream) else list(outputs)
        self._scene = scene
        self._last_state: str | None = None
        self._last_faults = 0
        self._floor: tuple[float, float, float, float] | None = None
        for out in self.outputs:
            self.log_static(out.recording)

    @property
    def rec(self) -> rr.RecordingStream:
        """The first output's stream."""
        return self.outputs[0].recording

    def log_static(self, rec: rr.RecordingStream) -> None:
        """The names and fixed shapes, once per stream (a new live viewer gets them again)."""
        short = [short_joint_name(n) for n in JOINT_NAMES]
        for group, sl in JOINT_GROUPS.items():
            for fld in GROUPED_FIELDS:
                rec.log(f"joints/{group}/{fld}", rr.SeriesLines(names=short[sl]), static=True)
        for fld in FULL_FIELDS:
            rec.log(f"joints/{fld}", rr.SeriesLines(names=short), static=True)
        rec.log("base/gravity", rr.SeriesLines(names=["gx", "gy", "gz"]), static=True)
        rec.log("loop/timing_us", rr.SeriesLines(names=["period error", "tick compute", "inference"]), static=True)
        if self._scene is not None:
            # Everything else of the scene is sent with its poses (columns.py: no static chunk per shape).
            rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # ---------------------------------------------------------------------------------- write
    def write(self, batch: Batch) -> None:
        rows: list[Rows] = []
        if batch.ticks:
            rows += self._tick_rows(batch)
        if batch.battery:
            rows += self._battery_rows(batch)
        if batch.truth:
            rows += self._truth_rows(batch)
        if batch.scene is not None:
            rows += self._scene_rows(batch.scene, batch.scene_wall_ns)
        for out in self.outputs:
            if out.ensure_connected():
                self.log_static(out.recording)
            out.add(rows)

    def _tick_rows(self, batch: Batch) -> list[Rows]:
        ticks, wall = batch.ticks, batch.tick_wall_ns
        t = np.array([r.t for r in ticks], dtype=np.float64)

        def rows(
            entity: str, archetype: Archetype = rr.Scalars, instances: int | None = None, **fields: np.ndarray
        ) -> Rows:
            return Rows(entity=entity, archetype=archetype, wall_ns=wall, loop_s=t, fields=fields, instances=instances)

        out: list[Rows] = []
        for fld in GROUPED_FIELDS:
            full = np.stack([getattr(r, fld) for r in ticks]).astype(np.float64)
            for group, sl in JOINT_GROUPS.items():
                out.append(rows(f"joints/{group}/{fld}", instances=sl.stop - sl.start, scalars=full[:, sl]))
        for fld in FULL_FIELDS:
            out.append(
                rows(
                    f"joints/{fld}",
                    instances=len(JOINT_NAMES),
                    scalars=np.stack([getattr(r, fld) for r in ticks]).astype(np.float64),
                )
            )
        command = np.stack([r.command for r in ticks]).astype(np.float64)
        for k, axis in enumerate(AXES):
            out.append(rows(f"base/velocity/{axis}/command", scalars=command[:, k]))
        out.append(rows("base/gravity", instances=3, scalars=np.stack([r.gravity for r in ticks]).astype(np.float64)))
        out.append(rows("base/tilt_deg", scalars=np.degrees([r.tilt_rad for r in ticks])))
        out.append(
            rows(
                "loop/timing_us",
                instances=3,
                scalars=np.array([[r.period_err_us, r.compute_us, r.inference_us] for r in ticks], dtype=np.float64),
            )
        )
        out.append(rows("loop/faults", scalars=np.array([r.faults for r in ticks], dtype=np.float64)))
        out.append(rows("telemetry/dropped", scalars=np.full(len(ticks), float(batch.dropped))))
        out += self._transitions(ticks, wall)
        return out

    def _transitions(self, ticks: Sequence[TickRecord], wall: np.ndarray) -> list[Rows]:
        """State and fault-count changes: StateChange rows for the timeline, TextLog rows for the log."""
        at: list[int] = []
        states: list[str | None] = []
        faults: list[str | None] = []
        texts: list[str | None] = []
        levels: list[str | None] = []

        def change(k: int, state: str | None, fault: str | None, text: str | None, level: str | None) -> None:
            at.append(k)
            states.append(state)
            faults.append(fault)
            texts.append(text)
            levels.append(level)

        for k, r in enumerate(ticks):
            if r.state != self._last_state:
                change(k, r.state, None, f"{self._last_state or 'start'} → {r.state}", "INFO")
            if r.faults != self._last_faults or self._last_state is None:
                if r.faults != self._last_faults:
                    change(k, None, _fault_label(r.faults), f"fault count {self._last_faults} → {r.faults}", "WARN")
                else:
                    change(k, None, _fault_label(r.faults), None, None)
            self._last_state, self._last_faults = r.state, r.faults
        if not at:
            return []
        idx = np.array(at)
        t = np.array([ticks[k].t for k in at], dtype=np.float64)
        out: list[Rows] = []
        archetype: Archetype
        for entity, archetype, values, name in (
            ("state/machine", rr.StateChange, states, "state"),
            ("state/faults", rr.StateChange, faults, "state"),
            ("state/log", rr.TextLog, texts, "text"),
        ):
            keep = [k for k, v in enumerate(values) if v is not None]
            if not keep:
                continue
            fields = {name: [values[k] for k in keep]}
            if archetype is rr.TextLog:
                fields["level"] = [levels[k] for k in keep]
            out.append(Rows(entity=entity, archetype=archetype, wall_ns=wall[idx[keep]], loop_s=t[keep], fields=fields))
        return out

    @staticmethod
    def _split(points: Sequence[_Point]) -> list[tuple[np.ndarray | None, np.ndarray, list[_Point]]]:
        """Rows split into those with a loop time and those before the first tick (wall time only)."""
        groups: list[tuple[np.ndarray | None, np.ndarray, list[_Point]]] = []
        with_loop = [p for p in points if p.t_loop_s is not None]
        without = [p for p in points if p.t_loop_s is None]
        if with_loop:
            groups.append(
                (np.array([p.t_loop_s for p in with_loop]), np.array([p.wall_ns for p in with_loop]), with_loop)
            )
        if without:
            groups.append((None, np.array([p.wall_ns for p in without]), without))
        return groups

    def _battery_rows(self, batch: Batch) -> list[Rows]:
        out: list[Rows] = []
        for t, wall, pts in self._split(batch.battery):
            for fld in ("power_w", "soc_pct", "voltage_v", "current_a"):
                out.append(
                    Rows(
                        entity=f"battery/{fld}",
                        archetype=rr.Scalars,
                        wall_ns=wall,
                        loop_s=t,
                        fields={"scalars": np.array([getattr(p, fld) for p in pts], dtype=np.float64)},
                    )
                )
        return out

    def _truth_rows(self, batch: Batch) -> list[Rows]:
        out: list[Rows] = []
        for t, wall, pts in self._split(batch.truth):
            twist = np.stack([p.twist_heading for p in pts])
            for k, axis in enumerate(AXES):
                out.append(
                    Rows(
                        entity=f"base/velocity/{axis}/measured",
                        archetype=rr.Scalars,
                        wall_ns=wall,
                        loop_s=t,
                        fields={"scalars": twist[:, k]},
                    )
                )
        return out

    def _scene_rows(self, pose: ScenePose, wall_ns: int) -> list[Rows]:
        """One row per shape entity: poses, and the fixed sizes and colours with them (10 Hz, small)."""
        if self._scene is None:
            raise ValueError(
                "telemetry batch carries a scene pose but this RerunSink has no scene geometry; "
                "construct it with scene=SceneGeometry() (telemetry.start(sim_scene=True) does)"
            )
        shapes = self._scene.shapes
        wall, t = np.array([wall_ns], dtype=np.int64), np.array([pose.t_s])

        def one(
            entity: str, archetype: Archetype, instances: int | None = None, solid: bool = False, **fields: ArrayLike
        ) -> Rows:
            return Rows(
                entity=entity,
                archetype=archetype,
                wall_ns=wall,
                loop_s=t,
                instances=instances,
                fields={k: np.asarray(v)[None] for k, v in fields.items()},
                mono={"fill_mode": [_SOLID]} if solid else {},
            )

        out: list[Rows] = []
        caps = shapes["capsules"]
        if caps.geom_ids.size:
            base = capsule_base(pose.centers_m["capsules"], pose.rotations["capsules"], caps.size[:, 1])
            out.append(
                one(
                    "world/capsules",
                    rr.Capsules3D,
                    caps.geom_ids.size,
                    True,
                    translations=base,
                    quaternions=pose.quats_xyzw["capsules"],
                    lengths=2.0 * caps.size[:, 1],
                    radii=caps.size[:, 0],
                    colors=caps.rgba_u8,
                )
            )
        sph = shapes["spheres"]
        if sph.geom_ids.size:
            out.append(
                one(
                    "world/spheres",
                    rr.Ellipsoids3D,
                    sph.geom_ids.size,
                    True,
                    centers=pose.centers_m["spheres"],
                    half_sizes=np.repeat(sph.size[:, :1], 3, axis=1),
                    colors=sph.rgba_u8,
                )
            )
        box = shapes["boxes"]
        if box.geom_ids.size:
            out.append(
                one(
                    "world/boxes",
                    rr.Boxes3D,
                    box.geom_ids.size,
                    True,
                    centers=pose.centers_m["boxes"],
                    quaternions=pose.quats_xyzw["boxes"],
                    half_sizes=box.size,
                    colors=box.rgba_u8,
                )
            )
        cyl = shapes["cylinders"]
        if cyl.geom_ids.size:
            out.append(
                one(
                    "world/cylinders",
                    rr.Cylinders3D,
                    cyl.geom_ids.size,
                    True,
                    centers=pose.centers_m["cylinders"],
                    quaternions=pose.quats_xyzw["cylinders"],
                    lengths=2.0 * cyl.size[:, 1],
                    radii=cyl.size[:, 0],
                    colors=cyl.rgba_u8,
                )
            )
        if pose.chair_pos_m is not None and pose.chair_quat_xyzw is not None:  # set together
            # The chair's frame (what the 3D view follows) and, drawn in it, its heading.
            out.append(
                one("world/chair", rr.Transform3D, translation=pose.chair_pos_m, quaternion=pose.chair_quat_xyzw)
            )
            out.append(
                one(
                    "world/chair/heading",
                    rr.Arrows3D,
                    1,
                    vectors=[[0.5, 0.0, 0.0]],
                    origins=[[0.0, 0.0, 0.03]],
                    colors=[[255, 140, 0, 255]],
                )
            )
            floor = self._grow_floor(pose.chair_pos_m)
            if floor is not None:
                x0, y0, x1, y1 = floor
                out.append(
                    one(
                        "world/floor",
                        rr.Boxes3D,
                        1,
                        True,
                        centers=[[(x0 + x1) / 2, (y0 + y1) / 2, -0.002]],
                        half_sizes=[[(x1 - x0) / 2, (y1 - y0) / 2, 0.002]],
                        colors=_FLOOR_RGBA,
                    )
                )
        return out

    def _grow_floor(self, chair_pos_m: np.ndarray) -> tuple[float, float, float, float] | None:
        """The floor's new (x0, y0, x1, y1) if the chair came within FLOOR_TRIGGER_M of its edge, else None."""
        x, y = float(chair_pos_m[0]), float(chair_pos_m[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            return None
        old = self._floor
        if (
            old is not None
            and old[0] + FLOOR_TRIGGER_M <= x <= old[2] - FLOOR_TRIGGER_M
            and old[1] + FLOOR_TRIGGER_M <= y <= old[3] - FLOOR_TRIGGER_M
        ):
            return None

        def lo(v: float) -> float:
            return FLOOR_STEP_M * math.floor((v - FLOOR_MARGIN_M) / FLOOR_STEP_M)

        def hi(v: float) -> float:
            return FLOOR_STEP_M * math.ceil((v + FLOOR_MARGIN_M) / FLOOR_STEP_M)

        new = (lo(x), lo(y), hi(x), hi(y))
        if old is not None:
            new = (min(old[0], new[0]), min(old[1], new[1]), max(old[2], new[2]), max(old[3], new[3]))
        self._floor = new
        return new

    # ---------------------------------------------------------------------------------- close
    def close(self, timeout_s: float) -> None:
        """Send what the outputs hold, flush what Rerun buffers (bounded by `timeout_s`), disconnect."""
        for out in self.outputs:
            try:
                out.flush()
                out.recording.flush(timeout_sec=timeout_s)
            except RuntimeError as exc:  # raised when the flush timed out (e.g. the viewer went away)
                log.warning("telemetry: Rerun flush incomplete: %s", exc)
            finally:
                out.recording.disconnect()


def _fault_label(n: int) -> str:
    return "no faults" if n == 0 else f"{n} fault" + ("s" if n > 1 else "")
