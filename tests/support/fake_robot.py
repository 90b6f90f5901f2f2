"""A kinematic robot for loop tests: on an InprocBus, or on real DDS (`endpoint=`) as a corrupting peer.

Kinematic on purpose: each joint with kp > 0 moves a fixed fraction toward its target per command,
so the tests can reason about what the loop sent. Answers every LowCmd_ with one LowState_ (a
lockstep robot) or, with `stream()`, publishes at a fixed rate like the real one. Knobs inject
faults: tilt, NaN, bad CRC, silence, mode_machine, a measured joint overridden (a failing
encoder), frozen states (byte-identical re-sends), a tick going backwards.
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np

from firmware_msgs import codec
from firmware_msgs import remote as remote_bytes
from firmware_msgs.codec import IMUSTATE, LOWSTATE
from firmware_msgs.remote import Key, RemoteState
from g1runtime.transport.base import Role, Topic


class FakeRobot:
    def __init__(self, bus=None, *, q0: np.ndarray | None = None, mode_machine: int = 5, endpoint=None):
        self.endpoint = endpoint if endpoint is not None else bus.endpoint(Role.ROBOT)
        self.q = np.zeros(29) if q0 is None else q0.astype(np.float64).copy()
        self.mode_machine = mode_machine
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])
        self.keys = Key(0)
        self.bad_crc = False
        self.silent = False
        self.nan_state = False
        self.override_q: dict[int, float] = {}
        """Measured q reported for these motor indices instead of the true one (a failing encoder)."""
        self.frozen = False
        """Re-send the last state byte for byte instead of a new one (a frozen stream)."""
        self.tick_step = 1
        """Added to the tick per state (negative: a replay running backwards)."""
        self.delayed_answer_s: float | None = None
        """Answer each command late, after first re-sending the previous state (a heartbeat)."""
        self._halt = threading.Event()
        self._threads: list[threading.Thread] = []
        self.answer = True
        """Answer each command with a state (lockstep); `stream()` turns it off."""
        self.max_in_flight = 0
        self._in_flight = 0
        self.commands: list[codec.Record] = []
        self.tick = 0
        self._state = LOWSTATE.new()
        self._imu = IMUSTATE.new()
        self.endpoint.add_listener(Topic.LOWCMD, self._on_command)

    def tilt(self, angle_rad: float) -> None:
        self.quat = np.array([np.cos(angle_rad / 2), np.sin(angle_rad / 2), 0.0, 0.0])

    def press(self, *keys: Key) -> None:
        self.keys = Key(0)
        for k in keys:
            self.keys |= k

    def _on_command(self, sample) -> None:
        rec = codec.decode_lowcmd(sample.data)
        assert rec.crc_ok, "the runtime sent a LowCmd_ with a bad CRC"
        self.commands.append(rec)
        motors = rec["motor_cmd"]
        kp = motors["kp"][:29].astype(np.float64)
        q_des = motors["q"][:29].astype(np.float64)
        self.q = np.where(kp > 0, self.q + 0.5 * (q_des - self.q), self.q)
        if not self.answer:
            return
        self._in_flight += 1
        self.max_in_flight = max(self.max_in_flight, self._in_flight)
        if self.delayed_answer_s is None:
            self.publish()
            return
        self.endpoint.publish(Topic.LOWSTATE, self._last)  # the old state again: not an answer
        threading.Timer(self.delayed_answer_s, self.publish).start()

    def publish(self) -> None:
        self._in_flight = 0
        if self.silent:
            return
        if self.frozen and getattr(self, "_last", None) is not None:
            self.endpoint.publish(Topic.LOWSTATE, self._last)
            return
        self.tick += self.tick_step
        s = self._state
        s["tick"] = self.tick
        s["mode_machine"] = self.mode_machine
        s["motor_state"]["q"][:29] = np.nan if self.nan_state else self.q
        for i, value in self.override_q.items():
            s["motor_state"]["q"][i] = value
        s["imu_state"]["quaternion"] = self.quat
        s["wireless_remote"] = np.frombuffer(remote_bytes.encode(RemoteState(keys=self.keys)), np.uint8)
        data = bytearray(LOWSTATE.encode(s))
        if self.bad_crc:
            data[-1] ^= 0xFF
        self._imu["quaternion"] = self.quat
        self.endpoint.publish(Topic.SECONDARY_IMU, IMUSTATE.encode(self._imu))
        self._last = bytes(data)
        self.endpoint.publish(Topic.LOWSTATE, self._last)

    def stream(self, rate_hz: float = 200.0) -> None:
        """Publish states on a thread at `rate_hz` until `stop()` (a robot that does not wait for us)."""
        self.answer = False

        def run():
            while not self._halt.wait(1.0 / rate_hz):
                self.publish()

        self._threads.append(threading.Thread(target=run, daemon=True))
        self._threads[-1].start()

    def stop(self) -> None:
        """Stop the `stream()` and `greet()` threads."""
        self._halt.set()
        for thread in self._threads:
            thread.join()

    def greet(self, period_s: float = 0.02) -> None:
        """Publish a first state, then re-send it until the first command arrives (DDS is volatile:
        a state sent before the controller's reader matched is lost)."""
        self.publish()

        def run():
            while not self.commands and not self._halt.wait(period_s):
                self.endpoint.publish(Topic.LOWSTATE, self._last)

        self._threads.append(threading.Thread(target=run, daemon=True))
        self._threads[-1].start()

    def last_gains(self) -> tuple[np.ndarray, np.ndarray]:
        motors = self.commands[-1]["motor_cmd"]
        return motors["kp"][:29].copy(), motors["kd"][:29].copy()


@contextlib.contextmanager
def fake_robot_on_dds(domain: int):
    """A FakeRobot on real DDS (lo, `domain`), its threads stopped and its endpoint closed at the end."""
    from g1runtime.transport import open_transport

    endpoint = open_transport("dds", Role.ROBOT, iface="lo", domain=domain)
    robot = FakeRobot(endpoint=endpoint)
    try:
        yield robot
    finally:
        robot.stop()
        endpoint.close()
