"""The Rerun side of telemetry: one `RecordingStream`, batched columns, a few static entities.

Every multi-valued signal is ONE entity holding all its values per row (`joints/q` has 29
scalars, named once by a static `SeriesLines`), and a batch of ticks goes out as one
`send_columns` call per entity. Measured here: 29 separate `rr.log` calls cost ~0.8 ms per tick,
one batched `rr.log` ~40 µs, and `send_columns` over a batch a few µs per row
(`g1bench telemetry`).

Entities (timelines `loop_time` and `wall_time`):

    joints/{q, q_target, dq}      (29,) rad, rad/s, motor order       joints/tau_est  (29,) N·m
    base/velocity/command         [vx, vy, wz] m/s, rad/s (clamped command)
    base/velocity/measured        [vx, vy, wz] from the mirror's truth (heading frame), if any
    base/gravity                  (3,) projected gravity, pelvis IMU   base/tilt_deg
    loop/timing_us                [period error, tick compute, inference] µs      loop/faults
    state/code                    index in g1runtime.runtime.state_machine.State    state/log (text, on change)
    battery/{power_w, voltage_v, current_a, soc_pct}   from BmsState_ (power_fields convention)
    telemetry/dropped             items the hand-off dropped so far
    world/{capsules, spheres, boxes, cylinders}        the mirror's scene, ~10 Hz (scene.py)
"""

from __future__ import annotations

import logging
import time

import numpy as np
import rerun as rr

from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.runtime.state_machine import State
from g1runtime.telemetry.pipeline import Batch
from g1runtime.telemetry.scene import SceneGeometry, ScenePose, capsule_base

log = logging.getLogger(__name__)

LOOP_TIME = "loop_time"
WALL_TIME = "wall_time"

JOINT_ENTITIES = {"joints/q": "q", "joints/q_target": "q_target", "joints/dq": "dq", "joints/tau_est": "tau_est"}
"""Entity → TickRecord field, each (29,) per tick."""
STATE_CODES = {s.value: k for k, s in enumerate(State)}
"""State name → the number `state/code` plots."""
_SOLID = rr.components.FillMode.Solid


def _multi(values: np.ndarray) -> rr.ComponentColumnList:
    """(rows, width) values as one Scalars column of `width` instances per row."""
    rows, width = values.shape
    return rr.Scalars.columns(scalars=values.reshape(-1)).partition(np.full(rows, width))


class RerunSink:
    """Writes telemetry batches into `recording` (already connected or saving)."""

    def __init__(self, recording: rr.RecordingStream, *, scene: SceneGeometry | None = None):
        self.rec = recording
        self._scene = scene
        self._last_state: str | None = None
        self._last_faults = 0
        self._log_static()

    def _log_static(self) -> None:
        rec = self.rec
        for entity in JOINT_ENTITIES:
            rec.log(entity, rr.SeriesLines(names=list(JOINT_NAMES)), static=True)
        rec.log("base/velocity/command", rr.SeriesLines(names=["vx cmd", "vy cmd", "wz cmd"]), static=True)
        rec.log("base/velocity/measured", rr.SeriesLines(names=["vx", "vy", "wz"]), static=True)
        rec.log("base/gravity", rr.SeriesLines(names=["gx", "gy", "gz"]), static=True)
        rec.log("loop/timing_us", rr.SeriesLines(names=["period error", "tick compute", "inference"]), static=True)
        rec.log("state/code", rr.TextDocument(
            "state/code: " + ", ".join(f"{k} = {name}" for name, k in STATE_CODES.items())), static=True)
        if self._scene is not None:
            rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            rec.log("world/floor", rr.Boxes3D(half_sizes=[[2.0, 2.0, 0.002]], centers=[[0.0, 0.0, -0.002]],
                                              colors=[[140, 140, 128, 255]], fill_mode=_SOLID), static=True)

    # ---------------------------------------------------------------------------------- write
    def write(self, batch: Batch) -> None:
        if batch.ticks:
            self._write_ticks(batch)
        if batch.battery:
            self._write_battery(batch)
        if batch.truth:
            self._write_truth(batch)
        if batch.scene is not None:
            self._write_scene(batch.scene, batch.scene_wall_ns)

    @staticmethod
    def _indexes(t_loop: np.ndarray | None, wall_ns: np.ndarray) -> list[rr.TimeColumn]:
        idx = [rr.TimeColumn(WALL_TIME, timestamp=np.asarray(wall_ns, dtype=np.int64).astype("datetime64[ns]"))]
        if t_loop is not None:
            idx.insert(0, rr.TimeColumn(LOOP_TIME, duration=np.asarray(t_loop, dtype=np.float64)))
        return idx

    def _send(self, entity: str, idx: list[rr.TimeColumn], columns) -> None:
        self.rec.send_columns(entity, indexes=idx, columns=columns)
        # Let a waiting control thread take the GIL now rather than after the 5 ms switch interval.
        time.sleep(0)

    def _write_ticks(self, batch: Batch) -> None:
        rec, ticks = self.rec, batch.ticks
        t = np.array([r.t for r in ticks])
        idx = self._indexes(t, batch.tick_wall_ns)
        for entity, field in JOINT_ENTITIES.items():
            self._send(entity, idx, _multi(np.stack([getattr(r, field) for r in ticks])))
        self._send("base/velocity/command", idx, _multi(np.stack([r.command for r in ticks])))
        self._send("base/gravity", idx, _multi(np.stack([r.gravity for r in ticks])))
        self._send("base/tilt_deg", idx, rr.Scalars.columns(scalars=np.degrees([r.tilt_rad for r in ticks])))
        self._send("loop/timing_us", idx,
                   _multi(np.array([[r.period_err_us, r.compute_us, r.inference_us] for r in ticks], dtype=float)))
        self._send("loop/faults", idx, rr.Scalars.columns(scalars=np.array([r.faults for r in ticks], dtype=float)))
        self._send("state/code", idx, rr.Scalars.columns(scalars=[float(STATE_CODES.get(r.state, -1)) for r in ticks]))
        self._send("telemetry/dropped", idx, rr.Scalars.columns(scalars=np.full(len(ticks), float(batch.dropped))))
        for r, wall in zip(ticks, batch.tick_wall_ns):
            if r.state != self._last_state or r.faults != self._last_faults:
                rec.set_time(LOOP_TIME, duration=r.t)
                rec.set_time(WALL_TIME, timestamp=np.datetime64(int(wall), "ns"))
                if r.state != self._last_state:
                    rec.log("state/log", rr.TextLog(f"{self._last_state or 'start'} → {r.state}", level="INFO"))
                if r.faults != self._last_faults:
                    rec.log("state/log", rr.TextLog(f"fault count {self._last_faults} → {r.faults}", level="WARN"))
                self._last_state, self._last_faults = r.state, r.faults

    def _points(self, points) -> list[tuple[list[rr.TimeColumn], list]]:
        """Rows split into those with a loop time and those before the first tick (wall time only)."""
        groups = []
        with_loop = [p for p in points if p.t_loop_s is not None]
        without = [p for p in points if p.t_loop_s is None]
        if with_loop:
            groups.append((self._indexes(np.array([p.t_loop_s for p in with_loop]),
                                         np.array([p.wall_ns for p in with_loop])), with_loop))
        if without:
            groups.append((self._indexes(None, np.array([p.wall_ns for p in without])), without))
        return groups

    def _write_battery(self, batch: Batch) -> None:
        for idx, rows in self._points(batch.battery):
            for entity, field in (("battery/power_w", "power_w"), ("battery/voltage_v", "voltage_v"),
                                  ("battery/current_a", "current_a"), ("battery/soc_pct", "soc_pct")):
                self._send(entity, idx, rr.Scalars.columns(scalars=np.array([getattr(p, field) for p in rows])))

    def _write_truth(self, batch: Batch) -> None:
        for idx, rows in self._points(batch.truth):
            self._send("base/velocity/measured", idx, _multi(np.stack([p.twist_heading for p in rows])))

    def _write_scene(self, pose: ScenePose, wall_ns: int) -> None:
        rec, shapes = self.rec, self._scene.shapes
        rec.set_time(LOOP_TIME, duration=pose.t_s)
        rec.set_time(WALL_TIME, timestamp=np.datetime64(int(wall_ns), "ns"))
        caps = shapes["capsules"]
        if caps.geom_ids.size:
            rec.log("world/capsules", rr.Capsules3D(
                lengths=2.0 * caps.size[:, 1], radii=caps.size[:, 0],
                translations=capsule_base(pose.centers_m["capsules"], pose.rotations["capsules"], caps.size[:, 1]),
                quaternions=pose.quats_xyzw["capsules"], colors=caps.rgba_u8, fill_mode=_SOLID))
            time.sleep(0)
        spheres = shapes["spheres"]
        if spheres.geom_ids.size:
            rec.log("world/spheres", rr.Ellipsoids3D(
                half_sizes=np.repeat(spheres.size[:, :1], 3, axis=1), centers=pose.centers_m["spheres"],
                colors=spheres.rgba_u8, fill_mode=_SOLID))
            time.sleep(0)
        boxes = shapes["boxes"]
        if boxes.geom_ids.size:
            rec.log("world/boxes", rr.Boxes3D(
                half_sizes=boxes.size, centers=pose.centers_m["boxes"], quaternions=pose.quats_xyzw["boxes"],
                colors=boxes.rgba_u8, fill_mode=_SOLID))
            time.sleep(0)
        cyl = shapes["cylinders"]
        if cyl.geom_ids.size:
            rec.log("world/cylinders", rr.Cylinders3D(
                lengths=2.0 * cyl.size[:, 1], radii=cyl.size[:, 0], centers=pose.centers_m["cylinders"],
                quaternions=pose.quats_xyzw["cylinders"], colors=cyl.rgba_u8, fill_mode=_SOLID))

    # ---------------------------------------------------------------------------------- close
    def close(self, timeout_s: float) -> None:
        """Flush what Rerun buffers (bounded by `timeout_s`), then disconnect (finishes an .rrd)."""
        try:
            self.rec.flush(timeout_sec=timeout_s)
        except RuntimeError as exc:  # raised when the flush timed out (e.g. the viewer went away)
            log.warning("telemetry: Rerun flush incomplete: %s", exc)
        finally:
            self.rec.disconnect()
