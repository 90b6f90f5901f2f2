"""Issue #13, the hostile test of g1run: each finding replayed against the loop on real CycloneDDS.

The peer is `FakeRobot` on a DDS endpoint (loopback, a fresh domain): a robot that corrupts its
own state on cue — a wrist beyond its range, a hip at 1e30, NaN, a frozen stream, a tick running
backwards, mode_machine changing. Every LowCmd_ it receives is kept, so the tests read what really
reached the wire. The loop runs in lockstep (one answered command per tick), so a fault's tick is
exact and no VM stall can make a test flaky.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from firmware_msgs import g1_joints as gj
from g1runtime.policy import DEFAULT_POLICY, POLICIES_DIR, load_policy
from g1runtime.runtime.commands import FixedCommand
from g1runtime.runtime.estop import ZenohEstop
from g1runtime.runtime.loop import ControlLoop, LoopConfig, LoopError
from g1runtime.runtime.safety import SafetyConfig
from g1runtime.runtime.state_machine import Event, StateMachineConfig
from g1runtime.transport import InprocBus, Role, open_transport
from tests.support.fake_robot import FakeRobot
from tests.support.loopback import free_port, fresh_domain
from tests.support.onnx_factory import linear_actor, mjlab_metadata

SPEC = POLICIES_DIR / "stay_seated_g1.toml"
MARGIN = SafetyConfig().joint_margin_rad
WRIST = gj.JOINT_NAMES.index("left_wrist_pitch_joint")
HIP = gj.JOINT_NAMES.index("left_hip_pitch_joint")
POLICY_TICK = 110  # ramp 1 s + autostart hold 1 s: the policy drives from tick ~101
FAST = StateMachineConfig(ramp_s=1.0, blend_s=0.2, stop_hold_s=0.2, damping_exit_s=0.2)


@pytest.fixture
def wire():
    """(controller endpoint, FakeRobot) on a fresh DDS domain on lo; closed afterwards."""
    domain = fresh_domain()
    robot_ep = open_transport("dds", Role.ROBOT, iface="lo", domain=domain)
    controller = open_transport("dds", Role.CONTROLLER, iface="lo", domain=domain)
    robot = FakeRobot(endpoint=robot_ep, q0=load_policy(DEFAULT_POLICY).spec.default_q_motor)
    robot.tick = 3_600_000  # up for an hour (ms), so a replay can jump back 100 s
    yield controller, robot
    robot.stop()
    controller.close()
    robot_ep.close()


def run_loop(controller, robot, *, at_tick: int, inject, policy=None, **config):
    """Run an autostart session; call `inject(robot)` once the loop has run `at_tick` ticks."""
    defaults = dict(
        lockstep=True,
        lockstep_timeout_s=2.0,
        autostart=True,
        duration_s=4.0,
        state_machine=StateMachineConfig(ramp_s=1.0, blend_s=0.2, stop_hold_s=0.2, damping_exit_s=0.2),
    )
    defaults.update(config)
    loop = ControlLoop(
        transport=controller,
        policy=policy or load_policy(DEFAULT_POLICY),
        commands=FixedCommand((0.3, 0.0, 0.0)),
        config=LoopConfig(**defaults),
    )
    count = {"n": 0}

    def hook(record):
        count["n"] += 1
        if count["n"] == at_tick:
            inject(robot)

    loop.hooks = (hook,)
    robot.greet()
    loop.run()
    return loop, loop.summary()


def motor_arrays(robot, field: str) -> np.ndarray:
    return np.array([r["motor_cmd"][field][:29] for r in robot.commands], dtype=np.float64)


def assert_damped_after(robot, s, kind: str) -> None:
    """The fault `kind` came first; from its tick on, every command on the wire was the damping frame."""
    assert s["faults"] and s["faults"][0]["kind"] == kind, s["faults"]
    fault_tick = round(s["faults"][0]["t"] / 0.02)
    kp, kd, q = motor_arrays(robot, "kp"), motor_arrays(robot, "kd"), motor_arrays(robot, "q")
    assert not kp[fault_tick:].any()  # the fault's own tick already sent kp 0
    assert np.all(kd[fault_tick:] == SafetyConfig().damping_kd) and not q[fault_tick:].any()
    assert s["final_state"] == "EXIT"


def assert_stiff_targets_inside_the_limits(robot) -> None:
    kp, q = motor_arrays(robot, "kp"), motor_arrays(robot, "q")
    stiff = kp > 0
    lo = np.broadcast_to(gj.LOWER_RAD + MARGIN, q.shape)
    hi = np.broadcast_to(gj.UPPER_RAD - MARGIN, q.shape)
    assert np.all(q[stiff] >= lo[stiff] - 1e-6) and np.all(q[stiff] <= hi[stiff] + 1e-6)


# Finding 1: implausible measured state was trusted.
def test_a_wrist_reading_beyond_its_range_damps_in_the_same_tick_and_no_target_leaves_the_limits(wire):
    robot = wire[1]
    loop, s = run_loop(*wire, at_tick=POLICY_TICK, inject=lambda r: r.override_q.update({WRIST: 2.5}))
    assert_damped_after(robot, s, "implausible_state")
    assert "left_wrist_pitch_joint" in s["faults"][0]["detail"] and "2.5" in s["faults"][0]["detail"]
    assert s["faults"][0]["t"] == pytest.approx(POLICY_TICK * 0.02)  # the next tick: the first that saw it
    assert_stiff_targets_inside_the_limits(robot)


def test_a_hip_reading_of_1e30_damps_in_the_same_tick(wire):
    robot = wire[1]
    loop, s = run_loop(*wire, at_tick=POLICY_TICK, inject=lambda r: r.override_q.update({HIP: 1e30}))
    assert_damped_after(robot, s, "implausible_state")
    assert_stiff_targets_inside_the_limits(robot)
    assert s["implausible_states"] > 0


# Finding 2: a NaN in the state cancelled the damping (q = NaN on the wire).
def test_nan_in_the_state_gives_a_finite_constant_damping_frame_with_the_live_mode_machine(wire):
    robot = wire[1]
    loop, s = run_loop(*wire, at_tick=POLICY_TICK, inject=lambda r: setattr(r, "nan_state", True))
    assert_damped_after(robot, s, "nan_state")
    for field in ("q", "dq", "tau", "kp", "kd"):
        assert np.isfinite(motor_arrays(robot, field)).all()
    assert {int(r["mode_machine"]) for r in robot.commands} == {5}


# Finding 5: frozen or replayed state, mode_machine changing.
def test_a_frozen_byte_identical_state_stream_is_stale(wire):
    robot = wire[1]
    # A frozen robot never answers a command: each lockstep tick waits out its (short) timeout.
    loop, s = run_loop(
        *wire, at_tick=POLICY_TICK, inject=lambda r: setattr(r, "frozen", True), lockstep_timeout_s=0.1, duration_s=2.5
    )
    assert_damped_after(robot, s, "stale_state")
    assert s["repeated_states"] >= 3


def test_a_tick_going_backwards_is_a_fault(wire):
    robot = wire[1]

    def replay(r):
        r.tick -= 100_000  # 100 s back, then running forward again from there

    loop, s = run_loop(*wire, at_tick=POLICY_TICK, inject=replay)
    assert_damped_after(robot, s, "tick_backwards")


def test_mode_machine_changing_mid_run_is_a_fault_and_damping_uses_the_live_one(wire):
    robot = wire[1]
    loop, s = run_loop(*wire, at_tick=POLICY_TICK, inject=lambda r: setattr(r, "mode_machine", 6))
    assert_damped_after(robot, s, "mode_machine_changed")
    assert "from 5 to 6" in s["faults"][0]["detail"]
    assert int(robot.commands[-1]["mode_machine"]) == 6  # the robot only obeys its own mode_machine


# Finding 6: a runaway policy within the old bound of 100.
def test_a_runaway_action_beyond_the_contract_bound_damps_on_the_first_policy_tick(wire, tmp_path):
    robot = wire[1]
    policy = load_policy(
        linear_actor(tmp_path / "runaway.onnx", bias=np.full(29, 50.0), metadata=mjlab_metadata()), SPEC
    )
    assert policy.spec.max_abs_action == 6.0  # the default: stay_seated_g1.toml does not set it
    loop, s = run_loop(*wire, at_tick=10_000, inject=lambda r: None, policy=policy)
    assert_damped_after(robot, s, "action_bound")
    assert "max_abs_action" in s["faults"][0]["detail"]
    t_policy = next(tr["t"] for tr in s["transitions"] if tr["to"] == "POLICY")
    assert s["faults"][0]["t"] == pytest.approx(t_policy)


def test_an_implausible_first_state_refuses_to_start_and_sends_nothing(wire):
    controller, robot = wire
    robot.override_q[WRIST] = 2.5
    loop = ControlLoop(
        transport=controller,
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand(),
        config=LoopConfig(autostart=True, first_state_timeout_s=5.0),
    )
    robot.greet()
    with pytest.raises(LoopError, match="left_wrist_pitch_joint"):
        loop.run()
    assert robot.commands == []


# Re-arming after a fault: only an explicit operator start, only after 1 s of healthy state.
def test_rearm_only_by_the_operator_and_only_after_a_second_of_healthy_state(caplog):
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand(),
        config=LoopConfig(lockstep=True, lockstep_timeout_s=0.05, autostart=True, state_machine=FAST),
    )
    states = []

    def hook(record):
        n = len(states)
        states.append(record.state)
        if n == 130:
            robot.tilt(np.deg2rad(60))  # pushed over while the policy drives
        elif n == 140:
            robot.tilt(0.0)  # sat back upright
        elif n == 150:
            loop.events.put((Event.START, "key 'r'"))  # too early: 10 healthy ticks
        elif n == 260:
            loop.events.put((Event.START, "key 'r'"))
        elif n == 400:
            loop.events.put((Event.EXIT, "key 'q'"))

    loop.hooks = (hook,)
    robot.publish()
    with caplog.at_level("WARNING"):
        loop.run()
    s = loop.summary()
    assert [t["to"] for t in s["transitions"]] == [
        "RAMP",
        "HOLD",
        "POLICY",
        "DAMPING",
        "RAMP",
        "HOLD",
        "HOLD",  # key 'q' in the hold: a fresh one toward the exit posture
        "DAMPING",
        "EXIT",
    ]
    assert "re-arm (key 'r') refused" in caplog.text and "1.00 s needed" in caplog.text
    rearm = s["transitions"][4]
    assert rearm["reason"] == "re-armed by the operator (key 'r')" and rearm["t"] == pytest.approx(261 * 0.02)
    # Autostart did not re-arm (DAMPING from the fault to the operator's start) nor engage after it.
    assert set(states[132:261]) == {"DAMPING"} and "POLICY" not in states[261:]
    assert s["faults"][0]["kind"] == "tilt"


def test_exit_on_fault_ends_the_run_after_the_damping_time_and_refuses_a_rearm():
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand(),
        config=LoopConfig(
            lockstep=True, lockstep_timeout_s=0.05, autostart=True, exit_on_fault=True, state_machine=FAST
        ),
    )
    count = {"n": 0}

    def hook(record):
        count["n"] += 1
        if count["n"] == 130:
            robot.nan_state = True
        if count["n"] == 135:
            robot.nan_state = False
            loop.events.put((Event.START, "key 'r'"))

    loop.hooks = (hook,)
    robot.publish()
    loop.run()
    s = loop.summary()
    assert [t["to"] for t in s["transitions"]][-2:] == ["DAMPING", "EXIT"]
    assert s["transitions"][-1]["t"] - s["faults"][0]["t"] == pytest.approx(FAST.damping_exit_s, abs=0.021)


def test_a_command_beyond_the_ranges_is_clamped_and_logged_once(caplog):
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand((5.0, 5.0, 5.0)),
        config=LoopConfig(lockstep=True, lockstep_timeout_s=0.05, autostart=True, duration_s=3.0, state_machine=FAST),
    )
    robot.publish()
    with caplog.at_level("WARNING"):
        loop.run()
    assert caplog.text.count("clamped to the policy's ranges") == 1
    assert "[5.0, 5.0, 5.0] clamped to the policy's ranges: [1.0, 1.0, 0.5]" in caplog.text
    # Every tick whose command came from the source was clamped; the settle at the end ramps its own.
    settle_ticks = round(loop.stops[0]["settle_s"] / loop.spec.control_period_s)
    assert settle_ticks > 10 and loop.summary()["commands_clamped_ticks"] == loop.ticks - settle_ticks


# Remote e-stop keep-alive, real zenoh on loopback, the loop in real time.
class _KeepAlive:
    """An e-stop device: a zenoh session that publishes a keep-alive every 50 ms while `alive`."""

    def __init__(self, endpoint: str, key: str):
        import zenoh

        from g1runtime.transport.zenoh import ZenohConfig, session_config

        self.session = zenoh.open(
            session_config(ZenohConfig(mode="peer", connect=(endpoint,), listen=()), Role.MONITOR)
        )
        self.pub = self.session.declare_publisher(key)
        self.alive = threading.Event()
        self.payload = b"ok"
        self.sent = 0
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._halt.wait(0.05):
            if self.alive.is_set():
                self.pub.put(self.payload)
                self.sent += 1

    def close(self):
        self._halt.set()
        self._thread.join()
        self.pub.undeclare()
        self.session.close()


@pytest.mark.parametrize("ending", ["lapse", "stop"])
def test_remote_estop_start_waits_for_a_keepalive_and_a_lapse_or_stop_damps(ending):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    estop = ZenohEstop("test/estop", listen=(endpoint,))
    device = _KeepAlive(endpoint, "test/estop")
    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand(),
        estop=estop,
        config=LoopConfig(
            autostart=True,
            duration_s=8.0,
            state_machine=FAST,
            exit_on_fault=True,
            safety=SafetyConfig(stale_control_periods=25),
        ),
    )
    seen = {"ticks": 0, "alive_at": None, "lapse_at_tick": None}

    def hook(record):
        seen["ticks"] += 1
        if seen["ticks"] == 25:
            seen["alive_at"] = record.t
            device.alive.set()
        if record.state == "POLICY" and seen["lapse_at_tick"] is None:
            seen["lapse_at_tick"] = seen["ticks"]
            if ending == "lapse":
                device.alive.clear()
            else:
                device.payload = b"stop"

    loop.hooks = (hook,)
    robot.stream(500.0)
    try:
        loop.run()
    finally:
        robot.stop()
        device.close()
        estop.close()
    s = loop.summary()
    ramp = next(t for t in s["transitions"] if t["to"] == "RAMP")
    assert ramp["t"] > seen["alive_at"]  # autostart waited for the e-stop to be armed
    fault = s["faults"][0]
    assert fault["kind"] == ("estop_lapsed" if ending == "lapse" else "estop_remote"), s["faults"]
    assert "test/estop" in fault["detail"]
    if ending == "lapse":
        assert "--estop-timeout-s" in fault["detail"] and "25 control ticks" in fault["detail"]
    damping = next(t for t in s["transitions"] if t["to"] == "DAMPING")
    assert damping["from"] == "POLICY" and s["final_state"] == "EXIT"
