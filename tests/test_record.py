"""g1run --record and g1replay end to end: the real loop, real CycloneDDS on loopback, the MuJoCo mirror.

Lockstep dry runs (deterministic, faster than real time). The recorded wire bytes are checked with
the plain `mcap` reader and the cyclonedds IdlStructs (not the recorder's own reader), the
replay is checked to be bit-exact and to notice a one-ulp change, a fault is replayed at its tick,
and a recorder killed with SIGKILL leaves a file that reads and replays up to its last chunk.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from firmware_msgs import crc
from firmware_msgs import unitree_hg as hg
from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.policy import DEFAULT_POLICY, POLICIES_DIR, load_policy
from g1runtime.record import (
    FORMAT_VERSION,
    Recorder,
    RecorderConfig,
    RecordingError,
    SessionInfo,
    read_recording,
    replay,
)
from g1runtime.record import schema as S
from g1runtime.record.replay import loop_config_of
from g1runtime.record.schema import IDL_PATH
from g1runtime.runtime.loop import Fault, LoopConfig, TickRecord
from g1runtime.runtime.settle import SettleConfig
from g1runtime.system.process import stop_process
from g1runtime.transport.base import Role, Topic
from g1runtime.transport.inproc import InprocBus
from tests.support.loopback import fresh_domain
from tests.support.onnx_factory import linear_actor, mjlab_metadata

PY = sys.executable


def _g1run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--headless",
            "--lockstep",
            "--autostart",
            "--ramp-s",
            "1",
            "--domain",
            str(fresh_domain()),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _g1replay(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "g1runtime.cli.replay", *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("rec")
    path, summary = out / "dry.mcap", out / "s.json"
    result = _g1run("--duration", "5", "--record", str(path), "--summary", str(summary))
    assert result.returncode == 0, result.stderr[-3000:]
    return path, json.loads(summary.read_text())


def test_dry_run_recording_holds_the_wire_bytes_foxglove_and_the_idl_types_decode(dry_run):
    path, summary = dry_run
    rec_stats = summary["record"]
    assert rec_stats["dropped_total"] == 0 and rec_stats["error"] is None and rec_stats["ticks"] == summary["ticks"]
    with open(path, "rb") as f:  # the plain mcap reader, through the index: the file was finished
        reader = make_reader(f)
        s = reader.get_summary()
        channels = {c.topic: c for c in s.channels.values()}
        for topic, type_name in (
            ("rt/lowstate", "LowState_"),
            ("rt/lowcmd", "LowCmd_"),
            ("rt/secondary_imu", "IMUState_"),
            ("rt/lf/bmsstate", "BmsState_"),
        ):
            channel = channels[topic]
            schema = s.schemas[channel.schema_id]
            assert channel.message_encoding == "cdr" and schema.encoding == "omgidl"
            assert schema.name == f"unitree_hg::msg::dds_::{type_name}" and schema.data == IDL_PATH.read_bytes()
        for topic in ("g1/tick", "g1/observation", "g1/action", "g1/target", "g1/command", "g1/state_machine"):
            assert channels[topic].message_encoding == "json"
            assert s.schemas[channels[topic].schema_id].encoding == "jsonschema"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        decoded: dict[str, list] = {"rt/lowcmd": [], "rt/lowstate": [], "rt/lf/bmsstate": []}
        types = {"rt/lowcmd": hg.LowCmd_, "rt/lowstate": hg.LowState_, "rt/lf/bmsstate": hg.BmsState_}
        for _, channel, message in reader.iter_messages(topics=list(decoded)):
            decoded[channel.topic].append(types[channel.topic].deserialize(message.data))
    assert meta["g1runtime.format"] == {"name": "g1runtime-record", "version": str(FORMAT_VERSION)}
    assert meta["g1runtime.policy"]["sha256"] == hashlib.sha256(DEFAULT_POLICY.read_bytes()).hexdigest()
    assert json.loads(meta["g1runtime.summary"]["dropped"])["rt/lowcmd"] == 0
    assert len(decoded["rt/lowcmd"]) == summary["sends"]  # every command sent, none twice
    assert len(decoded["rt/lowstate"]) >= summary["ticks"]
    assert all(crc.verify(m) for m in decoded["rt/lowcmd"]) and all(crc.verify(m) for m in decoded["rt/lowstate"])
    assert decoded["rt/lf/bmsstate"] and all(m.bmsvoltage[0] > 0 for m in decoded["rt/lf/bmsstate"])
    engaged = [m for m in decoded["rt/lowcmd"] if m.motor_cmd[0].kp > 0]
    assert engaged and {m.mode_machine for m in decoded["rt/lowcmd"]} == {5}


def test_dry_run_replays_bit_exact(dry_run, tmp_path):
    path, summary = dry_run
    report, rrd = tmp_path / "r.json", tmp_path / "replay.rrd"
    result = _g1replay(str(path), "--report", str(report), "--rerun", f"save:{rrd}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "bit-exact" in result.stdout
    assert f"rerun: {summary['ticks']} ticks written" in result.stdout and rrd.stat().st_size > 10_000
    r = json.loads(report.read_text())
    assert r["bit_exact"] and r["ticks_replayed"] == summary["ticks"] == r["commands_compared"]
    rec = read_recording(path)
    assert [m["state"] for m in rec.channels["g1/state_machine"]].count("POLICY") > 50  # the policy really ran
    assert len(rec.channels["g1/observation"]) == len(rec.channels["g1/action"]) > 50


def test_a_one_ulp_difference_is_named_by_tick_and_joint(dry_run):
    rec = read_recording(dry_run[0])
    k = next(m["tick"] for m in rec.channels["g1/action"]) + 10  # a tick where the policy drives
    target = next(m for m in rec.channels["g1/target"] if m["tick"] == k)
    target["q_target"][4] = float(np.nextafter(target["q_target"][4], np.inf))
    result = replay(rec)
    assert not result.bit_exact and result.ticks_replayed == k + 1
    m = result.mismatch
    assert (m.tick, m.what, m.joint) == (k, "q_target", JOINT_NAMES[4])
    assert f"tick {k}" in str(m) and JOINT_NAMES[4] in str(m)


def test_replay_with_another_policy_reports_per_joint_differences(dry_run):
    result = _g1replay(str(dry_run[0]), "--policy", str(DEFAULT_POLICY.parent / "seated.onnx"))
    assert result.returncode == 0, result.stderr[-3000:]
    assert "another policy" in result.stdout and "left_hip_pitch_joint" in result.stdout
    assert "safety clamps would have changed targets in" in result.stdout


def test_a_fault_is_recorded_and_replayed_at_the_same_tick(tmp_path):
    path, summary_path, report = tmp_path / "f.mcap", tmp_path / "s.json", tmp_path / "r.json"
    # The seated robot leans ~0.1° while the ramp moves it: a 0.05° limit trips mid-ramp. The IMU
    # override is part of what ran, so it is recorded and replayed too.
    result = _g1run(
        "--duration",
        "4",
        "--max-tilt-deg",
        "0.05",
        "--imu-source",
        "torso_from_pelvis",
        "--record",
        str(path),
        "--summary",
        str(summary_path),
    )
    assert result.returncode == 1, result.stderr[-3000:]  # a fault
    summary = json.loads(summary_path.read_text())
    assert [f["kind"] for f in summary["faults"]] == ["tilt"]
    rec = read_recording(path)
    assert rec.complete  # finished on the fault's exit path
    (fault,) = rec.channels["g1/faults"]
    assert fault["kind"] == "tilt" and fault["t"] == summary["faults"][0]["t"] and fault["tick"] > 5
    replayed = _g1replay(str(path), "--report", str(report))
    assert replayed.returncode == 0, replayed.stderr[-3000:]
    r = json.loads(report.read_text())
    assert r["bit_exact"] and r["faults"] == [[fault["tick"], "tilt"]] == r["recorded_faults"]
    assert rec.policy["imu_source_override"] == "torso_from_pelvis" == rec.policy["ang_vel_source"]
    rec.policy["imu_source_override"] = ""  # as if the override had not been recorded
    with pytest.raises(RecordingError, match="reloads with IMU sources"):
        replay(rec)


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "sigterm"])
def test_a_killed_or_stopped_recorder_leaves_a_file_that_replays(tmp_path, sig):
    """SIGKILL: readable up to the last flushed chunk. SIGTERM: damped, stopped, the file finished."""
    path = tmp_path / "k.mcap"
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--headless",
            "--lockstep",
            "--autostart",
            "--ramp-s",
            "1",
            "--domain",
            str(fresh_domain()),
            "--record",
            str(path),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    mirror: list[int] = []
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if "-> POLICY" in line or not line:
                break
        time.sleep(1.0)  # a few flushes of policy ticks
        mirror = _children(proc.pid)
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in mirror:  # the mirror runs in a session of its own: it outlives a SIGKILLed g1run
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    rec = read_recording(path)
    result = _g1replay(str(path))
    assert result.returncode == 0, result.stderr[-3000:]
    assert "bit-exact" in result.stdout and len(rec.ticks) > 60
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
        assert not rec.complete and "without its index" in rec.problem and "without its index" in result.stderr
        assert rec.summary is None
    else:
        assert proc.returncode == 0
        assert rec.complete and rec.summary["ticks"] == len(rec.ticks)
        events = [e for tick in rec.ticks for e in tick["events"]]
        assert events == [["exit", "SIGTERM"]]  # an orderly stop (the settle), replayed at its tick: bit-exact
        assert "SETTLE" in {state["state"] for state in rec.channels["g1/state_machine"]}
        began, ended = rec.channels["g1/stops"]  # which stop ran, and how long it took
        assert began["reason"] == ended["reason"] == "SIGTERM" and began["kind"] == "settle"
        assert began["outcome"] is None and ended["outcome"] == "at rest" and ended["tick"] > began["tick"]
        assert ended["settle_s"] == pytest.approx((ended["tick"] - began["tick"] + 1) * 0.02)


def _copy(src: Path, dst: Path, *, metadata=lambda name, data: data) -> None:
    """Rewrite a recording record by record, passing its metadata through `metadata`."""
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        s = reader.get_summary()
        w = Writer(out)
        w.start()
        schema_ids = {sid: w.register_schema(sc.name, sc.encoding, sc.data) for sid, sc in s.schemas.items()}
        channel_ids = {
            cid: w.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id])
            for cid, c in s.channels.items()
        }
        for m in reader.iter_metadata():
            w.add_metadata(m.name, metadata(m.name, dict(m.metadata)))
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for _, channel, message in reader.iter_messages():
            w.add_message(
                channel_ids[channel.id], message.log_time, message.data, message.publish_time, message.sequence
            )
        w.finish()


def _with_loop_config(src: Path, dst: Path, **fields) -> None:
    def edit(name: str, meta: dict) -> dict:
        if name != "g1runtime.loop_config":
            return meta
        return {**meta, "json": json.dumps({**json.loads(meta["json"]), **fields})}

    _copy(src, dst, metadata=edit)


def test_a_recording_that_chose_a_hot_path_still_replays_and_an_unknown_field_is_refused(dry_run, tmp_path):
    """Recordings made while `LoopConfig.hot_path` existed carry it; both paths sent the same bytes."""
    old, foreign = tmp_path / "hot_path.mcap", tmp_path / "foreign_field.mcap"
    _with_loop_config(dry_run[0], old, hot_path="reference")
    assert read_recording(old).loop_config["hot_path"] == "reference"
    result = _g1replay(str(old))
    assert result.returncode == 0 and "bit-exact" in result.stdout, result.stderr[-2000:]
    _with_loop_config(dry_run[0], foreign, warp_drive=True)
    refused = _g1replay(str(foreign))
    assert refused.returncode == 2 and "fields this g1runtime does not know: ['warp_drive']" in refused.stderr


def test_bad_input_gets_a_clear_error(dry_run, tmp_path):
    path = dry_run[0]
    data = path.read_bytes()
    cases = {}
    (tmp_path / "text.mcap").write_bytes(b"not a recording at all\n")
    cases["text.mcap"] = "is not an MCAP file"
    with open(tmp_path / "foreign.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        w.register_channel("/camera/image", "json", w.register_schema("Image", "jsonschema", b"{}"))
        w.finish()
    cases["foreign.mcap"] = "not a g1runtime recording"
    (tmp_path / "cut.mcap").write_bytes(data[:300])
    cases["cut.mcap"] = "is cut off after 300 bytes"
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    corrupt = bytearray(data)
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2  # inside the compressed records of a chunk
    corrupt[middle : middle + 64] = bytes(64)
    (tmp_path / "corrupt.mcap").write_bytes(bytes(corrupt))
    cases["corrupt.mcap"] = "is corrupted"
    _copy(
        path, tmp_path / "old.mcap", metadata=lambda name, m: {**m, "version": "0"} if name == "g1runtime.format" else m
    )
    cases["old.mcap"] = f"older recording format (version 0); this g1replay reads version {FORMAT_VERSION}"
    for name, match in cases.items():
        with pytest.raises(RecordingError, match=match.replace("(", r"\(").replace(")", r"\)")):
            read_recording(tmp_path / name)
    result = _g1replay(str(tmp_path / "old.mcap"))
    assert result.returncode == 2 and "older recording format" in result.stderr
    missing = _g1replay(str(tmp_path / "nope.mcap"))
    assert missing.returncode == 2 and "does not exist" in missing.stderr
    # A copy cut mid-file (not at a chunk boundary) still reads up to its last whole chunk.
    (tmp_path / "half.mcap").write_bytes(data[: len(data) // 2])
    half = read_recording(tmp_path / "half.mcap")
    assert not half.complete and 0 < len(half.ticks) < dry_run[1]["ticks"]


def test_a_full_recorder_queue_drops_and_counts_and_the_producer_never_waits(tmp_path):
    path = tmp_path / "q.mcap"
    config = RecorderConfig(queue_size=16, flush_interval_s=10.0, poll_interval_s=10.0)  # a writer that never wakes
    session = SessionInfo(
        backend="inproc",
        policy_path=DEFAULT_POLICY,
        spec_path=None,
        policy=load_policy(DEFAULT_POLICY),
        loop=LoopConfig(),
    )
    bus = InprocBus()
    robot = bus.endpoint(Role.ROBOT)
    recorder = Recorder(path, session=session, config=config)
    controller = recorder.wrap(bus.endpoint(Role.CONTROLLER))
    state = hg.LowState_(crc=crc.compute(hg.LowState_())).serialize()
    for _ in range(100):
        robot.publish(Topic.LOWSTATE, state)
    recorder.close()
    stats = recorder.stats()
    assert stats["dropped"]["rt/lowstate"] == 84 and stats["dropped_total"] == 84
    rec = read_recording(path)
    assert rec.complete and rec.summary["dropped"]["rt/lowstate"] == 84
    assert [m.sequence for m in rec.raw[Topic.LOWSTATE]] == list(range(1, 17))
    assert controller.latest(Topic.LOWSTATE).seq == 100  # the loop's view is untouched by the drops


def test_another_policy_shows_where_the_safety_layer_would_have_intervened(dry_run, tmp_path):
    # A policy that always asks for +20 actions (≈ 5-10 rad from the default): safety must cut every one.
    # Its contract allows that (the default action bound, 6, would call it a runaway and damp).
    wild = linear_actor(tmp_path / "wild.onnx", bias=np.full(29, 20.0), metadata=mjlab_metadata())
    spec = tmp_path / "wild.toml"
    spec.write_text(
        (POLICIES_DIR / "stay_seated_g1.toml")
        .read_text()
        .replace("[policy]\n", "[policy]\nmax_abs_action = 100.0\n", 1)
    )
    result = replay(read_recording(dry_run[0]), policy_path=wild, spec_path=spec)
    assert result.mode == "other" and result.ticks_replayed == result.ticks_recorded
    policy_ticks = len(read_recording(dry_run[0]).channels["g1/action"])
    # All but the first ticks of the blend-in (which starts at zero) are cut at the joint limits.
    assert sum(c[0] > 0 for _, _, c in result.interventions) > 0.9 * policy_ticks
    knee = result.joint_stats["left_knee_joint"]
    assert knee["safety_ticks"] > 0.9 * policy_ticks and knee["safety_max_rad"] > 1.0 and knee["max_abs_rad"] > 0.1
    assert result.faults == []


def test_tick_channels_carry_clamps_faults_and_non_finite_values(tmp_path):
    session = SessionInfo(
        backend="inproc",
        policy_path=DEFAULT_POLICY,
        spec_path=None,
        policy=load_policy(DEFAULT_POLICY),
        loop=LoopConfig(),
    )
    z = np.zeros(29)
    q_target = z.copy()
    q_target[3] = np.nan
    record = TickRecord(
        t=0.02,
        state="DAMPING",
        q=z,
        dq=z,
        tau_est=z,
        q_target=q_target,
        command=np.zeros(3),
        gravity=np.array([0.0, 0.0, -1.0]),
        tilt_rad=0.0,
        period_err_us=1.5,
        compute_us=300.0,
        inference_us=float("inf"),
        faults=1,
        kp=z,
        kd=np.full(29, 8.0),
        clamps=(1, 2, 3),
        new_faults=(Fault(0.02, "nan_action", "non-finite action"),),
        wanted=np.array([0.1, 0, 0]),
    )
    with Recorder(tmp_path / "t.mcap", session=session) as recorder:
        recorder.on_tick(record)
    rec = read_recording(tmp_path / "t.mcap")
    (clamps,), (fault,), (target,), (tick,) = (
        rec.channels[c] for c in ("g1/clamps", "g1/faults", "g1/target", "g1/tick")
    )
    assert (clamps["joint_limit"], clamps["effort"], clamps["step"]) == (1, 2, 3)
    assert (fault["tick"], fault["kind"], fault["detail"]) == (0, "nan_action", "non-finite action")
    assert target["q_target"][3] == "nan" and target["kd"] == [8.0] * 29 and tick["inference_us"] == "inf"
    assert rec.schemas["g1/clamps"] == ("g1runtime.Clamps", "jsonschema")
    with open(tmp_path / "t.mcap", "rb") as f:  # strict JSON (what Foxglove parses): no bare NaN/Infinity tokens
        for _, _, message in make_reader(f).iter_messages(topics=["g1/target", "g1/tick"]):
            data = message.data
            json.loads(data, parse_constant=lambda token, data=data: pytest.fail(f"bare {token} in {data!r}"))


def test_real_backend_in_real_time_records_and_replays_bit_exact(tmp_path):
    """`--backend real` against a g1sim playing the robot: real-time ticks (500 Hz re-sends between
    them; on this loaded VM usually a few ticks without a fresh state) replay bit-exact too."""
    domain = fresh_domain()
    sim = subprocess.Popen(
        [PY, "-m", "g1runtime.cli.sim", "--headless", "--iface", "lo", "--domain", str(domain)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    path, summary_path = tmp_path / "real.mcap", tmp_path / "s.json"
    try:
        result = subprocess.run(
            [
                PY,
                "-m",
                "g1runtime.cli.run",
                "--backend",
                "real",
                "--iface",
                "lo",
                "--domain",
                str(domain),
                "--yes",
                "--autostart",
                "--duration",
                "3",
                "--ramp-s",
                "1",
                "--stale-periods",
                "10",
                "--record",
                str(path),
                "--summary",
                str(summary_path),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        stop_process(sim, timeout_s=10.0)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads(summary_path.read_text())
    rec = read_recording(path)
    assert (
        rec.metadata["g1runtime.session"]["backend"] == "real"
        and rec.metadata["g1runtime.session"]["lockstep"] == "false"
    )
    preflight = json.loads(rec.metadata["g1runtime.preflight"]["json"])  # what the pre-flight found is recorded
    assert preflight == summary["preflight"] and preflight["motion_switcher"] == "released"
    assert len(rec.raw[Topic.LOWCMD]) == summary["sends"] > 2 * summary["ticks"]  # 500 Hz re-sends between ticks
    replayed = replay(rec)
    assert replayed.bit_exact and replayed.ticks_replayed == summary["ticks"], replayed.mismatch


def test_a_recording_from_before_the_exit_posture_replays_with_the_hold_it_had(dry_run, tmp_path):
    """`SettleConfig.exit_lean_rad` is newer than the first recordings: a recording without it held the
    seated default before damping, so replay must too (`replay.INTRODUCED_FIELDS`), not today's lean."""
    recorded = read_recording(dry_run[0]).loop_config
    assert recorded["settle"]["exit_lean_rad"] == SettleConfig().exit_lean_rad > 0.0
    older = tmp_path / "before_exit_posture.mcap"
    _with_loop_config(dry_run[0], older, settle={k: v for k, v in recorded["settle"].items() if k != "exit_lean_rad"})
    assert loop_config_of(read_recording(older)).settle.exit_lean_rad == 0.0
    assert loop_config_of(read_recording(dry_run[0])).settle.exit_lean_rad == SettleConfig().exit_lean_rad
    # This recording did lean, so replayed as an older one it differs: first at a hip, in the exit hold.
    result = _g1replay(str(older))
    assert result.returncode == 1 and "q_target joint left_hip_pitch_joint differs" in result.stderr, result.stderr
    tick = int(result.stderr.split("tick ")[1].split()[0])
    states = read_recording(dry_run[0]).by_tick(S.CH_STATE)
    assert states[tick]["state"] == "HOLD" and any(m["state"] == "SETTLE" for k, m in states.items() if k < tick)
