"""What telemetry costs: the hook on the control thread, the worker's throughput, Rerun call styles.

Prints, never asserts (timings on a shared VM are noisy). All Rerun output goes to a temporary
.rrd file (the same encoder and batcher a live viewer connection uses, without a socket).

    g1bench telemetry [--n 20000] [--loop-s 10]
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rerun as rr

from firmware_msgs.codec import IMUSTATE, LOWSTATE, decode_lowcmd
from g1runtime.bench.timing import percentiles_us, single_calls_ns
from g1runtime.commandline.options import CliParser
from g1runtime.runtime.loop import TickRecord
from g1runtime.sim.model import SEATED
from g1runtime.telemetry import Telemetry, TelemetryConfig
from g1runtime.telemetry.rerun_sink import RerunSink
from g1runtime.telemetry.scene import SceneGeometry


def record(t: float) -> TickRecord:
    q = SEATED.joint_array()
    return TickRecord(
        t=t,
        state="POLICY",
        q=q,
        dq=np.zeros(29),
        tau_est=np.zeros(29),
        q_target=q,
        command=np.zeros(3),
        gravity=np.array([0.0, 0.0, -1.0]),
        tilt_rad=0.01,
        period_err_us=5.0,
        compute_us=300.0,
        inference_us=80.0,
        faults=0,
    )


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


def _hook_us(fn, n: int) -> tuple[float, float, float]:
    """(mean, p50, p99) µs of `fn()` timed one call at a time: the hook's jitter on the control thread."""
    samples = single_calls_ns(fn, n)
    p = percentiles_us(samples)
    return float(samples.mean()) / 1e3, p["p50"], p["p99"]


def bench_hook(n: int) -> None:
    rec = record(0.0)
    tel = Telemetry(NullSink(), config=TelemetryConfig(queue_size=n + 10))
    mean, p50, p99 = _hook_us(lambda: tel.submit(rec), n)
    tel.close()
    print(f"hook (submit) into a free queue:    mean {mean:.2f} µs, p50 {p50:.2f}, p99 {p99:.2f}")
    stalled = StalledSink()
    tel = Telemetry(stalled, config=TelemetryConfig(queue_size=64))
    mean, p50, p99 = _hook_us(lambda: tel.submit(rec), n)
    print(
        f"hook with the sink stalled (drops): mean {mean:.2f} µs, p50 {p50:.2f}, p99 {p99:.2f}  "
        f"(dropped {tel.dropped} of {tel.submitted})"
    )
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
    print(
        f"worker throughput (RerunSink → .rrd): {n / dt:,.0f} ticks/s ({dt / n * 1e6:.1f} µs per tick, "
        f"{tel.batches} batches, largest {tel.max_backlog})"
    )

    # At 50 Hz with a 50 ms batch interval a batch holds ~2.5 ticks: the worker's real per-tick cost.
    stream = rr.RecordingStream("bench_small_batches")
    stream.save(tmp / "small.rrd")
    sink = RerunSink(stream)
    from g1runtime.telemetry.pipeline import Batch

    for size in (1, 3, 5, 50):
        batch = Batch(
            ticks=tuple(recs[:size]),
            tick_wall_ns=np.full(size, time.time_ns(), dtype=np.int64),
            battery=(),
            truth=(),
            scene=None,
            scene_wall_ns=0,
            dropped=0,
        )
        for _ in range(10):  # warm-up
            sink.write(batch)
        stream.flush()
        reps = max(40, 1000 // size)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(reps):
            sink.write(batch)
        stream.flush()  # Rerun encodes and writes on its own threads: count their CPU too
        dt, cpu = (time.perf_counter() - t0) / reps, (time.process_time() - c0) / reps
        print(
            f"  RerunSink.write, batch of {size:2d} ticks: {dt * 1e3:.2f} ms wall, {cpu * 1e3:.2f} ms CPU per batch "
            f"({cpu / size * 1e6:.0f} µs CPU per tick)"
        )
    sink.close(5.0)


def bench_scene(tmp: Path) -> None:
    scene = SceneGeometry()
    q = SEATED.joint_array()
    reps = 300
    t0 = time.perf_counter()
    for _ in range(reps):
        pose = scene.pose(
            t_s=0.0,
            q_motor_rad=q,
            pelvis_pos_m=np.array([-0.06, 0, 0.45]),
            pelvis_quat_wxyz=np.array([1.0, 0, 0, 0]),
            chair_pos_m=np.zeros(3),
            chair_quat_wxyz=np.array([1.0, 0, 0, 0]),
            seat_hinge_rad=0.0,
        )
    dt_pose = (time.perf_counter() - t0) / reps
    stream = rr.RecordingStream("bench_scene")
    stream.save(tmp / "scene.rrd")
    sink = RerunSink(stream, scene=scene)
    t0 = time.perf_counter()
    for _ in range(reps):
        sink._write_scene(pose, time.time_ns())  # type: ignore[attr-defined]
    dt_log = (time.perf_counter() - t0) / reps
    sink.close(5.0)
    n_geoms = sum(s.geom_ids.size for s in scene.shapes.values())
    print(
        f"3D scene ({n_geoms} primitives): pose {dt_pose * 1e6:.0f} µs + log {dt_log * 1e6:.0f} µs per frame "
        f"(10 Hz: {(dt_pose + dt_log) * 10 * 100:.2f} % of a core)"
    )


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
    for _ in range(ticks // chunk):
        stream.send_columns(
            "columns/q",
            indexes=[rr.TimeColumn("loop_time", duration=0.02 * np.arange(chunk))],
            columns=rr.Scalars.columns(scalars=values.reshape(-1)).partition(np.full(chunk, 29)),
        )
    columns = (time.perf_counter() - t0) / ticks
    stream.flush()
    print("one (29,) signal per tick:")
    print(f"  29 × rr.log(Scalars(x))        {per_scalar * 1e6:7.1f} µs per tick")
    print(f"  1 × rr.log(Scalars(29))        {batched * 1e6:7.1f} µs per tick")
    print(f"  send_columns, {chunk} ticks/call   {columns * 1e6:7.1f} µs per tick")


class _EchoRobot:
    """The cheapest robot a loop can run against: each LowCmd_ answered by one LowState_ (+ torso IMU),
    joints with kp > 0 moved half-way to their target, upright, no faults. Keeps the loop's numbers
    free of physics so the telemetry hook is what differs between the runs."""

    def __init__(self, bus) -> None:
        from g1runtime.transport.base import Role, Topic

        self._topic = Topic
        self.endpoint = bus.endpoint(Role.ROBOT)
        self.q = np.zeros(29)
        self._state = LOWSTATE.new()
        self._state["mode_machine"] = 5
        self._state["imu_state"]["quaternion"] = (1.0, 0.0, 0.0, 0.0)
        self._imu = IMUSTATE.new()
        self._imu["quaternion"] = (1.0, 0.0, 0.0, 0.0)
        self.endpoint.add_listener(Topic.LOWCMD, self._on_command)

    def _on_command(self, sample) -> None:
        motors = decode_lowcmd(sample.data)["motor_cmd"]
        kp, q_des = motors["kp"][:29], motors["q"][:29].astype(np.float64)
        self.q = np.where(kp > 0, self.q + 0.5 * (q_des - self.q), self.q)
        self.publish()

    def publish(self) -> None:
        self._state["tick"] += 1
        self._state["motor_state"]["q"][:29] = self.q
        self.endpoint.publish(self._topic.SECONDARY_IMU, IMUSTATE.encode(self._imu))
        self.endpoint.publish(self._topic.LOWSTATE, LOWSTATE.encode(self._state))


def bench_loop(seconds: float, tmp: Path) -> None:
    """A real-time 50 Hz ControlLoop against an in-memory robot, without and with Rerun telemetry."""
    from g1runtime.policy import DEFAULT_POLICY, load_policy
    from g1runtime.runtime.commands import FixedCommand
    from g1runtime.runtime.loop import ControlLoop, LoopConfig
    from g1runtime.transport.base import Role
    from g1runtime.transport.inproc import InprocBus

    policy = load_policy(DEFAULT_POLICY)
    for label in ("no hook", "Rerun telemetry (save)"):
        bus = InprocBus()
        robot = _EchoRobot(bus)
        tel = None
        hooks: tuple = ()
        if label != "no hook":
            stream = rr.RecordingStream("bench_loop")
            stream.save(tmp / "loop.rrd")
            tel = Telemetry(RerunSink(stream))
            hooks = (tel.submit,)
        loop = ControlLoop(
            transport=bus.endpoint(Role.CONTROLLER),
            policy=policy,
            commands=FixedCommand((0, 0, 0)),
            hooks=hooks,
            config=LoopConfig(autostart=True, duration_s=seconds),
        )
        robot.publish()
        loop.run()
        s = loop.summary()
        extra = ""
        if tel is not None:
            tel.close()
            extra = f", telemetry logged {tel.logged_ticks}/{tel.submitted} ticks, dropped {tel.dropped}"
        lp = s["loop"]
        print(
            f"real-time loop, {label:22s}: period error p50 {lp['period_err_p50_us']} µs, p99 "
            f"{lp['period_err_p99_us']} µs, max {lp['period_err_max_us']} µs; tick compute p99 "
            f"{s['tick_compute_us']['p99']} µs; missed {lp['missed_deadlines']}{extra}"
        )


def main(argv: list[str] | None = None) -> int:
    ap = CliParser(prog="g1bench telemetry", description=__doc__)
    ap.add_argument("--n", type=int, default=20000, help="records for the hook and worker benchmarks")
    ap.add_argument("--loop-s", type=float, default=10.0, help="seconds of each real-time loop run (0: skip)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_telemetry_") as tmp_name:
        tmp = Path(tmp_name)
        bench_hook(args.n)
        bench_worker(min(args.n, 5000), tmp)
        bench_scene(tmp)
        bench_rerun_styles(tmp)
        if args.loop_s > 0:
            bench_loop(args.loop_s, tmp)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
