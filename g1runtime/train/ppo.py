"""The learner: rsl_rl's PPO with a once-per-iteration KL-adaptive learning rate, built for our env."""

from __future__ import annotations

import copy
import functools

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage

from g1runtime.train import symmetry as sym
from g1runtime.train.checkpoint import build_models
from g1runtime.train.config import TrainConfig


class IterationKlPPO(PPO):
    """rsl_rl PPO whose KL-adaptive learning rate moves once per iteration, within [lr_min, lr_max].

    rsl_rl adapts after every minibatch (×1.5 or ÷1.5, floor 1e-5); with small minibatches the KL
    estimate is noisy and the rate collapsed to the floor in an earlier run here. We run the
    epochs at a fixed rate, then measure KL(old ‖ new) on the whole rollout and adapt once. The
    observation normalizers are frozen during the epochs (so the KL compares like with like) and
    updated from the rollout afterwards, as rsl_rl does.
    """

    def __init__(self, *args, learning_rate_min: float, learning_rate_max: float, freeze_normalizer: bool = False,
                 mirrored_old_log_prob: bool = False, **kwargs) -> None:
        kwargs["schedule"] = "fixed"
        super().__init__(*args, **kwargs)
        self.freeze_normalizer = freeze_normalizer
        self._old_actor: torch.nn.Module | None = None
        """The actor as it was when the update began (for the mirrored samples' old log-probabilities)."""
        if self.symmetry is not None and mirrored_old_log_prob:
            self.symmetry.augment_batch = functools.partial(self._augment, self.symmetry.augment_batch)
        self.learning_rate_min = learning_rate_min
        self.learning_rate_max = learning_rate_max
        self.adaptive = self.desired_kl is not None
        self.last_kl = float("nan")

    def _augment(self, repeat_augment, batch, original_batch_size: int) -> None:
        """rsl_rl's augmentation, then each mirrored sample's old log-probability from the old actor
        (see `PpoConfig.mirrored_old_log_prob`)."""
        repeat_augment(batch, original_batch_size)
        if self._old_actor is None or batch.observations.batch_size[0] == original_batch_size:
            return
        with torch.no_grad():
            self._old_actor(batch.observations[original_batch_size:], stochastic_output=True)
            old = self._old_actor.get_output_log_prob(batch.actions[original_batch_size:])
        batch.old_actions_log_prob = torch.cat((batch.old_actions_log_prob[:original_batch_size], old.unsqueeze(-1)))

    def _normalizers(self) -> list[torch.nn.Module]:
        return [m.obs_normalizer for m in (self.actor, self.critic) if m.obs_normalization]

    def rollout_kl(self) -> float:
        """Mean KL(old ‖ current) over the stored rollout."""
        st = self.storage
        with torch.no_grad():
            obs = st.observations.flatten(0, 1)
            self.actor(obs, stochastic_output=True)
            new = self.actor.output_distribution_params
            old = tuple(p.flatten(0, 1) for p in st.distribution_params)
            return float(self.actor.get_kl_divergence(old, new).mean())

    def update(self, *, adapt_lr: bool = True) -> dict[str, float]:
        """rsl_rl's update, then the learning rate adapted to the rollout's KL (unless `adapt_lr` is
        False: in a critic warm-up the actor's step is discarded, so its KL must not starve the
        critic's rate — measured: value loss stuck at 0.30 for 40 iterations at the 1e-5 floor,
        0.19 → 0.05 in 25 at a fixed 1e-4)."""
        norms = self._normalizers()
        for n in norms:
            n.train(False)
        self._old_actor = copy.deepcopy(self.actor) if self.symmetry is not None else None
        try:
            losses = super().update()
        finally:
            self._old_actor = None
            for n in norms:
                n.train(True)
        self.last_kl = self.rollout_kl()
        if self.adaptive and adapt_lr:
            if self.last_kl > 2.0 * self.desired_kl:
                self.learning_rate = max(self.learning_rate_min, self.learning_rate / 1.5)
            elif self.last_kl < 0.5 * self.desired_kl:
                self.learning_rate = min(self.learning_rate_max, self.learning_rate * 1.5)
            for group in self.optimizer.param_groups:
                group["lr"] = self.learning_rate
        if not self.freeze_normalizer:
            obs = self.storage.observations.flatten(0, 1)
            self.actor.update_normalization(obs)
            self.critic.update_normalization(obs)
        losses["kl"] = self.last_kl
        return losses


def build_algorithm(env, cfg: TrainConfig) -> IterationKlPPO:
    obs = env.get_observations()
    ppo = cfg.ppo
    actor, critic = build_models(obs, ppo, env.num_actions)
    storage = RolloutStorage("rl", env.num_envs, cfg.num_steps_per_env, obs, [env.num_actions], "cpu")
    symmetry_cfg = None
    if ppo.symmetry:
        symmetry_cfg = {"env": env, "data_augmentation_func": sym.augment, "use_data_augmentation": True,
                        "use_mirror_loss": True, "mirror_loss_coeff": ppo.mirror_loss_coeff}
    return IterationKlPPO(
        actor, critic, storage, num_learning_epochs=ppo.num_learning_epochs, num_mini_batches=ppo.num_mini_batches,
        clip_param=ppo.clip_param, gamma=ppo.gamma, lam=ppo.lam, value_loss_coef=ppo.value_loss_coef,
        entropy_coef=ppo.entropy_coef, learning_rate=ppo.learning_rate, max_grad_norm=ppo.max_grad_norm,
        desired_kl=ppo.desired_kl, device="cpu", symmetry_cfg=symmetry_cfg,
        learning_rate_min=ppo.learning_rate_min, learning_rate_max=ppo.learning_rate_max,
        freeze_normalizer=ppo.freeze_normalizer, mirrored_old_log_prob=ppo.mirrored_old_log_prob,
    )


