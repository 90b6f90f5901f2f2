"""The C kernels (firmware_msgs._wire, g1runtime.runtime._kernel) equal the numpy steps to the bit.

Each native call is compared with the numpy/zlib code it replaces on the SDK vectors and on
random inputs (hypothesis), including the inputs where the two could part: ties and signed zeros
in the clamps, NaN and ±inf in the plausibility and finiteness checks, bounds hit exactly. A
wrong argument is refused with nothing written.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from firmware_msgs import codec, crc
from firmware_msgs import g1_joints as gj
from firmware_msgs.codec import LOWCMD, LOWSTATE, LowCmdBuffer, NonFiniteCommandError
from g1runtime.runtime import _kernel, plausibility, safety
from g1runtime.runtime.plausibility import PlausibilityLimits, StateBounds
from tests.support.vectors import load_vector

N = gj.NUM_JOINTS
finite = st.floats(-4.0, 4.0, allow_nan=False, width=64)
special = st.sampled_from([0.0, -0.0, np.nan, np.inf, -np.inf, 1e30])
values = st.one_of(finite, finite, finite, special)


def test_the_kernels_are_built():
    """CI installs the project (which compiles them): a silent numpy fallback would hide a build break."""
    assert crc._wire is not None and codec._wire is not None and _kernel is not None
    assert crc.crc_of_image is crc._wire.crc


# ------------------------------------------------------------------------------------------ wire
@settings(max_examples=40, deadline=None)
@given(st.binary(min_size=2092, max_size=2092))
def test_crc_equals_zlib_form_and_definition(image_bytes):
    image = np.frombuffer(image_bytes, dtype=np.uint8)
    expected = crc.crc_of_image_zlib(image)
    assert crc._wire.crc(image) == expected
    assert crc.reference_crc([int(w) for w in image.view("<u4")[:-1]]) == expected


def _numpy_decode(data: bytes) -> codec.Record:
    rec = LOWSTATE.new()
    np.frombuffer(data, dtype=np.uint8).take(LOWSTATE.layout.c_from_cdr, out=rec.image, mode="clip")
    rec.crc_ok = crc.crc_of_image_zlib(rec.image) == int(rec.fields["crc"])
    return rec


@pytest.mark.parametrize("name", ["lowstate_pattern", "lowstate_remote"])
def test_decode_equals_numpy_on_sdk_vectors_and_flags_every_flipped_byte(name):
    data = load_vector(name)
    native = LOWSTATE.decode(data)
    assert native.crc_ok and np.array_equal(native.buffer, _numpy_decode(data).buffer)
    held = set(LOWSTATE.layout.c_from_cdr.tolist())
    rng = np.random.default_rng(3)
    for at in rng.choice(np.arange(4, len(data)), 40, replace=False):
        corrupt = bytearray(data)
        corrupt[at] ^= 1 << int(rng.integers(8))
        n, ref = LOWSTATE.decode(bytes(corrupt)), _numpy_decode(bytes(corrupt))
        assert np.array_equal(n.buffer, ref.buffer) and n.crc_ok == ref.crc_ok
        if int(at) in held:  # a byte of the C image (not CDR padding): CRC-32 catches every 1-bit error
            assert not n.crc_ok


@settings(max_examples=25, deadline=None)
@given(st.binary(min_size=1000, max_size=1000))
def test_encode_equals_numpy_gather(body):
    rec = LOWCMD.new()
    rec.buffer[:1000] = np.frombuffer(body, dtype=np.uint8)
    native = LOWCMD.encode(rec)
    rec.fields["crc"] = crc.crc_of_image_zlib(rec.image)
    assert native == np.take(rec.buffer, LOWCMD.layout.framed_from_c).tobytes()


@pytest.mark.parametrize("field", ["q", "dq", "tau", "kp", "kd"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_lowcmd_buffer_refuses_any_non_finite_motor_float(field, bad):
    cmd = LowCmdBuffer(N)
    cmd.record["motor_cmd"][field][34] = bad  # even an unused slot
    with pytest.raises(NonFiniteCommandError, match=field):
        cmd.encode(mode_machine=5)


def test_wire_arguments_are_checked():
    rec = LOWSTATE.new()
    with pytest.raises(ValueError, match="uint32 words"):
        crc._wire.crc(np.zeros(6, dtype=np.uint8))
    with pytest.raises(TypeError, match="c_from_cdr"):
        crc._wire.decode(b"\0" * 2092, LOWSTATE.layout.c_from_cdr.astype(np.int32), rec.buffer)
    with pytest.raises(IndexError, match="gather index"):
        crc._wire.decode(b"\0" * 100, LOWSTATE.layout.c_from_cdr, rec.buffer)
    with pytest.raises(ValueError, match="do not fit"):
        crc._wire.finite_f32(np.zeros(16, dtype=np.uint8), 0, 28, 35, 5)


# ------------------------------------------------------------------------------------- kernels
BOUNDS = StateBounds.of(PlausibilityLimits())
vec32 = hnp.arrays(np.float32, N, elements=values.map(lambda v: np.float32(v) if abs(v) < 3e38 or v != v else v))


@settings(max_examples=200, deadline=None)
@given(q=vec32, dq=vec32, tau=vec32, pick=st.sampled_from(["q", "dq", "none"]))
def test_joints_plausible_equals_numpy(q, dq, tau, pick):
    if pick == "q":  # mostly plausible states, so both answers are exercised
        q = np.clip(q, gj.LOWER_RAD, gj.UPPER_RAD).astype(np.float32)
    elif pick == "dq":
        dq = np.zeros(N, dtype=np.float32)
    expected = bool(
        (np.abs(q - BOUNDS.q_mid_rad) <= BOUNDS.q_half_range_rad).all()
        and (np.abs(dq) <= BOUNDS.dq_max_rads).all()
        and np.isfinite(tau).all()
    )
    assert (
        _kernel.joints_plausible(q, dq, tau, BOUNDS.q_mid_rad, BOUNDS.q_half_range_rad, BOUNDS.dq_max_rads) is expected
    )
    assert (plausibility.check_joints(q, dq, tau, BOUNDS) == ()) is expected


def test_joints_plausible_at_the_bound_and_on_strided_views():
    rec = LOWSTATE.new()
    motors = rec["motor_state"]
    q, dq, tau = motors["q"][:N], motors["dq"][:N], motors["tau_est"][:N]
    q[:] = (BOUNDS.q_mid_rad + BOUNDS.q_half_range_rad).astype(np.float32)
    on_bound = bool((np.abs(q - BOUNDS.q_mid_rad) <= BOUNDS.q_half_range_rad).all())
    assert (
        _kernel.joints_plausible(q, dq, tau, BOUNDS.q_mid_rad, BOUNDS.q_half_range_rad, BOUNDS.dq_max_rads) is on_bound
    )
    tau[7] = np.nan
    assert not _kernel.joints_plausible(q, dq, tau, BOUNDS.q_mid_rad, BOUNDS.q_half_range_rad, BOUNDS.dq_max_rads)


def _numpy_clamp(pending, q, previous, reach, step, lower, upper):
    effort = np.minimum(np.maximum(pending, q - reach), q + reach)
    stepped = np.minimum(np.maximum(effort, previous - step), previous + step)
    target = np.minimum(np.maximum(stepped, lower), upper)
    return target, (int((target != stepped).sum()), int((effort != pending).sum()), int((stepped != effort).sum()))


vec64 = hnp.arrays(np.float64, N, elements=st.one_of(finite, st.sampled_from([0.0, -0.0, 0.5, -0.5])))


@settings(max_examples=300, deadline=None)
@given(
    pending=vec64,
    q=vec64,
    previous=vec64,
    reach=hnp.arrays(np.float64, N, elements=st.sampled_from([0.0, 0.1, 0.5, 3.0, 1e6])),
    step=hnp.arrays(np.float64, N, elements=st.sampled_from([0.0, 0.02, 0.5])),
)
def test_clamp_equals_numpy_to_the_bit(pending, q, previous, reach, step):
    q32 = q.astype(np.float32)
    lower, upper = gj.LOWER_RAD + 0.05, gj.UPPER_RAD - 0.05
    expected, counts = _numpy_clamp(pending, q32, previous, reach, step, lower, upper)
    target = np.full(N, 7.0)
    assert _kernel.clamp(pending, q32, previous, reach, step, lower, upper, target) == counts
    assert target.tobytes() == expected.tobytes()  # signed zeros included


@pytest.mark.parametrize("a, b", [(-0.0, 0.0), (0.0, -0.0), (np.nan, 1.0), (1.0, np.nan)])
def test_clamp_ties_and_nan_follow_numpy(a, b):
    one = np.full(N, a)
    other = np.full(N, b)
    zeros = np.zeros(N)
    target = np.empty(N)
    _kernel.clamp(one, zeros.astype(np.float32), zeros, np.zeros(N), np.full(N, 1e9), other, np.full(N, 1e9), target)
    expected = np.minimum(np.maximum(np.minimum(np.maximum(one, zeros), zeros), zeros - 1e9), zeros + 1e9)
    expected = np.minimum(np.maximum(expected, other), np.full(N, 1e9))
    assert target.tobytes() == expected.tobytes()


@settings(max_examples=100, deadline=None)
@given(
    action=hnp.arrays(np.float32, N, elements=st.floats(-6, 6, width=32)),
    blend=st.one_of(st.floats(0, 1), st.sampled_from([0.0, 1.0])),
    perm=st.permutations(range(N)),
)
def test_policy_targets_equal_numpy(action, blend, perm):
    index = np.array(perm, dtype=np.int64)
    default_motor = np.linspace(-0.4, 0.6, N)
    default_policy = default_motor[index]
    scale = np.linspace(0.1, 0.5, N)
    expected = default_motor.copy()
    expected[index] = default_policy + (scale * blend) * action
    pending = np.empty(N)
    _kernel.policy_targets(pending, default_motor, default_policy, scale, blend, action, index)
    assert pending.tobytes() == expected.tobytes()


@settings(max_examples=100, deadline=None)
@given(
    a=hnp.arrays(
        np.float32,
        st.integers(0, 40),
        elements=st.one_of(st.floats(-1e6, 1e6, width=32), st.sampled_from([np.nan, np.inf, -np.inf, -0.0])),
    )
)
def test_peak_abs_equals_numpy_and_flags_nan(a):
    expected = float(np.abs(a).max()) if a.size else 0.0
    got = _kernel.peak_abs(a)
    assert (got == expected) or (np.isnan(got) and np.isnan(expected))
    assert np.isfinite(got) == bool(np.isfinite(a).all())
    assert safety.peak_abs(a[::2]) == safety.peak_abs(a[::2].copy()) or not np.isfinite(a).all()


def test_kernel_arguments_are_checked_and_nothing_is_written():
    x, x32 = np.zeros(N), np.zeros(N, dtype=np.float32)
    target = np.full(N, 3.0)
    with pytest.raises(ValueError, match="alias"):
        _kernel.clamp(x, x32, target, x, x, x, x, target)
    with pytest.raises(TypeError, match="'f'"):
        _kernel.clamp(x, x, x, x, x, x, x, target)  # q must be the float32 measurement
    with pytest.raises(ValueError, match="expected 29 elements"):
        _kernel.clamp(x, x32, x, x, x, x, np.zeros(5), target)
    with pytest.raises(TypeError, match="writable"):
        _kernel.clamp(x, x32, x, x, x, x, x, _readonly(N))
    assert (target == 3.0).all()
    pending = np.full(N, 3.0)
    with pytest.raises(IndexError, match="joint_index"):
        _kernel.policy_targets(pending, x, x, x, 1.0, x32, np.full(N, N, dtype=np.int64))
    assert (pending == 3.0).all()


def _readonly(n: int) -> np.ndarray:
    a = np.zeros(n)
    a.setflags(write=False)
    return a
