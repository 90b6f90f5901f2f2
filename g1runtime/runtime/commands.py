"""Velocity command sources: fixed, a schedule, the Unitree remote's sticks, the keyboard, or a zenoh key.

Every source returns an unclamped [vx, vy, wz] (base frame, m/s and rad/s); the loop clamps it to
the policy's command ranges. Sources are polled once per control tick and must not block.
"""

from __future__ import annotations

import json
import logging
import math
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from firmware_msgs.remote import RemoteState
from g1runtime.policy.command_ranges import CommandRanges

log = logging.getLogger(__name__)


class CommandSource(Protocol):
    def command(self, t: float, remote: RemoteState | None) -> np.ndarray:
        """(3,) [vx, vy, wz] wanted at loop time `t` (s since the loop started)."""
        ...


@dataclass(frozen=True)
class FixedCommand:
    """A constant command (`--command vx,vy,wz`)."""

    value: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def command(self, t: float, remote: RemoteState | None) -> np.ndarray:
        return np.asarray(self.value, dtype=np.float64)

    @classmethod
    def parse(cls, text: str) -> FixedCommand:
        parts = text.split(",")
        try:
            values = tuple(float(p) for p in parts)
        except ValueError:
            values = ()
        if len(values) != 3 or not all(np.isfinite(values)):
            raise ValueError(f"--command expects three numbers 'vx,vy,wz' (m/s, m/s, rad/s); got '{text}'")
        return cls(values)


Segments = tuple[tuple[float, tuple[float, float, float]], ...]
"""(duration_s, (vx, vy, wz)) pieces of a command schedule."""

TOUR: Segments = (
    (2.0, (0.0, 0.0, 0.0)),
    (3.0, (0.4, 0.0, 0.0)),
    (1.0, (0.0, 0.0, 0.0)),
    (3.0, (-0.4, 0.0, 0.0)),
    (1.0, (0.0, 0.0, 0.0)),
    (3.0, (0.0, 0.4, 0.0)),
    (1.0, (0.0, 0.0, 0.0)),
    (3.0, (0.0, -0.4, 0.0)),
    (1.0, (0.0, 0.0, 0.0)),
    (3.0, (0.0, 0.0, 0.4)),
    (1.0, (0.0, 0.0, 0.0)),
    (3.0, (0.0, 0.0, -0.4)),
)
"""The demo's tour, 25 s: forward, backward, left, right, turn left, turn right, each from a stop (then
the run's own stop, which settles the chair)."""
SCHEDULES: dict[str, Segments] = {"tour": TOUR}


class DrivenSince(Protocol):
    """When the policy first drove (None: not yet); the state machine answers it."""

    def policy_since(self) -> float | None: ...


class CommandSchedule:
    """Commands in segments, timed from the moment the policy first drove (`--command-schedule`).

    Before that, and after the last segment, the command is zero. The clock is the loop's (real or
    simulated time), read off the state machine, so a schedule means the same in lockstep and on
    the robot however long the ramp and the hold took.
    """

    def __init__(self, segments: Segments, driven: DrivenSince | None = None):
        if not segments or any(not (math.isfinite(d) and d > 0) for d, _ in segments):
            raise ValueError("a command schedule needs at least one segment, each lasting a positive, finite time")
        if any(len(c) != 3 or not all(map(math.isfinite, c)) for _, c in segments):
            raise ValueError("each segment's command must be three finite numbers (vx, vy, wz)")
        self.segments = segments
        self._ends = np.cumsum([d for d, _ in segments])
        self._values = np.vstack([np.array([c for _, c in segments], dtype=np.float64), np.zeros(3)])
        self._driven = driven

    def bind(self, driven: DrivenSince) -> None:
        """Time the schedule off `driven` (the loop's state machine, once the loop exists)."""
        self._driven = driven

    @property
    def duration_s(self) -> float:
        return float(self._ends[-1])

    def since(self, t: float) -> float | None:
        """Loop time `t` on the schedule's clock (s since the policy first drove), or None before."""
        start = self._driven.policy_since() if self._driven is not None else None
        return None if start is None else t - start

    def finished(self, t: float) -> bool:
        since = self.since(t)
        return since is not None and since >= self.duration_s - 1e-9

    def command(self, t: float, remote: RemoteState | None) -> np.ndarray:
        since = self.since(t)
        if since is None:
            return self._values[-1]
        return self._values[int(np.searchsorted(self._ends, since, side="right"))]

    @classmethod
    def parse(cls, text: str) -> CommandSchedule:
        """A named schedule (`tour`) or segments "D@vx,vy,wz …" (seconds @ m/s, m/s, rad/s)."""
        if text in SCHEDULES:
            return cls(SCHEDULES[text])
        segments = []
        for piece in text.replace(";", " ").split():
            duration, _, command = piece.partition("@")
            try:
                d, c = float(duration), tuple(float(v) for v in command.split(","))
            except ValueError:
                d, c = math.nan, ()
            if not (math.isfinite(d) and d > 0) or len(c) != 3 or not all(map(math.isfinite, c)):
                raise ValueError(
                    f"--command-schedule: {piece!r} is not 'SECONDS@vx,vy,wz'; expected e.g. "
                    f"'3@0.3,0,0 3@0,0,0.4' or one of: {', '.join(SCHEDULES)}"
                )
            segments.append((d, (c[0], c[1], c[2])))
        if not segments:
            raise ValueError(
                f"--command-schedule: empty; expected 'SECONDS@vx,vy,wz …' or one of: {', '.join(SCHEDULES)}"
            )
        return cls(tuple(segments))


def _deadzone(x: float, dz: float) -> float:
    if abs(x) <= dz:
        return 0.0
    return float(np.sign(x) * (abs(x) - dz) / (1.0 - dz))


@dataclass(frozen=True, kw_only=True)
class RemoteSticks:
    """Unitree remote: left stick forward/left → vx/vy, right stick left → +wz, scaled to the ranges."""

    ranges: CommandRanges
    deadzone: float = 0.08

    def command(self, t: float, remote: RemoteState | None) -> np.ndarray:
        if remote is None:
            return np.zeros(3)
        ly, lx, rx = (_deadzone(v, self.deadzone) for v in (remote.ly, remote.lx, remote.rx))
        # Scale each side of each axis to its range limit so full stick = full range.
        vx = ly * (self.ranges.vx_mps[1] if ly > 0 else -self.ranges.vx_mps[0])
        vy = -lx * (self.ranges.vy_mps[1] if lx < 0 else -self.ranges.vy_mps[0])
        wz = -rx * (self.ranges.wz_radps[1] if rx < 0 else -self.ranges.wz_radps[0])
        return np.array([vx, vy, wz])


class KeyboardCommand:
    """Command adjusted by keys (the CLI's key thread calls `key()`); thread-safe."""

    STEP = np.array([0.1, 0.1, 0.1])
    KEYS = {"w": (0, 1), "s": (0, -1), "a": (1, 1), "d": (1, -1), "j": (2, 1), "l": (2, -1)}

    def __init__(self):
        self._value = np.zeros(3)
        self._lock = threading.Lock()

    def key(self, ch: str) -> bool:
        """Apply a key: w/s ±vx, a/d ±vy, j/l ±wz, z zero. Returns whether it was a command key."""
        with self._lock:
            if ch == "z":
                self._value[:] = 0.0
                return True
            if ch in self.KEYS:
                axis, sign = self.KEYS[ch]
                self._value[axis] = round(self._value[axis] + sign * self.STEP[axis], 3)
                return True
        return False

    def command(self, t: float, remote: RemoteState | None) -> np.ndarray:
        with self._lock:
            return self._value.copy()


STOP_PAYLOAD = b"stop"
"""On the command key: an orderly stop of the run (not a command)."""
DEFAULT_COMMAND_KEY = "g1/cmd_vel"
DEFAULT_COMMAND_ENDPOINT = "tcp/127.0.0.1:7448"


class ZenohCommand:
    """Latest command from a zenoh key (default `g1/cmd_vel`), on a session of its own.

    Payload: JSON `[vx, vy, wz]` or `{"vx":…, "vy":…, "wz":…}`, or 3 little-endian float32; the
    payload `stop` asks for an orderly stop of the run (`on_stop`: g1run settles a moving chair, holds,
    damps and exits, as at the end of `--duration`) and zeroes the command. A command older than
    `timeout_s` decays to zero, so a vanished publisher stops the chair. By default the session
    listens on loopback only (`tcp/127.0.0.1:7448`); publishers connect to it.
    """

    def __init__(
        self,
        key: str = DEFAULT_COMMAND_KEY,
        *,
        listen: tuple[str, ...] = (DEFAULT_COMMAND_ENDPOINT,),
        connect: tuple[str, ...] = (),
        timeout_s: float = 0.5,
        clock=None,
        on_stop: Callable[[], None] = lambda: None,
    ):
        import time

        import zenoh

        from g1runtime.transport.base import Role
        from g1runtime.transport.zenoh import ZenohConfig, session_config

        self._clock = clock or time.monotonic
        self._timeout_s = timeout_s
        self._on_stop = on_stop
        self.name = f"zenoh key '{key}'"
        self._value = np.zeros(3)
        self._stamp = -np.inf
        self._lock = threading.Lock()
        config = ZenohConfig(mode="peer", connect=tuple(connect), listen=tuple(listen))
        self._session = zenoh.open(session_config(config, Role.MONITOR))
        handler = zenoh.handlers.Callback(self._on_sample, indirect=False)
        self._sub = self._session.declare_subscriber(key, handler)

    @staticmethod
    def decode(payload: bytes) -> np.ndarray:
        if len(payload) == 12:
            return np.array(struct.unpack("<3f", payload), dtype=np.float64)
        data = json.loads(payload)
        if isinstance(data, dict):
            data = [data.get("vx", 0.0), data.get("vy", 0.0), data.get("wz", 0.0)]
        value = np.asarray(data, dtype=np.float64)
        if value.shape != (3,) or not np.all(np.isfinite(value)):
            raise ValueError(f"command payload must hold three finite numbers, got {data!r}")
        return value

    def _on_sample(self, sample) -> None:
        payload = bytes(sample.payload.to_bytes())
        if payload.strip().lower() == STOP_PAYLOAD:
            with self._lock:
                self._value, self._stamp = np.zeros(3), self._clock()
            log.warning("stop requested on %s", self.name)
            self._on_stop()
            return
        try:
            value = self.decode(payload)
        except (ValueError, json.JSONDecodeError) as exc:
            log.warning("ignored zenoh command: %s", exc)
            return
        with self._lock:
            self._value, self._stamp = value, self._clock()

    def command(self, t: float, remote: RemoteState | None) -> np.ndarray:
        with self._lock:
            if self._clock() - self._stamp > self._timeout_s:
                return np.zeros(3)
            return self._value.copy()

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()
