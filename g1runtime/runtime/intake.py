"""State intake: LowState_ / IMUState_ bytes → a decoded, fresh, plausible measurement, or a problem.

The first stage of every control tick, before anything reads the robot's state:
bytes → decode (size, header) → CRC → robot tick (`TickWatch`: fresh, repeated, backwards,
mode_machine changed) → plausibility (`check_joints`, `check_imu`). Only a state that passes all
of them becomes `measured`; a state that fails leaves the last plausible one in place and records
a `problem` (kind, detail) that the loop turns into a fault in the same tick. `mode_machine` is
kept live from every CRC-valid state, so even a damping frame after a fault is one the robot
accepts.

`in_place=True` is the hot path's form (same verdicts, same numbers, tested bit for bit): states
are decoded into a reused staging image (`LowStateDecoder`), checked there, and only an accepted
one is copied into the live image, whose views `measured` holds for the whole run; the torso IMU
likewise. No record, view or `Measured` is created per state, and the remote is decoded only when
its 40 bytes change.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from firmware_msgs import g1_joints as gj
from firmware_msgs import remote as remote_bytes
from firmware_msgs.codec import IMUSTATE, LOWSTATE, LowStateDecoder, Record, WireFormatError, decode_lowstate
from firmware_msgs.remote import RemoteState
from g1runtime.policy.observations import Proprioception
from g1runtime.runtime.plausibility import (
    StateBounds,
    TickVerdict,
    TickWatch,
    check_imu,
    check_joints,
    describe,
    fault_kind,
)
from g1runtime.runtime.robot_profile import ROBOT, Freshness, RobotProfile, content_key, crc_acceptable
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


class _StateViews:
    """Views of one LowState_ record: what the checks read (motor order, the 29 joints)."""

    __slots__ = ("record", "q", "dq", "tau", "quat", "gyro", "accel", "remote", "header")

    def __init__(self, record: Record):
        motors, imu = record["motor_state"], record["imu_state"]
        n = gj.NUM_JOINTS
        self.record = record
        fields: Mapping[str, tuple] = record.layout.c_dtype.fields or {}
        self.header = record.buffer[fields["mode_machine"][1] : fields["tick"][1] + 4]
        """The bytes from mode_machine to the end of tick (read every state; `mode_machine_and_tick`)."""
        self.q, self.dq, self.tau = motors["q"][:n], motors["dq"][:n], motors["tau_est"][:n]
        self.quat, self.gyro, self.accel = imu["quaternion"], imu["gyroscope"], imu["accelerometer"]
        self.remote = record["wireless_remote"]


def _mode_machine_and_tick(header: np.ndarray) -> tuple[int, int]:
    """(mode_machine, tick) of a LowState_ from `_StateViews.header` (uint8 at 0, uint32 LE in the last 4)."""
    raw = header.tobytes()
    return raw[0], int.from_bytes(raw[-4:], "little")


class StateIntake:
    """Takes the newest samples from a transport (see the module docstring). Not thread-safe."""

    def __init__(
        self, transport: Transport, bounds: StateBounds, *, in_place: bool = False, profile: RobotProfile = ROBOT
    ):
        self.transport = transport
        self.in_place = in_place
        self._decoder = LowStateDecoder()  # in place only
        self._staged, self._live = _StateViews(self._decoder.staged), _StateViews(self._decoder.live)
        self._imu_staged, self._imu_live = IMUSTATE.new(), IMUSTATE.new()
        self._remote_raw = b""
        self._remote = RemoteState()
        self.bounds = bounds
        self.profile = profile
        """Which checks a named peer relaxes (`robot_profile`): zero CRC, freshness by content."""
        self._by_content = profile.freshness is Freshness.CONTENT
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

    def _newer(
        self, topic: Topic, seen_seq: int, decode: Callable[[bytes], Record]
    ) -> tuple[Sample | None, Record | None]:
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

    def in_place_sources(self) -> Proprioception:
        """The arrays an in-place intake overwrites with each accepted state (motor order), for
        binding the hot path's observation once. Zero until the first state and torso IMU."""
        if not self.in_place:
            raise ValueError("in_place_sources: this intake decodes into new buffers (in_place=False)")
        live, imu = self._live, self._imu_live
        return Proprioception(
            q=live.q,
            dq=live.dq,
            pelvis_quat=live.quat,
            pelvis_gyro=live.gyro,
            torso_quat=imu["quaternion"],
            torso_gyro=imu["gyroscope"],
        )

    def rehearse(self) -> None:
        """Decode and check the newest LowState_ into the staging image and discard the result
        (nothing is counted, committed or flagged): a warm-up before a real-time tick."""
        sample = self.transport.latest(Topic.LOWSTATE)
        if sample is None or not self.in_place:
            return
        try:
            self._decoder.decode(sample.data)
        except WireFormatError:
            return
        v = self._staged
        check_joints(v.q, v.dq, v.tau, self.bounds)
        check_imu(v.quat, v.gyro, v.accel, self.bounds, name="pelvis_imu")

    def _decode_staged(self, data: bytes) -> Record:
        """`decode_lowstate` into the reused staging image (its `crc_ok` set)."""
        return LOWSTATE.decode_into(data, self._decoder.staged)

    def take_state(self) -> bool:
        """Consume a new LowState_ if one arrived; returns whether it was fresh and plausible."""
        decode = self._decode_staged if self.in_place else decode_lowstate
        sample, rec = self._newer(Topic.LOWSTATE, self.seen_state_seq, decode)
        if sample is None:
            return False
        self.seen_state_seq = sample.seq
        if rec is None:
            return False
        if not crc_acceptable(rec, self.profile):
            self.crc_rejected += 1
            if _worth_logging(self.crc_rejected):
                log.warning("dropped LowState_ with a bad CRC (%d so far)", self.crc_rejected)
            return False
        if self.in_place:
            mode_machine, tick = _mode_machine_and_tick(self._staged.header)
        else:
            mode_machine, tick = int(rec["mode_machine"]), int(rec["tick"])
        self.mode_machine = mode_machine
        if self._by_content:
            verdict = self.ticks.observe_content(content_key(rec), mode_machine)
        else:
            verdict = self.ticks.observe(tick, mode_machine)
        if verdict is TickVerdict.REPEAT:
            self.repeated += 1
            return False
        if verdict is TickVerdict.BACKWARDS:
            self.problem = (
                "tick_backwards",
                f"LowState_ tick went back from {self.ticks.last_tick} to {tick} ms "
                "(a replayed or restarted state stream)",
            )
            return False
        if verdict is TickVerdict.MODE_CHANGED:
            self.problem = (
                "mode_machine_changed",
                f"mode_machine changed from {self.ticks.mode_machine} to {mode_machine} mid-run",
            )
            return False
        v = self._staged if self.in_place else _StateViews(rec)
        violations = check_joints(v.q, v.dq, v.tau, self.bounds) + check_imu(
            v.quat, v.gyro, v.accel, self.bounds, name="pelvis_imu"
        )
        if violations:
            self.implausible += 1
            self.problem = (fault_kind(violations), describe(violations))
            return False
        if self.in_place:
            self._accept_in_place(mode_machine, tick, sample)
            return True
        self.measured = Measured(
            q=v.q,
            dq=v.dq,
            tau=v.tau,
            pelvis_quat=v.quat,
            pelvis_gyro=v.gyro,
            pelvis_accel=v.accel,
            mode_machine=mode_machine,
            tick=tick,
            remote=remote_bytes.decode(v.remote.tobytes()),
            t_recv_ns=sample.t_recv_ns,
            seq=sample.seq,
        )
        return True

    def _accept_in_place(self, mode_machine: int, tick: int, sample: Sample) -> None:
        """The staged state becomes the live one; `measured` keeps its arrays (views of `live`)."""
        self._decoder.commit()
        live = self._live
        raw = live.remote.tobytes()
        if raw != self._remote_raw:
            self._remote_raw, self._remote = raw, remote_bytes.decode(raw)
        m = self.measured
        if m is None:
            self.measured = Measured(
                q=live.q,
                dq=live.dq,
                tau=live.tau,
                pelvis_quat=live.quat,
                pelvis_gyro=live.gyro,
                pelvis_accel=live.accel,
                mode_machine=mode_machine,
                tick=tick,
                remote=self._remote,
                t_recv_ns=sample.t_recv_ns,
                seq=sample.seq,
            )
            return
        m.mode_machine, m.tick, m.remote, m.t_recv_ns, m.seq = (
            mode_machine,
            tick,
            self._remote,
            sample.t_recv_ns,
            sample.seq,
        )

    def take_torso_imu(self) -> bool:
        """Consume a new rt/secondary_imu sample; returns whether it was plausible."""
        decode = self._decode_imu_staged if self.in_place else IMUSTATE.decode
        sample, rec = self._newer(Topic.SECONDARY_IMU, self.seen_imu_seq, decode)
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
        if self.in_place:
            self._imu_live.buffer[...] = rec.buffer
            rec = self._imu_live  # `torso` stays the same two views, now holding this sample
        if self.torso is None or not self.in_place:
            self.torso = (rec["quaternion"], rec["gyroscope"])
        self.torso_seq = sample.seq
        return True

    def _decode_imu_staged(self, data: bytes) -> Record:
        return IMUSTATE.decode_into(data, self._imu_staged)
