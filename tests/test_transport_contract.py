"""The Transport contract, one suite run over every implementation: inproc, dds (both receive modes), zenoh.

Real wires throughout: CycloneDDS on `lo` with a session-unique domain, zenoh over tcp/127.0.0.1
with scouting off. What differs between the transports is stated once, in `Wire`, never by
skipping a check: zenoh publishes with congestion control DROP (a slow peer must never block the
loop), so under load it may lose a sample of a burst that dds and inproc deliver.
"""

from __future__ import annotations

import struct
import threading
import time
from dataclasses import dataclass

import pytest

from firmware_msgs.codec import decode_lowcmd, decode_lowstate
from g1runtime.transport import InprocBus, Role, Topic, Transport, TransportError, open_transport
from g1runtime.transport.dds import open_dds
from g1runtime.transport.zenoh import open_zenoh
from tests.support.loopback import free_port, fresh_domain, publish_until, wait_for
from tests.support.transport_peer import PeerProcess
from tests.support.vectors import load_vector

LOWSTATE = load_vector("lowstate_pattern")
LOWCMD = load_vector("lowcmd_ramp")


@dataclass
class Wire:
    """A robot and a controller endpoint on one transport, and what that transport promises."""

    kind: str
    robot: Transport
    ctrl: Transport
    delivers_bursts: bool
    """Every sample of a back-to-back burst arrives (keep-last-1 then holds the newest)."""

    def close(self) -> None:
        self.ctrl.close()
        self.robot.close()


def _open(kind: str) -> Wire:
    if kind == "inproc":
        bus = InprocBus()
        return Wire(kind, bus.endpoint(Role.ROBOT), bus.endpoint(Role.CONTROLLER), delivers_bursts=True)
    if kind.startswith("dds"):
        domain = fresh_domain()
        robot = open_dds(Role.ROBOT, iface="lo", domain=domain)
        ctrl = open_dds(Role.CONTROLLER, iface="lo", domain=domain, receive=kind.partition("-")[2] or "waitset")
        return Wire(kind, robot, ctrl, delivers_bursts=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # both under one key prefix, the controller from the factory
    robot = open_zenoh(Role.ROBOT, listen=[endpoint], key_prefix="g1")
    ctrl = open_transport("zenoh", Role.CONTROLLER, connect=[endpoint], key_prefix="g1")
    return Wire(kind, robot, ctrl, delivers_bursts=False)


@pytest.fixture(params=["inproc", "dds", "dds-listener", "zenoh"])
def wire(request):
    w = _open(request.param)
    yield w
    w.close()


def _numbered(template: bytes, k: int) -> bytes:
    b = bytearray(template)
    struct.pack_into("<I", b, 4, k)  # LowState_.version[0]
    return bytes(b)


def test_keep_last_1_and_seq(wire):
    robot, ctrl = wire.robot, wire.ctrl
    publish_until(robot, Topic.LOWSTATE, _numbered(LOWSTATE, 0), lambda: ctrl.latest(Topic.LOWSTATE), "first sample")
    time.sleep(0.3)  # let repeats of sample 0 that are still in flight arrive
    first = ctrl.latest(Topic.LOWSTATE)
    n = 300
    for k in range(1, n + 1):
        robot.publish(Topic.LOWSTATE, _numbered(LOWSTATE, k))
    last = _numbered(LOWSTATE, n)
    if wire.delivers_bursts:
        wait_for(lambda: ctrl.latest(Topic.LOWSTATE).data == last, what="the last sample")
    else:  # the burst's last sample itself may be dropped: re-send it until it is the latest
        publish_until(robot, Topic.LOWSTATE, last, lambda: ctrl.latest(Topic.LOWSTATE).data == last, "the last sample")
    latest = ctrl.latest(Topic.LOWSTATE)
    assert first.seq < latest.seq
    if wire.delivers_bursts:
        assert latest.seq <= first.seq + n  # counts what arrived, never more
    # wait_newer hands out the newest sample, not the next one in line
    assert ctrl.wait_newer(Topic.LOWSTATE, first.seq, timeout_s=1.0).data == last
    if wire.delivers_bursts:  # (zenoh: re-sends of `last` may still be in flight)
        assert ctrl.wait_newer(Topic.LOWSTATE, latest.seq, timeout_s=0.05) is None


def test_close_while_publishing_and_receiving_does_not_hang(wire):
    robot, ctrl = wire.robot, wire.ctrl
    errors: list[BaseException] = []
    counts = {"robot": 0, "ctrl": 0}

    def hammer(endpoint, topic, data, key):
        try:
            while True:
                endpoint.publish(topic, data)
                counts[key] += 1
                time.sleep(0)
        except TransportError as exc:
            errors.append(exc)

    threads = [
        threading.Thread(target=hammer, args=(robot, Topic.LOWSTATE, LOWSTATE, "robot"), daemon=True),
        threading.Thread(target=hammer, args=(ctrl, Topic.LOWCMD, LOWCMD, "ctrl"), daemon=True),
    ]
    for t in threads:
        t.start()
    wait_for(lambda: ctrl.latest(Topic.LOWSTATE) and counts["ctrl"] > 10, what="traffic")
    closer = threading.Thread(target=lambda: (ctrl.close(), robot.close()), daemon=True)
    closer.start()
    closer.join(timeout=20)
    assert not closer.is_alive(), "close() hung while a publisher was active"
    for t in threads:
        t.join(timeout=20)
        assert not t.is_alive(), "publisher thread did not stop after close"
    assert len(errors) == 2 and all("after close" in str(e) for e in errors)
    ctrl.close()  # idempotent
    robot.close()
    with pytest.raises(TransportError, match="after close"):
        ctrl.publish(Topic.LOWCMD, LOWCMD)


def test_role_topic_and_size_errors_say_what_is_allowed(wire):
    ctrl = wire.ctrl
    with pytest.raises(
        ValueError,
        match=r"role controller does not publish rt/lowstate; it can "
        r"publish: rt/lowcmd",
    ):
        ctrl.publish(Topic.LOWSTATE, LOWSTATE)
    with pytest.raises(ValueError, match=r"role controller does not read rt/lowcmd"):
        ctrl.latest(Topic.LOWCMD)
    with pytest.raises(ValueError, match=r"unknown topic 'rt/nope'; known topics: rt/lowcmd"):
        ctrl.latest("rt/nope")
    with pytest.raises(ValueError, match=r"rt/lowcmd carries framed LowCmd_ of 1004 bytes, got 3"):
        ctrl.publish(Topic.LOWCMD, b"abc")
    with pytest.raises(ValueError, match=r"rt/lowcmd carries framed LowCmd_ of 1004 bytes, got 2092"):
        ctrl.publish(Topic.LOWCMD, LOWSTATE)
    assert ctrl.latest(Topic.LOWSTATE) is None  # nothing yet is not an error
    ctrl.publish("rt/lowcmd", LOWCMD)  # topic names work too


def test_only_dds_carries_rpc(wire):
    assert wire.robot.supports_rpc is wire.kind.startswith("dds")
    assert wire.ctrl.supports_rpc is wire.robot.supports_rpc


# -- two processes: the recorded SDK bytes cross the wire unchanged ------------------------------


@pytest.mark.parametrize("kind", ["dds", "zenoh"])
def test_two_processes_exchange_sdk_vectors_byte_for_byte(kind, tmp_path):
    if kind == "dds":
        domain = fresh_domain()
        # CYCLONEDDS_URI pointing elsewhere must not matter: the transport passes its own config.
        bogus_uri = (
            '<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="eth9"/>'
            "</Interfaces></General></Domain></CycloneDDS>"
        )
        peer_args, env = ("--kind", "dds", "--domain", str(domain)), {"CYCLONEDDS_URI": bogus_uri}

        def controller():
            return open_dds(Role.CONTROLLER, iface="lo", domain=domain)
    else:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        peer_args, env = ("--kind", "zenoh", "--listen", endpoint), {}

        def controller():
            return open_transport("zenoh", Role.CONTROLLER, connect=[endpoint], listen=[])

    with PeerProcess(
        *peer_args,
        "--role",
        "robot",
        "--publish",
        "rt/lowstate=tests/vectors/lowstate_pattern.cdr",
        "--expect",
        "rt/lowcmd",
        "--out",
        str(tmp_path),
        env=env,
    ) as robot:
        robot.wait_line("ready")
        with controller() as ctrl:
            state = publish_until(
                ctrl,
                Topic.LOWCMD,
                LOWCMD,
                lambda: ctrl.latest(Topic.LOWSTATE),
                f"rt/lowstate from the robot process over {kind}",
            )
            robot.wait_line("got rt/lowcmd")
        assert robot.stop() == 0, robot.stderr
    assert state.data == LOWSTATE
    assert decode_lowstate(state.data).crc_ok
    assert state.seq >= 1 and state.t_recv_ns > 0
    received_cmd = (tmp_path / "rt_lowcmd.bin").read_bytes()
    assert received_cmd == LOWCMD
    assert decode_lowcmd(received_cmd).crc_ok
