"""Rerun recordings: a few long chunks per entity, the layout inside the file, live+save, the web fallback."""

from __future__ import annotations

import collections
import logging
import os
import signal
import time

import numpy as np
import pytest
from rerun.chunk import RrdReader

from g1runtime.telemetry import TelemetryError, open_telemetry
from g1runtime.telemetry.blueprint import TRACKED_ENTITY
from g1runtime.transport.base import Role, Topic
from g1runtime.transport.inproc import InprocBus
from tests.support.loopback import unused_display
from tests.support.telemetry_samples import bms_sample, listening_addresses_of, record, truth_bytes


def _record_run(path, seconds: float, spec: str = "save") -> None:
    """`seconds` of a 50 Hz loop with 50 Hz mirror truth and 2 Hz BMS, submitted as fast as possible."""
    bus = InprocBus()
    monitor, robot = bus.endpoint(Role.MONITOR), bus.endpoint(Role.ROBOT)
    tel = open_telemetry(f"{spec}:{path}", monitor=monitor, sim_scene=True)
    try:
        for k in range(int(seconds * 50)):
            if k % 25 == 0:
                robot.publish(Topic.BMS, bms_sample(k).data)
            robot.publish(Topic.SIM_TRUTH, truth_bytes(0.02 * k))
            tel.submit(record(0.02 * k, state="HOLD" if k < 100 else "POLICY", faults=int(k > 400)))
            if k % 100 == 99:
                time.sleep(0.05)  # several worker batches, as in a real run
    finally:
        tel.close()
    assert tel.errors == 0 and tel.dropped == 0


def _chunks(path) -> list:
    return list(RrdReader(path).stream().to_chunks())


def _chunk_bound(chunks) -> int:
    """One temporal chunk per entity with temporal data, plus one per entity with static data."""
    temporal = {str(c.entity_path) for c in chunks if not c.is_static}
    static = {str(c.entity_path) for c in chunks if c.is_static}
    return len(temporal) + len(static)


def test_a_10s_recording_is_one_chunk_per_entity_whatever_its_length(tmp_path):
    short, long = tmp_path / "2s.rrd", tmp_path / "10s.rrd"
    _record_run(short, 2.0)
    _record_run(long, 10.0)
    chunks = _chunks(long)
    per_entity = collections.Counter((str(c.entity_path), c.is_static) for c in chunks)
    assert max(per_entity.values()) == 1, per_entity.most_common(3)
    assert len(chunks) <= _chunk_bound(chunks)
    assert len(chunks) == len(_chunks(short))  # 5× the rows, the same chunks
    assert len(chunks) <= 50
    rows = sum(c.num_rows for c in chunks if str(c.entity_path) == "/joints/legs/q" and not c.is_static)
    assert rows == 500


def test_the_layout_travels_inside_the_file(tmp_path):
    path = tmp_path / "r.rrd"
    _record_run(path, 1.0)
    reader = RrdReader(path)
    blueprints = reader.blueprints()
    assert len(blueprints) == 1
    values = collections.defaultdict(list)
    for chunk in reader.stream(store=blueprints[0]).to_chunks():
        batch = chunk.to_record_batch()
        for name in ("EyeControls3D:tracking_entity", "ViewBlueprint:class_identifier", "ViewContents:query"):
            if name in batch.schema.names:
                values[name] += [
                    v
                    for row in batch.column(batch.schema.get_field_index(name)).to_pylist()
                    for v in (row if isinstance(row, list) else [row])
                ]
    assert values["EyeControls3D:tracking_entity"] == [TRACKED_ENTITY]
    kinds = collections.Counter(values["ViewBlueprint:class_identifier"])
    assert kinds["3D"] == 1 and kinds["StateTimeline"] == 1 and kinds["TimeSeries"] >= 10
    queries = set(values["ViewContents:query"])
    assert {
        "base/velocity/vx/**",
        "base/velocity/vy/**",
        "base/velocity/wz/**",
        "joints/legs/q",
        "joints/waist/q",
        "joints/arms/q",
        "battery/power_w",
        "battery/soc_pct",
        "state/machine",
        "state/faults",
    } <= queries


def test_the_floor_grows_with_the_travelled_area(tmp_path):
    from g1runtime.telemetry.rerun_sink import FLOOR_MARGIN_M, FLOOR_TRIGGER_M, RerunSink

    sink = RerunSink.__new__(RerunSink)
    sink._floor = None
    first = sink._grow_floor(np.array([0.0, 0.0, 0.0]))
    assert first[0] <= -FLOOR_MARGIN_M and first[2] >= FLOOR_MARGIN_M
    for x in np.linspace(0.0, first[2] - FLOOR_TRIGGER_M - 0.01, 50):  # well inside: not re-logged
        assert sink._grow_floor(np.array([x, 0.2, 0.0])) is None
    grown = sink._grow_floor(np.array([7.3, -0.4, 0.0]))
    assert grown[2] >= 7.3 + FLOOR_MARGIN_M and grown[0] == first[0]  # covers where it has been, too
    assert sink._grow_floor(np.array([float("nan"), 0.0, 0.0])) is None


def test_live_plus_save_feeds_a_loopback_viewer_and_a_file(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    path = tmp_path / "both.rrd"
    bus = InprocBus()
    monitor, robot = bus.endpoint(Role.MONITOR), bus.endpoint(Role.ROBOT)
    tel = open_telemetry(f"live+save:{path}", monitor=monitor, sim_scene=True)
    viewer = tel.viewer
    try:
        assert viewer.web and "live (web)" in tel.description and f"save:{path}" in tel.description
        for k in range(100):
            robot.publish(Topic.SIM_TRUTH, truth_bytes(0.02 * k))
            tel.submit(record(0.02 * k))
        listening = listening_addresses_of(viewer.process.pid)
        assert listening and all(addr == "127.0.0.1" for addr, _ in listening)
    finally:
        tel.close()
    assert tel.errors == 0 and tel.logged_ticks == 100
    rows = sum(c.num_rows for c in _chunks(path) if str(c.entity_path) == "/joints/legs/q" and not c.is_static)
    assert rows == 100
    assert viewer.process.poll() is not None


def test_live_falls_back_to_the_web_viewer_when_the_native_one_cannot_start(monkeypatch, caplog):
    monkeypatch.setenv("DISPLAY", unused_display())  # a display that does not exist: the native viewer exits
    caplog.set_level(logging.WARNING, logger="g1runtime.telemetry.live")
    tel = open_telemetry("live")
    try:
        assert tel.viewer.web and tel.viewer_url.startswith("http://127.0.0.1:")
        tel.submit(record(0.0))
    finally:
        tel.close()
    text = caplog.text
    assert "the native Rerun viewer could not start" in text and "falling back to the web viewer" in text
    assert "X server" in text  # the viewer's own reason is passed on
    with pytest.raises(TelemetryError, match=r"native Rerun viewer could not start"):
        open_telemetry("live:native")


def test_a_viewer_that_dies_during_the_run_is_replaced_by_a_web_viewer(monkeypatch, caplog):
    monkeypatch.delenv("DISPLAY", raising=False)
    caplog.set_level(logging.WARNING, logger="g1runtime.telemetry.live")
    tel = open_telemetry("live:web")
    first = tel.viewer
    try:
        tel.submit(record(0.0))
        os.kill(first.process.pid, signal.SIGKILL)
        first.process.wait(10.0)
        k = 1
        deadline = time.monotonic() + 60.0
        while tel.viewer is first and time.monotonic() < deadline:
            tel.submit(record(0.02 * k))
            k += 1
            time.sleep(0.02)
        second = tel.viewer
        assert second is not first and second.process.poll() is None and second.web
        assert {p for _, p in listening_addresses_of(second.process.pid)} >= {second.grpc_port, second.web_port}
        for j in range(10):
            tel.submit(record(0.02 * (k + j)))
    finally:
        tel.close()
    assert tel.stats()["viewer_replacements"] == 1 and tel.errors == 0
    assert "exited during the run" in caplog.text and second.url in caplog.text
