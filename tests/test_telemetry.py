"""Telemetry: never blocks the loop, drops and counts overflow, writes .rrd files Rerun reads back."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from g1runtime.policy import DEFAULT_POLICY, load_policy
from g1runtime.runtime.commands import FixedCommand
from g1runtime.runtime.loop import ControlLoop, LoopConfig
from g1runtime.runtime.state_machine import StateMachineConfig
from g1runtime.telemetry import Telemetry, TelemetryConfig, open_telemetry, parse_spec
from g1runtime.transport.base import Role, Topic
from g1runtime.transport.inproc import InprocBus
from tests.support.fake_robot import FakeRobot
from tests.support.telemetry_samples import bms_sample, listening_addresses_of, record, truth_bytes


class StalledSink:
    """A sink whose write blocks until released (a viewer that stopped reading, a full disk)."""

    def __init__(self):
        self.entered = threading.Event()
        self.release = threading.Event()
        self.batches = []
        self.closed = False

    def write(self, batch):
        self.batches.append(batch)
        self.entered.set()
        assert self.release.wait(30.0), "the test never released the sink"

    def close(self, timeout_s):
        self.closed = True


class FailingSink:
    def __init__(self):
        self.calls = 0

    def write(self, batch):
        self.calls += 1
        raise ConnectionError("viewer went away")

    def close(self, timeout_s):
        pass


def test_submit_never_blocks_on_a_stalled_sink_and_counts_what_it_drops():
    sink = StalledSink()
    tel = Telemetry(sink, config=TelemetryConfig(queue_size=64, batch_interval_s=0.01))
    tel.submit(record(0.0))
    assert sink.entered.wait(10.0)  # the worker now sits in the sink's write
    burst = 5000
    for k in range(burst):  # far faster than 50 Hz; every call must return
        tel.submit(record(0.02 * (k + 1)))
    assert tel.submitted == burst + 1
    assert tel.dropped == burst - 64  # the hand-off holds 64, the rest is dropped and counted
    for k in range(10):
        tel.on_bms(bms_sample(k))  # the listeners drop too, never wait
    assert tel.dropped == burst - 64 + 10 and tel.stats()["dropped"]["bms"] == 10
    sink.release.set()
    tel.close()
    assert sink.closed and tel.errors == 0
    assert tel.logged_ticks + tel.stats()["dropped"]["ticks"] == burst + 1
    assert tel.logged_ticks == 1 + 64


def test_a_50hz_loop_runs_to_its_end_with_a_stalled_sink():
    bus = InprocBus()
    robot = FakeRobot(bus)
    sink = StalledSink()
    tel = Telemetry(sink, config=TelemetryConfig(queue_size=16, batch_interval_s=0.01))
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand((0.0, 0.0, 0.0)),
        hooks=(tel.submit,),
        config=LoopConfig(
            lockstep=True,
            lockstep_timeout_s=0.05,
            autostart=True,
            duration_s=3.0,
            state_machine=StateMachineConfig(ramp_s=1.0, blend_s=0.2, stop_hold_s=0.2, damping_exit_s=0.2),
        ),
    )
    robot.publish()
    loop.run()
    s = loop.summary()
    assert s["final_state"] == "EXIT" and s["faults"] == []
    assert sink.entered.is_set()
    taken = len(sink.batches[0].ticks)  # what the worker took before the sink stalled
    assert tel.dropped == loop.ticks - taken - 16
    sink.release.set()
    tel.close()


def test_a_failing_sink_is_counted_and_never_reaches_the_caller():
    sink = FailingSink()
    tel = Telemetry(sink, config=TelemetryConfig(batch_interval_s=0.01))
    for k in range(20):
        tel.submit(record(0.02 * k))
    tel.close()
    assert tel.errors == sink.calls >= 1 and tel.logged_ticks == 0


def test_off_starts_nothing():
    tel = open_telemetry("off")
    tel.submit(record(0.0))
    tel.on_bms(bms_sample(1))
    assert not tel.enabled and tel.dropped == 0 and tel.viewer_url is None
    tel.close()


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("live", ("live", None, None)),
        ("live:web", ("live", None, True)),
        ("off", ("off", None, None)),
        ("save:runs/a.rrd", ("save", Path("runs/a.rrd"), None)),
        ("live+save:runs/a.rrd", ("live+save", Path("runs/a.rrd"), None)),
    ],
)
def test_specs_parse(spec, expected):
    p = parse_spec(spec)
    assert (p.mode, p.path, p.web) == expected


@pytest.mark.parametrize(
    "spec", ["", "on", "save:", "save:x.txt", "live:tv", "off:now", "live+save:", "live+save:a.txt"]
)
def test_bad_specs_say_what_is_expected(spec):
    with pytest.raises(
        ValueError,
        match=r"expected live, live:web, live:native, save:PATH\.rrd, live\+save:PATH\.rrd "
        r"or off|must end in \.rrd",
    ):
        parse_spec(spec)


def test_the_3d_scene_needs_the_mirror_truth(tmp_path):
    bus = InprocBus()
    with pytest.raises(ValueError, match=r"sim_scene=True needs the mirror's sim/truth: pass monitor="):
        open_telemetry(f"save:{tmp_path / 'x.rrd'}", monitor=bus.endpoint(Role.CONTROLLER), sim_scene=True)
    assert not (tmp_path / "x.rrd").exists()


def test_save_writes_an_rrd_with_batched_joint_entities_that_rerun_reads_back(tmp_path):
    from rerun.chunk import RrdReader

    bus = InprocBus()
    monitor = bus.endpoint(Role.MONITOR)
    robot = bus.endpoint(Role.ROBOT)
    path = tmp_path / "run" / "t.rrd"
    tel = open_telemetry(f"save:{path}", monitor=monitor, sim_scene=True)
    n = 60
    for k in range(n):
        tel.submit(record(0.02 * k, state="HOLD" if k < 30 else "POLICY", faults=0 if k < 50 else 1))
        robot.publish(Topic.SIM_TRUTH, truth_bytes(0.02 * k))
        if k % 5 == 0:
            robot.publish(Topic.BMS, bms_sample(k).data)
    tel.close()
    assert tel.logged_ticks == n and tel.dropped == 0 and tel.errors == 0
    data = path.read_bytes()
    assert len(data) > 1000 and data[:4] == b"RRF2"

    store = RrdReader(path).stream().collect()
    entities = set(store.schema().entity_paths())
    assert {
        "/joints/legs/q",
        "/joints/waist/q",
        "/joints/arms/q",
        "/joints/legs/tau_est",
        "/joints/q_target",
        "/joints/dq",
        "/base/velocity/vx/command",
        "/base/velocity/vx/measured",
        "/base/velocity/wz/measured",
        "/battery/power_w",
        "/battery/soc_pct",
        "/state/machine",
        "/state/faults",
        "/state/log",
        "/loop/timing_us",
        "/world/capsules",
        "/world/boxes",
        "/world/spheres",
        "/world/chair",
        "/world/floor",
    } <= entities
    assert not any(e.startswith("/joints/legs/q/") for e in entities)  # one entity per group, not per joint
    rows, times = _column(path, "/joints/legs/q", "Scalars:scalars")
    assert len(rows) == n and all(len(r) == 12 for r in rows)
    np.testing.assert_allclose(rows[-1], record(0.0).q[:12])
    np.testing.assert_allclose(sorted(times), 0.02 * np.arange(n), atol=1e-6)
    arms, _ = _column(path, "/joints/arms/q", "Scalars:scalars")
    np.testing.assert_allclose(arms[0], record(0.0).q[15:])
    states, t_states = _column(path, "/state/machine", "StateChange:state")
    assert states == ["HOLD", "POLICY"] and t_states == pytest.approx([0.0, 0.6])
    faults, t_faults = _column(path, "/state/faults", "StateChange:state")
    assert faults == ["no faults", "1 fault"] and t_faults == pytest.approx([0.0, 1.0])
    measured, _ = _column(path, "/base/velocity/vx/measured", "Scalars:scalars")
    assert len(measured) == n and measured[0] == pytest.approx([0.25])


def _column(path, entity: str, component: str) -> tuple[list, list[float]]:
    """(values, loop times in s) of one component of one entity, over all its temporal chunks."""
    from rerun.chunk import RrdReader

    values, times = [], []
    for chunk in RrdReader(path).stream().to_chunks():
        if str(chunk.entity_path) == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            if component not in batch.schema.names:
                continue
            col = batch.column(batch.schema.get_field_index(component)).to_pylist()
            values += [v[0] if isinstance(v, list) and len(v) == 1 and isinstance(v[0], str) else v for v in col]
            loop = batch.column(batch.schema.get_field_index("loop_time")).to_numpy(zero_copy_only=False)
            times += list(loop.astype("timedelta64[ns]").astype(np.int64) / 1e9)
    return values, times


def test_live_without_a_display_serves_a_loopback_web_viewer_with_analytics_off():
    from g1runtime.telemetry.viewer import LOOPBACK

    tel = open_telemetry("live:web")
    viewer = tel.viewer
    try:
        for k in range(20):
            tel.submit(record(0.02 * k))
        pid = viewer.process.pid
        listening = listening_addresses_of(pid)
        assert listening and all(addr == LOOPBACK for addr, _ in listening), listening
        assert {viewer.grpc_port, viewer.web_port} <= {port for _, port in listening}
        env = dict(kv.split("=", 1) for kv in Path(f"/proc/{pid}/environ").read_text().split("\0") if "=" in kv)
        config = Path(env["XDG_CONFIG_HOME"]) / "rerun" / "analytics.json"
        assert '"analytics_enabled": false' in config.read_text()
        assert tel.viewer_url.startswith(f"http://127.0.0.1:{viewer.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A")
    finally:
        tel.close()
    assert tel.errors == 0 and tel.logged_ticks == 20
    assert viewer.process.poll() is not None and not viewer.workdir.exists()
