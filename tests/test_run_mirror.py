"""g1run end to end: the real loop, real CycloneDDS on loopback, the MuJoCo mirror as a process.

Fault injection here is on the wire: the mirror killed mid-run, a policy refused at load (and
provably no LowCmd_ on the wire), the motion switcher reporting a built-in controller, SIGINT.
The VM stalls ~150 ms every ~9 s: tests that are not about staleness run with a wider stale
window so a VM stall cannot fail them; the stale test itself uses the default of 3 periods.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from firmware_msgs.codec import decode_lowcmd
from firmware_msgs.g1_joints import JOINT_NAMES
from g1runtime.backends import MirrorConfig, PreflightError, RealConfig, WireConfig, make_backend
from g1runtime.policy import DEFAULT_POLICY, load_policy
from g1runtime.runtime.commands import FixedCommand
from g1runtime.runtime.loop import ControlLoop, LoopConfig
from g1runtime.runtime.state_machine import StateMachineConfig
from tests.support.g1run import LowCmdSpy, g1run
from tests.support.loopback import fresh_domain
from tests.support.onnx_factory import linear_actor, mjlab_metadata

PY = sys.executable


def _domain() -> int:
    return fresh_domain()  # never reused within a session: a leftover process cannot answer


_g1run = g1run


def test_seated_hold_dry_run_stays_seated(tmp_path):
    summary_path = tmp_path / "s.json"
    result = _g1run(
        "--backend",
        "mujoco",
        "--headless",
        "--autostart",
        "--duration",
        "20",
        "--stale-periods",
        "15",
        "--summary",
        str(summary_path),
    )
    assert result.returncode == 0, result.stderr[-3000:]
    s = json.loads(summary_path.read_text())
    assert s["final_state"] == "EXIT" and s["faults"] == []
    assert [t["to"] for t in s["transitions"]] == ["RAMP", "HOLD", "POLICY", "SETTLE", "HOLD", "DAMPING", "EXIT"]
    assert s["crc_rejected"] == 0 and s["ticks"] > 800
    sim = s["sim"]
    assert sim["pelvis_seat_dist_max_m"] < 0.03 and sim["seat_contact_fraction"] > 0.99
    assert sim["tilt_max_deg"] < 20 and sim["chair_tilt_max_deg"] < 2
    for key in ("period_err_p50_us", "period_err_p99_us", "period_err_max_us", "missed_deadlines"):
        assert key in s["loop"]
    assert s["tick_compute_us"]["p50"] > 0 and s["inference_us"]["p50"] > 0


def _kill_mirror_mid_run() -> tuple[dict, dict, list]:
    """Run the loop against a mirror process and SIGKILL the mirror while the policy drives."""
    domain = _domain()
    backend = make_backend(MirrorConfig(wire=WireConfig(domain=domain), headless=True))
    spy = LowCmdSpy(domain)
    killed: dict = {}
    try:
        wire = backend.open()
        backend.preflight(wire, confirm=lambda _: True)
        loop = ControlLoop(
            transport=wire,
            policy=load_policy(DEFAULT_POLICY),
            commands=FixedCommand(),
            config=LoopConfig(autostart=True, duration_s=9.0, state_machine=StateMachineConfig(ramp_s=1.0)),
        )

        def hook(record):
            killed.setdefault("ticks", []).append(record.t)
            if record.state == "POLICY" and "t" not in killed and record.t > 3.0:
                backend.mirror_process.send_signal(signal.SIGKILL)
                killed["t"], killed["wall"] = record.t, time.monotonic()

        loop.hooks = (hook,)
        loop.run()
    finally:
        backend.close()
        time.sleep(0.3)
        spy.close()
    return loop.summary(), killed, spy.samples


def test_killed_mirror_trips_damping_within_three_periods_and_damping_keeps_coming():
    # With the default 3-period watchdog a VM stall of the mirror process alone can trip it before
    # the kill; such a run says nothing about the kill, so it is repeated (at most 3 runs).
    for _attempt in range(3):
        s, killed, samples = _kill_mirror_mid_run()
        if "t" in killed and s["faults"] and s["faults"][0]["t"] >= killed["t"]:
            break
    else:
        pytest.fail(f"the watchdog tripped before the kill in 3 runs: {s['faults']}")
    fault = s["faults"][0]
    # Both of the mirror's streams stop; whichever delivered its last sample a tick earlier trips
    # first (a kill between the torso IMU and the LowState_ of one cycle leaves the IMU older).
    assert fault["kind"] in ("stale_state", "stale_torso_imu") and "3 control ticks" in fault["detail"], fault
    damping = next(t for t in s["transitions"] if t["to"] == "DAMPING")
    assert damping["from"] == "POLICY" and damping["t"] == fault["t"]
    # Damping on the 3rd tick without a fresh state. The tick after the kill may still take a state
    # that was in flight when the mirror died, so at most 4 control ticks after the kill (counted in
    # ticks the loop ran: a loaded VM may delay a tick, which is not the watchdog's doing).
    ticks_after_kill = [t for t in killed["ticks"] if killed["t"] < t <= fault["t"]]
    assert len(ticks_after_kill) <= 4
    after = [decode_lowcmd(d) for t, d in samples if t > killed["wall"] + 0.2]
    assert len(after) > 100  # kept sending, not one damping message
    assert all(r.crc_ok and not r["motor_cmd"]["kp"].any() and r["motor_cmd"]["kd"][0] > 0 for r in after)
    assert s["final_state"] == "EXIT"


@pytest.fixture
def robot_mirror():
    """A g1sim on a private domain, playing the real robot for `--backend real --iface lo`."""
    procs = []

    def start(*extra: str) -> int:
        domain = _domain()
        procs.append(
            subprocess.Popen(
                [PY, "-m", "g1runtime.cli.sim", "--headless", "--iface", "lo", "--domain", str(domain), *extra],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        return domain

    yield start
    for p in procs:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda d: linear_actor(d / "w.onnx", in_width=99, metadata=mjlab_metadata()), "ONNX input is 99 wide"),
        (
            lambda d: linear_actor(
                d / "j.onnx",
                metadata={**mjlab_metadata(), "joint_names": ",".join(("left_hip_pitch",) + JOINT_NAMES[1:])},
            ),
            "unknown joint name(s) ['left_hip_pitch']",
        ),
        (lambda d: linear_actor(d / "bare.onnx"), "no mjlab metadata and no spec file"),
    ],
    ids=["wrong_width", "bad_joint_names", "no_metadata_no_spec"],
)
def test_bad_policy_is_refused_and_nothing_reaches_the_wire(tmp_path, robot_mirror, make, match):
    domain = robot_mirror()
    spy = LowCmdSpy(domain)
    try:
        result = _g1run(
            "--backend", "real", "--iface", "lo", "--domain", str(domain), "--yes", "--policy", str(make(tmp_path))
        )
        time.sleep(0.5)
    finally:
        spy.close()
    assert result.returncode == 2, result.stderr[-2000:]
    assert match in result.stderr
    assert spy.samples == []


def test_real_backend_refuses_while_a_builtin_controller_is_active_and_can_release_it(robot_mirror):
    domain = robot_mirror("--builtin-mode", "ai")
    wire_cfg = WireConfig(iface="lo", domain=domain)
    with make_backend(RealConfig(wire=wire_cfg, assume_yes=True)) as backend:
        wire = backend.open()
        with pytest.raises(PreflightError, match="built-in controller 'ai' owns the robot"):
            backend.preflight(wire, confirm=lambda _: True)
    with make_backend(RealConfig(wire=wire_cfg, assume_yes=False, release=True)) as backend:
        wire = backend.open()
        with pytest.raises(PreflightError, match="not confirmed"):
            backend.preflight(wire, confirm=lambda prompt: False)  # released, but the operator says no
    with make_backend(RealConfig(wire=wire_cfg, assume_yes=True)) as backend:
        facts = backend.preflight(backend.open(), confirm=lambda _: True)
        assert facts["motion_switcher"] == "released" and facts["mode_machine"] == 5


def test_real_backend_needs_an_interface_and_a_known_one():
    with pytest.raises(ValueError, match="needs --iface"):
        RealConfig()
    result = _g1run("--backend", "real", "--iface", "eth9")
    assert result.returncode == 2
    assert "interface 'eth9' not found; available:" in result.stderr


def test_sigint_settles_holds_damps_then_exits_cleanly(tmp_path):
    summary_path = tmp_path / "s.json"
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--headless",
            "--autostart",
            "--stale-periods",
            "15",
            "--domain",
            str(_domain()),
            "--summary",
            str(summary_path),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait for the policy to be engaged
            line = proc.stderr.readline()
            if "-> POLICY" in line:
                break
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    s = json.loads(summary_path.read_text())
    after = [(t["from"], t["to"], t["reason"]) for t in s["transitions"]][3:]
    assert after[0] == ("POLICY", "SETTLE", "SIGINT") and after[1][:2] == ("SETTLE", "HOLD")
    assert after[1][2].startswith("at rest after") and after[2] == ("HOLD", "DAMPING", "orderly stop")
    assert s["final_state"] == "EXIT" and s["faults"] == [] and s["stops"][0]["outcome"] == "at rest"


def test_zenoh_dry_run(tmp_path):
    summary_path = tmp_path / "s.json"
    result = _g1run(
        "--transport",
        "zenoh",
        "--headless",
        "--autostart",
        "--duration",
        "4",
        "--stale-periods",
        "15",
        "--ramp-s",
        "1",
        "--summary",
        str(summary_path),
    )
    assert result.returncode == 0, result.stderr[-3000:]
    s = json.loads(summary_path.read_text())
    assert s["final_state"] == "EXIT" and "POLICY" in [t["to"] for t in s["transitions"]]
    assert s["sim"]["seat_contact_fraction"] > 0.99


def test_lockstep_dry_run_over_dds(tmp_path):
    summary_path = tmp_path / "s.json"
    result = _g1run("--headless", "--lockstep", "--autostart", "--duration", "10", "--summary", str(summary_path))
    assert result.returncode == 0, result.stderr[-3000:]
    s = json.loads(summary_path.read_text())
    assert s["final_state"] == "EXIT" and s["loop"]["lockstep"] and s["duration_s"] >= 10


def test_wrong_domain_is_refused_with_a_hint_and_sends_nothing(robot_mirror):
    domain = robot_mirror()
    other = _domain()
    spy = LowCmdSpy(domain)
    try:
        result = _g1run("--backend", "real", "--iface", "lo", "--domain", str(other), "--yes")
    finally:
        spy.close()
    assert result.returncode == 2
    assert "no valid LowState_" in result.stderr and "the domain id" in result.stderr
    assert spy.samples == []
