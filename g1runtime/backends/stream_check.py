"""Pre-flight facts about the LowState_ stream itself: its rate, whether the tick advances, whether it lives.

A frozen stream looks like a robot at rest; a slow one leaves the 50 Hz loop on old states. Both
are measured once, before the first command, and judged against the robot profile: the G1 sends
500 Hz with an advancing tick; a named peer (unitree_mujoco) may send ~200 Hz with tick 0, and is
then judged alive by its content changing (`robot_profile`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from firmware_msgs.codec import WireFormatError, decode_lowstate
from g1runtime.backends.base import PreflightError
from g1runtime.runtime.robot_profile import Freshness, RobotProfile, content_key, crc_acceptable
from g1runtime.transport import Topic, Transport

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class StreamFacts:
    """What `measure_stream` saw."""

    rate_hz: float
    """LowState_ samples per second of wall time over the window (by transport seq: none is missed)."""
    samples: int
    """Valid samples decoded and compared (the newest at each wake-up)."""
    tick_advances: bool
    """The tick of the last valid sample differs from the first one's."""
    content_changes: bool
    """The joints or the IMU of the last valid sample differ from the first one's."""

    def as_dict(self) -> dict:
        return {
            "state_rate_hz": round(self.rate_hz, 1),
            "tick_advances": self.tick_advances,
            "content_changes": self.content_changes,
        }


def wait_for_life(transport: Transport, timeout_s: float, profile: RobotProfile) -> float:
    """Wait (at most `timeout_s`) until a valid LowState_'s content differs from the first one's; the
    seconds waited. unitree_mujoco starts publishing before its physics steps (it prints the scene
    first): the first states are one snapshot, and a window that starts there sees a frozen stream."""
    start = time.monotonic()
    first: bytes | None = None
    latest = transport.latest(Topic.LOWSTATE)
    seq = latest.seq if latest is not None else 0
    while (remaining := start + timeout_s - time.monotonic()) > 0:
        sample = transport.wait_newer(Topic.LOWSTATE, seq, min(remaining, 0.1))
        if sample is None:
            continue
        seq = sample.seq
        try:
            rec = decode_lowstate(sample.data)
        except WireFormatError:
            continue
        if not crc_acceptable(rec, profile):
            continue
        key = content_key(rec)
        if first is None:
            first = key
        elif key != first:
            break
    return time.monotonic() - start


def measure_stream(transport: Transport, window_s: float, profile: RobotProfile) -> StreamFacts:
    """Count and compare the valid LowState_ samples arriving within `window_s` of wall time."""
    count = 0
    first: tuple[int, bytes] | None = None
    last: tuple[int, bytes] | None = None
    start = time.monotonic()
    deadline = start + window_s
    latest = transport.latest(Topic.LOWSTATE)
    seq = seq0 = latest.seq if latest is not None else 0  # count only what arrives from now on
    while (remaining := deadline - time.monotonic()) > 0:
        sample = transport.wait_newer(Topic.LOWSTATE, seq, min(remaining, 0.1))
        if sample is None:
            continue
        seq = sample.seq
        try:
            rec = decode_lowstate(sample.data)
        except WireFormatError:
            continue
        if not crc_acceptable(rec, profile):
            continue
        count += 1
        key = (int(rec["tick"]), content_key(rec))
        first = key if first is None else first
        last = key
    elapsed = max(time.monotonic() - start, 1e-9)
    if first is None or last is None:
        return StreamFacts(rate_hz=0.0, samples=0, tick_advances=False, content_changes=False)
    return StreamFacts(
        rate_hz=(seq - seq0) / elapsed,
        samples=count,
        tick_advances=last[0] != first[0],
        content_changes=last[1] != first[1],
    )


def judge_stream(facts: StreamFacts, profile: RobotProfile) -> None:
    """PreflightError if the stream is too slow, or not alive the way this profile recognises life."""
    hint = (
        ""
        if not profile.is_robot
        else ("; if this is Unitree's simulator (unitree_mujoco: tick 0, ~200 Hz), pass --robot-profile unitree_mujoco")
    )
    if facts.rate_hz < profile.min_state_rate_hz:
        raise PreflightError(
            f"LowState_ arrives at {facts.rate_hz:.0f} Hz, expected at least {profile.min_state_rate_hz:g} Hz "
            f"(profile {profile.name}; the G1 sends 500 Hz): check the link and the load on this machine{hint}; "
            "nothing was sent"
        )
    if profile.freshness is Freshness.TICK and not facts.tick_advances:
        raise PreflightError(
            f"the LowState_ tick did not advance over {facts.samples} states (a frozen robot or a re-sent "
            f"state){hint}; nothing was sent"
        )
    if profile.freshness is Freshness.CONTENT and not facts.content_changes:
        raise PreflightError(
            f"{facts.samples} LowState_ samples with identical joints and IMU: the simulator's physics is not running "
            "(unitree_mujoco: a physics thread that exited, e.g. USE_JOYSTICK=1 without a gamepad); nothing was sent"
        )
