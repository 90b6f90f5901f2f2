"""A tiny end-to-end training run: train, checkpoint, resume exactly, export an ONNX the runtime loads."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("rsl_rl")
pytest.importorskip("onnx")

import torch

from g1runtime.policy import load_policy
from g1runtime.train import train as train_cli
from g1runtime.train.checkpoint import actor_state_from_onnx, build_models, dummy_observations
from g1runtime.train.checks import CHECK_COMMANDS, check_score, run_checks
from g1runtime.train.export import check_parity, export_actor
from g1runtime.train.run_record import read_metrics

TINY = [
    "--envs",
    "4",
    "--threads",
    "2",
    "--steps-per-env",
    "8",
    "--checkpoint-every",
    "1",
    "--sy",
    "--cc",
    "--no-checks",
]


def test_train_checkpoint_resume_export(tmp_path):
    run = tmp_path / "run"
    onnx_path = tmp_path / "seated.onnx"
    assert train_cli.main(["--run-dir", str(run), "--iterations", "2", *TINY]) == 0
    records = read_metrics(run)
    assert [r["iteration"] for r in records] == [1, 2]
    assert records[-1]["total_steps"] == 2 * 4 * 8
    for key in ("mean_step_reward", "timeout_fraction", "tracking_rmse", "wall_time_s", "learning_rate"):
        assert key in records[-1]
    assert (run / "learning_curve.png").is_file() and (run / "training_record.json").is_file()
    assert (run / "policy_latest.onnx").is_file()

    # Refuses to overwrite a run; resumes from the checkpoint with its state intact.
    assert train_cli.main(["--run-dir", str(run), "--iterations", "2", *TINY]) == 2
    saved = torch.load(run / "checkpoint_latest.pt", weights_only=False)
    assert saved["iteration"] == 2
    resumed = train_cli.Trainer(
        train_cli.from_dict(train_cli.TrainConfig, json.loads((run / "config.json").read_text())), run, resume=True
    )
    try:
        assert resumed.iteration == 2 and resumed.total_steps == 64
        assert resumed.alg.learning_rate == pytest.approx(saved["learning_rate"])
        for k, v in saved["actor_state_dict"].items():
            assert torch.equal(resumed.alg.actor.state_dict()[k], v)
        assert resumed.env.state_dict()["rng"] == saved["env_state"]["rng"]
        opt = resumed.alg.optimizer.state_dict()["state"]
        assert opt and all(
            torch.equal(opt[k]["exp_avg"], saved["optimizer_state_dict"]["state"][k]["exp_avg"]) for k in opt
        )
    finally:
        resumed.close()
    # As a snapshot in the tree keeps it: the metrics gzipped. Read as they are; a resume unpacks and appends.
    metrics = run / "metrics.jsonl"
    (run / "metrics.jsonl.gz").write_bytes(gzip.compress(metrics.read_bytes()))
    metrics.unlink()
    assert [r["iteration"] for r in read_metrics(run)] == [1, 2]
    assert train_cli.main(["--run-dir", str(run), "--resume", "--iterations", "3", "--export", str(onnx_path)]) == 0
    assert [r["iteration"] for r in read_metrics(run)] == [1, 2, 3]
    assert metrics.is_file() and not (run / "metrics.jsonl.gz").exists()

    # A staged run starts from these networks with a fresh iteration count.
    staged = tmp_path / "staged"
    assert (
        train_cli.main(
            [
                "--run-dir",
                str(staged),
                "--iterations",
                "1",
                "--init-from",
                str(run / "checkpoint_latest.pt"),
                "--dr",
                *TINY,
            ]
        )
        == 0
    )
    assert [r["iteration"] for r in read_metrics(staged)] == [1]

    # The stage explores with its own --init-std, not the std its source ended with (the networks are
    # the source's: the warm-up holds the actor).
    staged_std = tmp_path / "staged_std"
    assert (
        train_cli.main(
            [
                "--run-dir",
                str(staged_std),
                "--iterations",
                "1",
                "--init-from",
                str(run / "checkpoint_latest.pt"),
                "--init-std",
                "0.2",
                "--critic-warmup",
                "1",
                *TINY,
            ]
        )
        == 0
    )
    source = torch.load(run / "checkpoint_latest.pt", weights_only=False)["actor_state_dict"]
    stage = torch.load(staged_std / "checkpoint_latest.pt", weights_only=False)["actor_state_dict"]
    assert not torch.allclose(source["distribution.std_param"], torch.full((29,), 0.2))
    assert torch.allclose(stage["distribution.std_param"], torch.full((29,), 0.2))
    assert all(torch.equal(stage[k], source[k]) for k in source if k.startswith("mlp."))

    loaded = load_policy(onnx_path)
    assert loaded.actor.input_width == 96 and loaded.actor.output_width == 29
    assert loaded.spec.commands.vx_mps == (-0.6, 0.6), "the contract carries the trained command range"
    assert loaded.spec.name == "stay-seated-g1-96"
    state = torch.load(run / "checkpoint_latest.pt", weights_only=False)
    actor, _ = build_models(dummy_observations(), train_cli.TrainConfig().ppo, 29)
    actor.load_state_dict(state["actor_state_dict"])
    assert check_parity(actor, onnx_path) <= 1e-5

    # A stage can also start from a shipped policy: the actor (MLP + normalizer) comes back from the
    # ONNX graph; the critic starts fresh and learns alone during the warm-up, the actor unchanged.
    from_onnx = tmp_path / "from_onnx"
    assert (
        train_cli.main(
            [
                "--run-dir",
                str(from_onnx),
                "--iterations",
                "1",
                "--init-from",
                str(onnx_path),
                "--critic-warmup",
                "1",
                *TINY,
            ]
        )
        == 0
    )
    warmed = torch.load(from_onnx / "checkpoint_latest.pt", weights_only=False)
    fresh, _ = build_models(dummy_observations(), train_cli.TrainConfig().ppo, 29)
    fresh.load_state_dict(warmed["actor_state_dict"])
    assert check_parity(fresh, onnx_path) <= 1e-5, "the actor is the shipped policy after the warm-up"


def test_frozen_normalizer_and_a_warm_up_that_does_not_move_the_learning_rate(tmp_path):
    """Staged training: --freeze-normalizer keeps the statistics the actor was trained on (an updating
    normalizer re-scales its inputs); during a critic warm-up the actor's discarded step must not
    adapt the shared learning rate (it starved the critic at the floor)."""
    base = tmp_path / "base"
    assert train_cli.main(["--run-dir", str(base), "--iterations", "1", *TINY]) == 0
    start = torch.load(base / "checkpoint_latest.pt", weights_only=False)
    norm_keys = [k for k in start["actor_state_dict"] if "normalizer" in k]
    args = [
        "--iterations",
        "2",
        "--init-from",
        str(base / "checkpoint_latest.pt"),
        "--lr-min",
        "1e-5",
        "--lr-max",
        "1e-3",
        "--desired-kl",
        "1e-9",
        *TINY,
    ]  # any KL is "too large": an adapting rate falls
    frozen, moving = tmp_path / "frozen", tmp_path / "moving"
    assert train_cli.main(["--run-dir", str(frozen), "--freeze-normalizer", "--critic-warmup", "2", *args]) == 0
    assert train_cli.main(["--run-dir", str(moving), *args]) == 0
    after_frozen = torch.load(frozen / "checkpoint_latest.pt", weights_only=False)["actor_state_dict"]
    after_moving = torch.load(moving / "checkpoint_latest.pt", weights_only=False)["actor_state_dict"]
    assert all(torch.equal(after_frozen[k], start["actor_state_dict"][k]) for k in norm_keys)
    assert not all(torch.equal(after_moving[k], start["actor_state_dict"][k]) for k in norm_keys)
    lr_warm = [r["learning_rate"] for r in read_metrics(frozen)]
    lr_learning = [r["learning_rate"] for r in read_metrics(moving)]
    assert lr_warm[0] == lr_warm[-1] == pytest.approx(1e-3), lr_warm
    assert lr_learning[-1] < 1e-3, lr_learning


def test_onnx_with_other_layer_sizes_is_refused(tmp_path):
    actor, _ = build_models(dummy_observations(), train_cli.TrainConfig().ppo, 29)
    path = export_actor(actor, tmp_path / "p.onnx", env_cfg=train_cli.TrainConfig().env)
    import dataclasses

    small, _ = build_models(
        dummy_observations(), dataclasses.replace(train_cli.TrainConfig().ppo, actor_hidden_dims=(64, 64)), 29
    )
    with pytest.raises(ValueError, match="layer 'mlp.0.weight' has shape"):
        actor_state_from_onnx(path, small)


def test_export_output_matches_torch_on_normalized_input(tmp_path):
    """Normalizer baked in: ONNX(raw obs) == MLP((obs − mean)/(std + eps)) of the torch actor."""
    actor, _ = build_models(dummy_observations(), train_cli.TrainConfig().ppo, 29)
    with torch.no_grad():
        actor.obs_normalizer._mean.uniform_(-1, 1)
        actor.obs_normalizer._std.uniform_(0.5, 2.0)
    path = export_actor(actor, tmp_path / "p.onnx", env_cfg=train_cli.TrainConfig().env)
    loaded = load_policy(path)
    obs = np.random.default_rng(1).normal(size=96).astype(np.float32)
    with torch.no_grad():
        x = torch.from_numpy(obs)[None]
        expected = actor.mlp((x - actor.obs_normalizer._mean) / (actor.obs_normalizer._std + actor.obs_normalizer.eps))
    np.testing.assert_allclose(loaded.actor(obs), expected.numpy()[0], atol=1e-5)


def test_stop_request_writes_a_checkpoint(tmp_path):
    """SIGTERM/SIGINT set `stop_requested`: the loop ends at an iteration boundary and checkpoints."""
    cfg = train_cli.config_from_args(train_cli.parse_args(["--run-dir", str(tmp_path), *TINY, "--iterations", "5"]))
    trainer = train_cli.Trainer(cfg, tmp_path)
    try:
        trainer.stop_requested = True
        trainer.run()
    finally:
        trainer.close()
    state = torch.load(tmp_path / "checkpoint_latest.pt", weights_only=False)
    assert state["iteration"] == 0 and json.loads((tmp_path / "config.json").read_text())["num_envs"] == 4


def test_deterministic_checks_report_every_direction():
    from g1runtime.train.config import EnvConfig
    from g1runtime.train.env import SeatedLocomotionEnv

    actor, _ = build_models(dummy_observations(), train_cli.TrainConfig().ppo, 29)
    env = SeatedLocomotionEnv(EnvConfig(), num_envs=len(CHECK_COMMANDS), num_threads=2, seed=0)
    try:
        result = run_checks(actor, env, hold_s=0.2, score_from_s=0.1)
    finally:
        env.close()
    assert set(result) == set(CHECK_COMMANDS)
    assert all(np.isfinite(v["rmse"]) and v["seated"] for v in result.values())
    assert result["+vx"]["rmse"] == pytest.approx(0.3, abs=0.1), "an untrained actor does not move the chair"
    assert 0.0 <= result["zero"]["joints_at_rest"] <= 1.0 and "joints_at_rest" not in result["+vx"]


def test_the_zero_check_counts_joints_at_rest_and_a_tapping_actor_is_not():
    """A zero-action actor holds the seated default (at rest); one whose output swings at 2.5 Hz is not."""
    from g1runtime.train.config import EnvConfig
    from g1runtime.train.env import SeatedLocomotionEnv

    actor, _ = build_models(dummy_observations(), train_cli.TrainConfig().ppo, 29)
    last = actor.mlp[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    env = SeatedLocomotionEnv(EnvConfig(), num_envs=len(CHECK_COMMANDS), num_threads=2, seed=0)
    try:
        still = run_checks(actor, env, hold_s=1.5, score_from_s=1.0)["zero"]["joints_at_rest"]

        class Tapping(torch.nn.Module):
            """±1 action on every joint, flipping every 4 steps (the DR actors' habit, exaggerated)."""

            def __init__(self):
                super().__init__()
                self.k = 0

            def forward(self, obs):
                self.k += 1
                sign = 1.0 if (self.k // 4) % 2 else -1.0
                return torch.full((len(CHECK_COMMANDS), 29), sign)

        tapping = run_checks(Tapping(), env, hold_s=1.5, score_from_s=1.0)["zero"]["joints_at_rest"]
    finally:
        env.close()
    assert still == 1.0
    assert tapping < 0.5


def test_check_score_is_the_worst_check_zero_hold_included_and_a_fall_disqualifies():
    ok = {"seated": True, "right_direction": True}
    checks = {"+vx": {"rmse": 0.1, **ok}, "-vx": {"rmse": 0.2, **ok}, "zero": {"rmse": 0.01, **ok}}
    assert check_score(checks) == 0.2
    checks["zero"] = {"rmse": 0.9, **ok}  # turning when told to keep still is the worst check
    assert check_score(checks) == 0.9
    checks["-vx"] = {"rmse": 0.05, "seated": False, "right_direction": True}
    assert check_score(checks) == float("inf")


def test_a_run_moved_to_another_checkout_finds_its_contract_here():
    import dataclasses
    from pathlib import Path

    from g1runtime.train.config import DEFAULT_SPEC_PATH

    base = train_cli.TrainConfig()
    moved = dataclasses.replace(
        base, env=dataclasses.replace(base.env, spec_path=Path("/elsewhere/stay_seated_g1.toml"))
    )
    assert train_cli.portable(moved).env.spec_path == DEFAULT_SPEC_PATH
    assert train_cli.portable(base) is base
    lost = dataclasses.replace(base, env=dataclasses.replace(base.env, spec_path=Path("/elsewhere/other.toml")))
    with pytest.raises(FileNotFoundError, match="other.toml does not exist"):
        train_cli.portable(lost)


def _sy_trainer_with_rollout(tmp_path, *, mirrored_old_log_prob: bool = True):
    """A tiny SY trainer whose actor is clearly asymmetric (as a trained one is a little), with one
    rollout stored and its returns computed: (trainer, one whole-rollout minibatch, its size)."""
    import dataclasses

    cfg = train_cli.TrainConfig()
    cfg = dataclasses.replace(
        cfg,
        num_envs=8,
        num_threads=1,
        num_steps_per_env=4,
        run_checks=False,
        ppo=dataclasses.replace(cfg.ppo, symmetry=True, mirrored_old_log_prob=mirrored_old_log_prob),
    )
    trainer = train_cli.Trainer(cfg, tmp_path / "run")
    alg, env = trainer.alg, trainer.env
    with torch.no_grad():
        for p in alg.actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(cfg.num_steps_per_env):
            obs, rew, done, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rew, done, extras)
        alg.compute_returns(obs)
    batch = next(alg.storage.mini_batch_generator(1, 1))
    return trainer, batch, batch.observations.batch_size[0]


@pytest.mark.parametrize("fixed", [True, False], ids=["mirrored-old-log-prob", "rsl_rl-repeat"])
def test_mirrored_samples_start_the_update_at_ratio_one(tmp_path, fixed):
    """SY: before any step, PPO's ratio is 1 for every sample, mirrored ones too — only when each
    mirrored sample carries the old policy's probability of its own action (rsl_rl repeats the
    original's, exact only for a perfectly symmetric policy)."""
    trainer, _, _ = _sy_trainer_with_rollout(tmp_path, mirrored_old_log_prob=fixed)
    alg = trainer.alg
    try:
        saved = alg._carry_mirrored_old_log_prob() if fixed else None
        batch = next(alg.storage.mini_batch_generator(2, 1))  # a shuffled half: the carried values follow
        n = batch.observations.batch_size[0]
        alg.symmetry.augment_batch(batch, n)
        assert len(batch.old_distribution_params) == 2  # mean, std: the carried column is taken off again
        with torch.no_grad():
            alg.actor(batch.observations, stochastic_output=True)
            ratio = torch.exp(alg.actor.get_output_log_prob(batch.actions) - batch.old_actions_log_prob.squeeze(-1))
        assert ratio.shape[0] == 2 * n
        assert torch.allclose(ratio[:n], torch.ones(n), atol=1e-5)
        mirrored_at_one = torch.allclose(ratio[n:], torch.ones(n), atol=1e-5)
        assert mirrored_at_one is fixed, ratio[n:]
        if saved is not None:
            alg.storage.distribution_params = saved
    finally:
        trainer.close()


def test_mirror_loss_from_the_update_forward_equals_rsl_rls_second_pass(tmp_path):
    """The mirror loss read from the update's own forward (one actor pass fewer per minibatch) has
    rsl_rl's value and gradient, and it fails loudly if that forward was not over the augmented batch."""
    from rsl_rl.extensions.symmetry import Symmetry

    trainer, batch, n = _sy_trainer_with_rollout(tmp_path)
    alg = trainer.alg
    try:
        assert alg.symmetry.compute_loss == alg._mirror_loss
        alg.symmetry.augment_batch(batch, n)
        params = list(alg.actor.parameters())

        def loss_and_grads(compute):
            alg.actor(batch.observations, stochastic_output=True)
            loss = compute(alg.actor, batch, n)
            return loss.detach(), torch.autograd.grad(loss, params, allow_unused=True)

        ours, ours_grads = loss_and_grads(alg.symmetry.compute_loss)
        theirs, theirs_grads = loss_and_grads(lambda *a: Symmetry.compute_loss(alg.symmetry, *a))
        assert ours > 1e-6  # the perturbed actor is asymmetric: the loss is not trivially zero
        assert torch.allclose(ours, theirs, rtol=1e-6, atol=0)
        graded = [(a, b) for a, b in zip(ours_grads, theirs_grads) if b is not None]
        assert graded and all(a is not None for a, _ in graded)
        for a, b in graded:
            assert torch.allclose(a, b, rtol=1e-4, atol=1e-7)

        alg.actor(batch.observations[:n], stochastic_output=True)
        with pytest.raises(RuntimeError, match="augmented"):
            alg.symmetry.compute_loss(alg.actor, batch, n)

        # A whole update carries the mirrored old log-probabilities and gives the storage back as it was.
        losses = alg.update()
        assert len(alg.storage.distribution_params) == 2 and not alg._carrying
        assert np.isfinite(losses["kl"]) and np.isfinite(losses["symmetry"]) and losses["symmetry"] > 0
    finally:
        trainer.close()


def test_probe_scores_sitting_still_and_an_actor_at_chosen_stds(tmp_path):
    """`train.probe`: the zero-action baseline, the actor's mean and its stochastic version per std,
    on the same seeded episode (so the zero baseline repeats exactly); bad input is refused."""
    from g1runtime.policy import POLICIES_DIR
    from g1runtime.train import probe

    cfg = probe.ProbeConfig(actor=POLICIES_DIR / "seated.onnx", stds=(0.5, 0.05), envs=2, seconds=1.0, score_from_s=0.2)
    result = probe.run(cfg)
    assert set(result) == {"zero", "mean", "std 0.5", "std 0.05"}
    assert all(np.isfinite(v) for v in result.values())
    assert result["std 0.5"] != result["std 0.05"]  # the std really is applied
    assert probe.run(probe.ProbeConfig(envs=2, seconds=1.0, score_from_s=0.2)) == {"zero": result["zero"]}
    for bad in ({"stds": (0.2,)}, {"envs": 0}, {"seconds": 1.0, "score_from_s": 2.0}, {"range_fraction": 0.0}):
        with pytest.raises(ValueError, match="ProbeConfig"):
            probe.ProbeConfig(**bad)
    out = tmp_path / "probe.json"
    assert probe.main(["--envs", "1", "--seconds", "2.5", "--json", str(out)]) == 0
    assert set(json.loads(out.read_text())) == {"zero"}


def test_an_update_that_leaves_nan_weights_stops_the_run_without_saving(tmp_path, monkeypatch):
    """A diverged update ends the run with what happened and where to resume; the last checkpoint
    is not overwritten with NaN weights."""
    run = tmp_path / "run"
    assert train_cli.main(["--run-dir", str(run), "--iterations", "1", *TINY]) == 0
    before = (run / "checkpoint_latest.pt").read_bytes()
    from g1runtime.train.ppo import IterationKlPPO

    real_update = IterationKlPPO.update

    def diverging_update(self, **kwargs):
        losses = real_update(self, **kwargs)
        with torch.no_grad():
            next(self.actor.parameters()).fill_(float("nan"))
        return losses

    monkeypatch.setattr(IterationKlPPO, "update", diverging_update)
    with pytest.raises(
        FloatingPointError,
        match=r"update of iteration 2 left non-finite weights \(distribution\.std_param\); "
        r"nothing was saved: resume from",
    ):
        train_cli.main(["--run-dir", str(run), "--resume", "--iterations", "3"])
    assert (run / "checkpoint_latest.pt").read_bytes() == before


def _checkpoint(actor, iteration: int) -> dict:
    return {"iteration": iteration, "actor_state_dict": {k: v.clone() for k, v in actor.state_dict().items()}}


def test_averaged_checkpoints_export_the_mean_of_their_actor_weights(tmp_path):
    from g1runtime.train.checkpoint import average_actor_states

    ppo = train_cli.TrainConfig().ppo
    a, _ = build_models(dummy_observations(), ppo, 29)
    b, _ = build_models(dummy_observations(), ppo, 29)
    with torch.no_grad():
        for m in (a, b):
            m.obs_normalizer._mean.fill_(0.5)  # one frozen normalizer: the same input space
        b.obs_normalizer._mean.copy_(a.obs_normalizer._mean)
    mean = average_actor_states([_checkpoint(a, 10), _checkpoint(b, 20)])
    sa, sb = a.state_dict(), b.state_dict()
    for k in ("mlp.0.weight", "mlp.6.bias"):
        assert not torch.equal(sa[k], sb[k])
        torch.testing.assert_close(mean[k], (sa[k] + sb[k]) / 2)
    assert torch.equal(mean["obs_normalizer._mean"], sa["obs_normalizer._mean"])
    averaged, _ = build_models(dummy_observations(), ppo, 29)
    averaged.load_state_dict(mean)
    check_parity(averaged, export_actor(averaged, tmp_path / "mean.onnx", env_cfg=train_cli.TrainConfig().env))


def test_checkpoints_with_different_normalizers_or_layers_are_not_averaged():
    from g1runtime.train.checkpoint import average_actor_states

    ppo = train_cli.TrainConfig().ppo
    a, _ = build_models(dummy_observations(), ppo, 29)
    b, _ = build_models(dummy_observations(), ppo, 29)
    with torch.no_grad():
        b.obs_normalizer._mean.fill_(0.1)
    with pytest.raises(ValueError, match="normalize observations differently"):
        average_actor_states([_checkpoint(a, 10), _checkpoint(b, 20)])
    import dataclasses

    small, _ = build_models(dummy_observations(), dataclasses.replace(ppo, actor_hidden_dims=(64, 64)), 29)
    with pytest.raises(ValueError, match="another actor"):
        average_actor_states([_checkpoint(a, 10), _checkpoint(small, 20)])
    with pytest.raises(ValueError, match="no checkpoints"):
        average_actor_states([])
