"""Telemetry off the control thread: a bounded hand-off, one worker, a sink that may be slow.

The control loop calls `Telemetry.submit(record)` synchronously every 50 Hz tick, and transport
listeners call `on_bms` / `on_truth` from receive threads. None of them may ever wait for the
viewer, the disk or the network, so each only appends a reference to a deque — no lock is shared
with the worker (a `queue.Queue` would make the control thread take the same mutex the worker
holds, and a worker preempted while holding it would stall the tick until it runs again). When
`queue_size` items are waiting the new item is dropped and counted per producer (each counter
has exactly one writing thread, so no increment is lost).

One worker thread wakes every `batch_interval_s` (0.1 s), takes everything waiting, decodes the
BMS and truth bytes, poses the 3D scene at `scene_rate_hz` (loop time) and hands one `Batch` to
the sink. Batching turns ~30 Rerun calls per tick into at most ~30 `send_columns` calls per batch
(a file holds them longer, see columns.py), so the worker's cost hardly grows with the tick rate.
An exception in the sink is logged (rate-limited) and counted; it never reaches the loop.

Time. Ticks carry the loop's time `t` (real time since start, or simulated time in lockstep)
and are stamped with the monotonic clock when submitted; BMS and truth carry their receive time.
Everything is logged on `wall_time` (monotonic → UTC, one offset taken at start), and on
`loop_time` too: ticks exactly, BMS and truth by the offset between the latest tick's stamp and
its loop time (exact in real time; in lockstep within one tick); those that arrive before the
first tick wait for it and get negative loop times.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from firmware_msgs.bms import power_from_bms
from firmware_msgs.codec import BMSSTATE, TRUTH, WireFormatError
from g1runtime.runtime.loop_types import TickRecord
from g1runtime.transport.base import Sample

if TYPE_CHECKING:  # MuJoCo and Rerun are loaded only by a process that draws the scene / logs telemetry
    from g1runtime.telemetry.live import LiveOutput
    from g1runtime.telemetry.scene import SceneGeometry, ScenePose
    from g1runtime.telemetry.viewer import ViewerProcess

log = logging.getLogger(__name__)

_TICK, _BMS, _TRUTH = 0, 1, 2


@dataclass(frozen=True, kw_only=True)
class TelemetryConfig:
    """How the hand-off and the worker behave."""

    queue_size: int = 1024
    """Items (ticks + BMS + truth) that may wait for the worker; ~9 s of a 50 Hz loop with 50 Hz truth."""
    batch_interval_s: float = 0.1
    """The worker hands a batch to the sink at most this often (the viewer lags by about this).
    Each batch costs ~2 ms of CPU whatever its size up to ~50 ticks (`g1bench telemetry`)."""
    scene_rate_hz: float = 10.0
    """3D scene updates per second of loop time (mirror only)."""
    close_timeout_s: float = 5.0
    """`close()` waits this long for the worker to drain, then this long for the sink to flush."""
    discharge_sign: int = 1
    """Battery current sign convention (see firmware_msgs.bms)."""

    def __post_init__(self) -> None:
        if self.queue_size < 1:
            raise ValueError(f"TelemetryConfig.queue_size={self.queue_size}; expected >= 1")
        if not (math.isfinite(self.batch_interval_s) and 0.0 < self.batch_interval_s <= 1.0):
            raise ValueError(f"TelemetryConfig.batch_interval_s={self.batch_interval_s}; expected (0, 1] s")
        if not (math.isfinite(self.scene_rate_hz) and 0.0 < self.scene_rate_hz <= 60.0):
            raise ValueError(f"TelemetryConfig.scene_rate_hz={self.scene_rate_hz}; expected (0, 60] Hz")
        if not self.close_timeout_s > 0:
            raise ValueError(f"TelemetryConfig.close_timeout_s={self.close_timeout_s}; expected > 0")
        if self.discharge_sign not in (1, -1):
            raise ValueError(f"TelemetryConfig.discharge_sign={self.discharge_sign}; expected 1 or -1")


@dataclass(frozen=True, kw_only=True, slots=True)
class BatteryPoint:
    """One decoded BmsState_."""

    wall_ns: int
    t_loop_s: float | None
    """None before the first tick."""
    voltage_v: float
    current_a: float
    power_w: float
    """Positive while discharging."""
    soc_pct: float


@dataclass(frozen=True, kw_only=True, slots=True)
class TruthPoint:
    """What telemetry uses of one mirror Truth_."""

    wall_ns: int
    t_loop_s: float | None
    sim_time_s: float
    twist_heading: np.ndarray
    """(3,) measured [vx, vy, wz] in the pelvis heading frame, comparable to the command."""
    pelvis_pos_m: np.ndarray
    pelvis_quat_wxyz: np.ndarray
    chair_pos_m: np.ndarray
    chair_quat_wxyz: np.ndarray
    seat_hinge_rad: float


@dataclass(frozen=True, kw_only=True)
class Batch:
    """Everything the worker took in one wake-up, in arrival order per kind."""

    ticks: tuple[TickRecord, ...]
    tick_wall_ns: np.ndarray
    """(len(ticks),) int64, UTC ns of each submit."""
    battery: tuple[BatteryPoint, ...]
    truth: tuple[TruthPoint, ...]
    scene: ScenePose | None
    scene_wall_ns: int
    dropped: int
    """Items dropped so far (all producers)."""


class TelemetrySink(Protocol):
    """Where batches go (RerunSink; tests pass fakes)."""

    def write(self, batch: Batch) -> None:
        """Log one batch. May be slow; runs on the worker thread only."""
        ...

    def close(self, timeout_s: float) -> None:
        """Flush and release; called once, after the worker has stopped."""
        ...


class Telemetry:
    """The hook, the listeners and the worker. `submit` is the loop hook; `close()` flushes and stops.

    With `sink=None` (spec "off") nothing is started and every entry point returns at once.
    """

    def __init__(
        self,
        sink: TelemetrySink | None,
        *,
        config: TelemetryConfig = TelemetryConfig(),
        scene: SceneGeometry | None = None,
        live: LiveOutput | None = None,
        description: str = "",
    ):
        self.config = config
        self.description = description or ("off" if sink is None else type(sink).__name__)
        self._live = live
        """What holds the viewer this telemetry started (live.LiveOutput: `.viewer`), or None."""
        self._sink = sink
        self._scene = scene
        self._items: collections.deque = collections.deque()
        self._limit = config.queue_size
        self._stop = threading.Event()
        self._closed = sink is None
        # One writer thread per counter.
        self.submitted = 0
        self._dropped_ticks = 0
        self._dropped_bms = 0
        self._dropped_truth = 0
        self.logged_ticks = 0
        self.batches = 0
        self.errors = 0
        self.malformed = 0
        self.max_backlog = 0
        # Worker state.
        self._wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self._loop_offset_ns: int | None = None
        self._early: list = []
        self._last_tick: TickRecord | None = None
        self._last_tick_wall_ns = 0
        self._last_truth: TruthPoint | None = None
        self._next_scene_t = -math.inf
        self._thread: threading.Thread | None = None
        if sink is not None:
            self._thread = threading.Thread(target=self._run, args=(sink,), name="telemetry", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ producers (never block)
    def submit(self, record: TickRecord) -> None:
        """Control-loop hook: hand the tick to the worker, or drop and count it. Never blocks."""
        if self._closed:
            return
        self.submitted += 1
        if len(self._items) >= self._limit:
            self._dropped_ticks += 1
            return
        self._items.append((_TICK, record, time.monotonic_ns()))

    def on_bms(self, sample: Sample) -> None:
        """Transport listener for rt/lf/bmsstate."""
        if self._closed:
            return
        if len(self._items) >= self._limit:
            self._dropped_bms += 1
            return
        self._items.append((_BMS, sample.data, sample.t_recv_ns))

    def on_truth(self, sample: Sample) -> None:
        """Transport listener for sim/truth (the mirror only)."""
        if self._closed:
            return
        if len(self._items) >= self._limit:
            self._dropped_truth += 1
            return
        self._items.append((_TRUTH, sample.data, sample.t_recv_ns))

    @property
    def dropped(self) -> int:
        """Items dropped because the worker (or the sink behind it) fell behind."""
        return self._dropped_ticks + self._dropped_bms + self._dropped_truth

    @property
    def enabled(self) -> bool:
        return self._sink is not None

    @property
    def viewer(self) -> ViewerProcess | None:
        """The viewer process in use (live mode; a fallback may have replaced the first), or None."""
        return None if self._live is None else self._live.viewer

    @property
    def viewer_url(self) -> str | None:
        """Where to look (web viewer URL, or the native viewer's gRPC URL); None if no viewer."""
        return None if self.viewer is None else self.viewer.url

    def stats(self) -> dict:
        """Counters for a run summary."""
        return {
            "telemetry": self.description,
            "submitted_ticks": self.submitted,
            "logged_ticks": self.logged_ticks,
            "dropped": {"ticks": self._dropped_ticks, "bms": self._dropped_bms, "truth": self._dropped_truth},
            "max_backlog": self.max_backlog,
            "sink_errors": self.errors,
            "malformed": self.malformed,
            "viewer_replacements": getattr(self._live, "replacements", 0),
        }

    # ------------------------------------------------------------------------------ the worker
    def _run(self, sink: TelemetrySink) -> None:
        interval = self.config.batch_interval_s
        while True:
            stopping = self._stop.is_set()
            items = self._take()
            if items or (stopping and self._early):
                self._handle(items, sink)
            if stopping and not self._items:
                return
            if not stopping:  # one batch per interval, also when items keep coming (few, long sends)
                self._stop.wait(interval)

    def _take(self) -> list:
        items = []
        pop = self._items.popleft
        try:
            while True:
                items.append(pop())
        except IndexError:
            pass
        if len(items) > self.max_backlog:
            self.max_backlog = len(items)
        return items

    def _handle(self, items: list, sink: TelemetrySink) -> None:
        if self._loop_offset_ns is None:
            # BMS and truth before the loop's first tick wait for it, so they get a loop time too
            # (negative: before the start) rather than a wall-time-only chunk of their own.
            first = next((it for it in items if it[0] == _TICK), None)
            if first is None and not self._stop.is_set() and len(self._early) + len(items) <= self._limit:
                self._early.extend(items)
                return
            if first is not None:
                self._loop_offset_ns = first[2] - int(round(first[1].t * 1e9))
            items, self._early = self._early + items, []
        ticks: list[TickRecord] = []
        tick_wall: list[int] = []
        battery: list[BatteryPoint] = []
        truth: list[TruthPoint] = []
        for kind, payload, mono_ns in items:
            wall_ns = mono_ns + self._wall_offset_ns
            if kind == _TICK:
                ticks.append(payload)
                tick_wall.append(wall_ns)
                self._loop_offset_ns = mono_ns - int(round(payload.t * 1e9))
                self._last_tick, self._last_tick_wall_ns = payload, wall_ns
                continue
            t_loop = None if self._loop_offset_ns is None else (mono_ns - self._loop_offset_ns) / 1e9
            try:
                if kind == _BMS:
                    battery.append(self._battery_point(payload, wall_ns, t_loop))
                else:
                    self._last_truth = self._truth_point(payload, wall_ns, t_loop)
                    truth.append(self._last_truth)
            except WireFormatError as exc:
                self.malformed += 1
                if self.malformed in (1, 10, 100) or self.malformed % 1000 == 0:
                    log.warning("telemetry: dropped a malformed sample (%d so far): %s", self.malformed, exc)
        scene = self._scene_pose()
        batch = Batch(
            ticks=tuple(ticks),
            tick_wall_ns=np.array(tick_wall, dtype=np.int64),
            battery=tuple(battery),
            truth=tuple(truth),
            scene=scene,
            scene_wall_ns=self._last_tick_wall_ns,
            dropped=self.dropped,
        )
        try:
            sink.write(batch)
        except Exception:  # the sink's failure must never reach the control loop
            self.errors += 1
            if self.errors in (1, 10, 100) or self.errors % 1000 == 0:
                log.exception("telemetry sink failed (%d times so far); the control loop is unaffected", self.errors)
            return
        self.batches += 1
        self.logged_ticks += len(ticks)

    def _battery_point(self, data: bytes, wall_ns: int, t_loop: float | None) -> BatteryPoint:
        rec = BMSSTATE.decode(data)
        volts, amps, watts = power_from_bms(rec, discharge_sign=self.config.discharge_sign)
        return BatteryPoint(
            wall_ns=wall_ns, t_loop_s=t_loop, voltage_v=volts, current_a=amps, power_w=watts, soc_pct=float(rec["soc"])
        )

    @staticmethod
    def _truth_point(data: bytes, wall_ns: int, t_loop: float | None) -> TruthPoint:
        rec = TRUTH.decode(data)
        f64 = np.float64
        return TruthPoint(
            wall_ns=wall_ns,
            t_loop_s=t_loop,
            sim_time_s=float(rec["time_s"]),
            twist_heading=rec["pelvis_twist_heading"].astype(f64),
            pelvis_pos_m=rec["pelvis_pos_m"].astype(f64),
            pelvis_quat_wxyz=rec["pelvis_quat_wxyz"].astype(f64),
            chair_pos_m=rec["chair_pos_m"].astype(f64),
            chair_quat_wxyz=rec["chair_quat_wxyz"].astype(f64),
            seat_hinge_rad=float(rec["seat_hinge_rad"]),
        )

    def _scene_pose(self) -> ScenePose | None:
        tick, truth = self._last_tick, self._last_truth
        if self._scene is None or tick is None or truth is None or tick.t < self._next_scene_t:
            return None
        self._next_scene_t = tick.t + 1.0 / self.config.scene_rate_hz
        return self._scene.pose(
            t_s=tick.t,
            q_motor_rad=tick.q,
            pelvis_pos_m=truth.pelvis_pos_m,
            pelvis_quat_wxyz=truth.pelvis_quat_wxyz,
            chair_pos_m=truth.chair_pos_m,
            chair_quat_wxyz=truth.chair_quat_wxyz,
            seat_hinge_rad=truth.seat_hinge_rad,
        )

    # ------------------------------------------------------------------------------- closing
    def close(self) -> None:
        """Stop taking items, let the worker log what is waiting, flush the sink. Idempotent."""
        sink = self._sink
        if self._thread is None or sink is None or self._stop.is_set():  # no worker: nothing to flush
            self._closed = True
            return
        self._closed = True
        self._stop.set()
        timeout = self.config.close_timeout_s
        self._thread.join(timeout)
        try:
            if self._thread.is_alive():
                log.warning(
                    "telemetry worker still busy after %.1f s (the sink is stalled); %d items not logged",
                    timeout,
                    len(self._items),
                )
            else:
                try:
                    sink.close(timeout)
                except Exception:
                    log.exception("telemetry sink did not close cleanly")
        finally:
            if self.viewer is not None:
                self.viewer.close()
        if self.dropped:
            log.warning(
                "telemetry dropped %d items (ticks %d, bms %d, truth %d): the sink fell behind",
                self.dropped,
                self._dropped_ticks,
                self._dropped_bms,
                self._dropped_truth,
            )

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
