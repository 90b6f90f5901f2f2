"""g1eval: metrics on hand-made series, and real lockstep rollouts through the runtime loop."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from g1runtime.cli import eval as eval_cli
from g1runtime.eval import metrics as m
from g1runtime.eval.protocols import checks, random_command
from g1runtime.eval.rollout import RolloutSpec, run_rollout
from g1runtime.policy import DEFAULT_POLICY


def _series(n=100, dt=0.02, **over):
    t = np.arange(n) * dt
    base = dict(
        t=t,
        command=np.tile([0.3, 0.0, 0.0], (n, 1)),
        measured=np.tile([0.2, 0.0, 0.0], (n, 1)),
        pelvis_xy=np.c_[0.2 * t, np.zeros(n)],
        seat_xy=np.zeros((n, 2)),
        torso_tilt=np.zeros(n),
        chair_tilt=np.zeros(n),
        seat_contact=np.ones(n, bool),
        foot_contact=np.ones((n, 2), bool),
        foot_normal_n=np.full((n, 2), 100.0),
        foot_tangential_n=np.full((n, 2), 10.0),
        positive_work_j=np.linspace(0.0, 50.0, n),
        joint_speed_max=np.zeros(n),
    )
    base.update(over)
    base.setdefault("requested", base["command"].copy())
    return m.Series(**base)


def _result(spec, series, *, sim_s):
    """A finished, successful rollout of a hand-made series (for the report functions)."""
    from g1runtime.eval.rollout import RolloutResult

    return RolloutResult(
        spec=spec,
        series=series,
        terminated=None,
        policy_start_s=0.0,
        faults=(),
        robot_mass_kg=33.0,
        wall_s=1.0,
        sim_s=sim_s,
    )


def test_metrics_on_a_known_series():
    s = _series()
    np.testing.assert_allclose(m.tracking_rmse(s), [0.1, 0.0, 0.0])
    assert m.seat_relative_rms(s) == 0.0
    d = 0.2 * 99 * 0.02
    assert m.path_length_m(s) == pytest.approx(d)
    assert m.cost_of_transport(s, 33.0) == pytest.approx(50.0 / (33.0 * 9.81 * d))
    assert m.contact_fractions(s)["single"] == 0.0 and m.mean_foot_forces(s)["normal_n"] == 100.0
    assert m.termination(s, 0.02) is None


def test_terminations():
    tilt = np.zeros(100)
    tilt[50] = np.deg2rad(71)
    assert m.termination(_series(torso_tilt=tilt), 0.02) == "torso_tilt"
    contact = np.ones(100, bool)
    contact[10:59] = False  # 0.98 s: not yet
    assert m.termination(_series(seat_contact=contact), 0.02) is None
    contact[10:60] = False  # 1.0 s
    assert m.termination(_series(seat_contact=contact), 0.02) == "seat_contact_lost"


def test_command_area():
    errors = np.array([[0.1, 0.2], [0.5, np.nan]])
    np.testing.assert_allclose(m.command_area(errors, 0.0625, np.array([0.15, 0.3, 1.0])), [0.0625, 0.125, 0.1875])


def test_seated_hold_rollout_through_the_real_loop():
    spec = RolloutSpec(policy=str(DEFAULT_POLICY), segments=((2.0, (0.3, 0.0, 0.0)), (2.0, (0.0, 0.0, 0.3))))
    result = run_rollout(spec)
    assert result.success and result.faults == ()
    assert len(result.series) == 200  # 4 s at 50 Hz, from the tick the policy took over
    np.testing.assert_allclose(result.series.command[:100], np.tile([0.3, 0, 0], (100, 1)))
    np.testing.assert_allclose(result.series.command[100:], np.tile([0, 0, 0.3], (100, 1)))
    np.testing.assert_array_equal(result.series.requested, result.series.command)  # inside the contract
    rmse = m.tracking_rmse(result.series)
    # The hold policy does not move: its error is the command itself.
    assert rmse[0] == pytest.approx(0.3 / np.sqrt(2), abs=0.01) and rmse[2] == pytest.approx(0.3 / np.sqrt(2), abs=0.01)
    assert m.seat_relative_rms(result.series) < 0.01
    assert 30.0 < result.robot_mass_kg < 36.0


def test_joints_at_rest_counts_the_ticks_where_every_joint_is_slow():
    speed = np.r_[np.full(30, 0.1), np.full(10, 0.6), np.full(60, 2.5)]  # the limit itself counts as at rest
    s = _series(joint_speed_max=speed)
    assert m.joints_at_rest_fraction(s, 0.6) == pytest.approx(0.4)
    assert m.joints_at_rest_fraction(s.window(1.0), 0.6) == 0.0  # from 1 s on, the legs keep moving
    assert np.isnan(m.joints_at_rest_fraction(s.window(99.0), 0.6))


def test_random_protocol_is_reproducible_and_in_range():
    a = random_command("p.onnx", None, n=5, lower=np.array([-0.5, -0.5, -0.5]), upper=np.array([0.5, 0.5, 0.5]), seed=3)
    b = random_command("p.onnx", None, n=5, lower=np.array([-0.5, -0.5, -0.5]), upper=np.array([0.5, 0.5, 0.5]), seed=3)
    assert a == b
    cmds = np.array([c for r in a for _, c in r.segments])
    assert cmds.shape == (10, 3) and np.all(np.abs(cmds) <= 0.5)
    specs = checks("p.onnx", None)
    assert len(specs) == 7 and specs[-1].label == "check/zero" and specs[-1].segments == ((10.0, (0.0, 0.0, 0.0)),)


def test_cli_checks_writes_json_and_markdown(tmp_path, capsys):
    assert eval_cli.main(["--protocol", "checks", "--workers", "2", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "eval.json").read_text())
    assert set(summary["checks"]) == {"+vx", "-vx", "+vy", "-vy", "+wz", "-wz", "zero"}
    zero = summary["checks"].pop("zero")
    for c in summary["checks"].values():  # the posture hold never moves the chair
        assert not c["right_direction"] and c["success"] and c["rmse_axis"] == pytest.approx(0.3, abs=0.02)
    assert zero["right_direction"] and zero["success"] and zero["rmse_axis"] < 0.02  # ... and keeps still
    assert zero["joints_at_rest_pct"] == 100.0  # ... its joints too
    md = (tmp_path / "eval.md").read_text()
    assert "Directional checks" in md and "Zero hold, joints" in md and "in 100.0 % of the scored ticks" in md


@pytest.mark.parametrize("flag", ["--n", "--workers"])
def test_zero_rollouts_or_workers_are_refused(flag, capsys):
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(["--protocol", "random", flag, "0"])
    assert exc.value.code == 2
    assert f"argument {flag}: 0: expected an integer in [1, " in capsys.readouterr().err


def test_randomize_chair_and_conditions_reach_every_protocol():
    from g1runtime.eval import protocols

    scene = {"randomize_chair": True, "conditions": "paper"}
    lower, upper = np.full(3, -0.5), np.full(3, 0.5)
    all_specs = (
        protocols.checks("p.onnx", None, **scene)
        + protocols.random_command("p.onnx", None, n=2, lower=lower, upper=upper, **scene)
        + protocols.fixed_grid("p.onnx", None, plane="vx-vy", values_x=[0.0], values_y=[0.0], **scene)
        + protocols.direction_speed("p.onnx", None, speeds=(0.5,), **scene)
    )
    assert all(s.randomize_chair and s.conditions == "paper" for s in all_specs)


def test_randomized_chair_and_paper_scene_differ_per_seed():
    from g1runtime.eval.conditions import DisturbedSim, build_sim

    def chair_friction(sim):
        return float(sim.model.geom_friction[sim.index.caster_geoms[0], 0])

    nominal = build_sim("nominal", seed=1, randomize_chair=False)
    chairs = [build_sim("nominal", seed=s, randomize_chair=True) for s in (1, 2)]
    assert not isinstance(chairs[0], DisturbedSim)
    assert len({chair_friction(nominal), *(chair_friction(c) for c in chairs)}) == 3
    papers = [build_sim("paper", seed=s, randomize_chair=False) for s in (1, 2)]
    soles = [float(p.model.geom_friction[p.index.sole_geoms[0], 0]) for p in papers]
    assert soles[0] != soles[1] and all(0.3 <= f <= 1.2 for f in soles)
    with pytest.raises(ValueError, match="conditions='windy'; expected one of"):
        build_sim("windy", seed=1, randomize_chair=False)


def test_paper_conditions_push_and_noise_the_published_state_only():
    from g1runtime.eval.conditions import build_sim
    from g1runtime.sim.motors import MotorCommand
    from g1runtime.sim.randomization import NoiseConfig

    sim = build_sim("paper", seed=4, randomize_chair=False)
    sim.reset(command=MotorCommand.hold(sim.robot_state().q_rad))
    assert np.all(np.abs(sim.encoder_bias) <= 0.015) and np.any(sim.encoder_bias != 0)
    for _ in range(1500):  # 7.5 s: pushes every 2–5 s
        sim.step(1)
    assert sim.pushes >= 2
    # The noise sits on top of the sensors, the truth is untouched.
    ix, n = sim.index, NoiseConfig()
    clean = sim.data.sensordata.copy()
    diffs = []
    for _ in range(200):
        sim.data.sensordata[:] = clean
        sim._perturb_sensors()
        diffs.append(sim.data.sensordata[ix.joint_pos_sensor] - clean[ix.joint_pos_sensor])
        assert np.all(
            np.abs(sim.data.sensordata[ix.joint_vel_sensor] - clean[ix.joint_vel_sensor]) <= n.joint_vel_radps
        )
        assert np.array_equal(sim.data.sensordata[ix.seat_touch], clean[ix.seat_touch])
    diffs = np.array(diffs)
    assert np.all(np.abs(diffs - sim.encoder_bias) <= n.joint_pos_rad + 1e-12)
    np.testing.assert_allclose(diffs.mean(axis=0), sim.encoder_bias, atol=0.004)


def test_checks_are_scored_against_the_command_the_loop_sent():
    """A 0.9 request clamped to the contract's 0.6: tracking 0.6 exactly is a perfect check."""
    from g1runtime.eval import report

    spec = RolloutSpec(policy="p.onnx", segments=((10.0, (0.9, 0.0, 0.0)),), label="check/+vx")
    series = _series(n=500, command=np.tile([0.6, 0.0, 0.0], (500, 1)), measured=np.tile([0.6, 0.0, 0.0], (500, 1)))
    result = _result(spec, series, sim_s=10.0)
    c = report.checks([result])["+vx"]
    assert c["requested"] == 0.9 and c["command"] == pytest.approx(0.6)
    assert c["rmse_axis"] == pytest.approx(0.0) and c["right_direction"]


def test_paper_conditions_rollout_through_the_real_loop():
    spec = RolloutSpec(policy=str(DEFAULT_POLICY), segments=((5.0, (0.0, 0.0, 0.0)),), seed=3, conditions="paper")
    result = run_rollout(spec)
    nominal = run_rollout(RolloutSpec(policy=str(DEFAULT_POLICY), segments=spec.segments, seed=3))
    assert result.success and result.faults == () and len(result.series) == 250
    # Pushes and noise move the pelvis more than the undisturbed hold does.
    assert np.abs(result.series.measured).max() > np.abs(nominal.series.measured).max()


def test_random_commands_are_scored_against_what_was_requested():
    """A policy whose contract clamps a 0.9 request to 0.6 and tracks the 0.6 exactly still owes the
    0.3 it did not deliver: the random protocol scores the request (the paper's full range is a fair
    comparison for any policy); the sent-command score and the clamped share are reported beside it."""
    from g1runtime.eval import report

    spec = RolloutSpec(policy="p.onnx", segments=((10.0, (0.9, 0.0, 0.0)),), label="random/0")
    n = 500
    requested = np.tile([0.9, 0.0, 0.0], (n, 1))
    requested[:250, 0] = 0.5  # half the ticks inside the contract
    sent = np.minimum(requested, 0.6)
    series = _series(n=n, requested=requested, command=sent, measured=sent.copy())
    result = _result(spec, series, sim_s=10.0)
    rc = report.random_command([result])
    assert rc["tracking_rmse"]["vx"] == pytest.approx(np.sqrt(0.5 * 0.3**2), abs=1e-4)
    assert rc["tracking_rmse_sent"]["vx"] == pytest.approx(0.0)
    assert rc["clamped_pct"] == pytest.approx(50.0)
    assert "clamped 50.00 % of the ticks" in report.markdown({"policy": "p.onnx", "random_command": rc})


def test_time_since_change_restarts_at_every_new_request():
    requested = np.tile([0.5, 0.0, 0.0], (100, 1))
    requested[40:, 1] = -0.2
    age = m.time_since_change(_series(n=100, requested=requested))
    assert age[0] == 0.0 and age[39] == pytest.approx(39 * 0.02)
    assert age[40] == 0.0 and age[99] == pytest.approx(59 * 0.02)


def test_the_random_report_splits_the_error_by_time_since_the_change():
    """A chair that needs 1 s to answer each new command and then tracks it exactly: all of the
    error is in the first second after each change, none of it later."""
    from g1runtime.eval import report

    n = 200  # 4 s: +0.5 for 2 s, then -0.5 for 2 s
    requested = np.tile([0.5, 0.0, 0.0], (n, 1))
    requested[100:, 0] = -0.5
    measured = requested.copy()
    measured[:50, 0] = 0.0
    measured[100:150, 0] = 0.0
    series = _series(n=n, requested=requested, command=requested.copy(), measured=measured)
    spec = RolloutSpec(policy="p.onnx", segments=((2.0, (0.5, 0.0, 0.0)), (2.0, (-0.5, 0.0, 0.0))))
    result = _result(spec, series, sim_s=4.0)
    first, middle = report.random_command([result])["after_change"]  # no tick is 3 s after a change
    assert (first["from_s"], first["to_s"], first["ticks_pct"]) == (0.0, 1.0, 50.0)
    assert first["rmse"]["vx"] == pytest.approx(0.5) and first["mse_share_pct"]["vx"] == pytest.approx(100.0)
    assert middle["rmse"]["vx"] == pytest.approx(0.0) and middle["mse_share_pct"]["vx"] == pytest.approx(0.0)
    assert middle["to_s"] == 3.0 and middle["ticks_pct"] == 50.0
    md = report.markdown({"policy": "p.onnx", "random_command": report.random_command([result])})
    assert "| 0–1 s | 50.0 | 0.500 / 0.000 / 0.000 | 100 / 0 / 0 |" in md


def test_max_speed_beyond_the_contract_requests_the_full_range(tmp_path, capsys):
    """--max-speed 1.0 on a ±0.6 policy draws from ±1.0 (the loop clamps what it sends): the report
    shows the requested range, the clamped share and the warning."""
    from g1runtime.policy import POLICIES_DIR

    assert (
        eval_cli.main(
            [
                "--policy",
                str(POLICIES_DIR / "seated.onnx"),
                "--protocol",
                "random",
                "--n",
                "2",
                "--workers",
                "2",
                "--max-speed",
                "1.0",
                "--seed",
                "5",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    summary = json.loads((tmp_path / "eval.json").read_text())
    assert summary["ranges"]["upper"][:2] == [1.0, 1.0] and summary["ranges"]["lower"][:2] == [-1.0, -1.0]
    rc = summary["random_command"]
    assert rc["clamped_pct"] > 0.0
    assert all(rc["tracking_rmse"][a] >= rc["tracking_rmse_sent"][a] - 0.02 for a in ("vx", "vy"))
    assert "exceeds the policy's contract" in capsys.readouterr().err


def test_a_zero_hold_that_turns_is_not_still():
    """The zero check scores the worst axis: a slow 0.1 rad/s turn fails it, a 0.01 creep does not."""
    from g1runtime.eval import report

    spec = RolloutSpec(policy="p.onnx", segments=((10.0, (0.0, 0.0, 0.0)),), label="check/zero")
    zero = np.zeros((500, 3))

    def check(measured):
        result = _result(spec, _series(n=500, command=zero, measured=measured), sim_s=10.0)
        return report.checks([result])["zero"]

    turning = check(np.tile([0.01, 0.0, 0.1], (500, 1)))
    assert turning["axis"] == "wz" and turning["rmse_axis"] == pytest.approx(0.1) and not turning["right_direction"]
    creeping = check(np.tile([0.01, -0.01, 0.0], (500, 1)))
    assert creeping["right_direction"] and creeping["rmse_axis"] == pytest.approx(0.01)
    assert "zero (worst axis wz)" in report.markdown({"policy": "p.onnx", "checks": {"zero": turning}})


def test_joint_friction_reaches_every_rollout_and_stalls_the_shipped_policy_at_small_commands(tmp_path):
    """`g1eval --joint-friction`: the drives' gear friction in every rollout (nominal or paper). The
    shipped ±0.6 policy, trained without any, stalls under unitree_mujoco's 0.2 N·m at +0.3 m/s
    forward (docs/unitree_mujoco.md) — the measurement this option exists for."""
    from g1runtime.eval.rollout import _sim

    rough = RolloutSpec(policy="p.onnx", segments=((1.0, (0.0, 0.0, 0.0)),), joint_friction_nm=0.2)
    for spec in (rough, dataclasses.replace(rough, conditions="paper")):
        sim = _sim(spec)
        assert np.all(sim.model.dof_frictionloss[sim.index.joint_dof] == 0.2)
    smooth = _sim(dataclasses.replace(rough, joint_friction_nm=0.0))
    assert not np.any(smooth.model.dof_frictionloss)  # the cached nominal scene is another model

    forward = ((10.0, (0.3, 0.0, 0.0)),)
    moved = {}
    for friction in (0.0, 0.2):
        r = run_rollout(RolloutSpec(policy="policies/seated.onnx", segments=forward, joint_friction_nm=friction))
        moved[friction] = float(np.mean(r.series.measured[-200:, 0]))
    assert moved[0.0] > 0.2 and abs(moved[0.2]) < 0.05, moved

    assert eval_cli.main(["--protocol", "checks", "--joint-friction", "0.2", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "eval.json").read_text())
    assert summary["joint_friction_nm"] == 0.2 and "joint friction 0.2 N·m" in (tmp_path / "eval.md").read_text()


def test_the_random_report_gives_the_pooled_rmse_and_the_mean_of_the_rollouts_rmses():
    """Two rollouts, one tracked exactly and one 0.4 off: pooled sqrt(0.4²/2) = 0.283, the mean of
    the rollouts' RMSEs 0.2 (the paper does not say which it reports; the smaller is never the ship
    number)."""
    from g1runtime.eval import report

    spec = RolloutSpec(policy="p.onnx", segments=((2.0, (0.5, 0.0, 0.0)),))
    requested = np.tile([0.5, 0.0, 0.0], (100, 1))
    exact = _series(n=100, requested=requested, command=requested.copy(), measured=requested.copy())
    off = _series(n=100, requested=requested, command=requested.copy(), measured=requested + [0.0, 0.4, 0.0])
    rc = report.random_command([_result(spec, exact, sim_s=2.0), _result(spec, off, sim_s=2.0)])
    assert rc["tracking_rmse"]["vy"] == pytest.approx(0.4 / np.sqrt(2), abs=1e-4)
    assert rc["tracking_rmse_rollout_mean"]["vy"] == pytest.approx(0.2, abs=1e-4)
    assert rc["tracking_rmse_rollout_mean"]["vx"] == pytest.approx(0.0)
    md = report.markdown({"policy": "p.onnx", "random_command": rc})
    assert "the mean of the rollouts' own RMSEs (the paper does not say which it reports) is vx 0.0000, vy 0.2000" in md
