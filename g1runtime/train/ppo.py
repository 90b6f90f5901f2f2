"""The learner: rsl_rl's PPO with a once-per-iteration KL-adaptive learning rate, built for our env."""

from __future__ import annotations

import functools
import math

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from g1runtime.train import symmetry as sym
from g1runtime.train.checkpoint import build_models
from g1runtime.train.config import TrainConfig

ACTOR_OBS = "actor"
COMMAND_WIDTH = 3
"""The velocity command is the actor observation's last term (the paper's layout, stay_seated_g1.toml),
noise-free: a zero command reads exactly zero."""


class IterationKlPPO(PPO):
    """rsl_rl PPO whose KL-adaptive learning rate moves once per iteration, within [lr_min, lr_max].

    rsl_rl adapts after every minibatch (×1.5 or ÷1.5, floor 1e-5); with small minibatches the KL
    estimate is noisy and the rate collapsed to the floor in an earlier run here. We run the
    epochs at a fixed rate, then measure KL(old ‖ new) on the whole rollout and adapt once. The
    observation normalizers are frozen during the epochs (so the KL compares like with like) and
    updated from the rollout afterwards, as rsl_rl does.
    """

    def __init__(
        self,
        *args,
        learning_rate_min: float,
        learning_rate_max: float,
        freeze_normalizer: bool = False,
        mirrored_old_log_prob: bool = False,
        single_pass_mirror_loss: bool = False,
        still_mean_steps: int = 0,
        **kwargs,
    ) -> None:
        kwargs["schedule"] = "fixed"
        super().__init__(*args, **kwargs)
        self.freeze_normalizer = freeze_normalizer
        self.mirrored_old_log_prob = self.symmetry is not None and mirrored_old_log_prob
        self._carrying = False
        """True while the storage's distribution params carry the mirrored samples' old log-probabilities."""
        if self.mirrored_old_log_prob:
            self.symmetry.augment_batch = functools.partial(self._augment, self.symmetry.augment_batch)
        if self.symmetry is not None and self.symmetry.use_data_augmentation and single_pass_mirror_loss:
            self.symmetry.compute_loss = self._mirror_loss
        self.learning_rate: float = float(self.learning_rate)  # rsl_rl's attribute, declared for the checker
        self.learning_rate_min = learning_rate_min
        self.learning_rate_max = learning_rate_max
        self.adaptive = self.desired_kl is not None
        self.last_kl = float("nan")
        self.still_mean_steps = still_mean_steps
        self._still_optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.learning_rate)
        """Its own Adam (actor only): extra steps of the PPO optimizer would also move the critic along
        its momentum. Its moments are not checkpointed: a resume starts them afresh."""

    def _augment(self, repeat_augment, batch, original_batch_size: int) -> None:
        """rsl_rl's augmentation, then each mirrored sample's old log-probability (see
        `PpoConfig.mirrored_old_log_prob`), computed once per update by `_carry_mirrored_old_log_prob`
        and sliced into this minibatch by rsl_rl's own generator as an extra distribution parameter."""
        if not self._carrying:
            repeat_augment(batch, original_batch_size)
            return
        *params, mirrored = batch.old_distribution_params
        batch.old_distribution_params = tuple(params)
        repeat_augment(batch, original_batch_size)
        batch.old_actions_log_prob = torch.cat((batch.old_actions_log_prob[:original_batch_size], mirrored))

    def _carry_mirrored_old_log_prob(self) -> tuple[torch.Tensor, ...]:
        """Before the first step of an update the actor is the old actor: give every stored sample's
        mirror image its log-probability under it (one forward over the rollout, instead of one per
        minibatch and epoch), appended to the storage's distribution params so that the minibatch
        generator slices it with the rest. Returns the params to restore."""
        st = self.storage
        saved = st.distribution_params
        t, b = st.actions.shape[:2]
        obs = st.observations.flatten(0, 1)
        with torch.no_grad():
            m_obs, m_act = self.symmetry.data_augmentation_func(
                env=self.symmetry.env, obs=obs, actions=st.actions.flatten(0, 1)
            )
            n = t * b
            self.actor(m_obs[n:], stochastic_output=True)
            lp = self.actor.get_output_log_prob(m_act[n:])
        st.distribution_params = (*saved, lp.reshape(t, b, 1))
        self._carrying = True
        return saved

    def _mirror_loss(self, actor: torch.nn.Module, batch, original_batch_size: int) -> torch.Tensor:
        """rsl_rl's mirror loss, MSE(μ(mirror(o)), mirror(μ(o)).detach()), from the means of the
        update's own forward over the augmented batch instead of a second actor pass over it: the
        same loss and gradient (the normalizers are frozen during the epochs), one actor forward and
        backward of 2 × minibatch fewer — a third of the update's arithmetic."""
        n = original_batch_size
        mean: torch.Tensor = actor.output_mean  # type: ignore[assignment]  # rsl_rl sets it in its forward
        if mean.shape[0] != 2 * n:
            raise RuntimeError(f"mirror loss: actor output holds {mean.shape[0]} rows, expected the augmented {2 * n}")
        _, mirrored = self.symmetry.data_augmentation_func(env=self.symmetry.env, obs=None, actions=mean[:n])
        loss = torch.nn.functional.mse_loss(mean[n:], mirrored.detach()[n:])
        return loss if self.symmetry.use_mirror_loss else loss.detach()

    def _normalizers(self) -> list[torch.nn.Module]:
        return [m.obs_normalizer for m in (self.actor, self.critic) if m.obs_normalization]

    def zero_command_pairs(self) -> tuple[TensorDict, TensorDict] | None:
        """The rollout's consecutive observations (o_t, o_t+1) of one env, both under a zero command
        and not split by a reset (None: there are none)."""
        st = self.storage
        obs = st.observations
        command = obs[ACTOR_OBS][..., -COMMAND_WIDTH:]
        zero = (command.abs() < 1e-6).all(dim=-1)  # (T, B)
        pair = zero[:-1] & zero[1:] & (st.dones[:-1, :, 0] == 0)
        if not bool(pair.any()):
            return None
        t, b = torch.nonzero(pair, as_tuple=True)
        return obs[t, b], obs[t + 1, b]

    def still_mean_loss(self, pairs: tuple[TensorDict, TensorDict]) -> torch.Tensor:
        """Mean over the pairs of |μ(o_t) − μ(o_t+1)|² (summed over the actions)."""
        now, after = pairs
        return torch.square(self.actor(now) - self.actor(after)).sum(dim=-1).mean()

    def _still_mean_update(self) -> float:
        """`still_mean_steps` Adam steps on `still_mean_loss`; the loss before them (nan: nothing to do)."""
        pairs = self.zero_command_pairs() if self.still_mean_steps > 0 else None
        if pairs is None:
            return float("nan")
        for group in self._still_optimizer.param_groups:
            group["lr"] = self.learning_rate
        first = float("nan")
        for k in range(self.still_mean_steps):
            loss = self.still_mean_loss(pairs)
            if k == 0:
                first = float(loss.detach())
            self._still_optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            self._still_optimizer.step()
        return first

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
        saved = self._carry_mirrored_old_log_prob() if self.mirrored_old_log_prob else None
        try:
            losses = super().update()
        finally:
            if saved is not None:
                self.storage.distribution_params = saved
                self._carrying = False
            still = self._still_mean_update()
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
        if not math.isnan(still):
            losses["still_mean"] = still
        return losses


def build_algorithm(env, cfg: TrainConfig) -> IterationKlPPO:
    obs = env.get_observations()
    ppo = cfg.ppo
    actor, critic = build_models(obs, ppo, env.num_actions)
    storage = RolloutStorage("rl", env.num_envs, cfg.num_steps_per_env, obs, [env.num_actions], "cpu")
    symmetry_cfg = None
    if ppo.symmetry:
        symmetry_cfg = {
            "env": env,
            "data_augmentation_func": sym.augment,
            "use_data_augmentation": True,
            "use_mirror_loss": True,
            "mirror_loss_coeff": ppo.mirror_loss_coeff,
        }
    return IterationKlPPO(
        actor,
        critic,
        storage,
        num_learning_epochs=ppo.num_learning_epochs,
        num_mini_batches=ppo.num_mini_batches,
        clip_param=ppo.clip_param,
        gamma=ppo.gamma,
        lam=ppo.lam,
        value_loss_coef=ppo.value_loss_coef,
        entropy_coef=ppo.entropy_coef,
        learning_rate=ppo.learning_rate,
        max_grad_norm=ppo.max_grad_norm,
        desired_kl=ppo.desired_kl,
        device="cpu",
        symmetry_cfg=symmetry_cfg,
        learning_rate_min=ppo.learning_rate_min,
        learning_rate_max=ppo.learning_rate_max,
        freeze_normalizer=ppo.freeze_normalizer,
        mirrored_old_log_prob=ppo.mirrored_old_log_prob,
        single_pass_mirror_loss=ppo.single_pass_mirror_loss,
        still_mean_steps=ppo.still_mean_steps,
    )
