"""`g1run --record PATH.mcap`: every wire sample and every control tick, written off the control thread.

Two taps, neither of which changes the loop: `RecordingTransport` wraps the controller's
transport (every received sample through a listener, every sent LowCmd_ in `publish`), and
`Recorder.on_tick` is one of the loop's hooks. Each only appends a reference to a deque (no lock
shared with the writer, as in telemetry/pipeline.py); when `queue_size` items wait, new ones are
dropped and counted per channel (each counter has one writing thread). One writer thread encodes
the ticks as JSON, writes MCAP chunks and finishes a chunk and flushes the file every
`flush_interval_s`, so a `kill -9` loses at most that much. `close()` (the CLI calls it on every
exit path: end, fault, signal, exception) drains the queue, writes the summary and finishes the
file with its index.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from g1runtime.policy import LoadedPolicy, spec_file_path
from g1runtime.policy.observations import ImuSource
from g1runtime.record import schema as S
from g1runtime.runtime.loop_types import LoopConfig, TickRecord
from g1runtime.transport.base import PUBLISHES, SUBSCRIBES, Sample, Topic, Transport

log = logging.getLogger(__name__)

_RECEIVED, _SENT, _TICK = 0, 1, 2
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class RecordError(RuntimeError):
    """The recording could not be created (path not writable, bad suffix)."""


@dataclass(frozen=True, kw_only=True)
class RecorderConfig:
    """How the hand-off and the writer behave."""

    queue_size: int = 32768
    """Items that may wait for the writer: ~30 s of 500 Hz state + 500 Hz commands + 50 Hz ticks."""
    flush_interval_s: float = 0.25
    """Finish the chunk and flush the file this often: what a kill -9 can lose."""
    chunk_size_bytes: int = 256 * 1024
    """A chunk is also finished when it grows past this."""
    compression: str = "zstd"
    """"zstd", "lz4" or "none" (Foxglove reads all three)."""
    poll_interval_s: float = 0.02
    """The writer takes what waits this often (`close()` wakes it at once)."""

    def __post_init__(self):
        if self.queue_size < 16:
            raise ValueError(f"RecorderConfig.queue_size={self.queue_size}; expected >= 16")
        if not 0.01 <= self.flush_interval_s <= 10.0:
            raise ValueError(f"RecorderConfig.flush_interval_s={self.flush_interval_s}; expected [0.01, 10] s")
        if not 0.001 <= self.poll_interval_s <= self.flush_interval_s:
            raise ValueError(
                f"RecorderConfig.poll_interval_s={self.poll_interval_s}; expected [1 ms, flush_interval_s]"
            )
        if self.compression not in _COMPRESSION:
            raise ValueError(f"RecorderConfig.compression={self.compression!r}; expected one of {sorted(_COMPRESSION)}")


@dataclass(frozen=True, kw_only=True)
class SessionInfo:
    """What a recording must carry to be replayed: the policy that ran and the loop's config."""

    backend: str
    """"real" or "mujoco" (for the reader's information)."""
    policy_path: Path
    """The ONNX file that was loaded (attached to the recording)."""
    spec_path: Path | None
    """The spec given on the command line (None: beside the ONNX or embedded in it)."""
    policy: LoadedPolicy
    """The loaded policy (its contract goes into the metadata)."""
    loop: LoopConfig
    """The loop's config, all of it: replay rebuilds the loop from it."""
    imu_source: ImuSource | None = None
    """The `--imu-source` override the policy was loaded with (None: its contract's)."""
    preflight: dict = dataclasses.field(default_factory=dict)
    """The pre-flight's facts (the stream, the motion switcher, what the operator stated)."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _policy_metadata(info: SessionInfo) -> dict[str, str]:
    spec_path = spec_file_path(info.policy_path, info.spec_path)
    return {
        "path": str(info.policy_path),
        "sha256": _sha256(info.policy_path),
        "name": info.policy.spec.name,
        "sources": json.dumps(list(info.policy.spec.sources)),
        "spec_path": "" if spec_path is None else str(spec_path),
        "spec_text": "" if spec_path is None else spec_path.read_text(),
        "control_period_s": repr(info.policy.spec.control_period_s),
        "imu_source_override": "" if info.imu_source is None else info.imu_source.value,
        "ang_vel_source": info.policy.spec.ang_vel_source.value,
        "gravity_source": info.policy.spec.gravity_source.value,
    }


class RecordingTransport:
    """The controller's transport, with every sample it receives and sends handed to a Recorder."""

    def __init__(self, inner: Transport, recorder: Recorder):
        self._inner, self._recorder = inner, recorder
        self.role = inner.role
        self.supports_rpc = inner.supports_rpc
        self._records = frozenset(PUBLISHES[inner.role]) & set(S.RAW_TOPICS)
        for topic in SUBSCRIBES[inner.role]:
            if topic in S.RAW_TOPICS:
                inner.add_listener(topic, recorder.listener(topic))
                primed = inner.latest(topic)  # arrived before the listener: the loop may take it first
                if primed is not None:
                    recorder.received(topic, primed, primed=True)

    def publish(self, topic: Topic, data: bytes) -> None:
        self._inner.publish(topic, data)
        if topic in self._records:
            self._recorder.sent(topic, data, time.monotonic_ns())

    def latest(self, topic: Topic) -> Sample | None:
        return self._inner.latest(topic)

    def wait_newer(self, topic: Topic, seq: int, timeout_s: float) -> Sample | None:
        return self._inner.wait_newer(topic, seq, timeout_s)

    def add_listener(self, topic: Topic, callback: Callable[[Sample], None]) -> None:
        self._inner.add_listener(topic, callback)

    def close(self) -> None:
        self._inner.close()

    def __getattr__(self, name: str):  # transport-specific attributes (e.g. the DDS participant)
        return getattr(self._inner, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Recorder:
    """One MCAP file being written. `wrap()` the transport, add `on_tick` to the hooks, `close()`."""

    def __init__(self, path: str | Path, *, session: SessionInfo, config: RecorderConfig = RecorderConfig()):
        self.path, self.config = Path(path), config
        if self.path.suffix != ".mcap":
            raise RecordError(f"--record {self.path}: the file must end in .mcap, e.g. --record runs/today.mcap")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordError(f"--record {self.path}: cannot write it ({exc.strerror}); pick a writable path") from exc
        self._queue: collections.deque = collections.deque()
        self._accepting = True
        self.dropped: dict[str, int] = {t.value: 0 for t in S.RAW_TOPICS} | {S.CH_TICK: 0}
        self.written: dict[str, int] = collections.defaultdict(int)
        self._sends = 0
        self._ticks = 0
        self._primed: dict[Topic, int] = {}
        self._primed_written: set[Topic] = set()
        self._error: BaseException | None = None
        self._mono_to_wall_ns = time.time_ns() - time.monotonic_ns()
        try:
            self._start_file(session)
        except Exception:
            self._file.close()
            raise
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        log.info("recording to %s", self.path)

    # ------------------------------------------------------------------------------ the file
    def _start_file(self, session: SessionInfo) -> None:
        cfg = self.config
        w = self._writer = Writer(
            self._file, chunk_size=cfg.chunk_size_bytes, compression=_COMPRESSION[cfg.compression]
        )
        w.start(profile=S.PROFILE, library=S.LIBRARY)
        self._channels: dict[str, int] = {}
        idl = S.idl_text()
        for topic in S.RAW_TOPICS:
            schema_id = w.register_schema(name=S.idl_schema_name(topic), encoding="omgidl", data=idl)
            self._channels[topic.value] = w.register_channel(
                topic=topic.value, message_encoding="cdr", schema_id=schema_id
            )
        for name, js in S.TICK_SCHEMAS.items():
            schema_id = w.register_schema(name=js["title"], encoding="jsonschema", data=json.dumps(js).encode())
            self._channels[name] = w.register_channel(topic=name, message_encoding="json", schema_id=schema_id)
        w.add_metadata(S.META_FORMAT, {"name": S.FORMAT_NAME, "version": str(S.FORMAT_VERSION)})
        w.add_metadata(
            S.META_SESSION,
            {
                "backend": session.backend,
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "mono_to_wall_ns": str(self._mono_to_wall_ns),
                "lockstep": str(session.loop.lockstep).lower(),
            },
        )
        w.add_metadata(S.META_LOOP, {"json": json.dumps(dataclasses.asdict(session.loop))})
        w.add_metadata(S.META_PREFLIGHT, {"json": json.dumps(session.preflight)})
        w.add_metadata(S.META_POLICY, _policy_metadata(session))
        w.add_metadata(S.META_POLICY_PROPS, dict(session.policy.actor.metadata_props))
        now = time.time_ns()
        w.add_attachment(
            create_time=now,
            log_time=now,
            name=S.POLICY_ATTACHMENT,
            media_type="application/x-onnx",
            data=session.policy_path.read_bytes(),
        )
        w.flush()

    # ------------------------------------------------------------------- producers (any thread)
    def wrap(self, transport: Transport) -> RecordingTransport:
        return RecordingTransport(transport, self)

    def listener(self, topic: Topic) -> Callable[[Sample], None]:
        return lambda sample: self.received(topic, sample)

    def _offer(self, key: str, item: tuple) -> None:
        if not self._accepting:
            return
        if len(self._queue) >= self.config.queue_size:
            self.dropped[key] += 1
            return
        self._queue.append(item)

    def received(self, topic: Topic, sample: Sample, primed: bool = False) -> None:
        if primed:
            self._primed[topic] = sample.seq
        self._offer(topic.value, (_RECEIVED, topic, sample))

    def sent(self, topic: Topic, data: bytes, t_ns: int) -> None:
        """A sample the controller sent (control thread)."""
        self._sends += 1
        self._offer(topic.value, (_SENT, topic, data, t_ns, self._sends))

    def on_tick(self, record: TickRecord) -> None:
        """The loop's hook: this tick and the sequence of the LowCmd_ it sent."""
        self._offer(S.CH_TICK, (_TICK, record, self._sends, time.monotonic_ns()))

    # ---------------------------------------------------------------------------- the writer
    def _run(self) -> None:
        next_flush = time.monotonic() + self.config.flush_interval_s
        while not self._stop.wait(self.config.poll_interval_s):
            try:
                self._drain()
                if time.monotonic() >= next_flush:
                    self._writer.flush()
                    next_flush = time.monotonic() + self.config.flush_interval_s
            except Exception as exc:  # disk full, closed file: the robot's loop must not notice
                self._error = exc
                self._accepting = False
                log.exception("recording to %s failed; the run goes on unrecorded", self.path)
                return

    def _drain(self) -> None:
        queue = self._queue
        n = 0
        while queue:
            n += 1
            if n % 8 == 0:
                time.sleep(0)  # hand the GIL over now and then: the control thread never waits a switch interval
            item = queue.popleft()
            if item[0] == _TICK:
                self._write_tick(*item[1:])
            elif item[0] == _RECEIVED:
                _, topic, sample = item
                if self._primed.get(topic) == sample.seq:
                    if topic in self._primed_written:
                        continue
                    self._primed_written.add(topic)
                self._add(topic.value, sample.t_recv_ns, sample.data, sample.seq)
            else:
                _, topic, data, t_ns, seq = item
                self._add(topic.value, t_ns, data, seq)

    def _add(self, channel: str, mono_ns: int, data: bytes, sequence: int) -> None:
        t = mono_ns + self._mono_to_wall_ns
        self._writer.add_message(
            channel_id=self._channels[channel], log_time=t, publish_time=t, data=data, sequence=sequence & 0xFFFFFFFF
        )
        self.written[channel] += 1

    def _write_tick(self, r: TickRecord, cmd_seq: int, mono_ns: int) -> None:
        k = self._ticks
        self._ticks += 1
        base = {"tick": k, "t": r.t}
        self._json(
            S.CH_TICK,
            mono_ns,
            k,
            {
                **base,
                "fresh": r.fresh,
                "state_seq": r.state_seq,
                "measured_seq": r.measured_seq,
                "imu_seq": r.imu_seq,
                "torso_seq": r.torso_seq,
                "imu_fresh": r.imu_fresh,
                "cmd_seq": cmd_seq,
                "wanted": S.numbers(r.wanted) if r.wanted is not None else [],
                "events": [list(e) for e in r.events],
                "period_err_us": S.number(r.period_err_us),
                "compute_us": S.number(r.compute_us),
                "inference_us": S.number(r.inference_us),
            },
        )
        if r.obs is not None:
            self._json(S.CH_OBSERVATION, mono_ns, k, {**base, "obs": S.numbers(r.obs)})
        if r.action is not None:
            self._json(S.CH_ACTION, mono_ns, k, {**base, "action": S.numbers(r.action)})
        self._json(
            S.CH_TARGET,
            mono_ns,
            k,
            {
                **base,
                "q_target": S.numbers(r.q_target),
                "kp": S.numbers(r.kp) if r.kp is not None else [],
                "kd": S.numbers(r.kd) if r.kd is not None else [],
            },
        )
        self._json(S.CH_COMMAND, mono_ns, k, {**base, "command": S.numbers(r.command)})
        self._json(S.CH_STATE, mono_ns, k, {**base, "state": r.state})
        if any(r.clamps):
            joint_limit, effort, step = r.clamps
            self._json(S.CH_CLAMPS, mono_ns, k, {**base, "joint_limit": joint_limit, "effort": effort, "step": step})
        for fault in r.new_faults:
            self._json(S.CH_FAULTS, mono_ns, k, {**base, "kind": fault.kind, "detail": fault.detail})
        for stop in r.stops:
            began_s, rest = stop["t"], {key: v for key, v in stop.items() if key != "t"}
            self._json(S.CH_STOPS, mono_ns, k, {**base, "began_s": began_s, **rest})

    def _json(self, channel: str, mono_ns: int, tick: int, message: dict) -> None:
        self._add(channel, mono_ns, S.encode(message), tick)

    # ------------------------------------------------------------------------------ the end
    def close(self) -> None:
        """Drain, write the summary, finish the file (idempotent; call it on every exit path)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=10.0)
        self._accepting = False
        try:
            if self._error is None:
                self._drain()
                self._writer.add_metadata(
                    S.META_SUMMARY,
                    {
                        "ticks": str(self._ticks),
                        "written": json.dumps(dict(self.written)),
                        "dropped": json.dumps(self.dropped),
                    },
                )
                self._writer.finish()
        except Exception as exc:
            self._error = exc
            log.exception("could not finish the recording %s", self.path)
        finally:
            self._file.close()
        log.info(
            "recording %s: %d ticks, %d messages, %d dropped",
            self.path,
            self._ticks,
            sum(self.written.values()),
            sum(self.dropped.values()),
        )

    def stats(self) -> dict:
        """For the run summary."""
        return {
            "path": str(self.path),
            "ticks": self._ticks,
            "messages": sum(self.written.values()),
            "dropped": dict(self.dropped),
            "dropped_total": sum(self.dropped.values()),
            "error": None if self._error is None else f"{type(self._error).__name__}: {self._error}",
            "bytes": self.path.stat().st_size if self.path.exists() else 0,
        }

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
