"""State intake: LowState_ / IMUState_ bytes → a decoded, fresh, plausible measurement, or a problem.

The first stage of every control tick, before anything reads the robot's state:
bytes → decode (size, header) → CRC → robot tick (`TickWatch`: fresh, repeated, backwards,
mode_machine changed) → plausibility (`check_joints`, `check_imu`). Only a state that passes all
of them becomes `measured`; a state that fails leaves the last plausible one in place and records
a `problem` (kind, detail) that the loop turns into a fault in the same tick. `mode_machine` is
kept live from every CRC-valid state, so even a damping frame after a fault is one the robot
accepts.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from firmware_msgs import g1_joints as gj
from firmware_msgs import remote as remote_bytes
from firmware_msgs.codec import IMUSTATE, Record, WireFormatError, decode_lowstate
from firmware_msgs.remote import RemoteState
from g1runtime.runtime.plausibility import StateBounds, TickVerdict, TickWatch, check_imu, check_joints, describe, fault_kind
from g1runtime.transport.base import Sample, Topic, Transport

log = logging.getLogger(__name__)

_LOG_AT = (1, 10, 100, 1000)


def _worth_logging(count: int) -> bool:
    return count in _LOG_AT or count % 10000 == 0


@dataclass
class Measured:
    """The latest fresh, plausible robot state (views into its own decoded buffer, motor order)."""

    q: np.ndarray
    """(29,) float32, rad."""
    dq: np.ndarray
    tau: np.ndarray
    pelvis_quat: np.ndarray
    """(4,) w, x, y, z."""
    pelvis_gyro: np.ndarray
    pelvis_accel: np.ndarray
    mode_machine: int
    tick: int
    remote: RemoteState
    t_recv_ns: int
    seq: int = 0
    """Transport seq of the sample it was decoded from."""


class StateIntake:
    """Takes the newest samples from a transport (see the module docstring). Not thread-safe."""

    def __init__(self, transport: Transport, bounds: StateBounds):
        self.transport = transport
        self.bounds = bounds
        self.ticks = TickWatch()
        self.measured: Measured | None = None
        self.torso: tuple[np.ndarray, np.ndarray] | None = None
        """The latest plausible torso IMU (quaternion, gyroscope)."""
        self.torso_seq = 0
        """Transport seq of `torso`."""
        self.mode_machine: int | None = None
        """From the newest CRC-valid LowState_, plausible or not."""
        self.problem: tuple[str, str] | None = None
        """(fault kind, detail) of the newest state, if it was refused; the loop clears it."""
        self.seen_state_seq = 0
        self.seen_imu_seq = 0
        self.crc_rejected = 0
        self.decode_errors = 0
        self.repeated = 0
        """CRC-valid states whose tick had not advanced (not fresh)."""
        self.implausible = 0

    def _newer(self, topic: Topic, seen_seq: int, decode: Callable[[bytes], Record]) -> tuple[Sample | None, Record | None]:
        """(sample, record) if a sample newer than `seen_seq` arrived; record None if it did not decode."""
        sample = self.transport.latest(topic)
        if sample is None or sample.seq == seen_seq:
            return None, None
        try:
            return sample, decode(sample.data)
        except WireFormatError as exc:
            self.decode_errors += 1
            if _worth_logging(self.decode_errors):
                log.warning("dropped a %s sample (%d so far): %s", topic.value, self.decode_errors, exc)
            return sample, None

    def take_state(self) -> bool:
        """Consume a new LowState_ if one arrived; returns whether it was fresh and plausible."""
        sample, rec = self._newer(Topic.LOWSTATE, self.seen_state_seq, decode_lowstate)
        if sample is None:
            return False
        self.seen_state_seq = sample.seq
        if rec is None:
            return False
        if not rec.crc_ok:
            self.crc_rejected += 1
            if _worth_logging(self.crc_rejected):
                log.warning("dropped LowState_ with a bad CRC (%d so far)", self.crc_rejected)
            return False
        mode_machine, tick = int(rec["mode_machine"]), int(rec["tick"])
        self.mode_machine = mode_machine
        verdict = self.ticks.observe(tick, mode_machine)
        if verdict is TickVerdict.REPEAT:
            self.repeated += 1
            return False
        if verdict is TickVerdict.BACKWARDS:
            self.problem = ("tick_backwards", f"LowState_ tick went back from {self.ticks.last_tick} to {tick} ms "
                            "(a replayed or restarted state stream)")
            return False
        if verdict is TickVerdict.MODE_CHANGED:
            self.problem = ("mode_machine_changed", f"mode_machine changed from {self.ticks.mode_machine} to "
                            f"{mode_machine} mid-run")
            return False
        motors, imu = rec["motor_state"], rec["imu_state"]
        n = gj.NUM_JOINTS
        q, dq, tau = motors["q"][:n], motors["dq"][:n], motors["tau_est"][:n]
        violations = check_joints(q, dq, tau, self.bounds) + check_imu(
            imu["quaternion"], imu["gyroscope"], imu["accelerometer"], self.bounds, name="pelvis_imu")
        if violations:
            self.implausible += 1
            self.problem = (fault_kind(violations), describe(violations))
            return False
        self.measured = Measured(
            q=q, dq=dq, tau=tau,
            pelvis_quat=imu["quaternion"], pelvis_gyro=imu["gyroscope"], pelvis_accel=imu["accelerometer"],
            mode_machine=mode_machine, tick=tick,
            remote=remote_bytes.decode(rec["wireless_remote"].tobytes()),
            t_recv_ns=sample.t_recv_ns,
            seq=sample.seq,
        )
        return True

    def take_torso_imu(self) -> bool:
        """Consume a new rt/secondary_imu sample; returns whether it was plausible."""
        sample, rec = self._newer(Topic.SECONDARY_IMU, self.seen_imu_seq, IMUSTATE.decode)
        if sample is None:
            return False
        self.seen_imu_seq = sample.seq
        if rec is None:
            return False
        violations = check_imu(rec["quaternion"], rec["gyroscope"], rec["accelerometer"], self.bounds, name="torso_imu")
        if violations:
            self.implausible += 1
            self.problem = (fault_kind(violations), describe(violations))
            return False
        self.torso = (rec["quaternion"], rec["gyroscope"])
        self.torso_seq = sample.seq
        return True
