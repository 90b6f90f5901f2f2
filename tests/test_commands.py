"""Command sources: fixed, remote sticks, keyboard, and a real zenoh key on loopback."""

from __future__ import annotations

import json
import socket
import struct
import time

import pytest

from firmware_msgs.remote import RemoteState
from g1runtime.policy.command_ranges import CommandRanges
from g1runtime.runtime.commands import TOUR, CommandSchedule, FixedCommand, KeyboardCommand, RemoteSticks, ZenohCommand


def test_fixed_command_parse():
    assert FixedCommand.parse("0.3,-0.1,0.2").command(0.0, None).tolist() == [0.3, -0.1, 0.2]
    for bad in ("0.3,0", "a,b,c", "nan,0,0"):
        with pytest.raises(ValueError, match="three numbers 'vx,vy,wz'"):
            FixedCommand.parse(bad)


def test_remote_sticks_map_to_the_command_ranges():
    sticks = RemoteSticks(ranges=CommandRanges(vx_mps=(-0.5, 1.0), vy_mps=(-1.0, 1.0), wz_radps=(-0.5, 0.5)))
    full_forward = sticks.command(0.0, RemoteState(ly=1.0))
    assert full_forward.tolist() == pytest.approx([1.0, 0.0, 0.0])
    assert sticks.command(0.0, RemoteState(ly=-1.0))[0] == pytest.approx(-0.5)  # asymmetric range
    assert sticks.command(0.0, RemoteState(lx=-1.0))[1] == pytest.approx(1.0)  # stick left = +vy
    assert sticks.command(0.0, RemoteState(rx=-1.0))[2] == pytest.approx(0.5)  # right stick left = +wz
    assert not sticks.command(0.0, RemoteState(ly=0.05, lx=-0.07)).any()  # inside the deadzone
    assert not sticks.command(0.0, None).any()


def test_keyboard_command_steps_and_zeroes():
    kb = KeyboardCommand()
    for ch in "wwad j":
        kb.key(ch)
    assert kb.command(0.0, None).tolist() == pytest.approx([0.2, 0.0, 0.1])
    assert not kb.key("?")
    kb.key("z")
    assert not kb.command(0.0, None).any()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_zenoh_command_over_loopback_and_timeout():
    import zenoh

    from g1runtime.transport.base import Role
    from g1runtime.transport.zenoh import ZenohConfig, session_config

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    source = ZenohCommand("test/cmd_vel", listen=(endpoint,), timeout_s=0.5)
    pub_session = zenoh.open(session_config(ZenohConfig(connect=(endpoint,)), Role.MONITOR))
    try:
        pub = pub_session.declare_publisher("test/cmd_vel")
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not source.command(0.0, None).any():
            pub.put(json.dumps({"vx": 0.3, "vy": -0.1, "wz": 0.2}))
            time.sleep(0.05)
        assert source.command(0.0, None).tolist() == pytest.approx([0.3, -0.1, 0.2])
        pub.put(struct.pack("<3f", 0.1, 0.0, 0.0))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and source.command(0.0, None)[0] != pytest.approx(0.1):
            time.sleep(0.02)
        assert source.command(0.0, None)[0] == pytest.approx(0.1)
        time.sleep(0.8)  # no new command: decays to zero
        assert not source.command(0.0, None).any()
    finally:
        pub_session.close()
        source.close()


def test_zenoh_payload_errors():
    with pytest.raises(ValueError, match="three finite numbers"):
        ZenohCommand.decode(b"[1, 2]")
    assert ZenohCommand.decode(b"[0.1, 0.2, 0.3]").tolist() == pytest.approx([0.1, 0.2, 0.3])


class _Driven:
    def __init__(self, since):
        self.since = since

    def policy_since(self):
        return self.since


def test_a_schedule_runs_from_the_moment_the_policy_drove_and_is_zero_before_and_after():
    driven = _Driven(None)
    schedule = CommandSchedule.parse("1@0.3,0,0 0.5@0,0,-0.2")
    schedule.bind(driven)
    assert not schedule.command(10.0, None).any() and not schedule.finished(10.0)  # not driving yet
    driven.since = 4.0
    assert schedule.command(4.0, None).tolist() == [0.3, 0.0, 0.0]
    assert schedule.command(4.99, None).tolist() == [0.3, 0.0, 0.0]
    assert schedule.command(5.0, None).tolist() == [0.0, 0.0, -0.2] and not schedule.finished(5.49)
    assert not schedule.command(5.5, None).any() and schedule.finished(5.5) and schedule.duration_s == 1.5
    assert CommandSchedule.parse("tour").segments == TOUR and TOUR[0][1] == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("text", ["", "3", "3@0.3,0", "0@0,0,0", "-1@0,0,0", "x@0,0,0", "3@nan,0,0", "tours"])
def test_a_bad_schedule_is_refused_with_what_is_expected(text):
    with pytest.raises(ValueError, match="SECONDS@vx,vy,wz"):
        CommandSchedule.parse(text)
