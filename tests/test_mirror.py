"""The MuJoCo mirror in one process: real MuJoCo, the InprocBus, no mocks.

Lockstep over the InprocBus (the mirror steps inside the controller's publish), command faults
compared against an identical twin that got a good command, the battery on the wire, the virtual
remote, and the real-time loop's pacing on a fake clock (so a stall is exact, not hoped for).
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware_msgs import remote as remote_bytes
from firmware_msgs import unitree_hg as hg
from firmware_msgs.bms import bms_fields_from, power_from_bms
from firmware_msgs.codec import BMSSTATE, LOWCMD, TRUTH, LowCmdEncoder, decode_lowcmd, decode_lowstate
from firmware_msgs.g1_joints import KD_MJLAB, KP_MJLAB
from firmware_msgs.remote import Key
from g1runtime.mirror.node import Mirror, MirrorConfig
from g1runtime.mirror.virtual_remote import parse_remote_script
from g1runtime.sim.battery import Battery
from g1runtime.sim.model import SEATED
from g1runtime.sim.physics import SeatedG1Sim
from g1runtime.transport import InprocBus, Role, Topic

ZEROS = np.zeros(29)


def hold_cmd(q=None, *, mode_machine=5, kp=KP_MJLAB, mode_pr=0) -> bytes:
    q = SEATED.joint_array() if q is None else q
    return LowCmdEncoder().encode(
        q=q, dq=ZEROS, tau=ZEROS, kp=kp, kd=KD_MJLAB, mode_machine=mode_machine, mode_pr=mode_pr
    )


class Rig:
    """A lockstep mirror on its own bus, with a controller and a monitor recording everything."""

    def __init__(self, model, **config):
        self.bus = InprocBus()
        self.ctrl = self.bus.endpoint(Role.CONTROLLER)
        self.monitor = self.bus.endpoint(Role.MONITOR)
        self.states: list[bytes] = []
        self.truths: list[bytes] = []
        self.bms: list[bytes] = []
        self.imu: list[bytes] = []
        self.monitor.add_listener(Topic.LOWSTATE, lambda s: self.states.append(s.data))
        self.monitor.add_listener(Topic.SIM_TRUTH, lambda s: self.truths.append(s.data))
        self.monitor.add_listener(Topic.BMS, lambda s: self.bms.append(s.data))
        self.monitor.add_listener(Topic.SECONDARY_IMU, lambda s: self.imu.append(s.data))
        self.sim = SeatedG1Sim(model)
        cfg = MirrorConfig(lockstep=True, gamepad_device=None, **config)
        self.mirror = Mirror(self.sim, self.bus.endpoint(Role.ROBOT), cfg)
        self.mirror.start()

    def send(self, data: bytes, n: int = 1) -> None:
        for _ in range(n):
            self.ctrl.publish(Topic.LOWCMD, data)
        self.mirror.check()

    def last_state(self):
        return decode_lowstate(self.ctrl.latest(Topic.LOWSTATE).data)


def test_seated_hold_for_20_s_in_lockstep_stays_seated(model):
    rig = Rig(model)
    assert len(rig.states) == 1 and decode_lowstate(rig.states[0])["tick"] == 1  # the initial state
    start = TRUTH.decode(rig.truths[0])
    rig.send(hold_cmd(), n=1000)  # 1000 × 20 ms

    stats = rig.mirror.stats()
    assert stats.commands_received == stats.commands_applied == 1000
    assert stats.physics_steps == 4000 and stats.sim_time_s == pytest.approx(20.0)
    assert stats.states_published == len(rig.states) == 1001 and len(rig.imu) == 1001
    assert len(rig.truths) == 1001

    states = [decode_lowstate(b) for b in rig.states]
    assert all(s.crc_ok for s in states)
    assert [int(s["tick"]) for s in states] == [1 + 20 * k for k in range(1001)]
    assert all(int(s["mode_machine"]) == 5 and int(s["mode_pr"]) == 0 for s in states)
    last = states[-1]
    q = last["motor_state"]["q"][:29].astype(float)
    assert np.abs(q - SEATED.joint_array()).max() < 0.15
    assert np.abs(last["imu_state"]["rpy"][:2]).max() < 0.1  # pelvis roll, pitch
    assert last["imu_state"]["accelerometer"][2] == pytest.approx(9.81, abs=0.5)
    assert np.all(last["motor_state"]["mode"][:29] == 1)
    assert np.abs(last["motor_state"]["tau_est"][:29]).max() > 1.0  # holding against gravity

    truths = [TRUTH.decode(b) for b in rig.truths[1:]]
    assert all(int(t["seat_contact"]) == 1 for t in truths)
    assert max(float(t["chair_tilt_rad"]) for t in truths) < 0.05
    assert max(float(t["pelvis_tilt_rad"]) for t in truths) < 0.1
    end = truths[-1]
    assert float(end["time_s"]) == pytest.approx(20.0 - 0.005)
    drift = np.linalg.norm(end["pelvis_in_seat_xy_m"] - start["pelvis_in_seat_xy_m"])
    assert drift < 0.03
    assert abs(float(end["pelvis_pos_m"][2]) - float(start["pelvis_pos_m"][2])) < 0.03
    assert np.abs(end["pelvis_twist_heading"]).max() < 0.05
    work = [float(t["positive_work_j"]) for t in truths]
    assert all(b >= a for a, b in zip(work, work[1:])) and 0.0 < work[-1] < 5.0  # holding still: ~no work


def test_positive_work_grows_when_the_joints_move(model):
    rig = Rig(model)
    rig.send(hold_cmd(SEATED.joint_array() + 0.2), n=50)  # every joint pushed 0.2 rad off the pose
    work = [float(TRUTH.decode(b)["positive_work_j"]) for b in rig.truths]
    assert work[0] == 0.0 and work[-1] > 1.0


FAULTS = {
    "bad_crc": ("commands_bad_crc", None),
    "wrong_mode_machine": ("commands_wrong_mode_machine", None),
    "ab_mode": ("commands_ab_mode", None),
    "nan": ("commands_rejected", "not finite"),
    "absurd_kp": ("commands_rejected", "kp outside"),
}


def faulty(kind: str) -> bytes:
    other = SEATED.joint_array() + 0.3  # a different target: applied, it would change the torque
    if kind == "bad_crc":
        data = bytearray(hold_cmd(other))
        data[-1] ^= 0xFF  # the crc word is last in the CDR body
        return bytes(data)
    if kind == "wrong_mode_machine":
        return hold_cmd(other, mode_machine=6)
    if kind == "ab_mode":
        return hold_cmd(other, mode_pr=1)
    if kind == "nan":  # a hostile peer: our LowCmdEncoder refuses NaN, so write it into the image directly
        rec = decode_lowcmd(hold_cmd(other))
        rec["motor_cmd"]["q"][3] = np.nan
        return LOWCMD.encode(rec)
    if kind == "absurd_kp":
        return hold_cmd(other, kp=np.full(29, 1e4))
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", sorted(FAULTS))
def test_a_bad_command_changes_nothing_and_is_counted(model, kind):
    """Twin mirrors: both get the same good command, then one gets it again and the other a bad one."""
    good, bad = Rig(model), Rig(model)
    for rig in (good, bad):
        rig.send(hold_cmd(), n=5)
    good.send(hold_cmd(), n=3)
    bad.send(faulty(kind), n=3)
    counter, reason = FAULTS[kind]
    stats = bad.mirror.stats()
    assert getattr(stats, counter) == 3
    assert stats.commands_received == 8 and stats.commands_applied == 5
    if reason is not None:
        assert reason in stats.last_rejection
    # Time went on (the robot's clock does not stop), and the state is bit-identical to the twin's.
    assert bad.mirror.stats().sim_time_s == pytest.approx(good.mirror.stats().sim_time_s)
    assert bad.states[-1] == good.states[-1]
    assert bad.sim.driver.command.q_rad.tolist() == pytest.approx(SEATED.joint_array().tolist())


def test_battery_on_the_wire_is_plausible_and_decodes_with_power_from_bms(model):
    rig = Rig(model)
    rig.send(hold_cmd(), n=100)  # 2 s
    assert 19 <= len(rig.bms) <= 22  # 10 Hz by simulated time, plus the initial sample
    rec = BMSSTATE.decode(rig.bms[-1])
    volts, amps, watts = power_from_bms(rec)
    assert 40.0 < volts < 56.0  # 13S Li-ion
    assert 1.0 < amps < 5.0
    assert 80.0 < watts < 150.0  # the paper's seated hold: ~101 W
    assert watts == pytest.approx(volts * amps)
    assert 0 < int(rec["soc"]) <= 100 and int(rec["soh"]) == 100
    cells = rec["cell_vol"]
    assert np.all(cells[13:] == 0) and np.all(np.abs(cells[:13] * 13 / 1000.0 - volts) < 0.05)
    assert 15 <= int(rec["temperature"][0]) <= 60 and np.all(rec["temperature"][3:] == 0)
    truth = TRUTH.decode(rig.truths[-1])
    assert float(truth["battery_power_w"]) == pytest.approx(watts, rel=0.05)
    # the same numbers through a typed sample, as a logger using the SDK types would read them
    typed = hg.BmsState_.deserialize(rig.bms[-1])
    assert power_from_bms(typed) == pytest.approx((volts, amps, watts))
    assert power_from_bms(rec, discharge_sign=-1)[1] == pytest.approx(-amps)
    # the motors report the bus voltage and warm up only a little in 2 s
    state = rig.last_state()
    assert state["motor_state"]["vol"][0] == pytest.approx(volts, abs=0.5)
    assert 24 <= int(state["motor_state"]["temperature"][3, 0]) <= 30


def test_bms_fields_round_trip():
    reading = Battery().step(np.full(29, 2.0), np.zeros(29), 0.01)
    rec = BMSSTATE.new()
    for name, value in bms_fields_from(reading).items():
        rec[name] = value
    rec = BMSSTATE.decode(BMSSTATE.encode(rec))
    volts, amps, watts = power_from_bms(rec)
    assert volts == pytest.approx(reading.pack_voltage_v, abs=1e-3)
    assert amps == pytest.approx(reading.current_a, abs=1e-3)
    assert watts == pytest.approx(reading.power_w, rel=1e-3)
    with pytest.raises(ValueError, match="discharge_sign"):
        power_from_bms(rec, discharge_sign=0)


def remote_at(rig: Rig):
    return [
        (int(s["tick"]), remote_bytes.decode(s["wireless_remote"].tobytes())) for s in map(decode_lowstate, rig.states)
    ]


def test_scripted_remote_and_viewer_keys_reach_the_wire(model):
    rig = Rig(model, remote_script="start@0.1, A@0.3:0.2, ly=0.5@0.2, L2+R2@0.6")
    rig.send(hold_cmd(), n=40)  # 0.8 s
    seen = remote_at(rig)
    pressed = lambda key: [t for t, r in seen if r.pressed(key)]  # noqa: E731
    assert pressed(Key.START) == [101, 121, 141, 161, 181]  # t ∈ [0.1, 0.2)
    assert pressed(Key.A)[0] == 301 and pressed(Key.A)[-1] == 481
    assert pressed(Key.L2) == pressed(Key.R2) and pressed(Key.L2)[0] == 601
    assert all(r.ly == pytest.approx(0.5) for t, r in seen if t >= 201)
    assert all(r.ly == 0.0 for t, r in seen if t < 201)

    rig.mirror.remote.keyboard.on_key(ord("B"))  # what the viewer's key_callback delivers
    rig.mirror.remote.keyboard.on_key(ord("L"))
    rig.send(hold_cmd(), n=20)
    later = remote_at(rig)[-20:]
    assert [r.pressed(Key.B) for _, r in later] == [True] * 13 + [False] * 7  # held 0.25 s
    assert all(r.lx == pytest.approx(0.25) for _, r in later)


@pytest.mark.parametrize(
    "script, match",
    [
        ("start", "expected WHAT@TIME"),
        ("jump@1", "unknown key 'jump'"),
        ("A@soon", "is not a number"),
        ("ly=2@1", "VALUE in \\[-1, 1\\]"),
        ("A@-1", "time >= 0"),
    ],
)
def test_bad_remote_scripts_say_what_is_wrong(script, match):
    with pytest.raises(ValueError, match=match):
        parse_remote_script(script)
    with pytest.raises(ValueError, match=match):
        MirrorConfig(remote_script=script)


def test_builtin_mode_needs_dds_and_config_errors_are_clear(model):
    bus = InprocBus()
    with pytest.raises(ValueError, match="only exists on DDS"):
        Mirror(SeatedG1Sim(model), bus.endpoint(Role.ROBOT), MirrorConfig(builtin_mode="ai"))
    with pytest.raises(ValueError, match="Role.ROBOT"):
        Mirror(SeatedG1Sim(model), bus.endpoint(Role.CONTROLLER), MirrorConfig())
    with pytest.raises(ValueError, match="mode_machine"):
        MirrorConfig(mode_machine=300)
    with pytest.raises(ValueError, match="pose"):
        MirrorConfig(pose="lying")


class FakeTime:
    """A clock that only moves when the mirror sleeps — plus injected stalls."""

    def __init__(self):
        self.now = 100.0
        self.stalls: dict[int, float] = {}  # sleep call number → extra seconds lost
        self.calls = 0

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.calls += 1
        self.now += seconds + 20e-6 + self.stalls.pop(self.calls, 0.0)


def test_real_time_pacing_catches_up_physics_and_never_bursts_states(model):
    fake = FakeTime()
    fake.stalls[1500] = 0.150  # one 150 ms freeze, like this VM's
    bus = InprocBus()
    ctrl = bus.endpoint(Role.CONTROLLER)
    ticks: list[int] = []
    ctrl.add_listener(Topic.LOWSTATE, lambda s: ticks.append(int(decode_lowstate(s.data)["tick"])))
    imu: list[bytes] = []
    ctrl.add_listener(Topic.SECONDARY_IMU, lambda s: imu.append(s.data))
    sim = SeatedG1Sim(model)
    mirror = Mirror(
        sim, bus.endpoint(Role.ROBOT), MirrorConfig(gamepad_device=None), clock=fake.clock, sleep=fake.sleep
    )
    mirror.start()
    ctrl.publish(Topic.LOWCMD, hold_cmd())
    stats = mirror.run(duration_s=3.0)

    assert stats.stalls == 1
    assert 70 <= stats.missed_state_deadlines <= 80  # 150 ms at 2 ms, skipped
    assert stats.catchup_steps >= 29  # 150 ms of physics caught up at once
    elapsed = fake.now - 100.0
    assert sim.time_s == pytest.approx(elapsed, abs=0.006)  # simulated time tracks wall time
    assert stats.states_published == len(ticks)
    assert abs(len(ticks) - (1 + 1500 - stats.missed_state_deadlines)) <= 1
    gaps = np.diff(ticks)
    assert gaps.min() == 2  # never two states for one deadline, never a burst after the stall
    assert sorted(set(gaps.tolist())) == [2, int(gaps.max())] and 150 <= gaps.max() <= 156
    assert len(imu) == len(ticks)
    assert stats.commands_applied == 1
    assert 151 - 9 <= stats.truth_published <= 151  # 50 Hz; the ~7 due inside the stall skipped
    assert 31 - 2 <= stats.bms_published <= 31
    mirror.close()


def test_the_real_control_loop_runs_against_the_mirror_in_one_thread(model):
    """What an evaluator does: g1runtime's ControlLoop in lockstep, the mirror inside its publish."""
    from g1runtime.policy import DEFAULT_POLICY, load_policy
    from g1runtime.runtime.commands import FixedCommand
    from g1runtime.runtime.loop import ControlLoop, LoopConfig
    from g1runtime.runtime.state_machine import StateMachineConfig

    bus = InprocBus()
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand((0.0, 0.0, 0.0)),
        config=LoopConfig(
            lockstep=True,
            autostart=True,
            duration_s=6.0,
            lockstep_timeout_s=0.05,
            state_machine=StateMachineConfig(ramp_s=1.0),
        ),
    )
    monitor = bus.endpoint(Role.MONITOR)
    truths: list[bytes] = []
    monitor.add_listener(Topic.SIM_TRUTH, lambda s: truths.append(s.data))
    mirror = Mirror(SeatedG1Sim(model), bus.endpoint(Role.ROBOT), MirrorConfig(lockstep=True, gamepad_device=None))
    mirror.start()  # after the loop's endpoint exists: it receives the initial state
    loop.run()
    mirror.check()

    summary = loop.summary()
    assert summary["final_state"] == "EXIT" and summary["faults"] == [] and summary["crc_rejected"] == 0
    stats = mirror.stats()
    assert stats.commands_received == stats.commands_applied == summary["sends"]
    assert stats.commands_wrong_mode_machine == stats.commands_bad_crc == 0
    assert stats.sim_time_s == pytest.approx(summary["sends"] * 0.02)
    seated = [TRUTH.decode(b) for b in truths[1:]]  # the initial one: placed 0.5 mm above the seat
    assert len(seated) == summary["sends"]
    assert all(int(t["seat_contact"]) for t in seated)
    assert max(float(t["pelvis_tilt_rad"]) for t in seated) < 0.15


def test_gamepad_events_become_remote_keys_and_sticks():
    """The Linux joystick protocol through a pipe: what /dev/input/js0 delivers."""
    import os
    import struct
    import time

    from g1runtime.mirror.virtual_remote import GamepadRemote, VirtualRemote

    read_fd, write_fd = os.pipe()
    pad = GamepadRemote(read_fd, "pipe")
    event = struct.Struct("<IhBB")
    os.write(
        write_fd,
        event.pack(0, 0, 0x81, 0)  # init: button A released
        + event.pack(1, 1, 0x01, 0)  # A pressed
        + event.pack(2, 1, 0x01, 7)  # Start pressed
        + event.pack(3, -32767, 0x02, 1)  # left stick fully up
        + event.pack(4, 32767, 0x02, 5)  # right trigger fully in
        + event.pack(5, 16000, 0x02, 3),
    )  # right stick half right
    remote = VirtualRemote(gamepad=pad)
    deadline = time.monotonic() + 5.0
    while not remote.state_at(0.0).pressed(Key.R2):
        assert time.monotonic() < deadline, "gamepad events not read"
        time.sleep(0.01)
    state = remote_bytes.decode(remote.sample(0.0))
    assert state.keys == Key.A | Key.START | Key.R2
    assert state.ly == pytest.approx(1.0) and state.rx == pytest.approx(16000 / 32767, abs=1e-6)
    os.close(write_fd)
    pad.close()
    assert GamepadRemote.open("/nonexistent/js0") is None  # absent device: no gamepad, no error


def test_a_blown_up_simulation_is_reset_and_the_robot_keeps_talking(model, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    rig = Rig(model)
    rig.send(hold_cmd(), n=10)
    soc_before = rig.mirror.battery_reading().energy_used_wh
    rig.sim.data.qpos[0] = np.nan  # fault injection: MuJoCo resets the data and warns
    rig.send(hold_cmd(), n=1)
    stats = rig.mirror.stats()
    assert stats.divergences == 1
    assert rig.sim.time_s == 0.0  # back at the start pose
    assert rig.last_state().crc_ok
    rig.send(hold_cmd(), n=5)  # the same command again is applied to the fresh drivers
    # Fresh drivers: the start-pose hold of the reset, then the re-sent command.
    assert rig.sim.driver.accepted_count == 2 and rig.mirror.stats().commands_applied == 16
    assert np.abs(rig.last_state()["motor_state"]["tau_est"][:29]).max() > 1.0
    assert rig.mirror.battery_reading().energy_used_wh >= soc_before  # the battery was not refilled


def _pelvis_pitch_deg(truth) -> float:
    """Pitch of the pelvis (positive: leaning forward, towards the knees; the seated G1 faces +x)."""
    w, x, y, z = (float(v) for v in truth["pelvis_quat_wxyz"])
    return float(np.degrees(np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))))


def test_the_exit_posture_tips_the_pelvis_back_on_the_seat(model):
    """Hips less flexed with the thighs on the seat rotate the pelvis *back*: the direction the docs
    give for the exit posture (`settle.exit_posture`; an earlier text had it forward)."""
    from g1runtime.runtime.settle import SettleConfig, exit_posture

    pitch = {}
    for lean in (0.0, SettleConfig().exit_lean_rad):
        rig = Rig(model)
        rig.send(hold_cmd(exit_posture(SEATED.joint_array(), lean)), n=75)  # 1.5 s
        truth = TRUTH.decode(rig.truths[-1])
        assert int(truth["seat_contact"]) == 1
        pitch[lean] = _pelvis_pitch_deg(truth)
    plain, leaned = pitch.values()
    assert abs(plain) < 1.0, pitch  # the seated default holds upright
    assert leaned < plain - 2.0, pitch  # the lean: back, by a few degrees
