"""Unitree RPC over real CycloneDDS on loopback: the motion switcher, timeouts, error codes."""

from __future__ import annotations

import json
import time

import pytest

from g1runtime.transport import Role
from g1runtime.transport.dds import open_dds
from g1runtime.transport.motion_switcher import SERVICE as MOTION_SWITCHER
from g1runtime.transport.motion_switcher import MotionSwitcherClient
from g1runtime.transport.rpc import (
    RpcClient,
    RpcCode,
    RpcError,
    RpcServer,
    RpcTimeout,
)
from tests.support.transport_peer import PeerProcess


def test_motion_switcher_release_against_a_server_process(domain):
    with (
        PeerProcess("--kind", "dds", "--domain", str(domain), "--role", "robot", "--rpc-mode", "ai") as robot,
        open_dds(Role.CONTROLLER, iface="lo", domain=domain) as ctrl,
    ):
        robot.wait_line("ready")
        with MotionSwitcherClient(ctrl, timeout_s=15.0) as switcher:
            assert switcher.check_mode()["name"] == "ai"
            switcher.release_mode()
            assert switcher.check_mode() == {"form": "0", "name": ""}
            with pytest.raises(RpcError, match=r"code 3203 \(SERVER_API_NOT_IMPL\)") as info:
                switcher.select_mode("ai")  # this server has no SelectMode
            assert info.value.code == RpcCode.SERVER_API_NOT_IMPL and info.value.api_id == 1002
        assert robot.stop() == 0, robot.stderr


def test_no_server_times_out_cleanly_with_a_typed_error(domain):
    with (
        open_dds(Role.CONTROLLER, iface="lo", domain=domain) as ctrl,
        MotionSwitcherClient(ctrl.participant, timeout_s=0.5) as switcher,
    ):
        t0 = time.monotonic()
        with pytest.raises(
            RpcTimeout,
            match=r"RPC motion_switcher/1001: no server discovered "
            r"within 0\.5 s",
        ) as info:
            switcher.check_mode()
        assert time.monotonic() - t0 < 30  # bounded (a hang guard, not a timing check)
    assert info.value.code == RpcCode.CLIENT_SEND and info.value.service == MOTION_SWITCHER


def test_server_errors_and_silent_server(domain):
    def slow(_p):
        time.sleep(1.0)
        return 0, "{}"

    def broken(_p):
        raise RuntimeError("handler bug")

    handlers = {
        1001: lambda _p: (0, "not json"),
        1002: slow,
        1003: broken,
        2000: lambda p: (0, json.dumps({"echo": json.loads(p)})),
        2001: lambda _p: (3204, "ignored"),
    }
    with (
        open_dds(Role.ROBOT, iface="lo", domain=domain) as robot,
        open_dds(Role.CONTROLLER, iface="lo", domain=domain) as ctrl,
        RpcServer(robot, MOTION_SWITCHER, handlers, api_version="1.0.0.1"),
        RpcClient(ctrl, MOTION_SWITCHER, timeout_s=15.0) as client,
    ):
        assert client.call(1) == "1.0.0.1"  # internal API: the server's version
        assert client.call(2000, '{"a": 1}') == '{"echo": {"a": 1}}'
        with pytest.raises(RpcError, match=r"code 3204") as info:
            client.call(2001)
        assert info.value.code == RpcCode.SERVER_API_PARAMETER
        with pytest.raises(RpcError, match=r"code 3202 \(SERVER_INTERNAL\)"):
            client.call(1003)
        with pytest.raises(RpcTimeout, match=r"no reply within 0\.3 s") as info:
            client.call(1002, timeout_s=0.3)
        assert info.value.code == RpcCode.CLIENT_API_TIMEOUT
        switcher = MotionSwitcherClient(ctrl, timeout_s=15.0)
        with pytest.raises(RpcError, match=r"reply data 'not json' is not a JSON object") as info:
            switcher.check_mode()
        assert info.value.code == RpcCode.CLIENT_API_DATA
        switcher.close()


def test_bad_arguments():
    with pytest.raises(TypeError, match="expected a DdsTransport or a cyclonedds DomainParticipant"):
        RpcClient(object(), MOTION_SWITCHER)
    with pytest.raises(ValueError, match="service name 'a/b'"):
        RpcClient(object(), "a/b")
    with pytest.raises(ValueError, match="timeout_s=0"):
        MotionSwitcherClient(object(), timeout_s=0)
