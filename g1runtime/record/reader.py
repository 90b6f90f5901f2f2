"""Reading a g1runtime recording back, with a clear error for anything that is not one.

The file is read sequentially (`mcap.stream_reader.StreamReader`, chunk CRCs checked), not through
its index: a recording cut by `kill -9` has no index, and is still good up to its last flushed
chunk. Such a file reads as `complete=False` with the reason; a file that is not MCAP, an MCAP
from another program, a corrupted chunk or another format version raises `RecordingError`.
"""

from __future__ import annotations

import json
import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from g1runtime.record import schema as S
from g1runtime.transport.base import Topic

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """Not a readable g1runtime recording (what, which file, what to do)."""


@dataclass(frozen=True, slots=True)
class RawMessage:
    log_time_ns: int
    sequence: int
    data: bytes


@dataclass
class Recording:
    """A recording in memory: metadata, the raw wire samples by seq, and the per-tick channels."""

    path: Path
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    raw: dict[Topic, list[RawMessage]]
    """Every recorded sample per wire topic, in file order."""
    channels: dict[str, list[dict]]
    """Decoded JSON messages per tick channel, in file order."""
    complete: bool
    """False when the file ends without its footer (killed, disk full): readable up to there."""
    problem: str = ""
    """Why it is incomplete."""
    schemas: dict[str, tuple[str, str]] = field(default_factory=dict)
    """Channel topic → (schema name, schema encoding)."""

    @property
    def version(self) -> int:
        return int(self.metadata[S.META_FORMAT]["version"])

    @property
    def ticks(self) -> list[dict]:
        return self.channels.get(S.CH_TICK, [])

    def by_tick(self, channel: str) -> dict[int, dict]:
        return {m["tick"]: m for m in self.channels.get(channel, [])}

    def by_seq(self, topic: Topic) -> dict[int, bytes]:
        return {m.sequence: m.data for m in self.raw.get(topic, [])}

    @property
    def loop_config(self) -> dict:
        return json.loads(self.metadata[S.META_LOOP]["json"])

    @property
    def policy(self) -> dict[str, str]:
        return self.metadata[S.META_POLICY]

    @property
    def summary(self) -> dict | None:
        meta = self.metadata.get(S.META_SUMMARY)
        if meta is None:
            return None
        return {
            "ticks": int(meta["ticks"]),
            "written": json.loads(meta["written"]),
            "dropped": json.loads(meta["dropped"]),
        }


def _check_magic(path: Path) -> None:
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except FileNotFoundError:
        raise RecordingError(f"recording '{path}' does not exist") from None
    except OSError as exc:
        raise RecordingError(f"recording '{path}' cannot be read: {exc.strerror}") from exc
    if head != MCAP_MAGIC:
        what = (
            "is empty"
            if not head
            else (
                "is cut inside its MCAP header"
                if MCAP_MAGIC.startswith(head)
                else "is not an MCAP file (its first bytes are not the MCAP magic)"
            )
        )
        raise RecordingError(f"recording '{path}' {what}; pass a file written by g1run --record")


def _check_format(path: Path, metadata: dict[str, dict[str, str]], topics: list[str]) -> None:
    fmt = metadata.get(S.META_FORMAT)
    if fmt is None or fmt.get("name") != S.FORMAT_NAME:
        held = ", ".join(sorted(topics)) or "no channels"
        raise RecordingError(
            f"'{path}' is an MCAP file but not a g1runtime recording (no '{S.META_FORMAT}' metadata naming "
            f"{S.FORMAT_NAME}; it holds {held}); g1replay reads files written by g1run --record"
        )
    try:
        version = int(fmt.get("version", ""))
    except ValueError:
        raise RecordingError(f"'{path}': format version {fmt.get('version')!r} is not a number") from None
    if version != S.FORMAT_VERSION:
        age = "an older" if version < S.FORMAT_VERSION else "a newer"
        raise RecordingError(
            f"'{path}' was written in {age} recording format (version {version}); this g1replay reads version "
            f"{S.FORMAT_VERSION}; replay it with the g1runtime release that recorded it "
            f"(its raw rt/* channels still open in Foxglove)"
        )
    for name in (S.META_LOOP, S.META_POLICY):
        if name not in metadata:
            raise RecordingError(f"'{path}': the '{name}' metadata is missing; the file is damaged or was edited")


def read_recording(path: str | Path) -> Recording:
    """Read a whole recording; RecordingError for anything that is not a readable one."""
    path = Path(path)
    _check_magic(path)
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    raw: dict[Topic, list[RawMessage]] = {}
    decoded: dict[str, list[dict]] = {}
    raw_topics = {t.value: t for t in S.RAW_TOPICS}
    complete, problem, n = False, "", 0
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                n += 1
                if isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise RecordingError(
                            f"'{path}': a message on unknown channel {record.channel_id}; the file is corrupted"
                        )
                    if channel.topic in raw_topics:
                        raw.setdefault(raw_topics[channel.topic], []).append(
                            RawMessage(record.log_time, record.sequence, bytes(record.data))
                        )
                    elif channel.message_encoding == "json":
                        decoded.setdefault(channel.topic, []).append(json.loads(record.data))
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    attachments[record.name] = bytes(record.data)
                elif isinstance(record, Footer):
                    complete = True
        except RecordingError:
            raise
        except CRCValidationError as exc:
            raise RecordingError(
                f"'{path}' is corrupted: a chunk fails its CRC ({exc}); the file was damaged after it was written"
            ) from exc
        except (EOFError, McapError, struct.error):
            problem = (
                f"the file ends after {f.tell()} bytes without its index (the recorder did not finish "
                "it: killed, power loss or disk full); read up to the last complete chunk"
            )
        except (ValueError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise RecordingError(f"'{path}' is corrupted near byte {f.tell()}: {exc}") from exc
        except Exception as exc:  # decompression errors come in the compressors' own types
            raise RecordingError(f"'{path}' is corrupted near byte {f.tell()}: {type(exc).__name__}: {exc}") from exc
    topics = [c.topic for c in channels.values()]
    if not complete and not all(name in metadata for name in (S.META_FORMAT, S.META_LOOP, S.META_POLICY)):
        raise RecordingError(
            f"'{path}' is cut off after {path.stat().st_size} bytes, before its g1runtime metadata "
            "(the recorder was stopped as it started); nothing in it can be replayed"
        )
    _check_format(path, metadata, topics)
    if not complete and not problem:
        problem = "the file has no footer"
    if not complete:
        log.warning("%s: %s", path, problem)
    names = {
        c.topic: (schemas[c.schema_id].name, schemas[c.schema_id].encoding)
        for c in channels.values()
        if c.schema_id in schemas
    }
    return Recording(
        path=path,
        metadata=metadata,
        attachments=attachments,
        raw=raw,
        channels=decoded,
        complete=complete,
        problem=problem,
        schemas=names,
    )


def targets_of(message: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q_target, kp, kd) float64 (29,) each from a g1/target message."""
    return tuple(S.array_of(message[k]) for k in ("q_target", "kp", "kd"))  # type: ignore[return-value]
