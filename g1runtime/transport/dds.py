"""CycloneDDS 0.10.x transport: the robot's own wire, carrying framed CDR bytes unchanged.

Why it looks the way it does:

- **One named interface, never auto-detected.** Each transport creates its domain from an
  explicit XML config (`config_xml`) passed to `cyclonedds.domain.Domain(id, xml)` before the
  participant exists, so `CYCLONEDDS_URI` cannot decide anything, and CycloneDDS cannot pick some
  other NIC and multicast on the LAN. On `lo` (no MULTICAST flag on Linux) discovery is unicast
  to 127.0.0.1 with participant-index ports; on a real NIC it is multicast, as the G1 expects.
- **Raw bytes, no Python objects.** The binding's `DataWriter.write` serializes an IdlStruct
  (~300 µs for LowState_) and then calls `ddspy_write(ref, bytes)`; `firmware_msgs.codec`
  already produced exactly those bytes, so `publish` calls `ddspy_write` directly (padded to 4
  like the binding). Receiving is `ddspy_take` → bytes, without `deserialize`. The topic is still
  registered with the IdlStruct class, so the type name, the XTypes type information and hence
  matching with Unitree's SDK and firmware are those of the typed path.
- **Unitree's QoS.** Readers best-effort / KEEP_LAST 1 / volatile; writers reliable
  (max_blocking 100 ms) / KEEP_LAST 1 / volatile, which matches both best-effort and reliable
  readers. With KEEP_LAST 1 a new sample replaces an unacknowledged one in the writer history,
  so a slow, stopped or absent reader never makes `publish` block (measured: `g1bench transport`
  and tests/test_transport_dds.py).
- **Receive path.** `receive="waitset"` (default): one reader thread sleeps in a WaitSet (GIL
  released) and takes samples when they arrive. `receive="listener"` (CycloneDDS's receive thread
  calls into Python, `on_data_available`) is kept for `g1bench transport` only: measured here
  it has *higher* RTT and CPU than the waitset, and it can deadlock the whole process. The 0.10.2
  binding's `ddspy_write` holds the GIL inside `dds_write`; when a same-process writer delivers
  locally to a reader whose listener is already running for a remote sample (and waiting for the
  GIL), CycloneDDS's per-reader listener serialization and the GIL wait on each other (reproduced:
  one in-process and one remote writer on rt/lowstate). The waitset keeps all Python off
  CycloneDDS's threads.

- **Who writes.** `writers(topic)` lists the other participants' writers from the built-in
  DCPSPublication topic (`dds_discovery`), with host and pid from DCPSParticipant and the
  endpoint tag our writers carry in their USER_DATA; the reader thread keeps it up to date.

Why this module is long: one endpoint's construction, receive thread, discovery hook-up and teardown
share its entities and locks and read best together (discovery itself is `dds_discovery`).

CycloneDDS domains are process-global: two transports of one process on the same domain share the
domain (same config required) and each gets its own participant.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import socket
import threading
import time
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.core import (
    DDSException,
    Entity,
    GuardCondition,
    InstanceState,
    Listener,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic as DdsTopic
from cyclonedds.util import duration

from g1runtime.transport.base import (
    FRAMED_SIZE,
    PUBLISHES,
    SUBSCRIBES,
    TOPIC_TYPES,
    EndpointBase,
    Role,
    Topic,
    TransportError,
    WriterInfo,
    check_tag,
)
from g1runtime.transport.dds_discovery import PublicationWatch, user_data

_log = logging.getLogger(__name__)

MAX_DOMAIN_ID = 232
"""Largest domain id whose default RTPS port numbers (7400 + 250·id + offsets) fit in 16 bits."""

RECEIVE_MODES = ("waitset", "listener")
_TAKE_MAX = 8
_WAIT_SLICE_NS = 500_000_000  # reader thread re-checks for close at least this often


def reader_qos() -> Qos:
    """Unitree's SDK reader QoS: best-effort, KEEP_LAST 1, volatile."""
    return Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1), Policy.Durability.Volatile)


def writer_qos(max_blocking_s: float = 0.1) -> Qos:
    """Unitree's SDK writer QoS: reliable (max_blocking 100 ms), KEEP_LAST 1, volatile."""
    return Qos(
        Policy.Reliability.Reliable(duration(seconds=max_blocking_s)),
        Policy.History.KeepLast(1),
        Policy.Durability.Volatile,
    )


@dataclass(frozen=True, kw_only=True, slots=True)
class DdsConfig:
    """Where a DDS transport lives on the network."""

    iface: str
    """Network interface to bind, e.g. "eth0" towards the robot, "lo" for the mirror."""
    domain: int = 0
    """DDS domain id, 0..232. The G1 uses 0; Unitree's simulators use 1."""
    peers: tuple[str, ...] | None = None
    """Unicast discovery peers (IPv4 addresses). None: 127.0.0.1 on lo, multicast elsewhere."""
    receive: str = "waitset"
    """How samples reach the slots: "waitset" (own reader thread) or "listener" (DDS's thread;
    for benchmarks only, it can deadlock with a same-process writer, see the module docstring)."""
    writer_max_blocking_s: float = 0.1
    """Reliable writers' max_blocking_time (Unitree: 0.1 s). KEEP_LAST 1 never reaches it."""

    def __post_init__(self):
        if not isinstance(self.iface, str) or not self.iface:
            raise ValueError(
                f"iface must be a network interface name such as 'lo' or 'eth0', got {self.iface!r}; pass --iface"
            )
        if isinstance(self.domain, bool) or not isinstance(self.domain, int) or not 0 <= self.domain <= MAX_DOMAIN_ID:
            raise ValueError(
                f"DDS domain {self.domain!r} out of range: expected an integer "
                f"0..{MAX_DOMAIN_ID} (the G1 uses 0, Unitree's simulators 1)"
            )
        if self.receive not in RECEIVE_MODES:
            raise ValueError(f"receive={self.receive!r}: expected one of {', '.join(RECEIVE_MODES)}")
        if not 0 <= self.writer_max_blocking_s <= 10:
            raise ValueError(f"writer_max_blocking_s={self.writer_max_blocking_s}: expected 0..10 s")
        if self.peers is not None:
            if isinstance(self.peers, str) or not isinstance(self.peers, tuple):
                raise ValueError(f"peers must be a tuple of IPv4 addresses, got {self.peers!r}")
            for peer in self.peers:
                try:
                    ipaddress.IPv4Address(peer)
                except ValueError:
                    raise ValueError(
                        f"discovery peer {peer!r} is not an IPv4 address (expected e.g. '192.168.123.161')"
                    ) from None

    @property
    def effective_peers(self) -> tuple[str, ...]:
        if self.peers is not None:
            return self.peers
        return ("127.0.0.1",) if self.iface == "lo" else ()


def available_interfaces() -> list[str]:
    """Names of this machine's network interfaces, in kernel index order."""
    try:
        return [name for _, name in sorted(socket.if_nameindex())]
    except OSError:
        try:
            return sorted(os.listdir("/sys/class/net"))
        except OSError:
            return []


def check_interface(iface: str) -> None:
    """TransportError naming `iface` and listing the interfaces when it does not exist."""
    names = available_interfaces()
    if iface not in names:
        raise TransportError(f"interface {iface!r} not found; available: {', '.join(names) or 'none'}; pass --iface")


def config_xml(config: DdsConfig) -> str:
    """The CycloneDDS 0.10 XML for `config`: the named interface only, never auto-detection.

    Loopback has no multicast, so multicast is switched off there (which also silences
    CycloneDDS's "not multicast-capable" warning) and SPDP goes unicast to the peers at the
    participant-index ports ("auto" index, so up to 10 processes per domain find each other).
    """
    peers = config.effective_peers
    multicast = "false" if config.iface == "lo" else "default"
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<CycloneDDS xmlns="https://cdds.io/config">',
        '  <Domain Id="any">',
        "    <General>",
        "      <Interfaces>",
        f'        <NetworkInterface name={quoteattr(config.iface)} priority="default" multicast="{multicast}"/>',
        "      </Interfaces>",
        f"      <AllowMulticast>{multicast}</AllowMulticast>",
        "    </General>",
    ]
    if peers:
        lines += [
            "    <Discovery>",
            "      <ParticipantIndex>auto</ParticipantIndex>",
            "      <Peers>",
            *(f"        <Peer address={quoteattr(p)}/>" for p in peers),
            "      </Peers>",
            "    </Discovery>",
        ]
    lines += ["  </Domain>", "</CycloneDDS>"]
    return "\n".join(lines)


def delete_entity(entity, children=()) -> None:
    """Delete a CycloneDDS entity now (its children with it) and stop the binding from deleting
    it, or the given `children`, again at garbage collection (a stale handle could by then name
    a new entity). Blocks until listener callbacks in progress on it have returned."""
    for child in children:
        Entity._entities.pop(child._ref, None)
    if entity is None:
        return
    ref = entity._ref
    Entity._entities.pop(ref, None)
    entity._delete(ref)


class _DomainRegistry:
    """CycloneDDS domains are per process: share one among transports with the same config."""

    def __init__(self):
        self._lock = threading.Lock()
        self._domains: dict[int, list] = {}  # id -> [Domain, xml, users]

    def acquire(self, config: DdsConfig, xml: str) -> None:
        with self._lock:
            entry = self._domains.get(config.domain)
            if entry is not None:
                if entry[1] != xml:
                    raise TransportError(
                        f"DDS domain {config.domain} is already open in this process with another "
                        f"config; use one interface per domain and process, or another domain"
                    )
                entry[2] += 1
                return
            try:
                domain = Domain(config.domain, xml)
            except DDSException as exc:
                raise TransportError(self._explain(config, exc)) from exc
            self._domains[config.domain] = [domain, xml, 1]

    def release(self, domain_id: int) -> None:
        with self._lock:
            entry = self._domains.get(domain_id)
            if entry is None:
                return
            entry[2] -= 1
            if entry[2] == 0:
                del self._domains[domain_id]
                delete_entity(entry[0])

    @staticmethod
    def _explain(config: DdsConfig, exc: DDSException) -> str:
        if exc.code == DDSException.DDS_RETCODE_PRECONDITION_NOT_MET:
            return (
                f"DDS domain {config.domain} already exists in this process (created outside "
                f"g1runtime, e.g. by a plain DomainParticipant); create the transport first "
                f"or use another domain"
            )
        state = "unknown"
        try:
            with open(f"/sys/class/net/{config.iface}/operstate") as f:
                state = f.read().strip()
        except OSError:
            pass
        return (
            f"CycloneDDS could not create domain {config.domain} on interface "
            f"{config.iface!r} (operstate {state}): {exc}; the interface needs to be up with an "
            f"IPv4 address (CycloneDDS's own reason is on stderr)"
        )


_DOMAINS = _DomainRegistry()


class DdsTransport(EndpointBase):
    """A `Transport` over CycloneDDS: one participant, one raw writer or reader per topic."""

    supports_rpc = True
    """RPC (`g1runtime.transport.rpc`, the motion switcher) runs on `participant`."""

    def __init__(self, role: Role, config: DdsConfig, *, tag: str = ""):
        super().__init__(role, name=f"dds[{config.iface}/{config.domain}]", tag=tag)
        self.config = config
        check_interface(config.iface)
        self.xml = config_xml(config)
        _DOMAINS.acquire(config, self.xml)
        self._domain_held = True
        self._participant: DomainParticipant | None = None
        self._writer_refs: dict[Topic, int] = {}
        self._reader_refs: dict[Topic, int] = {}
        self._pad: dict[Topic, bytes] = {t: b"\0" * (-n % 4) for t, n in FRAMED_SIZE.items()}
        self._children: list[Entity] = []  # deleted with the participant
        self._listeners: list[Listener] = []  # must outlive the readers they serve
        self._thread: threading.Thread | None = None
        self._guard: GuardCondition | None = None
        self._discovery: PublicationWatch | None = None
        try:
            self._build()
        except BaseException:
            self._teardown()
            raise

    @property
    def participant(self) -> DomainParticipant:
        """The DomainParticipant, for RPC (`g1runtime.transport.rpc`) on the same participant."""
        if self._closed or self._participant is None:
            raise TransportError(f"{self.name}: closed")
        return self._participant

    # -- construction ---------------------------------------------------------------------------
    def _build(self) -> None:
        cfg = self.config
        try:
            participant = self._participant = DomainParticipant(cfg.domain)
            self._discovery = PublicationWatch(participant)
            self._children += self._discovery.entities
            topics: dict[Topic, DdsTopic] = {
                t: DdsTopic(self._participant, t.value, TOPIC_TYPES[t])
                for t in (*PUBLISHES[self.role], *SUBSCRIBES[self.role])
            }
            self._children += topics.values()
            wqos = Qos(*writer_qos(cfg.writer_max_blocking_s), user_data(self.tag))
            for t in PUBLISHES[self.role]:
                writer = DataWriter(self._participant, topics[t], wqos)
                self._children.append(writer)
                self._writer_refs[t] = writer._ref
            rqos = reader_qos()
            readers = {}
            for t in SUBSCRIBES[self.role]:
                listener = None
                if cfg.receive == "listener":
                    listener = Listener(on_data_available=self._on_data_callback(t))
                    self._listeners.append(listener)
                reader = DataReader(self._participant, topics[t], rqos, listener)
                self._children.append(reader)
                readers[t] = reader
                self._reader_refs[t] = reader._ref
            if cfg.receive == "waitset" and readers:
                self._start_reader_thread(participant, readers)
            elif readers:
                for t in readers:  # anything that arrived before the refs were known
                    self._drain(t, self._reader_refs[t], time.monotonic_ns())
        except DDSException as exc:
            raise TransportError(f"{self.name}: creating DDS entities failed: {exc}") from exc
        if cfg.receive == "listener":
            _log.warning(
                "%s: receive='listener' runs Python on CycloneDDS's receive thread and "
                "can deadlock with a writer in this process; use it for benchmarks only",
                self.name,
            )
        _log.info("%s open as %s (receive=%s)", self.name, self.role.value, cfg.receive)

    def _on_data_callback(self, topic: Topic):
        def on_data_available(_reader) -> None:
            t_ns = time.monotonic_ns()
            ref = self._reader_refs.get(topic)
            if ref is not None and not self._closed:
                self._drain(topic, ref, t_ns)

        return on_data_available

    def _start_reader_thread(self, participant: DomainParticipant, readers: dict[Topic, DataReader]) -> None:
        waitset = WaitSet(participant)
        self._guard = GuardCondition(participant)
        waitset.attach(self._guard)
        mask = SampleState.NotRead | ViewState.Any | InstanceState.Any
        for reader in readers.values():
            condition = ReadCondition(reader, mask)
            waitset.attach(condition)
            self._children.append(condition)
        for condition in self._discovery.conditions if self._discovery is not None else ():
            waitset.attach(condition)
        self._children += (waitset, self._guard)
        self._thread = threading.Thread(
            target=self._reader_loop, args=(waitset,), name=f"{self.name} reader", daemon=True
        )
        self._thread.start()

    # -- receive --------------------------------------------------------------------------------
    def _reader_loop(self, waitset: WaitSet) -> None:
        refs = tuple(self._reader_refs.items())
        discovery = self._discovery
        try:
            while not self._closed:
                if waitset.wait(_WAIT_SLICE_NS) == 0:
                    continue
                t_ns = time.monotonic_ns()
                for topic, ref in refs:
                    self._drain(topic, ref, t_ns)
                if discovery is not None and discovery.pending():
                    discovery.refresh()
        except DDSException as exc:
            if not self._closed:
                _log.error("%s: reader thread stopped: %s", self.name, exc)

    def _drain(self, topic: Topic, ref: int, t_ns: int) -> None:
        got = ddspy_take(ref, _TAKE_MAX)
        if type(got) is int:  # a return code: the reader is being deleted
            return
        slot = self._slots[topic]
        size = FRAMED_SIZE[topic]
        for data, info in got:
            if info.valid_data:  # skip "writer gone" notifications
                slot.put(data[:size] if len(data) > size else data, t_ns)

    def _writers(self, topic: Topic) -> tuple[WriterInfo, ...]:
        discovery = self._discovery
        if discovery is None or self._closed:
            return ()
        if self._thread is None and discovery.pending():  # no reader thread (receive="listener")
            discovery.refresh()
        return discovery.writers(topic.value)

    # -- send -----------------------------------------------------------------------------------
    def _send(self, topic: Topic, data: bytes) -> None:
        pad = self._pad[topic]
        if pad and len(data) % 4:
            data = bytes(data) + pad
        ret = ddspy_write(self._writer_refs[topic], data)
        if ret < 0:
            if self._closed:
                raise TransportError(f"{self.name}: publish on {topic.value} after close")
            raise TransportError(f"{self.name}: write on {topic.value} failed: {DDSException(ret, 'in dds_write')}")

    # -- close ----------------------------------------------------------------------------------
    def _shutdown(self) -> None:
        self._teardown()
        _log.info("%s closed", self.name)

    def _teardown(self) -> None:
        self._closed = True
        if self._guard is not None:
            try:
                self._guard.set(True)
            except DDSException:
                pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                _log.error("%s: reader thread did not stop within 5 s", self.name)
        try:
            # Deleting the participant deletes its readers/writers/conditions; CycloneDDS waits
            # for listener callbacks in progress, and a concurrent ddspy_write returns an error.
            delete_entity(self._participant, self._children)
        except DDSException as exc:
            _log.warning("%s: deleting the participant: %s", self.name, exc)
        self._participant = None  # the writer refs stay: a racing publish gets an error code
        self._children.clear()
        self._listeners.clear()
        if self._domain_held:
            self._domain_held = False
            _DOMAINS.release(self.config.domain)


def open_dds(
    role: Role,
    *,
    iface: str,
    domain: int = 0,
    peers: tuple[str, ...] | None = None,
    receive: str = "waitset",
    writer_max_blocking_s: float = 0.1,
    tag: str = "",
) -> DdsTransport:
    """Open a DDS endpoint for `role` on `iface` / `domain` (see `DdsConfig`); `tag` is what its
    writers say they are to other participants (`Transport.writers`)."""
    try:
        config = DdsConfig(
            iface=iface, domain=domain, peers=peers, receive=receive, writer_max_blocking_s=writer_max_blocking_s
        )
    except ValueError as exc:
        raise TransportError(str(exc)) from exc
    try:
        tag = check_tag(tag)
    except ValueError as exc:
        raise TransportError(str(exc)) from exc
    return DdsTransport(role, config, tag=tag)
