"""Writing the policy contract into an ONNX file (used by tools/make_seated_hold.py and the trainer)."""

from __future__ import annotations

from pathlib import Path

from g1runtime.policy import EMBEDDED_SPEC_KEY
from g1runtime.policy.metadata import render
from g1runtime.policy.spec import PolicySpec


def contract_metadata(spec: PolicySpec, spec_toml_text: str | None, *, run_path: str = "local") -> dict[str, str]:
    """mjlab-style metadata for `spec`, plus the spec file's text so the ONNX is self-describing."""
    props = render(
        joint_names=spec.joint_names,
        stiffness=spec.kp_motor[spec.joint_index],
        damping=spec.kd_motor[spec.joint_index],
        default_joint_pos=spec.default_q,
        action_scale=spec.action_scale,
        observation_names=tuple(t.name for t in spec.terms),
        history_length=tuple(t.history_length for t in spec.terms),
        imu_sources={"base_ang_vel": spec.ang_vel_source.value, "projected_gravity": spec.gravity_source.value},
        run_path=run_path,
    )
    if spec_toml_text is not None:
        props[EMBEDDED_SPEC_KEY] = spec_toml_text
    return props


def attach_metadata(model, props: dict[str, str]):
    """Set `metadata_props` on an `onnx.ModelProto` (replacing keys that exist)."""
    existing = {p.key: p for p in model.metadata_props}
    for key, value in props.items():
        entry = existing.get(key) or model.metadata_props.add()
        entry.key, entry.value = key, value
    return model


def save(model, path: str | Path) -> None:
    import onnx

    onnx.checker.check_model(model)
    onnx.save(model, str(path))
