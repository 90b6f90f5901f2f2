"""Rows held per entity and sent as one `send_columns` call: how a recording stays a few chunks.

Every `send_columns` call becomes one chunk in the recording, whatever its size. Sending each
0.1 s batch as it comes gives a live viewer low latency but a file of thousands of small chunks
(a 10 s run held ~3,300, and the web viewer took a minute to load one). So each `Output` holds
the rows of every entity for `chunk_s` seconds of wall time and then sends each entity's rows as
one call: a live viewer uses chunk_s = 0 (every batch), a file 30 s (a 10 s run is one chunk per
entity). Rows arrive in time order, so a chunk is sorted on its timelines.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import rerun as rr

LOOP_TIME = "loop_time"
WALL_TIME = "wall_time"


class Archetype(Protocol):
    """A Rerun archetype class (rr.Scalars, rr.Transform3D, rr.TextLog, ...): what `_send` calls on it."""

    def columns(self, *args: Any, **fields: Any) -> rr.ComponentColumnList:
        """The archetype's component columns, one row per value (each archetype names its own fields)."""
        ...


@dataclass(frozen=True, kw_only=True, slots=True)
class Rows:
    """Rows of one entity: their times and, per archetype field, one value (or `instances`) per row."""

    entity: str
    archetype: Archetype
    """A Rerun archetype class with `.columns(**fields)` (rr.Scalars, rr.Transform3D, rr.TextLog, ...)."""
    wall_ns: np.ndarray
    """(rows,) int64 UTC ns."""
    loop_s: np.ndarray | None
    """(rows,) float64 s on `loop_time`; None for rows logged before the loop's first tick."""
    fields: Mapping[str, np.ndarray | Sequence[Any]]
    """field name → (rows, [instances,] ...) array, or a list of rows of str for text fields."""
    instances: int | None = None
    """Values per row of every field (a 29-wide joint vector: 29); None = one per row."""
    mono: dict[str, list[Any]] = field(default_factory=dict)
    """Fields with one value per row even when `instances` is set (e.g. a fill mode); empty: none."""

    @property
    def key(self) -> tuple[str, bool]:
        return self.entity, self.loop_s is not None


@dataclass
class Output:
    """One recording stream and how long its rows wait before they are sent."""

    recording: rr.RecordingStream
    chunk_s: float = 0.0
    """Seconds of wall time rows are held per entity; 0 sends every batch (live viewers)."""
    _pending: dict = field(default_factory=dict)
    _since: float | None = None

    def ensure_connected(self) -> bool:
        """True if the stream was reconnected to a new viewer (the caller re-sends static data)."""
        return False

    def add(self, rows: list[Rows]) -> None:
        """Hold `rows`; send everything held once the oldest has waited `chunk_s`."""
        for r in rows:
            self._pending.setdefault(r.key, []).append(r)
        if self._since is None and self._pending:
            self._since = time.monotonic()
        if self._since is not None and time.monotonic() - self._since >= self.chunk_s:
            self.flush()

    def flush(self) -> None:
        """Send every held entity as one chunk each."""
        pending, self._pending, self._since = self._pending, {}, None
        for parts in pending.values():
            _send(self.recording, parts)
            # Let a waiting control thread take the GIL now rather than after the 5 ms switch interval.
            time.sleep(0)

    @property
    def held_rows(self) -> int:
        return sum(len(p.wall_ns) for parts in self._pending.values() for p in parts)


def _send(rec: rr.RecordingStream, parts: list[Rows]) -> None:
    first = parts[0]
    wall = np.concatenate([p.wall_ns for p in parts]).astype(np.int64)
    indexes = [rr.TimeColumn(WALL_TIME, timestamp=wall.astype("datetime64[ns]"))]
    if first.loop_s is not None:
        indexes.insert(0, rr.TimeColumn(LOOP_TIME, duration=np.concatenate([p.loop_s for p in parts])))
    fields: dict[str, np.ndarray | Sequence[Any]] = {}
    for name in first.fields:
        values = [p.fields[name] for p in parts]
        if isinstance(values[0], list):
            fields[name] = [v for chunk in values for v in chunk]
            continue
        joined = np.concatenate(values, axis=0)
        if first.instances is not None:
            joined = joined.reshape(-1, *joined.shape[2:])
        fields[name] = joined
    built = first.archetype.columns(**fields)
    if first.instances is not None:
        built = built.partition(np.full(len(wall), first.instances))
    columns: Iterable[rr.ComponentColumn] = built
    if first.mono:
        mono = {name: [v for p in parts for v in p.mono[name]] for name in first.mono}
        columns = [*columns, *first.archetype.columns(**mono)]
    rec.send_columns(first.entity, indexes=indexes, columns=columns)
