"""A hostile second source of the robot's state, as a process on the DDS domain (loopback).

It listens to rt/lowstate and re-publishes every state one robot tick ahead with one knee bent a
little further and a valid CRC: each sample passes every per-sample check (CRC, tick order,
plausibility); only a second writer on the topic gives it away. `--topic` picks what it writes
(rt/lowstate, rt/secondary_imu, rt/lf/bmsstate: the latter two are copied unchanged).

    python -m tests.support.state_republisher --domain 42 [--topic rt/lowstate] [--knee-rad 0.3]

Prints "ready" once its endpoints exist, "publishing" after its first re-published sample, and
stops when stdin closes.
"""

from __future__ import annotations

import argparse
import collections
import sys
import threading

from firmware_msgs.codec import LOWSTATE
from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.transport import Role, Topic, open_transport

KNEE = JOINT_NAMES.index("left_knee_joint")
_stdout = threading.Lock()


def _say(line: str) -> None:
    """One whole line per write: "publishing" comes from DDS's listener thread, and print()'s
    separate write of the newline let it land inside "ready" ("readypublishing")."""
    with _stdout:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--domain", type=int, required=True)
    p.add_argument(
        "--topic",
        default=Topic.LOWSTATE.value,
        choices=[t.value for t in (Topic.LOWSTATE, Topic.SECONDARY_IMU, Topic.BMS)],
    )
    p.add_argument("--knee-rad", type=float, default=0.3)
    args = p.parse_args()
    topic = Topic(args.topic)
    started = threading.Event()
    with (
        open_transport("dds", Role.MONITOR, iface="lo", domain=args.domain) as ears,
        open_transport("dds", Role.ROBOT, iface="lo", domain=args.domain) as mouth,
    ):
        ours: collections.deque[bytes] = collections.deque(maxlen=16)  # what we sent comes back to our ears

        def forward(sample) -> None:
            data = sample.data
            if data in ours:
                return
            if topic is Topic.LOWSTATE:
                rec = LOWSTATE.decode(data)
                rec["tick"] = int(rec["tick"]) + 1
                rec["motor_state"]["q"][KNEE] += args.knee_rad
                data = LOWSTATE.encode(rec)  # the CRC recomputed: valid
            ours.append(data)
            mouth.publish(topic, data)
            if not started.is_set():
                started.set()
                _say("publishing")

        ears.add_listener(topic, forward)
        _say("ready")
        sys.stdin.read()  # until the test closes our stdin
    return 0


if __name__ == "__main__":
    sys.exit(main())
