"""Unitree's CRC: the published vectors V1–V6 / S1–S2, the SDK-recorded files, corruption."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_msgs import crc
from firmware_msgs.unitree_hg import LowCmd_, LowState_
from tests.support.vectors import load_vector


def _v2() -> LowCmd_:
    cmd = LowCmd_(mode_pr=0, mode_machine=5)
    for i in range(29):
        m = cmd.motor_cmd[i]
        m.mode, m.q, m.kp, m.kd = 1, 0.01 * i, 60.0, 1.0
    return cmd


def _v3() -> LowCmd_:
    cmd = LowCmd_()
    cmd.motor_cmd[0].q = 1.0
    return cmd


def _v4() -> LowCmd_:
    cmd = _v2()
    cmd.crc = 0xDEADBEEF
    return cmd


def _v5() -> LowCmd_:
    cmd = _v2()
    cmd.mode_pr = 1
    return cmd


def _v6() -> LowCmd_:
    return LowCmd_(reserve=[0, 0, 0, 7])


def _s2() -> LowState_:
    state = LowState_(mode_machine=5, tick=1)
    state.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0]
    for i in range(35):
        state.motor_state[i].q = 0.01 * i
    return state


@pytest.mark.parametrize(
    "make, expected",
    [
        (LowCmd_, 0xFE172F9F),  # V1
        (_v2, 0x2E8B4200),  # V2
        (_v3, 0x20AED660),  # V3
        (_v4, 0x2E8B4200),  # V4: the crc word itself is excluded
        (_v5, 0x3A5E1C08),  # V5
        (_v6, 0xE0507F9A),  # V6: reserve is covered
        (LowState_, 0xD64BB04A),  # S1
        (_s2, 0x35E44B82),  # S2
    ],
    ids=["V1", "V2", "V3", "V4", "V5", "V6", "S1", "S2"],
)
def test_published_vectors(make, expected):
    assert crc.compute(make()) == expected


@pytest.mark.parametrize("name", ["lowcmd_default", "lowcmd_ramp", "lowstate_pattern", "lowstate_remote"])
def test_recorded_vectors_verify(name, vector_index):
    entry = next(e for e in vector_index if e["name"] == name)
    cls = LowCmd_ if "LowCmd_" in entry["type"] else LowState_
    sample = cls.deserialize(load_vector(name))
    assert sample.crc == entry["crc"]
    assert crc.verify(sample)


def test_corruption_is_detected():
    sample = _s2()
    sample.crc = crc.compute(sample)
    assert crc.verify(sample)
    sample.motor_state[34].q = 0.35  # the last, unused slot counts too
    assert not crc.verify(sample)


@settings(max_examples=25, deadline=None)
@given(st.binary(min_size=1004, max_size=1004))
def test_fast_crc_equals_bit_serial_definition(image_bytes):
    image = np.frombuffer(image_bytes, dtype=np.uint8)
    words = [int(w) for w in image.view("<u4")[:-1]]
    assert crc.crc_of_image(image) == crc.reference_crc(words)


def test_crc_is_only_for_lowcmd_and_lowstate():
    from firmware_msgs.unitree_hg import BmsState_

    with pytest.raises(TypeError, match="LowCmd_ and LowState_"):
        crc.compute(BmsState_())
