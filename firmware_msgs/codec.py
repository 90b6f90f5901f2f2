"""Fast, byte-exact codec between numpy arrays and the unitree_hg wire bytes.

A message lives as its C image (`Record`): a small uint8 buffer viewed through a numpy structured
dtype, so fields are array views (`rec["motor_cmd"]["q"]` is a (35,) float32 view). Encoding
fills the CRC over that image and gathers it into XCDR1 bytes with one `np.take`; decoding is the
inverse gather plus the CRC check. No per-motor Python objects are built, yet the bytes equal
cyclonedds' own serialization of the typed IdlStruct (`tests/test_codec.py` checks both against
the SDK-recorded vectors and on random samples).

`LowCmdEncoder` and `decode_lowstate` are the two calls the control loop makes every tick.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from typing import Any

import numpy as np

from firmware_msgs import unitree_hg as hg
from firmware_msgs.crc import _wire, crc_of_image
from firmware_msgs.g1_joints import NUM_MOTOR_SLOTS
from firmware_msgs.layout import CDR_HEADER, Layout, layout_of
from firmware_msgs.sim_truth import Truth_

_CRC_TYPES = (hg.LowCmd_, hg.LowState_)


class WireFormatError(ValueError):
    """Bytes that are not a valid sample of the expected type."""


class NonFiniteCommandError(ValueError):
    """A LowCmd_ field would carry NaN or ±inf (or a value beyond float32): refused, nothing encoded.

    On the robot 0·NaN is undefined and a driver that rejects the frame keeps the previous, stiff
    one, so no such frame may ever reach the wire.
    """


class Record:
    """One message as its zero-padded C image, with numpy views of the fields."""

    __slots__ = ("layout", "buffer", "fields", "crc_ok")

    def __init__(self, layout: Layout, buffer: np.ndarray, crc_ok: bool | None = None):
        self.layout = layout
        self.buffer = buffer
        """(c_size + 2,) uint8: the C image followed by the constant bytes 0x00 0x01."""
        self.fields = buffer[: layout.c_size].view(layout.c_dtype)[0]
        self.crc_ok = crc_ok
        """For LowCmd_/LowState_ after decode: whether the carried CRC matched; else None."""

    @property
    def image(self) -> np.ndarray:
        """(c_size,) uint8 view of the C image (what the CRC covers)."""
        return self.buffer[: self.layout.c_size]

    def __getitem__(self, name: str):
        return self.fields[name]

    def __setitem__(self, name: str, value) -> None:
        self.fields[name] = value


class Codec:
    """Encoder/decoder for one fixed-size unitree_hg type."""

    def __init__(self, cls: type):
        self.cls: Any = cls
        """The IdlStruct class (cyclonedds adds `serialize`/`deserialize` at runtime)."""
        self.layout = layout_of(cls)
        self.has_crc = cls in _CRC_TYPES
        self._framed_size, self._c_size = self.layout.framed_size, self.layout.c_size  # read every tick
        self._name = cls.__name__

    def new(self) -> Record:
        """An all-zero record (the default sample)."""
        buffer = np.zeros(self.layout.c_size + 2, dtype=np.uint8)
        buffer[-1] = 1
        return Record(self.layout, buffer)

    def encode(self, record: Record, out: np.ndarray | None = None) -> bytes:
        """Framed XCDR1 bytes (header + body). LowCmd_/LowState_ get their CRC filled first.

        `out`: a reused (framed_size,) uint8 scratch for the gather (the hot path); the bytes
        returned are a copy either way, so a transport may keep them.
        """
        if self.has_crc and _wire is not None:  # CRC, store and gather in one native call
            return _wire.encode(record.buffer, self._c_size, self.layout.framed_from_c)
        if self.has_crc:
            record.fields["crc"] = crc_of_image(record.image)
        if out is None:
            return np.take(record.buffer, self.layout.framed_from_c).tobytes()
        # mode="clip": the indices are valid by construction, and numpy's default ("raise")
        # buffers the whole gather when `out` is given (~3× slower).
        return record.buffer.take(self.layout.framed_from_c, out=out, mode="clip").tobytes()

    def decode(self, data: bytes | bytearray | memoryview) -> Record:
        """Parse framed bytes; raises `WireFormatError` for a wrong size or header.

        A CRC mismatch does not raise: it is reported as `record.crc_ok = False`, for the caller
        to drop and count.
        """
        buffer = np.empty(self.layout.c_size + 2, dtype=np.uint8)
        buffer[-2:] = (0, 1)
        return self.decode_into(data, Record(self.layout, buffer))

    def decode_into(self, data: bytes | bytearray | memoryview, record: Record) -> Record:
        """`decode`, into an existing record of this type (its views stay valid); returns it.

        The record is only written once the size and header are known good.
        """
        expected = self._framed_size
        padded = (expected + 3) // 4 * 4  # DDS writers pad samples to a multiple of 4
        if not expected <= len(data) <= padded:
            raise WireFormatError(
                f"{self._name}: got {len(data)} bytes, expected {expected} "
                f"(4-byte header + {self.layout.cdr_size}-byte XCDR1 body)"
            )
        if data[:4] != CDR_HEADER:
            raise WireFormatError(
                f"{self._name}: encapsulation header {bytes(data[:4]).hex(' ')}, expected "
                f"{CDR_HEADER.hex(' ')} (XCDR1 little endian)"
            )
        if record.layout is not self.layout:
            raise TypeError(f"decode_into: a {record.layout.type_name} record is not a {self._name}")
        if self.has_crc and _wire is not None:  # gather and CRC check in one native call
            record.crc_ok = _wire.decode(data, self.layout.c_from_cdr, record.buffer)
            return record
        raw = np.frombuffer(data, dtype=np.uint8)
        raw.take(self.layout.c_from_cdr, out=record.image, mode="clip")
        if self.has_crc:
            record.crc_ok = crc_of_image(record.image) == int(record.fields["crc"])
        return record

    def from_sample(self, sample) -> Record:
        """Record of a typed IdlStruct sample (slow path, for interop and tests)."""
        if not isinstance(sample, self.cls):
            raise TypeError(f"expected {self._name}, got {type(sample).__name__}")
        return self.decode(sample.serialize())

    def to_sample(self, record: Record):
        """Typed IdlStruct of a record (slow path). The CRC field is taken as it is."""
        return self.cls.deserialize(np.take(record.buffer, self.layout.framed_from_c).tobytes())


CODECS: dict[type, Codec] = {cls: Codec(cls) for cls in (*hg.ALL_TYPES, Truth_)}
LOWCMD = CODECS[hg.LowCmd_]
LOWSTATE = CODECS[hg.LowState_]
IMUSTATE = CODECS[hg.IMUState_]
BMSSTATE = CODECS[hg.BmsState_]
TRUTH = CODECS[Truth_]


def _motor_array(name: str, value, n_max: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 1 or not 1 <= arr.shape[0] <= n_max:
        raise ValueError(f"{name}: expected a 1-D array of at most {n_max} motors, got shape {arr.shape}")
    return arr


class LowCmdEncoder:
    """Encodes LowCmd_ from per-motor arrays into a reused C image (the hot path)."""

    def __init__(self):
        self._record = LOWCMD.new()
        motors = self._record.fields["motor_cmd"]
        self._views = {name: motors[name] for name in ("mode", "q", "dq", "tau", "kp", "kd")}
        self._floats = _motor_floats(self._record)

    def encode(
        self,
        *,
        q: np.ndarray,
        dq: np.ndarray,
        tau: np.ndarray,
        kp: np.ndarray,
        kd: np.ndarray,
        mode: np.ndarray | int = 1,
        mode_machine: int,
        mode_pr: int = 0,
    ) -> bytes:
        """Framed LowCmd_ bytes with the CRC set. Arrays hold motors 0..n-1; the rest stay zero.

        Raises `NonFiniteCommandError` if any value is NaN or ±inf once stored as float32.
        """
        n = None
        for name, value in (("q", q), ("dq", dq), ("tau", tau), ("kp", kp), ("kd", kd)):
            arr = _motor_array(name, value, NUM_MOTOR_SLOTS)
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise ValueError(f"{name}: {arr.shape[0]} motors, but q has {n}")
            view = self._views[name]
            view[:n] = arr
            view[n:] = 0.0
        mode_view = self._views["mode"]
        mode_view[:n] = mode
        mode_view[n:] = 0
        _refuse_non_finite(self._floats)
        self._record.fields["mode_machine"] = mode_machine
        self._record.fields["mode_pr"] = mode_pr
        return LOWCMD.encode(self._record)


_FLOAT_FIELDS = ("q", "dq", "tau", "kp", "kd")


def _motor_float_block() -> tuple[int, int]:
    """(byte offset of motor 0's q, bytes per motor) in a LowCmd_ C image: q, dq, tau, kp, kd follow q."""
    c_fields: Mapping[str, tuple] = LOWCMD.layout.c_dtype.fields or {}
    motor_dtype = c_fields["motor_cmd"][0].base
    motor_fields: Mapping[str, tuple] = motor_dtype.fields or {}
    return c_fields["motor_cmd"][1] + motor_fields["q"][1], motor_dtype.itemsize


def _motor_floats(record: Record) -> np.ndarray:
    """(35, 5) float32 view of q, dq, tau, kp, kd of every motor of a LowCmd_: one finiteness check."""
    start, itemsize = _motor_float_block()
    words = record.buffer[start : start + NUM_MOTOR_SLOTS * itemsize].view(np.float32)
    return words.reshape(NUM_MOTOR_SLOTS, itemsize // 4)[:, : len(_FLOAT_FIELDS)]


def _refuse_non_finite(floats: np.ndarray) -> None:
    """NonFiniteCommandError naming the fields if any of the (35, 5) motor floats is NaN or ±inf."""
    if not np.isfinite(floats).all():
        bad = sorted(name for k, name in enumerate(_FLOAT_FIELDS) if not np.isfinite(floats[:, k]).all())
        raise NonFiniteCommandError(f"LowCmd_ refused: non-finite value(s) in {', '.join(bad)}; nothing was encoded")


def decode_lowstate(data: bytes | bytearray | memoryview) -> Record:
    """Record of a framed LowState_; check `.crc_ok` before using it."""
    return LOWSTATE.decode(data)


_TICK_OFFSET = 4 + 12  # header + version[2] + mode_pr + mode_machine + 2 padding bytes
_TICK = struct.Struct("<I")


def lowstate_tick(data: bytes | bytearray | memoryview) -> int:
    """The `tick` of framed LowState_ bytes, read in place (no decode, no CRC check)."""
    return _TICK.unpack_from(data, _TICK_OFFSET)[0]


def decode_lowcmd(data: bytes | bytearray | memoryview) -> Record:
    """Record of a framed LowCmd_ (the robot side: the mirror); check `.crc_ok`."""
    return LOWCMD.decode(data)


class LowStateDecoder:
    """Decodes LowState_ without per-tick objects: two reused C images, stable field views.

    `decode(data)` fills the *staged* image and checks the CRC; `commit()` copies a state the
    caller has accepted into the *live* image. A state that fails the CRC (or any later check of
    the caller's) therefore never overwrites the one in use, and views of `live` (`q`, `dq`, …,
    all (35,) float32 motor slots) stay valid for the whole run.
    """

    def __init__(self):
        self.staged = LOWSTATE.new()
        self.live = LOWSTATE.new()
        motors, imu = self.live["motor_state"], self.live["imu_state"]
        self.q, self.dq, self.tau_est = motors["q"], motors["dq"], motors["tau_est"]
        self.quaternion, self.gyroscope, self.accelerometer = imu["quaternion"], imu["gyroscope"], imu["accelerometer"]
        self.wireless_remote = self.live["wireless_remote"]
        """(40,) uint8 view; `firmware_msgs.remote.keys_of` reads the keys in place."""

    def decode(self, data: bytes | bytearray | memoryview) -> bool:
        """Stage a framed LowState_; True when its CRC matches. Raises `WireFormatError` on bad framing."""
        return bool(LOWSTATE.decode_into(data, self.staged).crc_ok)

    def commit(self) -> None:
        """Make the staged state the live one (one 2 KB copy)."""
        self.live.buffer[...] = self.staged.buffer

    @property
    def mode_machine(self) -> int:
        return int(self.live.fields["mode_machine"])

    @property
    def tick(self) -> int:
        return int(self.live.fields["tick"])


class LowCmdBuffer:
    """A LowCmd_ whose C image persists between ticks (the hot path).

    Write motors 0..n-1 through the (n,) float32 views `q`, `dq`, `tau`, `kp`, `kd` (assigning
    float64 rounds exactly as `LowCmdEncoder` does), then `encode()`; slots n.. stay zero and
    `mode` is set once. The bytes equal `LowCmdEncoder.encode` of the same arrays.
    """

    def __init__(self, n_motors: int, *, mode: int = 1):
        if not 1 <= n_motors <= NUM_MOTOR_SLOTS:
            raise ValueError(f"n_motors must be in 1..{NUM_MOTOR_SLOTS}, got {n_motors}")
        self.record = LOWCMD.new()
        motors = self.record["motor_cmd"]
        self.q, self.dq, self.tau, self.kp, self.kd = (motors[f][:n_motors] for f in ("q", "dq", "tau", "kp", "kd"))
        motors["mode"][:n_motors] = mode
        self._floats = _motor_floats(self.record)
        self._framed = np.empty(LOWCMD.layout.framed_size, dtype=np.uint8)
        c_fields: Mapping[str, tuple] = LOWCMD.layout.c_dtype.fields or {}
        self._mode_machine_at, self._mode_pr_at = c_fields["mode_machine"][1], c_fields["mode_pr"][1]
        self._floats_layout = (*_motor_float_block(), NUM_MOTOR_SLOTS, len(_FLOAT_FIELDS))
        """(offset, stride, motors, floats per motor) of the finiteness check in the C image."""

    def encode(self, *, mode_machine: int, mode_pr: int = 0) -> bytes:
        """Framed LowCmd_ bytes with the CRC set, gathered through a reused scratch.

        Raises `NonFiniteCommandError` (as `LowCmdEncoder` does) if any value is NaN or ±inf.
        """
        buffer = self.record.buffer
        if _wire is None or not _wire.finite_f32(buffer, *self._floats_layout):
            _refuse_non_finite(self._floats)
        buffer[self._mode_machine_at] = mode_machine  # uint8 fields: numpy refuses a value beyond 0..255
        buffer[self._mode_pr_at] = mode_pr
        return LOWCMD.encode(self.record, out=self._framed)
