"""The fast codec is byte-identical to cyclonedds' serializer and to the SDK-recorded vectors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_msgs import codec, crc
from firmware_msgs import unitree_hg as hg
from firmware_msgs.codec import CODECS, LOWCMD, LOWSTATE, LowCmdEncoder, WireFormatError
from tests.support.vectors import load_vector


def test_lowcmd_ramp_from_arrays_matches_sdk_bytes():
    n = 29
    data = LowCmdEncoder().encode(
        q=0.01 * np.arange(n),
        dq=np.zeros(n),
        tau=np.zeros(n),
        kp=np.full(n, 60.0),
        kd=np.ones(n),
        mode=1,
        mode_machine=5,
    )
    assert data == load_vector("lowcmd_ramp")


def test_lowcmd_default_matches_sdk_bytes():
    assert LOWCMD.encode(LOWCMD.new()) == load_vector("lowcmd_default")


def test_encoder_clears_slots_beyond_the_given_motors():
    enc = LowCmdEncoder()
    big = np.ones(35)
    enc.encode(q=big, dq=big, tau=big, kp=big, kd=big, mode=1, mode_machine=5)
    n = 29
    data = enc.encode(
        q=0.01 * np.arange(n),
        dq=np.zeros(n),
        tau=np.zeros(n),
        kp=np.full(n, 60.0),
        kd=np.ones(n),
        mode=1,
        mode_machine=5,
    )
    assert data == load_vector("lowcmd_ramp")


def test_lowcmd_decodes_to_the_recorded_values():
    rec = codec.decode_lowcmd(load_vector("lowcmd_ramp"))
    assert rec.crc_ok
    motors = rec["motor_cmd"]
    np.testing.assert_array_equal(motors["mode"][:29], 1)
    np.testing.assert_array_equal(motors["mode"][29:], 0)
    np.testing.assert_allclose(motors["q"][:29], 0.01 * np.arange(29), rtol=1e-6)
    np.testing.assert_array_equal(motors["kp"][:29], 60.0)
    np.testing.assert_array_equal(motors["kd"][:29], 1.0)
    assert rec["mode_machine"] == 5 and rec["mode_pr"] == 0


def test_lowstate_pattern_decodes_and_reencodes():
    raw = load_vector("lowstate_pattern")
    rec = codec.decode_lowstate(raw)
    assert rec.crc_ok
    assert rec["mode_machine"] == 5 and rec["tick"] == 1
    np.testing.assert_array_equal(rec["imu_state"]["quaternion"], [1, 0, 0, 0])
    np.testing.assert_allclose(rec["motor_state"]["q"], 0.01 * np.arange(35), rtol=1e-6)
    assert LOWSTATE.encode(rec) == raw


def test_lowstate_remote_bytes():
    rec = codec.decode_lowstate(load_vector("lowstate_remote"))
    assert rec.crc_ok
    remote = bytes(rec["wireless_remote"])
    assert remote[2:4] == bytes([0x04, 0x01])


def test_lowstate_from_arrays_matches_sdk_bytes():
    rec = LOWSTATE.new()
    rec["mode_machine"] = 5
    rec["tick"] = 1
    rec["imu_state"]["quaternion"] = (1, 0, 0, 0)
    rec["motor_state"]["q"] = 0.01 * np.arange(35)
    assert LOWSTATE.encode(rec) == load_vector("lowstate_pattern")


def _random_lowstate(rng: np.random.Generator) -> hg.LowState_:
    s = hg.LowState_(
        version=[int(v) for v in rng.integers(0, 2**32, 2)],
        mode_pr=int(rng.integers(0, 2)),
        mode_machine=int(rng.integers(0, 256)),
        tick=int(rng.integers(0, 2**32)),
        wireless_remote=[int(v) for v in rng.integers(0, 256, 40)],
        reserve=[int(v) for v in rng.integers(0, 2**32, 4)],
    )
    imu = s.imu_state
    imu.quaternion = [float(np.float32(v)) for v in rng.normal(size=4)]
    imu.gyroscope = [float(np.float32(v)) for v in rng.normal(size=3)]
    imu.accelerometer = [float(np.float32(v)) for v in rng.normal(size=3)]
    imu.rpy = [float(np.float32(v)) for v in rng.normal(size=3)]
    imu.temperature = int(rng.integers(-(2**15), 2**15))
    for m in s.motor_state:
        m.mode = int(rng.integers(0, 256))
        m.q, m.dq, m.ddq, m.tau_est, m.vol = (float(np.float32(v)) for v in rng.normal(size=5))
        m.temperature = [int(v) for v in rng.integers(-(2**15), 2**15, 2)]
        m.sensor = [int(v) for v in rng.integers(0, 2**32, 2)]
        m.motorstate = int(rng.integers(0, 2**32))
        m.reserve = [int(v) for v in rng.integers(0, 2**32, 4)]
    s.crc = crc.compute(s)
    return s


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_lowstate_codec_agrees_with_idlstruct(seed):
    sample = _random_lowstate(np.random.default_rng(seed))
    typed_bytes = sample.serialize()
    rec = codec.decode_lowstate(typed_bytes)
    assert rec.crc_ok
    assert LOWSTATE.encode(rec) == typed_bytes
    motors = rec["motor_state"]
    assert [float(v) for v in motors["tau_est"]] == [m.tau_est for m in sample.motor_state]
    assert [list(v) for v in motors["temperature"]] == [m.temperature for m in sample.motor_state]
    assert [int(v) for v in motors["motorstate"]] == [m.motorstate for m in sample.motor_state]
    assert list(rec["imu_state"]["rpy"]) == sample.imu_state.rpy
    assert int(rec["tick"]) == sample.tick


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_lowcmd_from_arrays_agrees_with_idlstruct(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 36))
    arrays = {k: rng.normal(size=n).astype(np.float32) for k in ("q", "dq", "tau", "kp", "kd")}
    mode = rng.integers(0, 2, n).astype(np.uint8)
    mode_machine = int(rng.integers(0, 256))
    data = LowCmdEncoder().encode(**arrays, mode=mode, mode_machine=mode_machine, mode_pr=1)
    typed = hg.LowCmd_(mode_pr=1, mode_machine=mode_machine)
    for i in range(n):
        m = typed.motor_cmd[i]
        m.mode = int(mode[i])
        m.q, m.dq, m.tau, m.kp, m.kd = (float(arrays[k][i]) for k in ("q", "dq", "tau", "kp", "kd"))
    typed.crc = crc.compute(typed)
    assert data == typed.serialize()
    assert crc.verify(hg.LowCmd_.deserialize(data))


@pytest.mark.parametrize("cls", [hg.BmsState_, hg.IMUState_, hg.MainBoardState_, hg.MotorCmd_, hg.MotorState_])
def test_other_types_roundtrip(cls):
    c = CODECS[cls]
    rec = c.new()
    raw = c.layout.c_dtype  # every numeric field gets a distinct value
    for name in raw.names:
        rec[name] = np.arange(np.size(rec[name])).reshape(np.shape(rec[name])) + 1 if np.ndim(rec[name]) else 7
    data = c.encode(rec)
    assert data == c.to_sample(rec).serialize()
    assert c.encode(c.decode(data)) == data


def test_imu_sample_padded_by_the_dds_writer_is_accepted():
    data = hg.IMUState_(quaternion=[1.0, 0.0, 0.0, 0.0]).serialize()
    assert len(data) == 58
    rec = CODECS[hg.IMUState_].decode(data + b"\0\0")
    assert list(rec["quaternion"]) == [1, 0, 0, 0]


def test_wrong_length_names_type_and_expected_size():
    with pytest.raises(WireFormatError, match=r"LowState_: got 1004 bytes, expected 2092"):
        codec.decode_lowstate(load_vector("lowcmd_ramp"))
    with pytest.raises(WireFormatError, match=r"LowCmd_: got 10 bytes, expected 1004"):
        codec.decode_lowcmd(b"\0" * 10)


def test_wrong_encapsulation_header_is_rejected():
    raw = bytearray(load_vector("lowstate_pattern"))
    raw[1] = 0x00  # big-endian CDR
    with pytest.raises(WireFormatError, match=r"LowState_: encapsulation header 00 00 00 00, expected 00 01 00 00"):
        codec.decode_lowstate(bytes(raw))


def test_corrupted_byte_fails_the_crc():
    raw = bytearray(load_vector("lowstate_pattern"))
    raw[100] ^= 0x10
    rec = codec.decode_lowstate(bytes(raw))
    assert rec.crc_ok is False


def test_encoder_rejects_mismatched_arrays():
    enc = LowCmdEncoder()
    z = np.zeros(29)
    with pytest.raises(ValueError, match="kd: 28 motors, but q has 29"):
        enc.encode(q=z, dq=z, tau=z, kp=z, kd=np.zeros(28), mode_machine=5)
    with pytest.raises(ValueError, match="at most 35 motors"):
        enc.encode(q=np.zeros(36), dq=z, tau=z, kp=z, kd=z, mode_machine=5)


def test_lowstate_tick_is_read_in_place():
    assert codec.lowstate_tick(load_vector("lowstate_pattern")) == 1
    rec = LOWSTATE.new()
    rec["tick"] = 123456789
    assert codec.lowstate_tick(LOWSTATE.encode(rec)) == 123456789


@pytest.mark.parametrize("field", ["q", "dq", "tau", "kp", "kd"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e39])  # 1e39 is inf once stored as float32
def test_the_lowcmd_encoder_refuses_non_finite_values(field, bad):
    from firmware_msgs.codec import LowCmdEncoder, NonFiniteCommandError

    enc = LowCmdEncoder()
    arrays_ = {name: np.zeros(29) for name in ("q", "dq", "tau", "kp", "kd")}
    good = enc.encode(**arrays_, mode_machine=5)
    arrays_[field][7] = bad
    with np.errstate(over="ignore"), pytest.raises(NonFiniteCommandError, match=field):
        enc.encode(**arrays_, mode_machine=5)
    arrays_[field][7] = 0.0
    assert enc.encode(**arrays_, mode_machine=5) == good  # nothing of the refused frame remains


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_in_place_lowstate_decoder_equals_decode_and_keeps_its_views(seed):
    rng = np.random.default_rng(seed)
    dec = codec.LowStateDecoder()
    q_view = dec.q
    for _ in range(3):
        data = _random_lowstate(rng).serialize()
        assert dec.decode(data)
        dec.commit()
        ref = codec.decode_lowstate(data)
        np.testing.assert_array_equal(dec.live.buffer, ref.buffer)
        assert dec.q is q_view and np.array_equal(dec.q, ref["motor_state"]["q"])
        assert dec.mode_machine == int(ref["mode_machine"]) and dec.tick == int(ref["tick"])


def test_in_place_decoder_never_overwrites_the_live_state_with_a_rejected_one():
    dec = codec.LowStateDecoder()
    good = load_vector("lowstate_pattern")
    assert dec.decode(good)
    dec.commit()
    live = dec.live.buffer.copy()
    bad = bytearray(good)
    bad[100] ^= 0x10
    assert dec.decode(bytes(bad)) is False
    with pytest.raises(WireFormatError, match="got 10 bytes, expected 2092"):
        dec.decode(b"\0" * 10)
    np.testing.assert_array_equal(dec.live.buffer, live)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_reused_lowcmd_buffer_encodes_the_same_bytes_as_the_encoder(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 36))
    buf, enc = codec.LowCmdBuffer(n), LowCmdEncoder()
    for _ in range(3):  # reuse: nothing of the previous command may leak into the next
        arrays = {k: rng.normal(size=n) for k in ("q", "dq", "tau", "kp", "kd")}
        mode_machine = int(rng.integers(0, 256))
        for k, v in arrays.items():
            getattr(buf, k)[:] = v
        assert buf.encode(mode_machine=mode_machine) == enc.encode(**arrays, mode=1, mode_machine=mode_machine)


def test_lowcmd_buffer_refuses_a_motor_count_beyond_the_slots():
    with pytest.raises(ValueError, match=r"n_motors must be in 1..35, got 36"):
        codec.LowCmdBuffer(36)


@pytest.mark.parametrize("field", ["q", "kp", "kd"])
def test_lowcmd_buffer_refuses_non_finite_values_like_the_encoder(field):
    buf = codec.LowCmdBuffer(29)
    buf.kd[:] = 1.0
    getattr(buf, field)[3] = np.nan
    with pytest.raises(codec.NonFiniteCommandError, match=f"non-finite value\\(s\\) in {field}; nothing was encoded"):
        buf.encode(mode_machine=5)
