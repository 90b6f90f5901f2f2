"""The motion switcher: Unitree's RPC service that owns the robot's built-in motion controller.

One module for both sides of it: the API ids, the client the runtime uses before low-level control
(`check_mode` → `release_mode` until the name is empty), and the server a simulated robot runs
(`MotionSwitcherServer`: which built-in mode owns the robot, as CheckMode/SelectMode/ReleaseMode
answer and change it). The wire mechanism is `g1runtime.transport.rpc`; facts §1.7.

RPC runs on DDS only (it needs the transport's participant): a transport says so with
`supports_rpc`.
"""

from __future__ import annotations

import enum
import json
import logging
import threading

from g1runtime.transport.base import Transport
from g1runtime.transport.rpc import RpcClient, RpcCode, RpcError, RpcServer

_log = logging.getLogger(__name__)

SERVICE = "motion_switcher"
"""The service name (topics rt/api/motion_switcher/request|response)."""
API_VERSION = "1.0.0.1"
"""What the robot's motion switcher answers to API id 1."""


class Api(enum.IntEnum):
    """The motion switcher's API ids."""

    CHECK_MODE = 1001
    SELECT_MODE = 1002
    RELEASE_MODE = 1003


class MotionSwitcherClient:
    """Client of the robot's `motion_switcher`: who owns the robot, and releasing it.

    The release pattern before low-level control: while `check_mode()["name"]` is non-empty, call
    `release_mode()` and check again (the SDK example sleeps 1 s in between).
    """

    def __init__(self, participant, *, timeout_s: float = 5.0):
        """`participant`: a DdsTransport or a cyclonedds DomainParticipant."""
        self._rpc = RpcClient(participant, SERVICE, timeout_s=timeout_s)

    def check_mode(self) -> dict:
        """The current mode as the robot reports it, e.g. {"name": "ai", ...}; name "" = released."""
        data = self._rpc.call(Api.CHECK_MODE, "{}")
        try:
            mode = json.loads(data)
        except ValueError:
            mode = None
        if not isinstance(mode, dict):
            raise RpcError(
                f"RPC {SERVICE}/{int(Api.CHECK_MODE)}: reply data {data!r} is not a JSON object",
                code=RpcCode.CLIENT_API_DATA,
                service=SERVICE,
                api_id=Api.CHECK_MODE,
            )
        return mode

    def select_mode(self, name: str) -> None:
        """Hand the robot to the built-in service `name` (e.g. "ai", "normal")."""
        self._rpc.call(Api.SELECT_MODE, json.dumps({"name": name}))

    def release_mode(self) -> None:
        """Release the robot from its built-in motion service (needed before rt/lowcmd)."""
        self._rpc.call(Api.RELEASE_MODE, "{}")

    def close(self) -> None:
        self._rpc.close()

    def __enter__(self) -> MotionSwitcherClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class MotionSwitcherServer:
    """The robot's side: `mode_name` is the built-in mode that owns the robot ("" = released, debug mode).

    While it is non-empty a robot ignores LowCmd_ (the mirror asks `mode_name`). `serve(transport)`
    answers the RPC on a DDS transport's participant until `close()`; without RPC the mode can
    only be what it started as.
    """

    def __init__(self, mode_name: str = ""):
        self._mode_name = mode_name
        self._lock = threading.Lock()
        self._rpc: RpcServer | None = None

    @property
    def mode_name(self) -> str:
        return self._mode_name

    def serve(self, transport: Transport) -> None:
        """Answer CheckMode/SelectMode/ReleaseMode on `transport` (needs `supports_rpc`)."""
        if not transport.supports_rpc:
            raise ValueError(f"the motion switcher RPC needs a DDS transport; {transport!r} has no RPC")
        if self._rpc is not None:
            return
        self._rpc = RpcServer(
            transport,
            SERVICE,
            {Api.CHECK_MODE: self.check_mode, Api.SELECT_MODE: self.select_mode, Api.RELEASE_MODE: self.release_mode},
            api_version=API_VERSION,
        )

    def close(self) -> None:
        if self._rpc is not None:
            self._rpc.close()
            self._rpc = None

    # -- handlers: parameter JSON -> (status code, data JSON) ----------------------------------------
    def check_mode(self, _parameter: str) -> tuple[int, str]:
        # The SDK's Python client reads "name"; unitree_ros2's G1 client also reads "form" ("0" = standard).
        return RpcCode.OK, json.dumps({"form": "0", "name": self._mode_name})

    def select_mode(self, parameter: str) -> tuple[int, str]:
        try:
            name = json.loads(parameter)["name"]
        except (ValueError, KeyError, TypeError):
            return RpcCode.SERVER_API_PARAMETER, ""
        if not isinstance(name, str) or not name:
            return RpcCode.SERVER_API_PARAMETER, ""
        _log.info("motion switcher: SelectMode(%r) — built-in mode now owns the robot (LowCmd_ ignored)", name)
        with self._lock:
            self._mode_name = name
        return RpcCode.OK, ""

    def release_mode(self, _parameter: str) -> tuple[int, str]:
        with self._lock:
            if self._mode_name:
                _log.info("motion switcher: ReleaseMode — %r released, LowCmd_ now drives the motors", self._mode_name)
            self._mode_name = ""
        return RpcCode.OK, ""
