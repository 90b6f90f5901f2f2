"""Trained actor → ONNX with the observation normalizer baked in and the policy contract embedded.

    python -m g1runtime.train.export --run-dir runs/NAME [--checkpoint FILE ...] --output policies/seated.onnx

Several `--checkpoint` files export the mean of their actor weights (`checkpoint.average_actor_states`:
checkpoints of one run with a frozen observation normalizer, e.g. the last ten kept ones).

The graph is rsl_rl's export wrapper (normalizer → MLP → Gaussian mean): input `obs` [1, 96]
float32 → output `actions` [1, 29], opset 18, so the runtime feeds raw observations
(g1runtime.policy.onnx_policy). The metadata is mjlab's (via g1runtime.policy.export) plus the
spec TOML text, with the [command] ranges replaced by the ranges the policy was trained on, so
`g1run` clamps commands to what the policy knows. The written file is loaded back with
`g1runtime.policy.load_policy` and compared with the torch actor before this returns.
"""

from __future__ import annotations

import io
import logging
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from g1runtime.commandline.options import CliParser
from g1runtime.policy import load_policy
from g1runtime.policy.export import attach_metadata, contract_metadata, save
from g1runtime.train.compat import onnx_wrapper
from g1runtime.train.config import EnvConfig

log = logging.getLogger(__name__)

OPSET = 18
PARITY_ATOL = 1e-5
"""Largest |onnx − torch| accepted on the same observations."""


def trained_spec_text(spec_text: str, env_cfg: EnvConfig) -> str:
    """The contract's TOML with [command] ranges set to the trained ones (everything else verbatim)."""
    c = env_cfg.commands
    values = {
        "vx_range_mps": c.lin_vel_max_mps,
        "vy_range_mps": c.lin_vel_max_mps,
        "wz_range_radps": c.yaw_rate_max_radps,
    }
    out = spec_text
    for key, limit in values.items():
        line = f"{key} = [{-limit:g}, {limit:g}]"
        out, count = re.subn(rf"(?m)^{key}\s*=\s*\[[^\]]*\]", line, out)
        if count != 1:
            raise ValueError(f"spec text has {count} '{key}' lines; expected one in its [command] section")
    return out.replace("[command]\n", "[command]\n# Ranges this policy was trained on (g1runtime.train).\n", 1)


def export_actor(actor, path: str | Path, *, env_cfg: EnvConfig, run_path: str = "g1runtime/train") -> Path:
    """Write `actor` (rsl_rl MLPModel, obs width 96) to `path`; verify it loads and matches torch."""
    import onnx

    from g1runtime.policy.spec import SpecFile, resolve

    path = Path(path)
    spec_text = trained_spec_text(Path(env_cfg.spec_path).read_text(), env_cfg)
    wrapper = onnx_wrapper(actor)
    wrapper.to("cpu")
    wrapper.eval()
    width = int(wrapper.input_size)
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        # The TorchScript exporter is deprecated in torch >= 2.9 but gives the plain fixed-shape graph
        # mjlab ships (rsl_rl uses it too); the dynamo exporter needs onnxscript and renames nodes.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            wrapper,
            (torch.zeros(1, width),),
            buffer,  # type: ignore[arg-type]  # torch.onnx.export writes to a file object too
            export_params=True,
            opset_version=OPSET,
            input_names=["obs"],
            output_names=["actions"],
            dynamo=False,
        )
    model = onnx.load_from_string(buffer.getvalue())
    spec = resolve(
        metadata=None,
        spec=SpecFile.parse(spec_text, origin=str(env_cfg.spec_path)),
        onnx_input_width=width,
        onnx_output_width=29,
        origin=str(env_cfg.spec_path),
    )
    model.doc_string = "Seated locomotion on a caster chair (g1runtime.train, PPO); observation normalizer baked in."
    attach_metadata(model, contract_metadata(spec, spec_text, run_path=run_path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save(model, tmp)
    tmp.replace(path)
    check_parity(actor, path)
    return path


def check_parity(actor, path: Path, n: int = 16, seed: int = 0) -> float:
    """Max |onnx − torch| over `n` random observations; raises ValueError above PARITY_ATOL."""
    loaded = load_policy(path)
    rng = np.random.default_rng(seed)
    width = loaded.actor.input_width
    obs = rng.normal(size=(n, width)).astype(np.float32)
    wrapper = onnx_wrapper(actor).eval()
    with torch.no_grad():
        expected = wrapper(torch.from_numpy(obs)).numpy()
    got = np.stack([loaded.actor(o) for o in obs])
    err = float(np.max(np.abs(got - expected)))
    if err > PARITY_ATOL:
        raise ValueError(f"ONNX export of {path} differs from the torch actor by {err:.2e} (> {PARITY_ATOL})")
    return err


def main(argv: list[str] | None = None) -> int:
    from g1runtime.train.checkpoint import (
        CONFIG_FILE,
        LATEST_CHECKPOINT,
        average_actor_states,
        build_models,
        dummy_observations,
        load_checkpoint_file,
    )
    from g1runtime.train.config import TrainConfig, from_dict

    p = CliParser("python -m g1runtime.train.export", __doc__)
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument(
        "--checkpoint",
        type=Path,
        nargs="+",
        help="default: <run-dir>/checkpoint_latest.pt; several: the mean of their actor weights",
    )
    p.add_argument("--output", "-o", type=Path, required=True)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    import json

    cfg = from_dict(TrainConfig, json.loads((args.run_dir / CONFIG_FILE).read_text()))
    states = [load_checkpoint_file(path) for path in args.checkpoint or [args.run_dir / LATEST_CHECKPOINT]]
    try:
        weights = average_actor_states(states)
    except ValueError as exc:
        p.error(str(exc))
    state, iterations = max(states, key=lambda st: st["iteration"]), sorted(st["iteration"] for st in states)
    critic_width = state["critic_state_dict"]["obs_normalizer._mean"].shape[-1]
    actor, _ = build_models(dummy_observations(critic_width), cfg.ppo, 29)
    actor.load_state_dict(weights)
    n, first, last = len(iterations), iterations[0], iterations[-1]
    tag = f"it{first}" if n == 1 else f"mean{n}-it{first}-it{last}"
    export_actor(actor, args.output, env_cfg=cfg.env, run_path=f"{args.run_dir}@{tag}")
    what = f"iteration {first}" if n == 1 else f"the mean of {n} checkpoints, iterations {first}..{last}"
    print(f"exported {args.output} from {what} ({state['total_steps']} steps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
