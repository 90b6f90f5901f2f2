"""Zenoh transport: the same framed CDR payloads under key expressions named like the DDS topics.

A sample published on `rt/lowcmd` here carries exactly the bytes a DDS writer would put on the
DDS topic `rt/lowcmd` (encapsulation header included), so a zenoh–DDS bridge on the robot
(zenoh-bridge-dds maps topic names to keys one to one) forwards it unchanged; `key_prefix`
matches a bridge started with a scope.

Network exposure is opt-in: multicast and gossip scouting are off, so peers meet only through the
endpoints given here, and by default nothing listens beyond loopback — the robot side listens on
`tcp/127.0.0.1:7447` and the controller and monitor connect to it. Publishers use congestion
control DROP (a slow or stalled peer makes zenoh drop the sample instead of blocking `publish`),
priority REAL_TIME and express (no batching delay).

Who writes (`Transport.writers`): zenoh announces no publishers, so each publisher declares a
liveliness token `g1rt_writer/<session id>/<host>/<pid>/<tag>/<topic>` and every session follows
those tokens (history included). Tokens travel like any declaration: a session sees those of the
sessions it is linked to and, through a router (zenoh-bridge-dds on the robot is one), everyone's.
Peers do not forward for other peers, so in the dry run's star (every controller connected to the
mirror only) the mirror sees all writers and a controller sees none of the others.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import re
import socket
import threading
import time
from dataclasses import dataclass

import zenoh
import zenoh.handlers

from g1runtime.transport.base import (
    PUBLISHES,
    SUBSCRIBES,
    EndpointBase,
    Role,
    Topic,
    TransportError,
    WriterInfo,
    check_tag,
)

_log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the robot side listens, and the controller side connects, when not told otherwise."""

MODES = ("peer", "client")
_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_PATH_PROTOCOLS = ("unixsock-stream",)
_ENDPOINT_RE = re.compile(r"^(?P<proto>[A-Za-z0-9-]+)/(?P<addr>[^?#]+)(?:\?[^#]*)?(?:#.*)?$")
_HOSTNAME_RE = re.compile(
    r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
    r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$"
)
_KEY_PREFIX_RE = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")


def check_endpoint(endpoint: str, *, listen: bool = False) -> str:
    """`endpoint` if it is a zenoh locator we can use; TransportError naming it otherwise.

    zenoh itself accepts e.g. "tcp/127.0.0.1" or port 99999 in the config and only fails (or
    retries forever) at connect time, so the form is checked here.
    """
    expected = f"expected <protocol>/<host>:<port>, e.g. {DEFAULT_ENDPOINT}"

    def bad(why: str) -> TransportError:
        return TransportError(f"zenoh endpoint {endpoint!r} does not parse: {why}; {expected}")

    if not isinstance(endpoint, str):
        raise bad("not a string")
    m = _ENDPOINT_RE.match(endpoint)
    if m is None:
        raise bad("no '<protocol>/' part")
    proto, addr = m["proto"], m["addr"]
    if proto in _PATH_PROTOCOLS:
        return endpoint
    if proto not in _HOST_PORT_PROTOCOLS:
        raise bad(f"unknown protocol {proto!r} (known: {', '.join(_HOST_PORT_PROTOCOLS + _PATH_PROTOCOLS)})")
    host, sep, port = addr.rpartition(":")
    if not sep or not host:
        raise bad("missing ':<port>'")
    if not port.isdigit() or not (0 if listen else 1) <= int(port) <= 65535:
        raise bad(f"port {port!r} is not a number in {0 if listen else 1}..65535")
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise bad(f"{host} is not an IPv6 address") from None
    elif re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise bad(f"{host!r} is not an IPv4 address") from None
    elif not _HOSTNAME_RE.match(host):
        raise bad(f"{host!r} is not an IPv4 address, [IPv6] address or host name")
    return endpoint


@dataclass(frozen=True, kw_only=True, slots=True)
class ZenohConfig:
    """How a zenoh transport joins the network."""

    mode: str = "peer"
    """"peer" (direct links) or "client" (through a router / the bridge's router)."""
    connect: tuple[str, ...] | None = None
    """Endpoints to connect to. None: the controller and monitor connect to DEFAULT_ENDPOINT."""
    listen: tuple[str, ...] | None = None
    """Endpoints to listen on. None: the robot listens on DEFAULT_ENDPOINT, others nowhere."""
    key_prefix: str = ""
    """Prepended to every key ("<prefix>/rt/lowcmd"), e.g. a bridge's scope; "" for none."""
    multicast_scouting: bool = False
    """Let zenoh scout peers by UDP multicast (off: nothing is announced on the LAN)."""

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode {self.mode!r}: expected one of {', '.join(MODES)}")
        for name in ("connect", "listen"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, str) or not isinstance(value, tuple)):
                raise ValueError(
                    f"{name} must be a tuple of endpoint strings such as ({DEFAULT_ENDPOINT!r},), got {value!r}"
                )
        if self.key_prefix and not _KEY_PREFIX_RE.match(self.key_prefix):
            raise ValueError(
                f"key_prefix {self.key_prefix!r}: expected plain chunks separated by "
                f"'/', no wildcards and no leading or trailing '/' (e.g. 'g1')"
            )
        if self.mode == "client" and self.listen:
            raise ValueError("a zenoh client does not listen; use mode='peer' to listen")

    def endpoints(self, role: Role) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(connect, listen) for `role`, defaults filled in."""
        robot = role is Role.ROBOT
        connect = self.connect if self.connect is not None else (() if robot else (DEFAULT_ENDPOINT,))
        listen = self.listen if self.listen is not None else ((DEFAULT_ENDPOINT,) if robot else ())
        if self.mode == "client":
            listen = ()
        return connect, listen

    def key(self, topic: Topic) -> str:
        return f"{self.key_prefix}/{topic.value}" if self.key_prefix else topic.value


def session_config(config: ZenohConfig, role: Role) -> zenoh.Config:
    """The zenoh.Config for `config` and `role` (endpoints checked)."""
    connect, listen = config.endpoints(role)
    for e in connect:
        check_endpoint(e)
    for e in listen:
        check_endpoint(e, listen=True)
    if config.mode == "client" and not connect:
        raise TransportError(
            f"a zenoh client needs at least one endpoint to connect to, e.g. connect=({DEFAULT_ENDPOINT!r},)"
        )
    settings = {
        "mode": config.mode,
        "connect/endpoints": list(connect),
        "listen/endpoints": list(listen),
        "scouting/multicast/enabled": config.multicast_scouting,
        "scouting/gossip/enabled": False,
        # Return from open() at once instead of waiting 500 ms for scouting we switched off; the
        # connect endpoints are dialled (and re-dialled) in the background either way.
        "scouting/delay": 0,
        # Reconnect quickly after the other side restarts (zenoh's default backs off to 4 s).
        "connect/retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2},
        # Our payloads (<= 2 kB) sit far below the shared-memory threshold; don't map a pool.
        "transport/shared_memory/enabled": False,
    }
    zconfig = zenoh.Config()
    for key, value in settings.items():
        try:
            zconfig.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh rejected config {key}={value!r}: {exc}") from exc
    return zconfig


WRITER_TOKENS = "g1rt_writer"
"""Key chunk under which every publisher declares a liveliness token (zenoh has no publisher
discovery of its own): `g1rt_writer/<session id>/<host>/<pid>/<tag or ->/<topic>`."""


def _chunk(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.:-]", "_", text) or "-"


class ZenohTransport(EndpointBase):
    """A `Transport` over one zenoh session: a publisher or a subscriber per topic, a liveliness
    token per publisher, and a liveliness subscriber that tracks everyone else's tokens."""

    def __init__(self, role: Role, config: ZenohConfig, *, tag: str = ""):
        super().__init__(role, name=f"zenoh[{config.mode}]", tag=tag)
        self.config = config
        zconfig = session_config(config, role)
        try:
            self._session = zenoh.open(zconfig)
        except zenoh.ZError as exc:
            connect, listen = config.endpoints(role)
            raise TransportError(
                f"zenoh session did not open (connect={list(connect)}, listen={list(listen)}): {exc}"
            ) from exc
        self._publishers: dict[Topic, zenoh.Publisher] = {}
        self._subscribers: list = []
        self._tokens: list = []
        self._zid = str(self._session.zid())
        self._writer_lock = threading.Lock()
        self._writer_keys: dict[str, tuple[str, WriterInfo]] = {}  # token key -> (topic, info)
        self._writers_by_topic: dict[str, tuple[WriterInfo, ...]] = {}
        try:
            tokens = config.key(Topic.LOWCMD).removesuffix(Topic.LOWCMD.value) + WRITER_TOKENS
            self._subscribers.append(
                self._session.liveliness().declare_subscriber(
                    tokens + "/**", zenoh.handlers.Callback(self._on_token, indirect=False), history=True
                )
            )
            me = f"{tokens}/{self._zid}/{_chunk(socket.gethostname())}/{os.getpid()}/{tag or '-'}"
            for t in PUBLISHES[role]:
                self._tokens.append(self._session.liveliness().declare_token(f"{me}/{t.value}"))
            for t in PUBLISHES[role]:
                self._publishers[t] = self._session.declare_publisher(
                    config.key(t),
                    congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.REAL_TIME,
                    express=True,
                )
            for t in SUBSCRIBES[role]:
                # indirect=False: run the callback on zenoh's receive thread. The default hands
                # each sample to an extra, non-daemon Python thread: one more wake-up per sample,
                # and an unclosed session then keeps the interpreter from exiting.
                handler = zenoh.handlers.Callback(self._on_sample_callback(t), indirect=False)
                self._subscribers.append(self._session.declare_subscriber(config.key(t), handler))
        except zenoh.ZError as exc:
            self._session.close()
            raise TransportError(f"{self.name}: declaring publishers/subscribers failed: {exc}") from exc
        _log.info("%s open as %s (connect=%s, listen=%s)", self.name, role.value, *config.endpoints(role))

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        parts = key.split("/")
        at = parts.index(WRITER_TOKENS) if WRITER_TOKENS in parts else -1
        if at < 0 or len(parts) < at + 6 or parts[at + 1] == self._zid:
            return
        zid, host, pid, tag = parts[at + 1 : at + 5]
        topic = "/".join(parts[at + 5 :])
        with self._writer_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._writer_keys[key] = (
                    topic,
                    WriterInfo(
                        writer_id=zid,
                        participant=zid,
                        tag="" if tag == "-" else tag,
                        host=host,
                        pid=int(pid) if pid.isdigit() else None,
                    ),
                )
            else:
                self._writer_keys.pop(key, None)
            by_topic: dict[str, list[WriterInfo]] = {}
            for name, info in self._writer_keys.values():
                by_topic.setdefault(name, []).append(info)
            self._writers_by_topic = {
                name: tuple(sorted(ws, key=lambda w: w.writer_id)) for name, ws in by_topic.items()
            }

    def _writers(self, topic: Topic) -> tuple[WriterInfo, ...]:
        return self._writers_by_topic.get(topic.value, ())

    def _on_sample_callback(self, topic: Topic):
        slot = self._slots[topic]
        put_kind = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            t_ns = time.monotonic_ns()
            if sample.kind == put_kind and not self._closed:
                slot.put(sample.payload.to_bytes(), t_ns)

        return on_sample

    def _send(self, topic: Topic, data: bytes) -> None:
        try:
            self._publishers[topic].put(data)
        except zenoh.ZError as exc:
            if self._closed:
                raise TransportError(f"{self.name}: publish on {topic.value} after close") from exc
            raise TransportError(f"{self.name}: put on {self.config.key(topic)} failed: {exc}") from exc

    def _shutdown(self) -> None:
        for token in self._tokens:
            try:
                token.undeclare()
            except zenoh.ZError:
                pass
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass
        try:
            self._session.close()
        except zenoh.ZError as exc:
            _log.warning("%s: closing the session: %s", self.name, exc)
        _log.info("%s closed", self.name)


def open_zenoh(
    role: Role,
    *,
    mode: str = "peer",
    connect: list[str] | tuple[str, ...] | None = None,
    listen: list[str] | tuple[str, ...] | None = None,
    key_prefix: str = "",
    multicast_scouting: bool = False,
    tag: str = "",
) -> ZenohTransport:
    """Open a zenoh endpoint for `role` (see `ZenohConfig`; None endpoints take role defaults);
    `tag` is what its writers say they are (`Transport.writers`)."""
    try:
        config = ZenohConfig(
            mode=mode,
            connect=None if connect is None else tuple(connect),
            listen=None if listen is None else tuple(listen),
            key_prefix=key_prefix,
            multicast_scouting=multicast_scouting,
        )
        tag = check_tag(tag)
    except ValueError as exc:
        raise TransportError(str(exc)) from exc
    return ZenohTransport(role, config, tag=tag)
