"""Issue #18: `g1run` against Unitree's own simulator, played by `g1sim --peer-profile unitree_mujoco`.

The peer leaves crc, tick and mode_machine at 0, publishes ~200 Hz, no rt/secondary_imu, never
answers the motion switcher and holds each command's PD torque until the next one. A monitor on
the same domain reads the mirror's truth and the joint speeds on the wire, so "without throwing
the robot" is checked on what the simulated robot did, not on what g1run believed.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

from firmware_msgs.codec import LOWSTATE, TRUTH
from g1runtime.geometry.rotations import tilt_scalar
from g1runtime.policy import POLICIES_DIR
from g1runtime.transport import Role, Topic, open_transport
from tests.support.fake_robot import fake_robot_on_dds
from tests.support.g1run import g1run
from tests.support.loopback import fresh_domain

PY = sys.executable
SEATED = str(POLICIES_DIR / "seated.onnx")


class WireWatch:
    """A monitor on the peer's domain: max pelvis tilt (truth), max |dq| and the quirks on the wire."""

    def __init__(self, domain: int):
        self.endpoint = open_transport("dds", Role.MONITOR, iface="lo", domain=domain)
        self.max_tilt_deg = 0.0
        self.max_dq = 0.0
        self.truths = self.states = self.imus = 0
        self.crcs: set[int] = set()
        self.ticks: set[int] = set()
        self.mode_machines: set[int] = set()
        self._lock = threading.Lock()
        self.endpoint.add_listener(Topic.SIM_TRUTH, self._truth)
        self.endpoint.add_listener(Topic.LOWSTATE, self._state)
        self.endpoint.add_listener(Topic.SECONDARY_IMU, self._imu)

    def _truth(self, sample) -> None:
        rec = TRUTH.decode(sample.data)
        with self._lock:
            self.truths += 1
            self.max_tilt_deg = max(self.max_tilt_deg, math.degrees(tilt_scalar(rec["pelvis_quat_wxyz"])))

    def _state(self, sample) -> None:
        rec = LOWSTATE.decode(sample.data)
        with self._lock:
            self.states += 1
            self.max_dq = max(self.max_dq, float(np.max(np.abs(rec["motor_state"]["dq"][:29]))))
            self.crcs.add(int(rec["crc"]))
            self.ticks.add(int(rec["tick"]))
            self.mode_machines.add(int(rec["mode_machine"]))

    def _imu(self, sample) -> None:
        self.imus += 1

    def close(self) -> None:
        self.endpoint.close()


@pytest.fixture
def peer():
    """`g1sim --peer-profile unitree_mujoco` on a fresh domain (seated start, as the README sets it up)."""
    procs = []

    def start() -> int:
        domain = fresh_domain()
        procs.append(
            subprocess.Popen(
                [
                    PY,
                    "-m",
                    "g1runtime.cli.sim",
                    "--headless",
                    "--gamepad",
                    "none",
                    "--iface",
                    "lo",
                    "--domain",
                    str(domain),
                    "--peer-profile",
                    "unitree_mujoco",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        return domain

    yield start
    for p in procs:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


def test_seated_policy_against_the_unitree_mujoco_peer_runs_clean_and_does_not_throw_the_robot(tmp_path, peer):
    domain = peer()
    watch = WireWatch(domain)
    summary_path = tmp_path / "s.json"
    try:
        result = g1run(
            "--backend",
            "real",
            "--iface",
            "lo",
            "--domain",
            str(domain),
            "--robot-profile",
            "unitree_mujoco",
            "--imu-source",
            "torso_from_pelvis",
            "--autostart",
            "--command",
            "0.3,0,0",
            "--duration",
            "8",
            "--yes",
            "--policy",
            SEATED,
            "--summary",
            str(summary_path),
            timeout=120,
        )
    finally:
        watch.close()
    assert result.returncode == 0, result.stderr[-3000:]
    s = json.loads(summary_path.read_text())
    # The peer keeps real time (it falls behind only across this VM's stalls): the rate from the joints'
    # motion says so; a loaded machine's 0.3× would be logged as a warning.
    assert 0.4 < s["physics_rate"] < 1.3, s["physics_rate"]
    path = [(tr["from"], tr["to"]) for tr in s["transitions"]]
    assert path[:5] == [
        ("PASSIVE", "RAMP"),
        ("RAMP", "HOLD"),
        ("HOLD", "POLICY"),
        ("POLICY", "SETTLE"),
        ("SETTLE", "HOLD"),
    ], path
    assert path[-2:] == [("HOLD", "DAMPING"), ("DAMPING", "EXIT")] and s["faults"] == []
    facts = s["preflight"]
    assert facts["robot_profile"] == "unitree_mujoco" and facts["mode_machine"] == 0
    assert facts["tick_advances"] is False and facts["content_changes"] is True and facts["state_rate_hz"] > 0
    assert facts["motion_switcher"] == "none (profile unitree_mujoco)"  # not asked, not waited for
    assert "motion_switcher did not answer" not in result.stderr and "no motion switcher" in result.stderr
    assert "first_command_after_preflight_ms" in s and "preflight_after_stream_check_ms" in facts
    for relaxed in (
        "crc = 0 accepted",
        "by content, not by arrival",
        "mode_machine 0 accepted",
        "damping kd 1",
        "stale watchdog 25 control periods",
    ):
        assert relaxed in result.stderr
    assert "freshness judged by content" in result.stderr
    # The peer really was unitree_mujoco-like on the wire ...
    assert watch.crcs == {0} and watch.ticks == {0} and watch.mode_machines == {0} and watch.imus == 0
    # ... and the robot stayed seated: no tilt, no flailing joints (kd 8 on this peer reaches ~30 rad/s).
    assert watch.truths > 100 and watch.states > 1000
    assert watch.max_tilt_deg < 15.0, watch.max_tilt_deg
    assert watch.max_dq < 8.0, watch.max_dq


def test_without_the_profile_an_all_zero_crc_stream_is_refused_naming_unitree_mujoco_and_the_flag(peer):
    domain = peer()
    result = g1run("--backend", "real", "--iface", "lo", "--domain", str(domain), "--yes", timeout=60)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "carries crc = 0" in result.stderr and "unitree_mujoco" in result.stderr
    assert "--robot-profile unitree_mujoco" in result.stderr and "nothing was sent" in result.stderr


@pytest.mark.parametrize(
    "args, match",
    [
        (("--iface", "eth9", "--domain", "1"), "only on a loopback interface (--iface lo), got --iface eth9"),
        (("--iface", "lo", "--domain", "0"), "never 0 (the robot's); got --domain 0"),
        (("--iface", "lo"), "got --domain (default 0)"),
        (("--iface", "lo", "--domain", "1", "--transport", "zenoh"), "over DDS on loopback"),
    ],
    ids=["not_loopback", "domain_0", "domain_default", "zenoh"],
)
def test_the_profile_is_refused_off_loopback_or_on_the_robots_domain_in_one_line(args, match):
    result = subprocess.run(
        [PY, "-m", "g1runtime.cli.run", "--backend", "real", "--robot-profile", "unitree_mujoco", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert match in lines[0]


def test_the_profile_is_for_the_real_backend_and_damping_kd_is_bounded():
    for args, match in (
        (("--robot-profile", "unitree_mujoco"), "is for --backend real"),
        (("--damping-kd", "30"), "--damping-kd: 30: expected a number in [0.5, 10]"),
    ):
        result = subprocess.run([PY, "-m", "g1runtime.cli.run", *args], capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
        assert match in result.stderr


def test_the_profile_commands_within_a_tenth_of_a_second_of_the_physics_start():
    """unitree_mujoco steps its physics before any LowCmd_ arrives; its limp G1 rolls back on its rounded
    pelvis mesh, and no joint target rolls it forward again. Measured on their G1 (docs/unitree_mujoco.md):
    0.1 s limp -> 0.3 deg at the first command, the hold at 3.2 deg, damping ends at 7.6 deg; 0.2 s limp ->
    19 deg at the hold and damping falls over (74 deg); 0.3 s of stream check (the old window) fell in stock
    unitree_mujoco. The stream check is the profile's only wait after the physics starts."""
    from g1runtime.runtime.robot_profile import ROBOT, UNITREE_MUJOCO, RobotProfile

    assert UNITREE_MUJOCO.stream_window_s <= 0.1 < ROBOT.stream_window_s
    assert any("0.05 s" in line for line in UNITREE_MUJOCO.relaxations())
    with pytest.raises(ValueError, match=r"stream_window_s must be in \[0.05, 5\] s"):
        RobotProfile(stream_window_s=0.04)


@pytest.fixture
def fast_robot():
    """A FakeRobot on DDS streaming fast (a G1's rate); it never answers the motion switcher (3 s wait)."""
    domain = fresh_domain()
    with fake_robot_on_dds(domain) as robot:
        yield domain, robot


def test_a_silent_motion_switcher_refuses_the_robot_start_unless_debug_mode_is_stated(fast_robot, tmp_path):
    domain, robot = fast_robot
    robot.stream(1000.0)
    result = g1run("--backend", "real", "--iface", "lo", "--domain", str(domain), "--yes", timeout=60)
    assert result.returncode == 2, result.stderr[-2000:]
    refusal = next(line for line in result.stderr.splitlines() if "refusing to start" in line)
    assert "motion switcher did not answer" in refusal and "L2+R2" in refusal and "--debug-mode" in refusal
    assert robot.commands == []
    summary = tmp_path / "s.json"
    result = g1run(
        "--backend",
        "real",
        "--iface",
        "lo",
        "--domain",
        str(domain),
        "--yes",
        "--debug-mode",
        "--autostart",
        "--duration",
        "2",
        "--ramp-s",
        "1",
        "--summary",
        str(summary),
        timeout=60,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    facts = json.loads(summary.read_text())["preflight"]
    assert facts["debug_mode"] == "stated by the operator (--debug-mode)"
    assert facts["motion_switcher"] == "no answer (debug mode stated by the operator)"
    assert "the operator stated debug mode (--debug-mode)" in result.stderr and robot.commands


def test_a_robot_that_falls_between_preflight_and_the_first_command_is_refused(fast_robot):
    domain, robot = fast_robot
    robot.stream(1000.0)
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--backend",
            "real",
            "--iface",
            "lo",
            "--domain",
            str(domain),
            "--yes",
            "--autostart",
            "--debug-mode",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        seen = []
        for line in proc.stderr:  # the stream was measured: the motion-switcher wait (3 s) begins
            seen.append(line)
            if "state stream:" in line:
                robot.tilt(np.deg2rad(80))  # it falls off the chair
                break
        err = "".join(seen) + proc.stderr.read()
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2, err[-2000:]
    assert "posture re-read before the first command (pre-flight read 0.0°)" in err and "tilted 80.0°" in err
    assert robot.commands == []


def test_mode_machine_0_without_the_profile_is_refused_naming_the_profile(fast_robot):
    domain, robot = fast_robot
    robot.mode_machine = 0
    robot.stream(1000.0)
    result = g1run("--backend", "real", "--iface", "lo", "--domain", str(domain), "--yes", timeout=60)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "mode_machine is 0" in result.stderr and "--robot-profile unitree_mujoco" in result.stderr
    assert robot.commands == []


def test_with_the_profile_a_stream_whose_content_never_changes_is_refused_as_stopped_physics(fast_robot):
    """unitree_mujoco with USE_JOYSTICK=1 and no gamepad: the physics thread exits, the publisher goes on."""
    domain, robot = fast_robot
    robot.mode_machine = 0
    robot.stream(1000.0)  # the tick advances here, the joints and IMU never change
    result = g1run(
        "--backend",
        "real",
        "--iface",
        "lo",
        "--domain",
        str(domain),
        "--robot-profile",
        "unitree_mujoco",
        "--yes",
        timeout=60,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    assert "identical joints and IMU: the simulator's physics is not running" in result.stderr
    assert robot.commands == []
