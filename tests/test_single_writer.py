"""One writer on rt/lowcmd: `writers()` on every transport, the refusal at start, the fault mid-run,
our own supervisor counted as ours, and the mirror reporting who it hears.

Real CycloneDDS and zenoh on loopback; the foreign writer is another process, written like
Unitree's SDK (`transport_peer.py --kind sdk`): an untagged participant publishing LowCmd_.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from g1runtime.backends.single_writer import (
    STATE_TOPICS,
    ForeignWriterGuard,
    StateSourceGuard,
    WriterSession,
    state_sources,
)
from g1runtime.policy import DEFAULT_POLICY, load_policy
from g1runtime.runtime.commands import FixedCommand
from g1runtime.runtime.loop import ControlLoop, LoopConfig
from g1runtime.runtime.state_machine import StateMachineConfig
from g1runtime.transport import InprocBus, Role, Topic, open_transport
from tests.support.fake_robot import FakeRobot
from tests.support.loopback import free_port, fresh_domain, wait_for
from tests.support.transport_peer import PeerProcess
from tests.support.vectors import VECTORS_DIR

PY = sys.executable
LOWCMD_VECTOR = str(VECTORS_DIR / "lowcmd_default.cdr")


def _foreign_writer(domain: int, period_s: float = 0.01) -> PeerProcess:
    peer = PeerProcess(
        "--kind", "sdk", "--domain", str(domain), "--publish", f"rt/lowcmd={LOWCMD_VECTOR}", "--period-s", str(period_s)
    )
    peer.wait_line("ready")
    return peer


def test_inproc_writers_are_the_other_publishers_with_their_tags():
    bus = InprocBus()
    robot = bus.endpoint(Role.ROBOT)
    loop = bus.endpoint(Role.CONTROLLER, tag="g1run-1-aa:loop")
    sup = bus.endpoint(Role.SUPERVISOR, tag="g1run-1-aa:supervisor")
    bus.endpoint(Role.MONITOR)
    assert sorted(w.tag for w in robot.writers(Topic.LOWCMD)) == ["g1run-1-aa:loop", "g1run-1-aa:supervisor"]
    assert [w.tag for w in loop.writers(Topic.LOWCMD)] == ["g1run-1-aa:supervisor"]  # never itself
    assert [w.writer_id for w in loop.writers(Topic.LOWSTATE)] == [robot.name]
    sup.close()
    assert [w.tag for w in robot.writers(Topic.LOWCMD)] == ["g1run-1-aa:loop"]
    with pytest.raises(ValueError, match="endpoint tag 'a b'"):
        bus.endpoint(Role.CONTROLLER, tag="a b")


def test_dds_writers_name_a_foreign_process_and_forget_it_when_it_goes():
    domain = fresh_domain()
    with (
        open_transport("dds", Role.ROBOT, iface="lo", domain=domain) as robot,
        open_transport("dds", Role.CONTROLLER, iface="lo", domain=domain, tag="g1run-7-bb:loop") as ours,
    ):
        wait_for(lambda: robot.writers(Topic.LOWCMD), what="our writer discovered")
        assert [w.tag for w in robot.writers(Topic.LOWCMD)] == ["g1run-7-bb:loop"]
        assert ours.writers(Topic.LOWCMD) == ()
        peer = _foreign_writer(domain)
        try:
            foreign = wait_for(lambda: [w for w in ours.writers(Topic.LOWCMD) if not w.tag], what="the foreign writer")
            assert foreign[0].pid == peer.proc.pid and foreign[0].host
            assert f"pid {peer.proc.pid}" in foreign[0].describe() and "unknown writer" in foreign[0].describe()
        finally:
            peer.stop()
        wait_for(lambda: ours.writers(Topic.LOWCMD) == (), what="the foreign writer gone")


def test_zenoh_writers_are_seen_by_the_robot_side_with_tags():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_transport("zenoh", Role.ROBOT, listen=[endpoint]) as robot:
        with (
            open_transport("zenoh", Role.CONTROLLER, connect=[endpoint], tag="g1run-9-cc:loop"),
            open_transport("zenoh", Role.CONTROLLER, connect=[endpoint]),
        ):
            wait_for(lambda: len(robot.writers(Topic.LOWCMD)) == 2, what="two zenoh writers")
            assert sorted(w.tag for w in robot.writers(Topic.LOWCMD)) == ["", "g1run-9-cc:loop"]
        wait_for(lambda: robot.writers(Topic.LOWCMD) == (), what="the zenoh writers gone")


def test_guard_counts_the_sessions_own_supervisor_as_ours_and_faults_on_anyone_else():
    bus = InprocBus()
    session = WriterSession.new()
    robot = FakeRobot(bus)
    ctrl = bus.endpoint(Role.CONTROLLER, tag=session.tag("loop"))
    bus.endpoint(Role.SUPERVISOR, tag=session.tag("supervisor"))
    guard = ForeignWriterGuard(ctrl, session)
    assert guard.check() is None
    ticks = {"n": 0}

    def intruder(record):
        ticks["n"] += 1
        if ticks["n"] == 120:  # in POLICY: another controller joins the bus
            bus.endpoint(Role.CONTROLLER, tag="g1run-99-dd:loop")

    loop = ControlLoop(
        transport=ctrl,
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand(),
        hooks=(intruder,),
        guards=(guard,),
        config=LoopConfig(
            lockstep=True,
            lockstep_timeout_s=0.05,
            autostart=True,
            duration_s=6.0,
            state_machine=StateMachineConfig(ramp_s=1.0),
        ),
    )
    robot.publish()
    loop.run()
    s = loop.summary()
    assert [f["kind"] for f in s["faults"]] == ["foreign_writer"]
    assert "g1run-99-dd:loop" in s["faults"][0]["detail"]
    damping = next(t for t in s["transitions"] if t["to"] == "DAMPING")
    assert damping["from"] == "POLICY" and damping["t"] == s["faults"][0]["t"]
    assert not robot.last_gains()[0].any()


def _g1run(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "g1runtime.cli.run", *args], capture_output=True, text=True, timeout=timeout)


def test_g1run_refuses_to_start_while_another_participant_writes_lowcmd():
    domain = fresh_domain()
    mirror = subprocess.Popen(
        [PY, "-m", "g1runtime.cli.sim", "--headless", "--iface", "lo", "--domain", str(domain)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    peer = _foreign_writer(domain, period_s=0.5)
    try:
        result = _g1run("--backend", "real", "--iface", "lo", "--domain", str(domain), "--yes")
    finally:
        peer.stop()
        mirror.terminate()
        mirror.wait(timeout=10)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "another participant writes rt/lowcmd" in result.stderr
    assert f"pid {peer.proc.pid}" in result.stderr and "nothing was sent" in result.stderr


def test_a_writer_appearing_mid_run_faults_to_damping_and_the_mirror_reports_it(tmp_path):
    domain = fresh_domain()
    summary = tmp_path / "s.json"
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--headless",
            "--autostart",
            "--stale-periods",
            "15",
            "--domain",
            str(domain),
            "--duration",
            "12",
            "--ramp-s",
            "1",
            "--summary",
            str(summary),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    peer = None
    log = []
    try:
        for line in proc.stderr:
            log.append(line)
            if "-> POLICY" in line:
                break
        peer = _foreign_writer(domain, period_s=0.5)
        log += proc.stderr.readlines()  # to its end: the fault ends the run (damped) at --duration at the latest
        proc.wait(timeout=60)
    finally:
        if peer is not None:
            peer.stop()
        proc.kill()
    text = "".join(log)
    s = json.loads(summary.read_text())
    assert proc.returncode == 1
    # The fault names the peer; its pid comes from DCPSParticipant, which discovery may deliver a
    # moment after the peer's DCPSPublication: then the guard's next CRITICAL line names it.
    assert s["faults"][0]["kind"] == "foreign_writer"
    assert f"pid {peer.proc.pid}" in s["faults"][0]["detail"] or f"pid {peer.proc.pid}" in text, s["faults"][0]
    damping = next(t for t in s["transitions"] if t["to"] == "DAMPING")
    assert damping["from"] == "POLICY" and damping["t"] == s["faults"][0]["t"]
    assert "ANOTHER WRITER ON rt/lowcmd" in text
    # The mirror heard g1run's two writers (its loop and its supervisor) as one controller, then two.
    assert "2 writer(s) on rt/lowcmd" in text and "from 2 controllers" in text


# ------------------------------------------------------------------ one source per state topic


def test_state_sources_take_the_one_writer_of_each_topic_and_refuse_two():
    bus = InprocBus()
    session = WriterSession.new()
    robot = bus.endpoint(Role.ROBOT)
    ctrl = bus.endpoint(Role.CONTROLLER, tag=session.tag("loop"))
    sources = state_sources(ctrl, session)
    assert {topic: [w.writer_id for w in ws] for topic, ws in sources.items()} == {
        topic: [robot.name] for topic in STATE_TOPICS
    }
    copy = bus.endpoint(Role.ROBOT)
    with pytest.raises(
        RuntimeError,
        match=rf"more than one participant writes the robot's state \(rt/lowstate: "
        rf".*{copy.name}.*nothing was sent",
    ):
        state_sources(ctrl, session)


def test_state_source_guard_faults_on_a_second_source_mid_run_and_names_it():
    bus = InprocBus()
    session = WriterSession.new()
    robot = FakeRobot(bus)
    ctrl = bus.endpoint(Role.CONTROLLER, tag=session.tag("loop"))
    guard = StateSourceGuard(ctrl, session, state_sources(ctrl, session))
    assert guard.check() is None
    ticks = {"n": 0}

    def intruder(record):
        ticks["n"] += 1
        if ticks["n"] == 120:  # in POLICY: a second robot-side endpoint (it writes every state topic)
            bus.endpoint(Role.ROBOT, tag="republisher")

    loop = ControlLoop(
        transport=ctrl,
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand(),
        hooks=(intruder,),
        guards=(guard,),
        config=LoopConfig(
            lockstep=True,
            lockstep_timeout_s=0.05,
            autostart=True,
            duration_s=6.0,
            state_machine=StateMachineConfig(ramp_s=1.0),
        ),
    )
    robot.publish()
    loop.run()
    s = loop.summary()
    assert [f["kind"] for f in s["faults"]] == ["second_state_source"]
    assert "ANOTHER SOURCE OF rt/lowstate: 'republisher'" in s["faults"][0]["detail"]
    damping = next(t for t in s["transitions"] if t["to"] == "DAMPING")
    assert damping["from"] == "POLICY" and damping["t"] == s["faults"][0]["t"]
    assert round(damping["t"] / 0.02) == 120  # the tick after it appeared: discovery is immediate on the bus


def test_a_topic_without_a_source_at_start_takes_the_first_and_faults_on_a_second():
    bus = InprocBus()
    session = WriterSession.new()
    ctrl = bus.endpoint(Role.CONTROLLER, tag=session.tag("loop"))
    guard = StateSourceGuard(ctrl, session, state_sources(ctrl, session))  # nobody writes yet
    bus.endpoint(Role.ROBOT, tag="robot")
    assert guard.check() is None
    bus.endpoint(Role.ROBOT, tag="second")
    assert "ANOTHER SOURCE OF rt/lowstate: 'second'" in guard.check()


def _republisher(domain: int, topic: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [PY, "-m", "tests.support.state_republisher", "--domain", str(domain), "--topic", topic],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _stop(proc: subprocess.Popen) -> None:
    proc.stdin.close()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.mark.parametrize("topic", ["rt/lowstate", "rt/secondary_imu", "rt/lf/bmsstate"])
def test_g1run_refuses_to_start_while_a_second_source_writes_a_state_topic(topic):
    domain = fresh_domain()
    mirror = subprocess.Popen(
        [PY, "-m", "g1runtime.cli.sim", "--headless", "--iface", "lo", "--domain", str(domain)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    copy = _republisher(domain, topic)
    try:
        assert copy.stdout.readline().strip() == "publishing"
        result = _g1run("--backend", "real", "--iface", "lo", "--domain", str(domain), "--yes")
    finally:
        _stop(copy)
        mirror.terminate()
        mirror.wait(timeout=10)
    assert result.returncode == 2, result.stderr[-2000:]
    refusal = next(line for line in result.stderr.splitlines() if "more than one participant writes" in line)
    assert f"{topic}: " in refusal  # (a robot-side endpoint writes every state topic: each is named)
    assert f"pid {copy.pid}" in result.stderr and "nothing was sent" in result.stderr


def test_a_hostile_republisher_appearing_mid_run_faults_to_damping(tmp_path):
    domain = fresh_domain()
    summary = tmp_path / "s.json"
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--headless",
            "--autostart",
            "--stale-periods",
            "15",
            "--domain",
            str(domain),
            "--duration",
            "12",
            "--ramp-s",
            "1",
            "--summary",
            str(summary),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    copy = None
    log = []
    try:
        for line in proc.stderr:
            log.append(line)
            if "-> POLICY" in line:
                break
        copy = _republisher(domain, "rt/lowstate")
        log += proc.stderr.readlines()
        proc.wait(timeout=60)
    finally:
        if copy is not None:
            _stop(copy)
        proc.kill()
    text = "".join(log)
    s = json.loads(summary.read_text())
    assert proc.returncode == 1, text[-3000:]
    assert s["faults"][0]["kind"] == "second_state_source", s["faults"]
    assert f"pid {copy.pid}" in s["faults"][0]["detail"] or f"pid {copy.pid}" in text, s["faults"][0]
    damping = next(t for t in s["transitions"] if t["to"] == "DAMPING")
    assert damping["from"] == "POLICY" and damping["t"] == s["faults"][0]["t"]
    assert "ANOTHER SOURCE OF rt/lowstate" in text
