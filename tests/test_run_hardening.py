"""Issue #13 against `g1run` itself: arguments, signals, pre-flight, a busy machine, a fault's last word.

Every test runs the real CLI in a subprocess: against the MuJoCo mirror (its own process, real DDS
on lo), or as `--backend real --iface lo` against `FakeRobot` streaming on DDS where the robot has
to be wrong (tilted, implausible). A wire tap (`LowCmdSpy`) shows what reached rt/lowcmd.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from firmware_msgs.codec import decode_lowcmd
from g1runtime.policy import POLICIES_DIR
from g1runtime.transport import Role, open_transport
from tests.support.fake_robot import FakeRobot
from tests.support.g1run import LowCmdSpy
from tests.support.g1run import g1run as _g1run
from tests.support.loopback import fresh_domain
from tests.support.onnx_factory import linear_actor, mjlab_metadata

PY = sys.executable
SPEC = POLICIES_DIR / "stay_seated_g1.toml"


@pytest.mark.parametrize(
    "args, names",
    [
        (("--duration", "-1"), "--duration"),
        (("--duration", "0"), "--duration"),
        (("--duration", "nan"), "--duration"),
        (("--send-rate-hz", "0"), "--send-rate-hz"),
        (("--ramp-s", "0.1"), "--ramp-s"),
        (("--max-tilt-deg", "90"), "--max-tilt-deg"),
        (("--stale-periods", "100000"), "--stale-periods"),
        (
            ("--backend", "real", "--iface", "lo", "--stale-periods", "11"),
            "--stale-periods 11: expected an integer in [1, 10]",
        ),
        (("--backend", "real"), "--iface"),
        (("--command", "abc"), "three values vx,vy,wz expected"),
        (("--command", "0.3,0"), "three values vx,vy,wz expected"),
        (("--estop-timeout-s", "0"), "--estop-timeout-s"),
    ],
)
def test_an_invalid_argument_is_one_line_naming_the_flag_and_the_range_exit_2(args, names):
    result = subprocess.run([PY, "-m", "g1runtime.cli.run", *args], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert names in lines[0]
    if "three values" not in names and "--iface" not in names:
        assert "[" in lines[0] or "(" in lines[0]  # the valid range


def test_rerun_into_a_missing_directory_is_refused_before_anything_and_creates_nothing(tmp_path):
    target = tmp_path / "missing" / "dir" / "x.rrd"
    result = subprocess.run(
        [PY, "-m", "g1runtime.cli.run", "--rerun", f"save:{target}"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2 and "does not exist" in result.stderr
    assert "starting the MuJoCo mirror" not in result.stderr  # refused before the backend opened
    assert not (tmp_path / "missing").exists()


def test_sigint_during_preflight_exits_cleanly_with_nothing_sent():
    domain = fresh_domain()
    spy = LowCmdSpy(domain)
    proc = subprocess.Popen(
        [PY, "-m", "g1runtime.cli.run", "--backend", "real", "--iface", "lo", "--domain", str(domain), "--yes"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for line in proc.stderr:  # the transport is open: pre-flight waits for a robot that never comes
            if "dds[lo/" in line:
                break
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=30)[1]  # not stderr.read(): a child holding the pipe would block it
    finally:
        if proc.poll() is None:
            proc.kill()
        spy.close()
    assert proc.returncode == 2 and "Traceback" not in err
    assert "interrupted during pre-flight; nothing was sent" in err
    assert spy.samples == []


@pytest.fixture
def streaming_robot():
    """A FakeRobot on a fresh DDS domain, publishing at 200 Hz (it never answers the motion switcher)."""
    domain = fresh_domain()
    endpoint = open_transport("dds", Role.ROBOT, iface="lo", domain=domain)
    robot = FakeRobot(endpoint=endpoint)
    yield domain, robot
    robot.stop()
    endpoint.close()


@pytest.mark.parametrize(
    "fault, match", [("tilt", "tilted 60.0°"), ("joint", "implausible: q[left_wrist_pitch_joint]")]
)
def test_preflight_refuses_a_tilted_or_implausible_robot_whatever_yes_says(streaming_robot, fault, match):
    domain, robot = streaming_robot
    if fault == "tilt":
        robot.tilt(np.deg2rad(60))
    else:
        robot.override_q[20] = 2.5
    robot.stream(200.0)
    result = _g1run("--backend", "real", "--iface", "lo", "--domain", str(domain), "--yes")
    assert result.returncode == 2, result.stderr[-2000:]
    assert match in result.stderr and "nothing was sent" in result.stderr
    assert robot.commands == []


def test_three_sigints_1ms_apart_still_put_a_quarter_second_of_damping_on_the_wire(tmp_path):
    domain = fresh_domain()
    spy = LowCmdSpy(domain)
    summary_path = tmp_path / "s.json"
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--headless",
            "--autostart",
            "--ramp-s",
            "1",
            "--domain",
            str(domain),
            "--summary",
            str(summary_path),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for line in proc.stderr:
            if "-> POLICY" in line:
                break
        time.sleep(0.3)
        t_signal = time.monotonic()
        for _ in range(3):  # settle, cut, end now: the third leaves the loop at once, after final damping
            os.kill(proc.pid, signal.SIGINT)
            time.sleep(0.001)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        time.sleep(0.3)
        spy.close()
    assert proc.returncode == 0
    after = [(t, decode_lowcmd(d)) for t, d in spy.samples if t >= t_signal]
    damping = [t for t, r in after if not r["motor_cmd"]["kp"].any() and r["motor_cmd"]["kd"][0] > 0]
    assert len(damping) > 10  # before #13: exactly one
    # The loop sends for 0.25 s of its own clock; a slow machine only stretches the span.
    assert damping[-1] - damping[0] >= 0.2
    assert all(not r["motor_cmd"]["kp"].any() for t, r in after if t > damping[0])  # nothing stiff after damping began
    s = json.loads(summary_path.read_text())
    assert s["final_state"] == "EXIT" and s["transitions"][-1]["reason"] == "SIGINT three times"


def test_a_dry_run_ends_soon_after_a_fault_and_says_why_last(tmp_path):
    runaway = linear_actor(tmp_path / "runaway.onnx", bias=np.full(29, 50.0), metadata=mjlab_metadata())
    summary_path = tmp_path / "s.json"
    result = _g1run(
        "--headless",
        "--autostart",
        "--ramp-s",
        "1",
        "--duration",
        "60",
        "--policy",
        str(runaway),
        "--spec",
        str(SPEC),
        "--summary",
        str(summary_path),
    )
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert "action_bound" in last and "max_abs_action" in last, result.stderr[-2000:]
    s = json.loads(summary_path.read_text())
    assert s["final_state"] == "EXIT" and s["transitions"][-1]["t"] - s["faults"][0]["t"] <= 2.0


def test_the_quick_start_demo_survives_two_cpu_bound_processes_beside_it(tmp_path):
    hogs = [subprocess.Popen([PY, "-c", "while True: pass"]) for _ in range(2)]
    summary_path = tmp_path / "s.json"
    try:
        result = _g1run(
            "--backend",
            "mujoco",
            "--headless",
            "--autostart",
            "--duration",
            "12",
            "--summary",
            str(summary_path),
            timeout=120,
        )
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    assert result.returncode == 0, result.stderr[-3000:]
    s = json.loads(summary_path.read_text())
    assert s["faults"] == [] and "POLICY" in [t["to"] for t in s["transitions"]]
    assert "the stale-state watchdog trips after 25 control periods" in result.stderr
