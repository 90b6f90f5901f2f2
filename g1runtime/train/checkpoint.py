"""Checkpoint files and models built without an env: what the trainer and the exporter share.

The trainer (train.py) writes and resumes checkpoints; the exporter (export.py) reads them and the
trainer calls the exporter after each checkpoint. Both import this module, so neither imports the
other. `actor_state_from_onnx` turns a shipped policy (the exported graph: normalizer → MLP → mean)
back into an actor state dict, so a new stage can start from `policies/seated.onnx` when its
training checkpoint is gone.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from g1runtime.train.config import PpoConfig
from g1runtime.train.contract import ACTOR_WIDTH
from g1runtime.train.layout import PRIVILEGED_WIDTH

log = logging.getLogger(__name__)

CONFIG_FILE = "config.json"
LATEST_CHECKPOINT = "checkpoint_latest.pt"
OBS_GROUPS = {"actor": ["actor"], "critic": ["critic"]}
ONNX_NORMALIZER_COUNT = 1e7
"""Sample count given to a normalizer imported from ONNX (the graph does not carry one): large, so the
imported statistics move slowly, as they would after the millions of steps that produced them."""


def build_models(obs: TensorDict, ppo: PpoConfig, num_actions: int) -> tuple[MLPModel, MLPModel]:
    """(actor, critic): MLPs with empirical observation normalization; Gaussian actor (Table II)."""
    actor = MLPModel(
        obs,
        OBS_GROUPS,
        "actor",
        num_actions,
        hidden_dims=list(ppo.actor_hidden_dims),
        activation=ppo.activation,
        obs_normalization=True,
        distribution_cfg={"class_name": "GaussianDistribution", "init_std": ppo.init_noise_std, "std_type": "scalar"},
    )
    critic = MLPModel(
        obs,
        OBS_GROUPS,
        "critic",
        1,
        hidden_dims=list(ppo.critic_hidden_dims),
        activation=ppo.activation,
        obs_normalization=True,
    )
    return actor, critic


def dummy_observations(critic_width: int = ACTOR_WIDTH + PRIVILEGED_WIDTH) -> TensorDict:
    """A one-sample observation TensorDict with our group widths (to build models without an env)."""
    return TensorDict({"actor": torch.zeros(1, ACTOR_WIDTH), "critic": torch.zeros(1, critic_width)}, batch_size=[1])


def load_checkpoint_file(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise FileNotFoundError(f"checkpoint '{path}' does not exist; train first or pass --checkpoint") from None


NORMALIZER_PREFIX = "obs_normalizer."


def average_actor_states(states: list[dict]) -> dict[str, torch.Tensor]:
    """The mean of several checkpoints' actor weights (checkpoints of one run, late in training).

    Late PPO iterations move the policy by a noisy step each (KL ~0.01 per iteration here), so any
    one checkpoint is a draw around where the run is; the weight average of nearby checkpoints is
    that centre. Measured on stage H (g1eval, full range, n 200, seed 9137): the mean of iterations
    3200..3650 gave RMSE 0.211 / 0.266 / 0.177, single checkpoints 0.214-0.219 / 0.263-0.289 /
    0.183-0.185. Only a shared input space makes a mean meaningful: every checkpoint's observation
    normalizer must be identical (a frozen normalizer), else ValueError.
    """
    if not states:
        raise ValueError("average_actor_states: no checkpoints")
    first = states[0]["actor_state_dict"]
    for st in states[1:]:
        actor = st["actor_state_dict"]
        if actor.keys() != first.keys() or any(actor[k].shape != first[k].shape for k in first):
            raise ValueError(f"checkpoint of iteration {st['iteration']} has another actor (layers or sizes)")
        moved = [k for k in first if k.startswith(NORMALIZER_PREFIX) and not torch.equal(actor[k], first[k])]
        if moved:
            raise ValueError(
                f"checkpoints of iterations {states[0]['iteration']} and {st['iteration']} normalize observations "
                f"differently ({moved[0]}): their weights live in different input spaces and cannot be averaged "
                "(average only checkpoints trained with a frozen normalizer)"
            )
    return {
        k: v
        if not v.is_floating_point()
        else sum(st["actor_state_dict"][k].double() for st in states).div(len(states)).to(v.dtype)
        for k, v in first.items()
    }


def actor_state_from_onnx(path: Path, actor: MLPModel) -> dict[str, torch.Tensor]:
    """`actor`'s state dict with the MLP and normalizer of the exported policy at `path`.

    The export graph is Sub(mean) → Div(std + eps) → Gemm/Elu…; the Div constant is read back as
    std + eps. The action std is not in the graph: `actor`'s own (its init_noise_std) is kept.
    Raises ValueError when the graph's layers do not fit `actor`.
    """
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    tensors = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    div = next((n for n in model.graph.node if n.op_type == "Div"), None)
    if div is None or div.input[1] not in tensors or "obs_normalizer._mean" not in tensors:
        raise ValueError(
            f"{path} has no observation normalizer (Sub/Div) in its graph; expected a g1runtime.train "
            "export (normalizer → MLP → mean)"
        )
    state = {k: v.clone() for k, v in actor.state_dict().items()}
    eps = float(actor.obs_normalizer.eps)
    std = tensors[div.input[1]].astype(np.float32) - eps
    mean = tensors["obs_normalizer._mean"].astype(np.float32)
    imported = {"obs_normalizer._mean": mean, "obs_normalizer._std": std, "obs_normalizer._var": std * std}
    imported.update({k: v for k, v in tensors.items() if k.startswith("mlp.")})
    for key, value in imported.items():
        if key not in state or tuple(state[key].shape) != tuple(value.shape):
            want = None if key not in state else tuple(state[key].shape)
            raise ValueError(
                f"{path}: layer '{key}' has shape {tuple(value.shape)}, the actor expects {want}; "
                "build the actor with the hidden sizes the policy was trained with"
            )
        state[key] = torch.from_numpy(np.array(value, dtype=np.float32, copy=True))
    missing = [k for k in state if k.startswith("mlp.") and k not in imported]
    if missing:
        raise ValueError(f"{path} lacks the actor layers {missing}")
    state["obs_normalizer.count"] = torch.tensor(ONNX_NORMALIZER_COUNT, dtype=state["obs_normalizer.count"].dtype)
    log.info(
        "actor imported from %s (%d MLP tensors and the normalizer)", path, sum(k.startswith("mlp.") for k in imported)
    )
    return state


def set_action_std(actor: MLPModel, std: float) -> None:
    """Set a Gaussian actor's action std on every joint (scalar or log parameterisation)."""
    dist = actor.distribution
    with torch.no_grad():
        if hasattr(dist, "std_param"):
            dist.std_param.fill_(std)
        else:
            dist.log_std_param.fill_(math.log(std))
