"""Stopping a moving chair: every operator stop settles with the policy first, and the robot stays up.

Three levels. The settle's own arithmetic on hand-made inputs. Every stop path from every direction
through the real loop against the real mirror (g1eval's `stops` protocol: lockstep, the runtime's
own blend, hold and damping times, and 3 s watched after the run ended), beside the counter-example
that shows the test can fail: the same stop without the settle tips the robot over. And g1run end
to end (real CycloneDDS and zenoh on loopback, the mirror as a process, real time): SIGTERM and a
`stop` on the command channel while the chair rolls forward, and the escalation of repeated signals.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from g1runtime.eval import protocols, report
from g1runtime.eval.rollout import run_rollout
from g1runtime.eval.runner import run_all
from g1runtime.policy import POLICIES_DIR
from g1runtime.runtime.settle import SettleConfig, Settler, exit_posture
from g1runtime.runtime.state_machine import Event
from g1runtime.runtime.stop_signals import loop_stop_handler
from tests.support.loopback import free_port, fresh_domain

PY = sys.executable
SEATED = str(POLICIES_DIR / "seated.onnx")
STILL_DQ, STILL_GYRO = np.zeros(29), np.zeros(3)


# ------------------------------------------------------------------------------------ the settle


def test_the_command_ramps_to_zero_at_the_bounded_deceleration_per_axis():
    settler = Settler(SettleConfig(lin_decel_mps2=1.0, yaw_decel_radps2=0.5), control_period_s=0.02)
    settler.begin(np.array([0.5, -0.1, 0.3]))
    commands = []
    for _ in range(40):
        settler.step(STILL_DQ, STILL_GYRO)
        commands.append(settler.command.copy())
    c = np.array(commands)
    steps = np.abs(np.diff(np.vstack([[0.5, -0.1, 0.3], c]), axis=0))
    assert steps[:, :2].max() <= 0.02 + 1e-12 and steps[:, 2].max() <= 0.01 + 1e-12
    assert c[24, 0] == 0.0 and c[24, 0] == c[-1, 0] and c[4, 1] == 0.0 and c[29, 2] == 0.0
    assert np.all(np.sign(c[c != 0.0]) == np.sign(np.array([0.5, -0.1, 0.3])[np.nonzero(c)[1]]))  # never overshoots


def test_at_rest_needs_rest_s_of_stillness_after_the_command_reached_zero():
    cfg = SettleConfig(rest_s=0.1, timeout_s=5.0, rest_joint_vel_radps=0.5, rest_gyro_radps=0.2)
    settler = Settler(cfg, control_period_s=0.02)
    settler.begin(np.array([0.04, 0.0, 0.0]))  # zero after 2 ticks at 1 m/s²
    outcomes = [settler.step(STILL_DQ, STILL_GYRO) for _ in range(7)]
    assert outcomes[:6] == [None] * 6 and outcomes[6].at_rest and outcomes[6].ticks == 7  # 2 ramping + 5 still
    assert not settler.active
    # A moving joint or a turning pelvis restarts the count.
    settler.begin(np.zeros(3))
    moving = np.zeros(29)
    moving[3] = 0.6
    for dq, gyro in [(STILL_DQ, STILL_GYRO)] * 3 + [(moving, STILL_GYRO)] + [(STILL_DQ, np.array([0, 0, 0.3]))]:
        assert settler.step(dq, gyro) is None
    assert [settler.step(STILL_DQ, STILL_GYRO) for _ in range(5)][-1].ticks == 10


def test_a_settle_that_never_comes_to_rest_ends_at_its_timeout():
    settler = Settler(SettleConfig(rest_s=0.2, timeout_s=1.0), control_period_s=0.02)
    settler.begin(np.zeros(3))
    spinning = np.array([0.0, 0.0, 2.0])
    outcomes = [settler.step(STILL_DQ, spinning) for _ in range(50)]
    assert outcomes[:49] == [None] * 49
    assert not outcomes[49].at_rest and outcomes[49].duration_s == pytest.approx(1.0)
    assert "timed out" in outcomes[49].reason


def test_settle_config_is_validated():
    with pytest.raises(ValueError, match="lin_decel_mps2"):
        SettleConfig(lin_decel_mps2=0.0)
    with pytest.raises(ValueError, match="rest_s"):
        SettleConfig(rest_s=6.0, timeout_s=5.0)
    for lean in (-0.05, 0.31, float("nan")):
        with pytest.raises(ValueError, match="exit_lean_rad"):
            SettleConfig(exit_lean_rad=lean)


def test_the_exit_posture_changes_only_the_hips():
    default = np.linspace(-1.0, 1.0, 29)
    q = exit_posture(default, 0.15)
    assert np.flatnonzero(q != default).tolist() == [0, 6]  # left and right hip pitch, motor order
    assert np.allclose(q[[0, 6]] - default[[0, 6]], 0.15) and np.array_equal(exit_posture(default, 0.0), default)


# ------------------------------------------------------------------ every path, every direction


@pytest.fixture(scope="module")
def stop_matrix() -> dict:
    specs = protocols.stops(SEATED, None, speed=0.5, yaw_rate=0.5, drive_s=4.0)
    return report.stops(run_all(specs, workers=2, label="stops"))


def test_every_stop_path_from_every_direction_settles_at_rest_and_stays_upright(stop_matrix):
    rows = stop_matrix["rows"]
    assert {(r["direction"], r["path"]) for r in rows} == {
        (d, p) for d in ("+vx", "-vx", "+vy", "-vy", "+wz", "-wz") for p in ("exit", "disengage")
    }
    for r in rows:
        moving = abs(r["yaw_rate_at_stop_radps"]) if r["direction"].endswith("wz") else r["speed_at_stop_mps"]
        assert moving > 0.3, f"{r['direction']}: the chair was not moving when the stop came: {r}"
        assert r["faults"] == [] and r["terminated"] is None, r
        assert r["outcome"] == "at rest" and r["settle_s"] < SettleConfig().timeout_s, r
        assert r["max_pelvis_tilt_deg"] <= 20.0, r
    assert stop_matrix["all_ok"]


@pytest.mark.parametrize("exit_lean_rad", [0.0, SettleConfig().exit_lean_rad])
def test_without_the_settle_only_the_exit_posture_keeps_the_robot_up(exit_lean_rad):
    """The counter-example (what every stop did before the settle): hold at once while rolling forward
    at 0.75 m/s. With the seated default as the hold the pelvis tips past the stop's 20° (23°; 117°, fell,
    while the hold started from the policy's last target rather than the mean of its targets); the exit
    posture's lean (the pelvis back) alone keeps it within (11°): a second layer under the settle."""
    (spec,) = [
        s for s in protocols.stops(SEATED, None, speed=0.5, drive_s=4.0, paths=("exit",)) if s.label.endswith("+vx")
    ]
    no_settle = SettleConfig(rest_s=0.0, timeout_s=0.0, exit_lean_rad=exit_lean_rad)
    result = run_rollout(dataclasses.replace(spec, settle=no_settle))
    (row,) = report.stops([result])["rows"]
    if exit_lean_rad == 0.0:
        assert row["max_pelvis_tilt_deg"] > 20.0 and not row["ok"], row
    else:
        assert row["max_pelvis_tilt_deg"] <= 20.0 and row["faults"] == [] and row["ok"], row


TAPPING = str(POLICIES_DIR / "seated_paper_training" / "stage_h" / "policy_mean3550_3750.onnx")
"""The DR candidate: at a zero command it taps (hip targets ±0.6 rad at ~2.5 Hz), so its settles time out."""


@pytest.mark.parametrize("direction", ["+vx", "-wz"])
def test_a_policy_that_taps_at_a_zero_command_still_stops_upright(direction):
    """Its settle runs to the 5 s limit; the hold then starts from the mean of its targets
    (hot_path.HOLD_FROM_MEAN_S). From its last target the legs were kicked, the waist rolled 22°
    in the exit hold and damping slumped the torso to 41° (pelvis 8°)."""
    (spec,) = [s for s in protocols.stops(TAPPING, None, paths=("exit",)) if s.label.endswith(direction)]
    (row,) = report.stops([run_rollout(spec)])["rows"]
    assert row["outcome"] == "timed out" and row["faults"] == [] and row["terminated"] is None, row
    assert row["max_pelvis_tilt_deg"] <= 5.0 and row["max_torso_tilt_deg"] <= 20.0, row


# ---------------------------------------------------------------------------------- signals


class _Loop:
    def __init__(self):
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.aborted: list[str] = []

    def abort(self, reason: str) -> None:
        self.aborted.append(reason)

    def drained(self) -> list:
        out = []
        while not self.events.empty():
            out.append(self.events.get_nowait())
        return out


def test_repeated_signals_escalate_settle_cut_end_now_interrupt():
    loop = _Loop()
    handler = loop_stop_handler(lambda: loop)
    handler(signal.SIGTERM, None)
    assert loop.drained() == [(Event.EXIT, "SIGTERM")]
    handler(signal.SIGINT, None)
    assert loop.drained() == [(Event.ESTOP, "SIGINT again: cut"), (Event.EXIT, "SIGINT")]
    handler(signal.SIGINT, None)
    assert loop.aborted == ["SIGINT three times"] and loop.drained() == []
    with pytest.raises(KeyboardInterrupt):
        handler(signal.SIGINT, None)
    with pytest.raises(KeyboardInterrupt):  # no loop yet (pre-flight): nothing was sent, just stop
        loop_stop_handler(lambda: None)(signal.SIGINT, None)


# ------------------------------------------------------------------------- g1run end to end


def _wait_for_policy(proc: subprocess.Popen, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if "-> POLICY" in line:
            return
        if not line:
            break
    raise AssertionError("g1run never engaged the policy")


def _g1run(summary, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--headless",
            "--autostart",
            "--ramp-s",
            "1",
            "--stale-periods",
            "15",
            "--policy",
            SEATED,
            "--domain",
            str(fresh_domain()),
            "--summary",
            str(summary),
            *args,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(proc: subprocess.Popen) -> str:
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return err


def _assert_settled_and_upright(summary: dict, reason: str) -> None:
    assert summary["faults"] == [] and summary["final_state"] == "EXIT", summary["faults"]
    (stop,) = summary["stops"]
    assert stop["kind"] == "settle" and stop["reason"] == reason and stop["outcome"] == "at rest", stop
    assert [t["to"] for t in summary["transitions"]][-5:] == ["POLICY", "SETTLE", "HOLD", "DAMPING", "EXIT"]
    assert summary["max_tilt_deg"] <= 20.0 and summary["sim"]["pelvis_tilt_max_deg"] <= 20.0, summary["sim"]


def test_sigterm_while_the_chair_rolls_forward_settles_holds_damps_and_exits_0(tmp_path):
    summary_path = tmp_path / "s.json"
    proc = _g1run(summary_path, "--command", "0.5,0,0")
    try:
        _wait_for_policy(proc)
        time.sleep(4.0)  # rolling at speed
        proc.send_signal(signal.SIGTERM)
    finally:
        err = _finish(proc)
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads(summary_path.read_text())
    _assert_settled_and_upright(summary, "SIGTERM")
    assert "stop (SIGTERM): settling" in err and "settle: at rest after" in err


def test_a_stop_on_the_command_channel_settles_like_the_end_of_the_run(tmp_path):
    import zenoh

    from g1runtime.transport.base import Role
    from g1runtime.transport.zenoh import ZenohConfig, session_config

    endpoint, summary_path = f"tcp/127.0.0.1:{free_port()}", tmp_path / "s.json"
    proc = _g1run(summary_path, "--command-zenoh", "test/cmd_vel", "--command-zenoh-listen", endpoint)
    session = zenoh.open(session_config(ZenohConfig(connect=(endpoint,)), Role.MONITOR))
    try:
        publisher = session.declare_publisher("test/cmd_vel")
        stop_publishing = time.monotonic() + 120.0
        engaged = False
        while time.monotonic() < stop_publishing:
            publisher.put(json.dumps([0.0, 0.5, 0.0]))  # sideways, at 20 Hz: the command decays without it
            if not engaged:
                engaged = True
                _wait_for_policy(proc)
                stop_publishing = time.monotonic() + 4.0
            time.sleep(0.05)
        publisher.put(b"stop")
        err = _finish(proc)
    finally:
        session.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads(summary_path.read_text())
    _assert_settled_and_upright(summary, "stop on zenoh key test/cmd_vel")
