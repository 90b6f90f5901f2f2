"""Unitree's RPC over DDS: a generic client and server (the motion switcher's ids, client and
handlers live in `g1runtime.transport.motion_switcher`).

The wire protocol (`../shared/facts/unitree_dds.md` §1.7): a client writes `Request_` on
`rt/api/<service>/request`; the server answers with `Response_` on `rt/api/<service>/response`,
copying the request's `identity` (id + api_id). Every client of a service reads the same response
topic, so a reply is matched by `identity.id` (a monotonic-ns stamp, unique within the process).
Request header: lease 0, priority 0, noreply false, as the SDK sends it.

Differences from the SDK, on purpose:
- failures raise typed errors (`RpcTimeout`, `RpcError` with Unitree's code) instead of returning
  `(code, None)` that callers then index (`None['name']`, rl_gym#83);
- no background threads or DDS listeners on the client: `call` waits in a WaitSet with the GIL
  released, so nothing runs Python on CycloneDDS's threads;
- before the first request the client waits (within the call's timeout) until a server's endpoints
  have matched ours, instead of sleeping a fixed 0.5 s; "never matched" is code 3102.

The participant is the process's one participant: pass the `DdsTransport` (or a
DomainParticipant) the control loop already uses.
"""

from __future__ import annotations

import ctypes as ct
import enum
import logging
import threading
import time
from collections.abc import Callable

from cyclonedds.core import DDSException, GuardCondition, InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.internal import dds_c_t, load_cyclonedds
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic as DdsTopic
from cyclonedds.util import duration

from firmware_msgs import unitree_api as api
from g1runtime.transport.base import TransportError
from g1runtime.transport.dds import delete_entity

_log = logging.getLogger(__name__)

API_ID_VERSION = 1
"""Internal API id every Unitree server answers with its API version."""


class RpcCode(enum.IntEnum):
    """Unitree's RPC status codes (client 31xx, server 32xx)."""

    OK = 0
    UNKNOWN = 3001
    CLIENT_SEND = 3102
    CLIENT_API_NOT_REG = 3103
    CLIENT_API_TIMEOUT = 3104
    CLIENT_API_NOT_MATCH = 3105
    CLIENT_API_DATA = 3106
    CLIENT_LEASE_INVALID = 3107
    SERVER_SEND = 3201
    SERVER_INTERNAL = 3202
    SERVER_API_NOT_IMPL = 3203
    SERVER_API_PARAMETER = 3204
    SERVER_LEASE_DENIED = 3205
    SERVER_LEASE_NOT_EXIST = 3206
    SERVER_LEASE_EXIST = 3207


def code_name(code: int) -> str:
    try:
        return RpcCode(code).name
    except ValueError:
        return "unlisted"


class RpcError(TransportError):
    """An RPC failed: `code` is Unitree's status code (the server's, or a client-side 31xx)."""

    def __init__(self, message: str, *, code: int, service: str, api_id: int):
        super().__init__(message)
        self.code = code
        self.service = service
        self.api_id = api_id


class RpcTimeout(RpcError):
    """No answer in time: code 3102 (no server ever matched) or 3104 (matched, no reply)."""


def request_topic(service: str) -> str:
    return f"rt/api/{service}/request"


def response_topic(service: str) -> str:
    return f"rt/api/{service}/response"


def _participant_of(owner) -> DomainParticipant:
    participant = getattr(owner, "participant", owner)  # a DdsTransport, or the participant
    if not isinstance(participant, DomainParticipant):
        raise TypeError(f"expected a DdsTransport or a cyclonedds DomainParticipant, got {owner!r}")
    return participant


def _check_service(service: str) -> str:
    if not isinstance(service, str) or not service or "/" in service:
        raise ValueError(f"service name {service!r}: expected a plain name like 'motion_switcher'")
    return service


def _rpc_writer_qos() -> Qos:
    # Reliable matches best-effort and reliable readers alike; a little history so back-to-back
    # requests or replies are not replaced before they are acknowledged.
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(8), Policy.Durability.Volatile
    )


def _rpc_reader_qos() -> Qos:
    # Best-effort matches any writer; depth 8 because all clients' replies share the topic.
    return Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(8), Policy.Durability.Volatile)


_ANY_NOT_READ = SampleState.NotRead | ViewState.Any | InstanceState.Any


class _Matched:
    """Current matched-endpoint counts, read from the C library (no listener callbacks)."""

    def __init__(self):
        lib = load_cyclonedds()  # own CDLL object: setting argtypes here touches nobody else
        self._pub = lib.dds_get_publication_matched_status
        self._pub.argtypes = [dds_c_t.entity, ct.POINTER(dds_c_t.publication_matched_status)]
        self._pub.restype = dds_c_t.returnv
        self._sub = lib.dds_get_subscription_matched_status
        self._sub.argtypes = [dds_c_t.entity, ct.POINTER(dds_c_t.subscription_matched_status)]
        self._sub.restype = dds_c_t.returnv

    def readers_of(self, writer: DataWriter) -> int:
        status = dds_c_t.publication_matched_status()
        return status.current_count if self._pub(writer._ref, ct.byref(status)) == 0 else 0

    def writers_of(self, reader: DataReader) -> int:
        status = dds_c_t.subscription_matched_status()
        return status.current_count if self._sub(reader._ref, ct.byref(status)) == 0 else 0


_id_lock = threading.Lock()
_last_id = 0


def _new_request_id() -> int:
    """A monotonic-ns stamp like the SDK's, strictly increasing within the process."""
    global _last_id
    with _id_lock:
        _last_id = max(time.monotonic_ns(), _last_id + 1)
        return _last_id


class RpcClient:
    """Calls one Unitree RPC service. Thread-safe (one call at a time); close it when done."""

    DISCOVERY_SETTLE_S = 0.1
    """After the first match, let the server's side of discovery finish before the first request."""

    def __init__(self, participant, service: str, *, timeout_s: float = 5.0):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s={timeout_s}: expected a positive number of seconds")
        self.service = _check_service(service)
        self.timeout_s = float(timeout_s)
        dp = _participant_of(participant)
        self._domain_id = dp.domain_id
        self._lock = threading.Lock()
        self._matched_once = False
        self._status = _Matched()
        try:
            self._req_topic = DdsTopic(dp, request_topic(service), api.Request_)
            self._resp_topic = DdsTopic(dp, response_topic(service), api.Response_)
            self._writer = DataWriter(dp, self._req_topic, _rpc_writer_qos())
            self._reader = DataReader(dp, self._resp_topic, _rpc_reader_qos())
            self._condition = ReadCondition(self._reader, _ANY_NOT_READ)
            self._waitset = WaitSet(dp)
            self._waitset.attach(self._condition)
        except DDSException as exc:
            raise TransportError(f"RPC client for {service!r}: creating DDS entities failed: {exc}") from exc
        self._closed = False

    def call(self, api_id: int, parameter: str = "{}", *, timeout_s: float | None = None) -> str:
        """Send one request and return the reply's `data` (JSON text).

        Raises RpcTimeout (3102: no server discovered; 3104: no reply in time) or RpcError with
        the server's status code.
        """
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        with self._lock:
            if self._closed:
                raise TransportError(f"RPC client for {self.service!r} is closed")
            deadline = time.monotonic() + timeout
            self._wait_matched(api_id, timeout, deadline)
            request_id = _new_request_id()
            request = api.Request_(
                header=api.RequestHeader_(
                    identity=api.RequestIdentity_(id=request_id, api_id=api_id),
                    lease=api.RequestLease_(id=0),
                    policy=api.RequestPolicy_(priority=0, noreply=False),
                ),
                parameter=parameter,
                binary=[],
            )
            try:
                self._writer.write(request)
            except DDSException as exc:
                raise RpcError(
                    f"{self._what(api_id)}: sending the request failed: {exc}",
                    code=RpcCode.CLIENT_SEND,
                    service=self.service,
                    api_id=api_id,
                ) from exc
            return self._wait_reply(api_id, request_id, timeout, deadline)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for entity in (
                self._waitset,
                self._condition,
                self._reader,
                self._writer,
                self._resp_topic,
                self._req_topic,
            ):
                delete_entity(entity)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals ------------------------------------------------------------------------------
    def _what(self, api_id: int) -> str:
        return f"RPC {self.service}/{api_id}"

    def _wait_matched(self, api_id: int, timeout: float, deadline: float) -> None:
        while not (self._status.readers_of(self._writer) and self._status.writers_of(self._reader)):
            if time.monotonic() >= deadline:
                raise RpcTimeout(
                    f"{self._what(api_id)}: no server discovered within {timeout:g} s (nothing "
                    f"reads {request_topic(self.service)} on DDS domain {self._domain_id}); is the "
                    f"robot or its mirror running on this interface and domain?",
                    code=RpcCode.CLIENT_SEND,
                    service=self.service,
                    api_id=api_id,
                )
            self._matched_once = False
            time.sleep(0.01)
        if not self._matched_once:
            self._matched_once = True
            time.sleep(min(self.DISCOVERY_SETTLE_S, max(0.0, deadline - time.monotonic())))

    def _wait_reply(self, api_id: int, request_id: int, timeout: float, deadline: float) -> str:
        while True:
            for response in self._reader.take(8):
                if not isinstance(response, api.Response_):
                    continue  # "writer gone" notification
                identity = response.header.identity
                if identity.id != request_id:
                    continue  # another client's reply, or a late one of ours
                if identity.api_id != api_id:
                    raise RpcError(
                        f"{self._what(api_id)}: reply carries api_id {identity.api_id}",
                        code=RpcCode.CLIENT_API_NOT_MATCH,
                        service=self.service,
                        api_id=api_id,
                    )
                code = response.header.status.code
                if code != RpcCode.OK:
                    raise RpcError(
                        f"{self._what(api_id)}: server answered code {code} ({code_name(code)})",
                        code=code,
                        service=self.service,
                        api_id=api_id,
                    )
                return response.data
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RpcTimeout(
                    f"{self._what(api_id)}: no reply within {timeout:g} s (a server is matched but did not answer)",
                    code=RpcCode.CLIENT_API_TIMEOUT,
                    service=self.service,
                    api_id=api_id,
                )
            self._waitset.wait(int(remaining * 1e9) + 1)


Handler = Callable[[str], "tuple[int, str]"]
"""parameter JSON -> (status code, data JSON)."""


class RpcServer:
    """Answers one service's requests from `handlers` (api_id -> handler) in its own thread.

    The mechanism only: what a simulated robot answers (e.g. CheckMode name "" in debug mode) is
    `motion_switcher.MotionSwitcherServer`'s decision. API id 1 returns `api_version`; unknown ids
    get 3203, a handler that raises gets 3202 (and is logged); requests with policy.noreply get no response.
    """

    def __init__(self, participant, service: str, handlers: dict[int, Handler], *, api_version: str = ""):
        self.service = _check_service(service)
        self._handlers = dict(handlers)
        for api_id, handler in self._handlers.items():
            if not isinstance(api_id, int) or not callable(handler):
                raise TypeError(f"handlers must map int api ids to callables, got {api_id!r}: {handler!r}")
        self.api_version = api_version
        dp = _participant_of(participant)
        self._closed = False
        try:
            self._req_topic = DdsTopic(dp, request_topic(service), api.Request_)
            self._resp_topic = DdsTopic(dp, response_topic(service), api.Response_)
            self._reader = DataReader(dp, self._req_topic, _rpc_reader_qos())
            self._writer = DataWriter(dp, self._resp_topic, _rpc_writer_qos())
            self._condition = ReadCondition(self._reader, _ANY_NOT_READ)
            self._guard = GuardCondition(dp)
            self._waitset = WaitSet(dp)
            self._waitset.attach(self._condition)
            self._waitset.attach(self._guard)
        except DDSException as exc:
            raise TransportError(f"RPC server for {service!r}: creating DDS entities failed: {exc}") from exc
        self._thread = threading.Thread(target=self._serve, name=f"rpc {service}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._guard.set(True)
        except DDSException:
            pass
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        for entity in (
            self._waitset,
            self._guard,
            self._condition,
            self._writer,
            self._reader,
            self._resp_topic,
            self._req_topic,
        ):
            delete_entity(entity)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _serve(self) -> None:
        try:
            while not self._closed:
                if self._waitset.wait(500_000_000) == 0:
                    continue
                for request in self._reader.take(8):
                    if isinstance(request, api.Request_) and not self._closed:
                        self._answer(request)
        except DDSException as exc:
            if not self._closed:
                _log.error("RPC server %s stopped: %s", self.service, exc)

    def _answer(self, request: api.Request_) -> None:
        identity = request.header.identity
        api_id = identity.api_id
        code: int = RpcCode.OK
        data = ""
        if api_id == API_ID_VERSION:
            data = self.api_version
        elif api_id not in self._handlers:
            code = RpcCode.SERVER_API_NOT_IMPL
        else:
            try:
                code, data = self._handlers[api_id](request.parameter)
                if not isinstance(data, str):
                    raise TypeError(f"handler returned data {data!r}; expected JSON text (str)")
                code = int(code)
            except Exception:
                _log.exception("RPC %s/%d handler failed", self.service, api_id)
                code, data = RpcCode.SERVER_INTERNAL, ""
            if code != RpcCode.OK:
                data = ""
        if request.header.policy.noreply:
            return
        response = api.Response_(
            header=api.ResponseHeader_(
                identity=api.RequestIdentity_(id=identity.id, api_id=api_id),
                status=api.ResponseStatus_(code=int(code)),
            ),
            data=data,
            binary=[],
        )
        try:
            self._writer.write(response)
        except DDSException as exc:
            _log.warning("RPC %s/%d: sending the response failed: %s", self.service, api_id, exc)
