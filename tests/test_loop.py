"""The control loop against an in-memory lockstep robot: state machine, safety, faults, wire."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_msgs import g1_joints as gj
from firmware_msgs.remote import Key
from g1runtime.policy import DEFAULT_POLICY, POLICIES_DIR, load_policy
from g1runtime.runtime.commands import FixedCommand
from g1runtime.runtime.loop import ControlLoop, LoopConfig, LoopError
from g1runtime.runtime.settle import exit_posture
from g1runtime.runtime.state_machine import Event, StateMachineConfig
from g1runtime.transport.base import Role
from g1runtime.transport.inproc import InprocBus
from tests.support.fake_robot import FakeRobot
from tests.support.onnx_factory import linear_actor, mjlab_metadata

SPEC = POLICIES_DIR / "stay_seated_g1.toml"
PERIOD = 0.02


def make_loop(bus, robot, policy=None, first_state=True, **config):
    defaults = dict(
        lockstep=True,
        lockstep_timeout_s=0.05,
        autostart=True,
        duration_s=8.0,
        state_machine=StateMachineConfig(ramp_s=1.0, blend_s=0.2, stop_hold_s=0.2, damping_exit_s=0.2),
    )
    defaults.update(config)
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=policy or load_policy(DEFAULT_POLICY),
        commands=FixedCommand((0.3, 0.0, 0.0)),
        config=LoopConfig(**defaults),
    )
    if first_state:
        robot.publish()  # the first state, once the controller listens (volatile, like DDS)
    return loop


def states_of(loop):
    return [tr["to"] for tr in loop.summary()["transitions"]]


def test_autostart_session_goes_through_every_state_in_order():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot)
    loop.run()
    assert states_of(loop) == ["RAMP", "HOLD", "POLICY", "SETTLE", "HOLD", "DAMPING", "EXIT"]
    s = loop.summary()
    assert s["final_state"] == "EXIT" and s["faults"] == [] and s["crc_rejected"] == 0
    # The hold policy's action is zero: it drove the seated default, and the hold before damping was
    # the exit posture (both hips less flexed, settle.exit_posture), reached with the spec's gains.
    leaned = exit_posture(loop.spec.default_q_motor, loop.config.settle.exit_lean_rad)
    assert leaned[0] - loop.spec.default_q_motor[0] == pytest.approx(0.15)
    np.testing.assert_allclose(robot.q, leaned, atol=0.05)
    # Every command enabled the 29 motors, echoed mode_machine, and left slots 29..34 off.
    for rec in robot.commands:
        assert list(rec["motor_cmd"]["mode"][:29]) == [1] * 29 and not rec["motor_cmd"]["mode"][29:].any()
        assert rec["mode_machine"] == 5 and rec["mode_pr"] == 0
    kp, kd = robot.last_gains()
    assert not kp.any() and np.all(kd == loop.config.safety.damping_kd)


def test_mode_machine_is_copied_from_the_live_state():
    bus = InprocBus()
    robot = FakeRobot(bus, mode_machine=6)
    loop = make_loop(bus, robot, duration_s=0.5)
    loop.run()
    assert {int(r["mode_machine"]) for r in robot.commands} == {6}


def test_ramp_starts_at_the_measured_posture_and_respects_velocity_limits():
    bus = InprocBus()
    q0 = gj.LOWER_RAD * 0.0 + 0.3 * np.sign(np.random.default_rng(0).normal(size=29))
    q0 = np.clip(q0, gj.LOWER_RAD + 0.05, gj.UPPER_RAD - 0.05)
    robot = FakeRobot(bus, q0=q0)
    loop = make_loop(bus, robot, duration_s=2.0)
    loop.run()
    ramp = [r for r in robot.commands if r["motor_cmd"]["kp"][0] > 0]
    targets = np.array([r["motor_cmd"]["q"][:29] for r in ramp], dtype=np.float64)
    kps = np.array([r["motor_cmd"]["kp"][:29] for r in ramp], dtype=np.float64)
    first_ramp = ramp[0]["motor_cmd"]["q"][:29]
    np.testing.assert_allclose(first_ramp, q0, atol=0.02)  # no jump at the start
    steps = np.abs(np.diff(targets, axis=0))
    assert np.all(steps <= gj.VELOCITY_LIMIT_RADS * PERIOD + 1e-5)
    assert np.all(np.diff(kps, axis=0)[: len(kps) // 3] >= -1e-4)  # gains ramp up, no jump
    assert np.all(kps <= loop.spec.kp_motor + 1e-4)


def test_remote_buttons_are_edge_triggered():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot, autostart=False, duration_s=3.0)
    seen = []
    original = loop.sm.handle

    def spy(event, t, reason=""):
        seen.append((event, reason))
        return original(event, t, reason)

    loop.sm.handle = spy
    robot.press(Key.START)  # held down for the whole run: one START, not one per tick
    loop.run()
    assert [e for e, r in seen if r == "remote START"] == [Event.START]
    assert "POLICY" not in states_of(loop)  # A was never pressed


def test_select_on_the_remote_is_an_emergency_stop():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot, duration_s=3.0)
    n = {"ticks": 0}

    def hook(record):
        n["ticks"] += 1
        if n["ticks"] == 130:  # ramp 1 s + autostart hold 1 s: the policy is driving
            robot.press(Key.SELECT)

    loop.hooks = (hook,)
    loop.run()
    damp = next(tr for tr in loop.summary()["transitions"] if tr["to"] == "DAMPING")
    assert damp["reason"] == "remote SELECT" and damp["from"] == "POLICY"


def test_policy_emitting_nan_goes_to_damping_in_the_same_tick(tmp_path):
    # actions = sqrt(-vx_command): finite at load (zero observation), NaN once vx = 0.3 is commanded.
    w = np.zeros((96, 29), np.float32)
    w[93, :] = 1.0
    path = linear_actor(tmp_path / "nan_later.onnx", weights=w, sqrt_of_negative=True, metadata=mjlab_metadata())
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot, policy=load_policy(path, SPEC))
    loop.run()
    s = loop.summary()
    assert [f["kind"] for f in s["faults"]] == ["nan_action"]
    t_policy = next(tr["t"] for tr in s["transitions"] if tr["to"] == "POLICY")
    t_damp = next(tr["t"] for tr in s["transitions"] if tr["to"] == "DAMPING")
    assert t_damp == pytest.approx(t_policy)  # the first policy tick
    # Damping was sent (kp 0, kd > 0) on every command after the fault until EXIT.
    n_after = round((s["duration_s"] - t_damp) / PERIOD)
    tail = robot.commands[-n_after:]
    assert all(not r["motor_cmd"]["kp"].any() and r["motor_cmd"]["kd"][0] > 0 for r in tail)
    assert s["final_state"] == "EXIT"


def test_tilt_beyond_the_limit_trips_damping():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot)
    count = {"n": 0}

    def hook(record):
        count["n"] += 1
        if count["n"] == 100:
            robot.tilt(np.deg2rad(60))

    loop.hooks = (hook,)
    loop.run()
    faults = loop.summary()["faults"]
    assert faults and faults[0]["kind"] == "tilt" and "60.0°" in faults[0]["detail"]


def test_bad_crc_states_are_dropped_counted_and_trip_the_watchdog():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot, duration_s=4.0)
    count = {"n": 0}

    def hook(record):
        count["n"] += 1
        if count["n"] == 90:
            robot.bad_crc = True

    loop.hooks = (hook,)
    loop.run()
    s = loop.summary()
    assert s["crc_rejected"] > 0
    stale = s["faults"][0]
    assert stale["kind"] == "stale_state"
    # The hook runs after tick 90's command was answered; tick 91 (t = 90·P) still had a good state,
    # ticks 92, 93, 94 had none: tripped on the 3rd tick without a valid state.
    first_stale_t = 91 * PERIOD
    assert stale["t"] == pytest.approx(first_stale_t + 2 * PERIOD, abs=1e-9)


def test_nan_in_the_state_trips_damping():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot, duration_s=3.0)
    count = {"n": 0}

    def hook(record):
        count["n"] += 1
        if count["n"] == 70:
            robot.nan_state = True

    loop.hooks = (hook,)
    loop.run()
    assert loop.summary()["faults"][0]["kind"] == "nan_state"


def test_no_state_at_all_refuses_to_start_and_sends_nothing():
    bus = InprocBus()
    robot = FakeRobot(bus)  # never publishes
    loop = make_loop(bus, robot, first_state=False, first_state_timeout_s=0.2)
    with pytest.raises(LoopError, match="no valid LowState_ within 0.2 s"):
        loop.run()
    assert robot.commands == []


def test_exception_in_a_tick_damps_then_is_reraised():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot)

    class Boom(RuntimeError):
        pass

    count = {"n": 0}

    def hook(record):
        count["n"] += 1
        if count["n"] == 60:
            raise Boom("telemetry broke")

    loop.hooks = (hook,)
    with pytest.raises(Boom):
        loop.run()
    kp, kd = robot.last_gains()
    assert not kp.any() and kd[0] > 0
    assert loop.summary()["faults"][0]["kind"] == "exception"
    assert loop.summary()["final_state"] == "EXIT"


def test_operator_events_from_another_thread():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot, autostart=False, duration_s=None)
    for event in (Event.START, Event.ENGAGE):
        loop.events.put((event, "key"))
    count = {"n": 0}

    def hook(record):
        count["n"] += 1
        if count["n"] == 150:
            loop.events.put((Event.ENGAGE, "key"))
        if count["n"] == 250:
            loop.events.put((Event.EXIT, "key q"))

    loop.hooks = (hook,)
    loop.run()
    assert states_of(loop) == ["RAMP", "HOLD", "POLICY", "SETTLE", "HOLD", "DAMPING", "EXIT"]


def test_lockstep_waits_for_the_answering_state_not_a_repeat():
    # A robot that re-sends its previous state before answering (as the mirror re-sends its
    # initial state until it hears from a controller) must not get a second command in flight.
    bus = InprocBus()
    robot = FakeRobot(bus)
    robot.delayed_answer_s = 0.002
    loop = make_loop(bus, robot, duration_s=1.0, lockstep_timeout_s=5.0)  # a loaded VM may fire the timer late
    loop.run()
    assert robot.max_in_flight == 1
    assert len(robot.commands) == loop.ticks


def test_torso_imu_going_silent_trips_damping(tmp_path):
    # The paper's spec reads torso angular velocity from rt/secondary_imu: it must be fresh too.
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = make_loop(bus, robot, duration_s=4.0)
    assert loop.spec.needs_torso_imu
    original = robot.endpoint.publish
    count = {"n": 0}

    def hook(record):
        count["n"] += 1
        if count["n"] == 120:
            robot.endpoint.publish = lambda topic, data: (
                None if topic.value == "rt/secondary_imu" else original(topic, data)
            )

    loop.hooks = (hook,)
    loop.run()
    fault = loop.summary()["faults"][0]
    assert fault["kind"] == "stale_torso_imu" and "3 control ticks" in fault["detail"]


def test_no_torso_imu_at_start_refuses_with_the_way_out():
    bus = InprocBus()
    robot = FakeRobot(bus)
    original = robot.endpoint.publish
    robot.endpoint.publish = lambda topic, data: None if topic.value == "rt/secondary_imu" else original(topic, data)
    loop = make_loop(bus, robot, first_state_timeout_s=0.3)
    with pytest.raises(LoopError, match="torso_from_pelvis"):
        loop.run()
    assert robot.commands == []
