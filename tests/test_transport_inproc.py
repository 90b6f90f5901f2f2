"""In-process transport and the shared slot/endpoint machinery of every transport."""

from __future__ import annotations

import itertools
import threading

import pytest

from g1runtime.transport import (
    InprocBus,
    Role,
    Topic,
    Transport,
    TransportError,
    open_transport,
)
from tests.support.vectors import load_vector

LOWSTATE = load_vector("lowstate_pattern")
LOWSTATE_REMOTE = load_vector("lowstate_remote")
LOWCMD = load_vector("lowcmd_ramp")


@pytest.fixture
def bus():
    ticks = itertools.count(1000, 10)
    return InprocBus(clock_ns=lambda: next(ticks))


def test_delivery_is_synchronous_with_seq_and_clock(bus):
    ctrl, robot, monitor = (bus.endpoint(r) for r in (Role.CONTROLLER, Role.ROBOT, Role.MONITOR))
    assert isinstance(ctrl, Transport)
    assert ctrl.latest(Topic.LOWSTATE) is None
    robot.publish(Topic.LOWSTATE, LOWSTATE)
    first = ctrl.latest(Topic.LOWSTATE)  # there before publish returned: no waiting
    assert (first.data, first.seq, first.t_recv_ns) == (LOWSTATE, 1, 1000)
    assert monitor.latest(Topic.LOWSTATE).data == LOWSTATE  # observers see state too
    robot.publish(Topic.LOWSTATE, LOWSTATE_REMOTE)
    assert ctrl.latest(Topic.LOWSTATE).seq == 2
    assert ctrl.latest(Topic.LOWSTATE).data == LOWSTATE_REMOTE  # keep-last-1
    ctrl.publish(Topic.LOWCMD, bytearray(LOWCMD))
    got = robot.latest(Topic.LOWCMD)
    assert got.data == LOWCMD and type(got.data) is bytes  # copied, immutable


def test_listeners_run_in_the_publishers_thread_and_a_raising_one_is_contained(bus, caplog):
    ctrl, robot = bus.endpoint(Role.CONTROLLER), bus.endpoint(Role.ROBOT)
    seen: list[tuple[int, int]] = []

    def broken(_sample):
        raise RuntimeError("logger bug")

    ctrl.add_listener(Topic.LOWSTATE, broken)
    ctrl.add_listener(Topic.LOWSTATE, lambda s: seen.append((s.seq, threading.get_ident())))
    robot.publish(Topic.LOWSTATE, LOWSTATE)
    robot.publish(Topic.LOWSTATE, LOWSTATE)
    assert seen == [(1, threading.get_ident()), (2, threading.get_ident())]
    assert "must not raise" in caplog.text
    with pytest.raises(TypeError, match="must be callable"):
        ctrl.add_listener(Topic.LOWSTATE, "not callable")


def test_wait_newer(bus):
    ctrl, robot = bus.endpoint(Role.CONTROLLER), bus.endpoint(Role.ROBOT)
    assert ctrl.wait_newer(Topic.LOWSTATE, 0, timeout_s=0.01) is None
    robot.publish(Topic.LOWSTATE, LOWSTATE)
    assert ctrl.wait_newer(Topic.LOWSTATE, 0, timeout_s=0.0).seq == 1  # already newer: no wait
    result = {}

    def waiter():
        result["sample"] = ctrl.wait_newer(Topic.LOWSTATE, 1, timeout_s=30.0)

    t = threading.Thread(target=waiter)
    t.start()
    robot.publish(Topic.LOWSTATE, LOWSTATE_REMOTE)
    t.join(timeout=30)
    assert result["sample"].seq == 2 and result["sample"].data == LOWSTATE_REMOTE


def test_close_wakes_waiters_and_is_idempotent(bus):
    ctrl, robot = bus.endpoint(Role.CONTROLLER), bus.endpoint(Role.ROBOT)
    robot.publish(Topic.LOWSTATE, LOWSTATE)
    errors = []

    def waiter():
        try:
            ctrl.wait_newer(Topic.LOWSTATE, 1, timeout_s=30.0)
        except TransportError as exc:
            errors.append(exc)

    t = threading.Thread(target=waiter)
    t.start()
    ctrl.close()
    t.join(timeout=30)
    assert not t.is_alive() and "closed while waiting" in str(errors[0])
    ctrl.close()
    assert ctrl.latest(Topic.LOWSTATE).seq == 1  # the last sample stays readable
    robot.publish(Topic.LOWSTATE, LOWSTATE)  # a closed endpoint no longer receives
    assert ctrl.latest(Topic.LOWSTATE).seq == 1
    with pytest.raises(TransportError, match=r"publish on rt/lowcmd after close"):
        ctrl.publish(Topic.LOWCMD, LOWCMD)


def test_a_monitor_publishes_nothing(bus):
    # (the controller's role, topic and size errors: tests/test_transport_contract.py, every transport)
    monitor = bus.endpoint(Role.MONITOR)
    with pytest.raises(
        ValueError,
        match=r"role monitor does not publish rt/lowcmd; it can "
        r"publish: nothing",
    ):
        monitor.publish(Topic.LOWCMD, LOWCMD)


def test_open_transport_factory(bus):
    with open_transport("inproc", Role.ROBOT, bus=bus) as robot:
        assert robot.role is Role.ROBOT
    with pytest.raises(
        ValueError,
        match=r"unknown transport kind 'udp'; expected one of dds, "
        r"zenoh, inproc",
    ):
        open_transport("udp", Role.ROBOT)
    with pytest.raises(TypeError, match=r"bus=InprocBus\(\)"):
        open_transport("inproc", Role.ROBOT)
    with pytest.raises(TypeError, match="role must be a Role"):
        bus.endpoint("robot")
