#!/usr/bin/env python3
"""What telemetry costs: the hook on the control thread, the worker's throughput, Rerun call styles.

Prints, never asserts (timings on a shared VM are noisy). All Rerun output goes to a temporary
.rrd file (the same encoder and batcher a live viewer connection uses, without a socket).

    python tools/bench_telemetry.py [--n 20000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rerun as rr

from g1runtime.runtime.loop import TickRecord
from g1runtime.sim.model import SEATED
from g1runtime.telemetry import Telemetry, TelemetryConfig
from g1runtime.telemetry.rerun_sink import RerunSink
from g1runtime.telemetry.scene import SceneGeometry


def record(t: float) -> TickRecord:
    q = SEATED.joint_array()
    return TickRecord(t=t, state="POLICY", q=q, dq=np.zeros(29), tau_est=np.zeros(29), q_target=q, command=np.zeros(3),
                      gravity=np.array([0.0, 0.0, -1.0]), tilt_rad=0.01, period_err_us=5.0, compute_us=300.0,
                      inference_us=80.0, faults=0)


class NullSink:
    def write(self, batch):
        pass

    def close(self, timeout_s):
        pass


class StalledSink(NullSink):
    def __init__(self):
        self.release = threading.Event()

    def write(self, batch):
        self.release.wait()


def per_call_us(fn, n: int) -> tuple[float, float, float]:
    """(mean, p50, p99) µs of `fn()` timed one call at a time (includes ~0.1 µs of timer overhead)."""
    samples = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    samples.sort()
    return statistics.fmean(samples) / 1e3, samples[n // 2] / 1e3, samples[int(n * 0.99)] / 1e3


def bench_hook(n: int) -> None:
    rec = record(0.0)
    tel = Telemetry(NullSink(), config=TelemetryConfig(queue_size=n + 10))
    mean, p50, p99 = per_call_us(lambda: tel.submit(rec), n)
    tel.close()
    print(f"hook (submit) into a free queue:    mean {mean:.2f} µs, p50 {p50:.2f}, p99 {p99:.2f}")
    stalled = StalledSink()
    tel = Telemetry(stalled, config=TelemetryConfig(queue_size=64))
    mean, p50, p99 = per_call_us(lambda: tel.submit(rec), n)
    print(f"hook with the sink stalled (drops): mean {mean:.2f} µs, p50 {p50:.2f}, p99 {p99:.2f}  "
          f"(dropped {tel.dropped} of {tel.submitted})")
    stalled.release.set()
    tel.close()


def bench_worker(n: int, tmp: Path) -> None:
    recs = [record(0.02 * k) for k in range(n)]
    stream = rr.RecordingStream("bench_worker")
    stream.save(tmp / "worker.rrd")
    tel = Telemetry(RerunSink(stream), config=TelemetryConfig(queue_size=n + 10, batch_interval_s=0.05))
    t0 = time.perf_counter()
    for r in recs:
        tel.submit(r)
    while tel.logged_ticks < n:
        time.sleep(0.005)
    dt = time.perf_counter() - t0
    tel.close()
    print(f"worker throughput (RerunSink → .rrd): {n / dt:,.0f} ticks/s ({dt / n * 1e6:.1f} µs per tick, "
          f"{tel.batches} batches, largest {tel.max_backlog})")

    # At 50 Hz with a 50 ms batch interval a batch holds ~2.5 ticks: the worker's real per-tick cost.
    stream = rr.RecordingStream("bench_small_batches")
    stream.save(tmp / "small.rrd")
    sink = RerunSink(stream)
    from g1runtime.telemetry.pipeline import Batch

    for size in (1, 3, 5, 50):
        batch = Batch(ticks=tuple(recs[:size]), tick_wall_ns=np.full(size, time.time_ns(), dtype=np.int64),
                      battery=(), truth=(), scene=None, scene_wall_ns=0, dropped=0)
        for _ in range(10):  # warm-up
            sink.write(batch)
        stream.flush()
        reps = max(40, 1000 // size)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(reps):
            sink.write(batch)
        stream.flush()  # Rerun encodes and writes on its own threads: count their CPU too
        dt, cpu = (time.perf_counter() - t0) / reps, (time.process_time() - c0) / reps
        print(f"  RerunSink.write, batch of {size:2d} ticks: {dt * 1e3:.2f} ms wall, {cpu * 1e3:.2f} ms CPU per batch "
              f"({cpu / size * 1e6:.0f} µs CPU per tick)")
    sink.close(5.0)


def bench_scene(tmp: Path) -> None:
    scene = SceneGeometry()
    q = SEATED.joint_array()
    reps = 300
    t0 = time.perf_counter()
    for _ in range(reps):
        pose = scene.pose(t_s=0.0, q_motor_rad=q, pelvis_pos_m=np.array([-0.06, 0, 0.45]),
                          pelvis_quat_wxyz=np.array([1.0, 0, 0, 0]), chair_pos_m=np.zeros(3),
                          chair_quat_wxyz=np.array([1.0, 0, 0, 0]), seat_hinge_rad=0.0)
    dt_pose = (time.perf_counter() - t0) / reps
    stream = rr.RecordingStream("bench_scene")
    stream.save(tmp / "scene.rrd")
    sink = RerunSink(stream, scene=scene)
    t0 = time.perf_counter()
    for _ in range(reps):
        sink._write_scene(pose, time.time_ns())
    dt_log = (time.perf_counter() - t0) / reps
    sink.close(5.0)
    n_geoms = sum(s.geom_ids.size for s in scene.shapes.values())
    print(f"3D scene ({n_geoms} primitives): pose {dt_pose * 1e6:.0f} µs + log {dt_log * 1e6:.0f} µs per frame "
          f"(10 Hz: {(dt_pose + dt_log) * 10 * 100:.2f} % of a core)")


def bench_rerun_styles(tmp: Path) -> None:
    stream = rr.RecordingStream("bench_styles")
    stream.save(tmp / "styles.rrd")
    q = SEATED.joint_array()
    ticks = 300
    t0 = time.perf_counter()
    for k in range(ticks):
        stream.set_time("loop_time", duration=0.02 * k)
        for j in range(29):
            stream.log(f"per_scalar/q/{j}", rr.Scalars(q[j]))
    per_scalar = (time.perf_counter() - t0) / ticks
    t0 = time.perf_counter()
    for k in range(ticks):
        stream.set_time("loop_time", duration=0.02 * k)
        stream.log("batched/q", rr.Scalars(q))
    batched = (time.perf_counter() - t0) / ticks
    chunk = 50
    values = np.tile(q, (chunk, 1))
    t0 = time.perf_counter()
    for k in range(ticks // chunk):
        stream.send_columns("columns/q", indexes=[rr.TimeColumn("loop_time", duration=0.02 * np.arange(chunk))],
                            columns=rr.Scalars.columns(scalars=values.reshape(-1)).partition(np.full(chunk, 29)))
    columns = (time.perf_counter() - t0) / ticks
    stream.flush()
    print("one (29,) signal per tick:")
    print(f"  29 × rr.log(Scalars(x))        {per_scalar * 1e6:7.1f} µs per tick")
    print(f"  1 × rr.log(Scalars(29))        {batched * 1e6:7.1f} µs per tick")
    print(f"  send_columns, {chunk} ticks/call   {columns * 1e6:7.1f} µs per tick")


def bench_loop(seconds: float, tmp: Path) -> None:
    """A real-time 50 Hz ControlLoop against an in-memory robot, without and with Rerun telemetry."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from fake_robot import FakeRobot

    from g1runtime.runtime.commands import FixedCommand
    from g1runtime.runtime.loop import ControlLoop, LoopConfig
    from g1runtime.policy import DEFAULT_POLICY, load_policy
    from g1runtime.transport.base import Role
    from g1runtime.transport.inproc import InprocBus

    policy = load_policy(DEFAULT_POLICY)
    for label in ("no hook", "Rerun telemetry (save)"):
        bus = InprocBus()
        robot = FakeRobot(bus)
        tel = None
        hooks = ()
        if label != "no hook":
            stream = rr.RecordingStream("bench_loop")
            stream.save(tmp / "loop.rrd")
            tel = Telemetry(RerunSink(stream))
            hooks = (tel.submit,)
        loop = ControlLoop(transport=bus.endpoint(Role.CONTROLLER), policy=policy, commands=FixedCommand((0, 0, 0)),
                           hooks=hooks, config=LoopConfig(autostart=True, duration_s=seconds))
        robot.publish()
        loop.run()
        s = loop.summary()
        extra = ""
        if tel is not None:
            tel.close()
            extra = f", telemetry logged {tel.logged_ticks}/{tel.submitted} ticks, dropped {tel.dropped}"
        lp = s["loop"]
        print(f"real-time loop, {label:22s}: period error p50 {lp['period_err_p50_us']} µs, p99 "
              f"{lp['period_err_p99_us']} µs, max {lp['period_err_max_us']} µs; tick compute p99 "
              f"{s['tick_compute_us']['p99']} µs; missed {lp['missed_deadlines']}{extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=20000, help="records for the hook and worker benchmarks")
    ap.add_argument("--loop-s", type=float, default=10.0, help="seconds of each real-time loop run (0: skip)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_telemetry_") as tmp:
        tmp = Path(tmp)
        bench_hook(args.n)
        bench_worker(min(args.n, 5000), tmp)
        bench_scene(tmp)
        bench_rerun_styles(tmp)
        if args.loop_s > 0:
            bench_loop(args.loop_s, tmp)


if __name__ == "__main__":
    main()
