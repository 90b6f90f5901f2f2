"""Who writes which topic on a DDS domain: CycloneDDS's built-in discovery topics, cached.

Every DDS participant announces its writers on the built-in DCPSPublication topic (topic name,
writer GUID, participant GUID, QoS); CycloneDDS participants also announce `__Hostname`, `__Pid`
and `__ProcessName` as properties on DCPSParticipant. A g1runtime writer puts its endpoint tag in
the writer's USER_DATA QoS (`user_data()`), which DCPSPublication carries to everyone.

The transport's reader thread calls `refresh()` when the DCPSPublication reader has news (its
`condition` sits in the same WaitSet as the data readers), so `writers()` returns a cached tuple:
the control loop may ask every tick. Reading the built-in topic costs ~1-2 ms in Python, which is
why it never happens on the control thread.
"""

from __future__ import annotations

import logging
import threading
import uuid

from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsParticipant, BuiltinTopicDcpsPublication, DcpsEndpoint
from cyclonedds.core import DDSException, InstanceState, ReadCondition, SampleState, ViewState
from cyclonedds.domain import DomainParticipant
from cyclonedds.qos import Policy

from g1runtime.transport.base import WriterInfo

_log = logging.getLogger(__name__)

_USER_DATA_PREFIX = b"g1runtime:"
_MAX_SAMPLES = 256


def user_data(tag: str) -> Policy.Userdata:
    """The writer QoS policy that carries `tag` to every participant's DCPSPublication."""
    return Policy.Userdata(_USER_DATA_PREFIX + tag.encode())


def _tag_of(qos) -> str:
    try:
        data = qos[Policy.Userdata].data
    except (KeyError, AttributeError, TypeError):
        return ""
    return data[len(_USER_DATA_PREFIX) :].decode(errors="replace") if data.startswith(_USER_DATA_PREFIX) else ""


def _properties(qos) -> dict[str, str]:
    return {p.key: p.value for p in qos if isinstance(p, Policy.Property)}


class PublicationWatch:
    """The writers other participants announce, per topic name; this participant's own excluded."""

    def __init__(self, participant: DomainParticipant):
        self._own = participant.guid
        self._pubs = BuiltinDataReader(participant, BuiltinTopicDcpsPublication)
        self._parts = BuiltinDataReader(participant, BuiltinTopicDcpsParticipant)
        news = SampleState.NotRead | ViewState.Any | InstanceState.Any
        self.conditions = (ReadCondition(self._pubs, news), ReadCondition(self._parts, news))
        """Trigger when DCPSPublication or DCPSParticipant has news; attach them to a WaitSet."""
        self.entities = (*self.conditions, self._pubs, self._parts)
        """Deleted with the participant (the transport keeps the binding from deleting them twice)."""
        self._lock = threading.Lock()
        self._endpoints: dict[int, DcpsEndpoint] = {}  # instance handle -> what was announced
        self._by_topic: dict[str, tuple[WriterInfo, ...]] = {}

    def writers(self, topic_name: str) -> tuple[WriterInfo, ...]:
        return self._by_topic.get(topic_name, ())

    def pending(self) -> bool:
        """Whether discovery has news that `refresh()` would take."""
        return any(c.triggered for c in self.conditions)

    def refresh(self) -> None:
        """Take what DCPSPublication has new and rebuild the per-topic tuples (reader thread)."""
        try:
            news = self._pubs.take(_MAX_SAMPLES)
        except DDSException as exc:
            _log.debug("DCPSPublication take failed: %s", exc)
            return
        with self._lock:
            for sample in news:
                info = sample.sample_info
                if info.instance_state != InstanceState.Alive:
                    self._endpoints.pop(info.instance_handle, None)
                elif info.valid_data and sample.participant_key != self._own:
                    self._endpoints[info.instance_handle] = sample
            self._by_topic = self._rebuild()

    def _rebuild(self) -> dict[str, tuple[WriterInfo, ...]]:
        hosts: dict[uuid.UUID, dict[str, str]] = {}
        try:
            for p in self._parts.read(_MAX_SAMPLES):
                if p.sample_info.valid_data:
                    hosts[p.key] = _properties(p.qos)
        except DDSException:
            pass
        by_topic: dict[str, list[WriterInfo]] = {}
        for ep in self._endpoints.values():
            props = hosts.get(ep.participant_key, {})
            pid = props.get("__Pid", "")
            by_topic.setdefault(ep.topic_name, []).append(
                WriterInfo(
                    writer_id=str(ep.key),
                    participant=str(ep.participant_key),
                    tag=_tag_of(ep.qos),
                    host=props.get("__Hostname", ""),
                    pid=int(pid) if pid.isdigit() else None,
                    process=props.get("__ProcessName", ""),
                )
            )
        return {name: tuple(sorted(ws, key=lambda w: w.writer_id)) for name, ws in by_topic.items()}
