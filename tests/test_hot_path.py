"""The lean hot path sends the very bytes of the reference path, for a recorded state sequence.

A lockstep run of the real mirror (MuJoCo) records the LowState_ and torso IMU bytes the loop
saw; the sequence is extended with states that must fault (NaN, implausible) and then replayed,
frame by frame, through a fresh loop on each hot path, with the real-time loop's rehearsal
(a warm-up that must change nothing) between the ticks. Every LowCmd_ published must be equal to
the byte, and so must the summaries (clamp counts, faults, transitions).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from firmware_msgs.codec import LOWSTATE, decode_lowcmd, decode_lowstate
from g1runtime.bench.reference_path import HOT_PATHS
from g1runtime.mirror.node import Mirror, MirrorConfig
from g1runtime.policy import DEFAULT_POLICY, load_policy
from g1runtime.runtime.commands import FixedCommand
from g1runtime.runtime.loop import ControlLoop, LoopConfig
from g1runtime.runtime.safety import SafetyConfig
from g1runtime.runtime.settle import SettleConfig, exit_posture
from g1runtime.runtime.state_machine import StateMachineConfig
from g1runtime.sim.physics import SeatedG1Sim
from g1runtime.system.rt import RealtimeConfig
from g1runtime.transport import InprocBus, Role, Topic
from tests.support.fake_robot import FakeRobot

PERIOD = 0.02
MACHINE = StateMachineConfig(ramp_s=0.5, blend_s=0.1, stop_hold_s=0.1, damping_exit_s=0.0)


TIGHT = SafetyConfig(velocity_limit_factor=0.05, joint_margin_rad=0.19)
"""Limits tight enough that every clamp acts during the replay."""


def _config(seconds: float, **kw) -> LoopConfig:
    return LoopConfig(
        lockstep=True, autostart=True, autostart_hold_s=0.3, duration_s=seconds, state_machine=MACHINE, **kw
    )


@pytest.fixture(scope="module")
def policy():
    return load_policy(DEFAULT_POLICY)


@pytest.fixture(scope="module")
def recorded(policy) -> list[tuple[bytes, bytes]]:
    """(LowState_, IMUState_) of 2 s of a closed lockstep run (ramp, hold, policy)."""
    bus = InprocBus()
    monitor = bus.endpoint(Role.MONITOR)
    frames: list[tuple[bytes, bytes]] = []
    imu = [b""]
    monitor.add_listener(Topic.SECONDARY_IMU, lambda s: imu.__setitem__(0, s.data))
    monitor.add_listener(Topic.LOWSTATE, lambda s: frames.append((s.data, imu[0])))
    mirror = Mirror(SeatedG1Sim.from_config(), bus.endpoint(Role.ROBOT), MirrorConfig(lockstep=True))
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=policy,
        commands=FixedCommand((0.4, 0.0, 0.3)),
        config=_config(2.0, settle=SettleConfig(rest_s=0.0, timeout_s=0.0)),
        hot_path=HOT_PATHS["reference"],
    )
    mirror.start()  # (no settle at the end: 2 s of ramp, hold and policy is what the replay needs)
    loop.run()
    mirror.close()
    frames = [f for f in frames if f[1]]
    assert [tr["to"] for tr in loop.summary()["transitions"]][:3] == ["RAMP", "HOLD", "POLICY"]
    return frames


def _edited(frame: bytes, edit) -> bytes:
    rec = decode_lowstate(frame)
    edit(rec)
    return LOWSTATE.encode(rec)  # a valid CRC over the edited state


def _with_faults(frames: list[tuple[bytes, bytes]]) -> list[tuple[bytes, bytes]]:
    """The recording — its first states with a wrist just inside its hard stop (the ramp starts
    beyond the margin: the joint-limit clamp acts) — then sudden jumps (effort and step clamps),
    an implausible wrist, a corrupted CRC and a NaN (faults)."""

    def near_stop(rec):
        rec["motor_state"]["q"][20] = 1.55

    out = [(_edited(state, near_stop), imu) for state, imu in frames[:4]] + list(frames[4:])
    last_state, last_imu = frames[-1]
    tick = int(decode_lowstate(last_state)["tick"])

    def later(k):
        def edit(rec):
            rec["tick"] = tick + 20 * k

        return edit

    def implausible(rec):
        later(3)(rec)
        rec["motor_state"]["q"][20] = 2.5

    def nan(rec):
        later(5)(rec)
        rec["motor_state"]["dq"][4] = np.nan

    def jump(k, joint, offset):  # a plausible but sudden measurement: the effort clamp acts
        def edit(rec):
            later(k)(rec)
            rec["motor_state"]["q"][joint] += offset

        return edit

    out += [(_edited(last_state, jump(1, 20, 0.5)), last_imu), (_edited(last_state, jump(2, 15, -1.2)), last_imu)]
    corrupted = bytearray(_edited(last_state, later(4)))
    corrupted[200] ^= 0x01
    out += [
        (_edited(last_state, implausible), last_imu),
        (bytes(corrupted), last_imu),
        (_edited(last_state, nan), last_imu),
    ]
    out += [(_edited(last_state, later(5 + k)), last_imu) for k in range(1, 4)]
    return out


def _replay(policy, frames, hot_path: str) -> tuple[list[bytes], dict]:
    bus = InprocBus()
    robot = bus.endpoint(Role.ROBOT)
    sent: list[bytes] = []
    robot.add_listener(Topic.LOWCMD, lambda s: sent.append(s.data))
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=policy,
        commands=FixedCommand((0.4, 0.0, 0.3)),
        config=_config(10.0, safety=TIGHT),
        hot_path=HOT_PATHS[hot_path],
    )
    state, imu = frames[0]
    robot.publish(Topic.SECONDARY_IMU, imu)
    robot.publish(Topic.LOWSTATE, state)
    loop.start()
    for k, (state, imu) in enumerate(frames[1:], start=1):
        loop.rehearse()  # the real-time loop's warm-up must change nothing
        robot.publish(Topic.SECONDARY_IMU, imu)
        robot.publish(Topic.LOWSTATE, state)
        loop.rehearse()  # nor when the next state is already in (not yet taken)
        loop.step(k * PERIOD)
        loop.resend()
    return sent, loop.summary()


def test_lean_and_reference_paths_send_identical_bytes_for_a_recorded_sequence(policy, recorded):
    frames = _with_faults(recorded)
    results = {path: _replay(policy, frames, path) for path in HOT_PATHS}
    (ref_sent, ref_summary), (lean_sent, lean_summary) = results["reference"], results["lean"]
    assert len(ref_sent) == 2 * (len(frames) - 1)
    for k, (a, b) in enumerate(zip(ref_sent, lean_sent)):
        assert a == b, f"LowCmd_ {k} differs between the hot paths"
    assert len(lean_sent) == len(ref_sent)
    for key in ("transitions", "faults", "clamped_joint_ticks", "max_abs_action", "implausible_states", "crc_rejected"):
        assert lean_summary[key] == ref_summary[key], key
    # The sequence really exercised what it should: every state, clamps, and the faults.
    assert [tr["to"] for tr in ref_summary["transitions"]][:4] == ["RAMP", "HOLD", "POLICY", "DAMPING"]
    assert all(count > 0 for count in ref_summary["clamped_joint_ticks"].values()), ref_summary["clamped_joint_ticks"]
    assert [f["kind"] for f in ref_summary["faults"]][:1] == ["implausible_state"]
    assert ref_summary["crc_rejected"] == 1
    assert len(set(ref_sent)) > len(ref_sent) // 4  # each command twice (tick + re-send); not a constant stream


def test_without_the_native_kernels_the_lean_path_sends_the_same_bytes(policy, recorded, monkeypatch):
    """A tree without the built C kernels runs the lean path's numpy steps: the same commands."""
    from firmware_msgs import codec, crc
    from g1runtime.runtime import hot_path, plausibility, safety

    frames = _with_faults(recorded)
    native_sent, _ = _replay(policy, frames, "lean")
    for module in (codec, hot_path, plausibility, safety):
        monkeypatch.setattr(module, "_wire" if module is codec else "_kernel", None)
    monkeypatch.setattr(codec, "crc_of_image", crc.crc_of_image_zlib)
    numpy_sent, summary = _replay(policy, frames, "lean")
    assert numpy_sent == native_sent
    assert summary["crc_rejected"] == 1 and summary["faults"]


def test_no_command_line_reaches_the_reference_path():
    """The reference implementation exists to be measured and compared against, not to be run."""
    from g1runtime.cli.run import parse_args

    assert not any(field.name == "hot_path" for field in dataclasses.fields(LoopConfig))
    with pytest.raises(SystemExit):
        parse_args(["--backend", "mujoco", "--hot-path", "reference"])


def test_real_time_loop_with_rehearsal_and_spin_reaches_the_policy_without_faults(policy):
    """The real-time path end to end (real clock): rehearsals before the ticks, polling in the window."""
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=policy,
        commands=FixedCommand(),
        config=LoopConfig(
            autostart=True,
            autostart_hold_s=0.2,
            duration_s=1.5,
            state_machine=MACHINE,
            realtime=RealtimeConfig(spin_s=0.0005, rehearse_s=0.001),
        ),
    )
    robot.publish()
    loop.run()
    summary = loop.summary()
    assert summary["faults"] == []
    assert "POLICY" in [tr["to"] for tr in summary["transitions"]]
    assert summary["loop"]["hot_path"] == "lean"
    assert 0 < summary["loop"]["rehearsals"] <= summary["ticks"]  # at most one per tick; none when late


def _orderly_exit_bytes(
    policy, hot_path: str, *, command=(0.3, 0.0, 0.0), seconds: float = 1.0, hooks=()
) -> tuple[list[bytes], list[str]]:
    """A lockstep run against the real mirror that ends in order: settle, the exit hold, damping."""
    bus = InprocBus()
    sent: list[bytes] = []
    robot = bus.endpoint(Role.ROBOT)
    robot.add_listener(Topic.LOWCMD, lambda s: sent.append(s.data))
    mirror = Mirror(SeatedG1Sim.from_config(), robot, MirrorConfig(lockstep=True))
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=policy,
        commands=FixedCommand(command),
        config=dataclasses.replace(
            _config(seconds, settle=SettleConfig(rest_s=0.1, timeout_s=0.3)),
            state_machine=dataclasses.replace(MACHINE, stop_hold_s=0.5),  # the blend completes in the hold
        ),
        hot_path=HOT_PATHS[hot_path],
    )
    loop.hooks = tuple(hooks)
    mirror.start()
    loop.run()
    mirror.close()
    return sent, [tr["to"] for tr in loop.summary()["transitions"]]


def test_both_paths_send_the_same_exit_posture_before_damping(policy):
    (ref, ref_states), (lean, lean_states) = (_orderly_exit_bytes(policy, p) for p in ("reference", "lean"))
    assert ref_states == lean_states and ref_states[-4:] == ["SETTLE", "HOLD", "DAMPING", "EXIT"]
    assert ref == lean
    # The last stiff command before damping holds the exit posture: both hips 0.15 rad less flexed.
    stiff = [decode_lowcmd(b) for b in lean if decode_lowcmd(b)["motor_cmd"]["kp"][:29].any()]
    q = stiff[-1]["motor_cmd"]["q"][:29]
    default = policy.spec.default_q_motor
    np.testing.assert_allclose(q, exit_posture(default, SettleConfig().exit_lean_rad), atol=1e-6)
    assert not np.allclose(q[[0, 6]], default[[0, 6]], atol=0.1)


def test_the_hold_after_a_tapping_policy_starts_from_the_mean_of_its_targets(tmp_path):
    """A policy whose elbow action alternates every tick (a = 0.6 − last action: 0.6, 0, 0.6, …),
    as the DR actors tap at a zero command. The hold after it starts from the mean of the policy's
    targets (`HOLD_FROM_MEAN_S`), not from whichever extreme came last: its first target sits in the
    middle of the swing, on both paths, to the byte."""
    from firmware_msgs import g1_joints as gj
    from tests.support.onnx_factory import linear_actor, mjlab_metadata

    elbow = gj.JOINT_NAMES.index("left_elbow_joint")  # the spec's joint order is the motor order here
    weights, bias = np.zeros((96, 29)), np.zeros(29)
    weights[64 + elbow, elbow], bias[elbow] = -1.0, 0.6  # `actions` (the last action) starts at 64
    tapping = load_policy(linear_actor(tmp_path / "tap.onnx", weights=weights, bias=bias, metadata=mjlab_metadata()))

    def run(hot_path: str) -> tuple[list[str], list[float], list[bytes]]:
        states: list[str] = []
        targets: list[float] = []
        hook = lambda rec: (states.append(rec.state), targets.append(float(rec.q_target[elbow])))  # noqa: E731
        sent, _ = _orderly_exit_bytes(tapping, hot_path, command=(0.0, 0.0, 0.0), seconds=1.5, hooks=(hook,))
        return states, targets, sent

    (ref_states, ref_q, ref_sent), (states, q, sent) = run("reference"), run("lean")
    assert ref_sent == sent and ref_states == states and ref_q == q
    first_hold = next(k for k in range(1, len(states)) if states[k] == "HOLD" and states[k - 1] == "SETTLE")
    driven = np.array(q[first_hold - 40 : first_hold])  # the last 0.8 s of policy ticks
    lo, hi = float(driven.min()), float(driven.max())
    assert hi - lo > 0.1, f"the policy did not tap: targets {lo:.3f}..{hi:.3f}"
    # The hold's first tick: 20 % of the 0.1 s blend from its start towards the default (the swing's low end).
    # The EMA of that square wave sits in its middle (± a tenth of the swing at HOLD_FROM_MEAN_S 0.2 s);
    # the last target is one of its ends.
    start = (q[first_hold] - 0.2 * lo) / 0.8
    assert 0.35 < (start - lo) / (hi - lo) < 0.65, (lo, hi, q[first_hold], start)


def test_a_hold_starts_from_the_policy_mean_only_right_after_policy_ticks(policy):
    """After policy ticks: the mean of their targets. After the ramp (a fault's re-arm goes through
    it), or for a hold entered afresh: the current target, never a mean left from an earlier drive."""
    from g1runtime.runtime.hot_path import PathCommon

    path = PathCommon(policy, SafetyConfig(), intake=None)  # type: ignore[arg-type]
    for value in (0.0, 1.0, 0.0, 1.0):  # the previous tick's safe target, folded in each policy tick
        path.q_target = np.full(29, value)
        path.track_target_mean()
    mean = path.hold_start(after_policy=True).copy()
    assert 0.0 < mean[0] < 1.0 and np.all(mean == mean[0])
    assert path.hold_start(after_policy=False) is path.q_target
