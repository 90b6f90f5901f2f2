"""`g1sim` as a separate process on real CycloneDDS over loopback, seen by clients that know
only the wire: an SDK-style typed reader, the motion switcher RPC, and a lockstep controller.

Rates are counted broadly (this VM stalls ~150 ms every ~9 s and is shared); nothing asserts a
wall-clock duration.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic as DdsTopic

from firmware_msgs import crc
from firmware_msgs import unitree_hg as hg
from firmware_msgs.bms import power_from_bms
from firmware_msgs.codec import LowCmdEncoder, decode_lowstate
from firmware_msgs.g1_joints import KD_MJLAB, KP_MJLAB
from g1runtime.sim.model import SEATED
from g1runtime.transport import Role, Topic
from g1runtime.transport.dds import open_dds
from g1runtime.transport.motion_switcher import MotionSwitcherClient
from tests.support.loopback import SDK_STYLE_XML

ROOT = Path(__file__).resolve().parent.parent
ZEROS = np.zeros(29)
HOLD = LowCmdEncoder().encode(q=SEATED.joint_array(), dq=ZEROS, tau=ZEROS, kp=KP_MJLAB, kd=KD_MJLAB, mode_machine=5)


class SimProcess:
    """`python -m g1runtime.cli.sim` in a subprocess; its log (stderr) read line by line."""

    def __init__(self, *args: str):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "g1runtime.cli.sim", "--headless", "--gamepad", "none", "--duration", "60", *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
        )
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stderr:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def wait_line(self, text: str, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            if line is None:
                raise RuntimeError(
                    f"g1sim exited (rc {self.proc.wait()}) before {text!r}:\n" + "\n".join(self.lines[-20:])
                )
            self.lines.append(line)
            if text in line:
                return line
        raise TimeoutError(f"g1sim logged no {text!r} within {timeout_s} s:\n" + "\n".join(self.lines[-20:]))

    def stop(self) -> int:
        """SIGINT (what g1run's backend sends), then the exit status; the rest of the log is kept."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise
        while True:
            try:
                line = self._queue.get(timeout=2.0)
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
        return rc

    def __enter__(self) -> SimProcess:
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.stop()


def _take_all(reader: DataReader, cls: type) -> list:
    return [s for s in reader.take(64) if isinstance(s, cls)]


def test_sdk_style_typed_client_sees_500_hz_state_torso_imu_bms_and_the_motion_switcher(domain):
    with SimProcess("--domain", str(domain)) as sim:
        sim.wait_line("mirror started")
        # What Unitree's SDK does: its own config for the interface, a plain participant, typed
        # readers (depth 64 instead of the SDK's 1, so a stall of this test process loses nothing).
        dds_domain = Domain(domain, SDK_STYLE_XML)
        dp = DomainParticipant(domain)
        qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(64), Policy.Durability.Volatile)
        readers = {
            cls: DataReader(dp, DdsTopic(dp, name, cls), qos)
            for name, cls in (
                ("rt/lowstate", hg.LowState_),
                ("rt/secondary_imu", hg.IMUState_),
                ("rt/lf/bmsstate", hg.BmsState_),
            )
        }
        deadline = time.monotonic() + 20.0
        while not _take_all(readers[hg.LowState_], hg.LowState_):
            assert time.monotonic() < deadline, "no LowState_ from g1sim within 20 s"
            time.sleep(0.01)
        for r in readers.values():
            r.take(64)  # start the count from now
        states, imus, bms = [], [], []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            time.sleep(0.01)
            states += _take_all(readers[hg.LowState_], hg.LowState_)
            imus += _take_all(readers[hg.IMUState_], hg.IMUState_)
            bms += _take_all(readers[hg.BmsState_], hg.BmsState_)
        window = time.monotonic() - t0

        assert len(states) / window > 300  # 500 Hz nominal; broad for this shared VM
        assert all(crc.verify(s) for s in states)
        ticks = [s.tick for s in states]
        assert all(b > a for a, b in zip(ticks, ticks[1:]))
        assert {s.mode_machine for s in states} == {5}
        # (no command was sent: the motors hold the start pose, as if the operator had sat it down)
        assert np.linalg.norm(states[-1].imu_state.quaternion) == pytest.approx(1.0, abs=1e-5)
        assert len(imus) > 0.5 * len(states)
        assert np.linalg.norm(imus[-1].quaternion) == pytest.approx(1.0, abs=1e-5)
        assert 10 <= len(bms) <= 30  # ~10 Hz
        volts, amps, watts = power_from_bms(bms[-1])
        assert 40 < volts < 56 and 60 < watts < 200  # a seated hold: mostly the base load

        with MotionSwitcherClient(dp, timeout_s=15.0) as switcher:
            assert switcher.check_mode() == {"form": "0", "name": ""}  # a robot in debug mode
            switcher.release_mode()  # answered with code 0 (RpcError otherwise)
        del readers, dp, dds_domain
        assert sim.stop() == 0
    assert any("final: mirror:" in line for line in sim.lines)


def _latest_state(ctrl, after_seq: int, timeout_s: float = 10.0):
    sample = ctrl.wait_newer(Topic.LOWSTATE, after_seq, timeout_s)
    assert sample is not None, "no LowState_ from g1sim"
    return sample.seq, decode_lowstate(sample.data)


def _send_for(ctrl, data: bytes, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ctrl.publish(Topic.LOWCMD, data)
        time.sleep(0.004)


def test_builtin_mode_owns_the_robot_until_release_mode(domain):
    with (
        SimProcess("--domain", str(domain), "--builtin-mode", "ai", "--start-limp") as sim,
        open_dds(Role.CONTROLLER, iface="lo", domain=domain) as ctrl,
    ):
        sim.wait_line("mirror started")
        seq, _ = _latest_state(ctrl, 0, timeout_s=20.0)
        with MotionSwitcherClient(ctrl, timeout_s=15.0) as switcher:
            assert switcher.check_mode()["name"] == "ai"
            _send_for(ctrl, HOLD, 0.3)
            seq, state = _latest_state(ctrl, seq)
            assert np.all(state["motor_state"]["tau_est"][:29] == 0.0)  # commands ignored: motors off
            switcher.release_mode()
            assert switcher.check_mode() == {"form": "0", "name": ""}
            _send_for(ctrl, HOLD, 0.3)
            seq, state = _latest_state(ctrl, seq)
            assert np.abs(state["motor_state"]["tau_est"][:29]).max() > 1.0  # now it holds
        assert sim.stop() == 0
    assert any("LowCmd_ ignored: built-in motion mode 'ai'" in line for line in sim.lines)


def test_lockstep_between_processes_answers_each_command_with_one_state(domain):
    n = 50
    with (
        SimProcess("--domain", str(domain), "--lockstep") as sim,
        open_dds(Role.CONTROLLER, iface="lo", domain=domain) as ctrl,
    ):
        sim.wait_line("mirror started")
        seq, state = _latest_state(ctrl, 0, timeout_s=20.0)  # the initial state (re-sent until we talk)
        assert state.crc_ok and int(state["tick"]) == 1
        # Discovery is per direction: repeat the first command until the mirror has heard one.
        tick = 1
        while tick == 1:
            ctrl.publish(Topic.LOWCMD, HOLD)
            sample = ctrl.wait_newer(Topic.LOWSTATE, seq, 0.5)
            if sample is not None:
                seq, tick = sample.seq, int(decode_lowstate(sample.data)["tick"])
        assert (tick - 1) % 20 == 0
        start_tick = tick
        answered = 0
        for _ in range(n):
            ctrl.publish(Topic.LOWCMD, HOLD)
            while True:
                seq, state = _latest_state(ctrl, seq)
                if int(state["tick"]) > tick:
                    break  # (a late copy of an earlier state would carry an old tick)
            assert state.crc_ok and int(state["tick"]) == tick + 20  # exactly one control period
            tick = int(state["tick"])
            answered += 1
        assert answered == n and tick == start_tick + 20 * n
        assert sim.stop() == 0
    assert any("final: mirror (lockstep)" in line for line in sim.lines)
