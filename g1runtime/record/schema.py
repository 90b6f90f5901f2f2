"""What a g1runtime recording holds: channels, their schemas, and the metadata records.

Raw wire channels carry the framed CDR bytes exactly as the transport received or sent them
(4-byte encapsulation header + XCDR1 body), named like the DDS topics, with schema encoding
`omgidl` (the text of firmware_msgs/idl/unitree_hg.idl) and message encoding `cdr`: Foxglove and
any OMG IDL reader decode them with no plug-in. The MCAP `sequence` of a raw message is the
transport's `Sample.seq` (received) or the send count (sent); `log_time` is the receive/send time,
monotonic ns + the session's `mono_to_wall_ns` offset (metadata `g1runtime.session`).

Per-tick channels are JSON with a JSON Schema (encoding `jsonschema`): Foxglove plots them as
they are, `json` round-trips float64 exactly (Python writes the shortest repr), and a few
hundred bytes per tick at 50 Hz cost nothing worth a binary layout. A non-finite number is
written as the string "nan", "inf" or "-inf" (JSON has no NaN). Every message has `tick` (0, 1, …
in loop order) and `t` (loop time, s: real time since start, or simulated time in lockstep).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from g1runtime.runtime.state_machine import State
from g1runtime.transport.base import TOPIC_TYPES, Topic

FORMAT_NAME = "g1runtime-record"
FORMAT_VERSION = 2
"""Bumped whenever a channel, field or metadata record changes meaning; replay refuses others.
2: an orderly stop of a driven robot settles first (state SETTLE, channel g1/stops), so version 1's
ticks after a stop would not replay as they ran; the pre-flight's facts are recorded."""
PROFILE = ""
LIBRARY = f"{FORMAT_NAME}/{FORMAT_VERSION}"

META_FORMAT = "g1runtime.format"
"""{"name": FORMAT_NAME, "version": "1"}."""
META_SESSION = "g1runtime.session"
"""backend, start time, mono_to_wall_ns, lockstep."""
META_LOOP = "g1runtime.loop_config"
"""{"json": LoopConfig as JSON}: everything replay needs to rebuild the loop."""
META_POLICY = "g1runtime.policy"
"""path, sha256 of the ONNX file, name, spec path and text, the spec's sources."""
META_POLICY_PROPS = "g1runtime.policy_metadata"
"""The ONNX file's metadata_props as they are (the mjlab contract)."""
META_SUMMARY = "g1runtime.summary"
META_PREFLIGHT = "g1runtime.preflight"
"""What the pre-flight found and what the operator stated (e.g. `--debug-mode`), as JSON."""
"""Written at finish: messages written and dropped per channel (absent after kill -9)."""
POLICY_ATTACHMENT = "policy.onnx"
"""The ONNX file itself, so a recording replays with the policy that ran."""

IDL_PATH = Path(__file__).resolve().parent.parent.parent / "firmware_msgs" / "idl" / "unitree_hg.idl"

RAW_TOPICS = (Topic.LOWSTATE, Topic.SECONDARY_IMU, Topic.BMS, Topic.LOWCMD)
"""Recorded wire topics: all the controller receives, and what it sends."""


def idl_schema_name(topic: Topic) -> str:
    """`unitree_hg::msg::dds_::LowState_` for rt/lowstate (the IDL's scoped name)."""
    return f"unitree_hg::msg::dds_::{TOPIC_TYPES[topic].__name__}"


def idl_text() -> bytes:
    try:
        return IDL_PATH.read_bytes()
    except OSError as exc:
        raise FileNotFoundError(f"the unitree_hg IDL {IDL_PATH} is missing ({exc}); reinstall g1runtime") from exc


# ------------------------------------------------------------------------------ tick channels
CH_TICK = "g1/tick"
CH_OBSERVATION = "g1/observation"
CH_ACTION = "g1/action"
CH_TARGET = "g1/target"
CH_COMMAND = "g1/command"
CH_STATE = "g1/state_machine"
CH_CLAMPS = "g1/clamps"
CH_FAULTS = "g1/faults"
CH_STOPS = "g1/stops"

_NUM = {"type": ["number", "string"], "description": 'a number; non-finite as "nan", "inf", "-inf"'}
_VEC = {"type": "array", "items": _NUM}
_BASE = {
    "tick": {"type": "integer", "description": "control tick, 0-based"},
    "t": {"type": "number", "description": "loop time, s"},
}


def _schema(title: str, description: str, props: dict) -> dict:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": {**_BASE, **props},
        "required": ["tick", "t", *props],
    }


TICK_SCHEMAS: dict[str, dict] = {
    CH_TICK: _schema(
        "g1runtime.Tick",
        "What the tick consumed (every tick; replay's input)",
        {
            "fresh": {"type": "boolean", "description": "a new valid LowState_ was taken"},
            "state_seq": {"type": "integer", "description": "seq of the last rt/lowstate sample consumed"},
            "measured_seq": {"type": "integer", "description": "seq of the rt/lowstate sample in use"},
            "imu_seq": {"type": "integer", "description": "seq of the last rt/secondary_imu sample consumed (0: none)"},
            "torso_seq": {"type": "integer", "description": "seq of the rt/secondary_imu sample in use (0: none)"},
            "imu_fresh": {"type": "boolean", "description": "a new valid torso IMU sample was taken"},
            "cmd_seq": {"type": "integer", "description": "sequence of this tick's rt/lowcmd message"},
            "wanted": {**_VEC, "description": "[vx, vy, wz] from the command source, before clamping"},
            "events": {
                "type": "array",
                "items": {"type": "array", "items": {"type": "string"}},
                "description": "operator events [event, reason] taken this tick",
            },
            "period_err_us": _NUM,
            "compute_us": _NUM,
            "inference_us": _NUM,
        },
    ),
    CH_OBSERVATION: _schema(
        "g1runtime.Observation",
        "Policy input (ticks where the policy ran)",
        {"obs": {**_VEC, "description": "(obs_width,) float32, the spec's term order"}},
    ),
    CH_ACTION: _schema(
        "g1runtime.Action",
        "Raw policy output (ticks where the policy ran)",
        {"action": {**_VEC, "description": "(n_actions,) float32, policy joint order"}},
    ),
    CH_TARGET: _schema(
        "g1runtime.Target",
        "Targets after safety and gains sent (every tick)",
        {
            "q_target": {**_VEC, "description": "(29,) rad, motor order"},
            "kp": {**_VEC, "description": "(29,) N·m/rad"},
            "kd": {**_VEC, "description": "(29,) N·m·s/rad"},
        },
    ),
    CH_COMMAND: _schema(
        "g1runtime.Command",
        "Velocity command after clamping to the policy's ranges",
        {"command": {**_VEC, "description": "[vx m/s, vy m/s, wz rad/s]"}},
    ),
    CH_STATE: _schema(
        "g1runtime.StateMachine",
        "State-machine state after the tick",
        {"state": {"type": "string", "enum": [state.value for state in State]}},
    ),
    CH_CLAMPS: _schema(
        "g1runtime.Clamps",
        "Joints each safety clamp changed this tick (ticks with any)",
        {"joint_limit": {"type": "integer"}, "effort": {"type": "integer"}, "step": {"type": "integer"}},
    ),
    CH_FAULTS: _schema(
        "g1runtime.Fault",
        "A fault, in the tick that raised it",
        {"kind": {"type": "string"}, "detail": {"type": "string"}},
    ),
    CH_STOPS: _schema(
        "g1runtime.Stop",
        "A stop of the driven robot, when it began and when it ended",
        {
            "began_s": {"type": "number", "description": "loop time the stop began, s"},
            "reason": {"type": "string"},
            "kind": {"type": "string", "enum": ["settle", "cut"]},
            "outcome": {
                "type": ["string", "null"],
                "description": "null while settling; at rest, timed out, cut: …, damping",
            },
            "settle_s": {"type": ["number", "null"], "description": "how long the settle ran, s"},
        },
    ),
}


def numbers(values) -> list:
    """A JSON-safe list of floats (exact: float64 repr), non-finite values as strings."""
    arr = np.asarray(values, dtype=np.float64).ravel()
    if np.isfinite(arr).all():
        return arr.tolist()
    return [v if math.isfinite(v) else str(v) for v in arr.tolist()]


def number(value: float) -> float | str:
    value = float(value)
    return value if math.isfinite(value) else str(value)


def array_of(values: list, dtype=np.float64) -> np.ndarray:
    """Inverse of `numbers`."""
    return np.array([float(v) for v in values], dtype=dtype)


def encode(message: dict) -> bytes:
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
