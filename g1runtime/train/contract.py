"""The actor's policy contract as the trainer uses it: loaded from the spec TOML, noise per column."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from g1runtime.policy.observations import TERMS, canonical_term
from g1runtime.policy.spec import PolicySpec, SpecFile, resolve

ACTOR_WIDTH = 96
"""The paper's actor observation width."""


def load_contract(spec_path) -> tuple[PolicySpec, str]:
    """(PolicySpec, spec TOML text) of the paper's 96-dim actor contract."""
    text = Path(spec_path).read_text()
    spec = resolve(
        metadata=None,
        spec=SpecFile.parse(text, origin=str(spec_path)),
        onnx_input_width=ACTOR_WIDTH,
        onnx_output_width=29,
        origin=str(spec_path),
    )
    return spec, text


def noise_amplitudes(spec: PolicySpec, cfg) -> np.ndarray:
    """(actor width,) ± amplitude of the uniform actor noise per column (Table III)."""
    per_term = {
        "base_ang_vel": cfg.ang_vel_radps,
        "projected_gravity": cfg.gravity,
        "joint_pos": cfg.joint_pos_rad,
        "joint_vel": cfg.joint_vel_radps,
    }
    cols = []
    for term in spec.terms:
        canonical = canonical_term(term.name)
        width = TERMS[canonical].size(spec.n_actions) * term.frames()
        cols.append(np.full(width, per_term.get(canonical, 0.0)))
    return np.concatenate(cols).astype(np.float32)
