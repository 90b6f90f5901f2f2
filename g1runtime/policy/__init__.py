"""Loading a policy: the ONNX actor plus its validated contract (`PolicySpec`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from g1runtime.policy import metadata as _metadata
from g1runtime.policy.observations import ImuSource
from g1runtime.policy.onnx_policy import OnnxPolicy
from g1runtime.policy.shipped import policies_dir
from g1runtime.policy.spec import CommandRanges, PolicyError, PolicySpec, SpecFile, resolve

__all__ = ["CommandRanges", "LoadedPolicy", "OnnxPolicy", "PolicyError", "PolicySpec", "load_policy"]

POLICIES_DIR = policies_dir()
"""The shipped policies (g1runtime.policy.shipped: the checkout's policies/ or $G1RUNTIME_POLICIES)."""
DEFAULT_POLICY = POLICIES_DIR / "seated_hold.onnx"


@dataclass(frozen=True)
class LoadedPolicy:
    actor: OnnxPolicy
    spec: PolicySpec


EMBEDDED_SPEC_KEY = "g1runtime_spec_toml"
"""Metadata key under which our exports carry their spec file's text (the contract travels along)."""


def spec_file_path(onnx_path: str | Path, spec_path: str | Path | None) -> Path | None:
    """The spec file that applies: the one given, else `<name>.toml` beside the ONNX, else None."""
    if spec_path is not None:
        return Path(spec_path)
    sidecar = Path(onnx_path).with_suffix(".toml")
    return sidecar if sidecar.is_file() else None


def find_spec(onnx_path: Path, spec_path: str | Path | None, props: dict[str, str]) -> SpecFile | None:
    """The spec: the file given, else `<name>.toml` beside the ONNX, else the one embedded in it."""
    path = spec_file_path(onnx_path, spec_path)
    if path is not None:
        return SpecFile.load(path)
    if EMBEDDED_SPEC_KEY in props:
        return SpecFile.parse(props[EMBEDDED_SPEC_KEY], origin=f"{onnx_path}#{EMBEDDED_SPEC_KEY}")
    return None


def load_policy(
    onnx_path: str | Path, spec_path: str | Path | None = None, *, imu_source: ImuSource | None = None
) -> LoadedPolicy:
    """Load and validate; raises PolicyError on anything that does not fit (nothing is sent)."""
    actor = OnnxPolicy(onnx_path)
    try:
        meta = _metadata.parse(actor.metadata_props)
    except _metadata.MetadataError as exc:
        raise PolicyError(f"'{onnx_path}': {exc}") from exc
    spec = resolve(
        metadata=meta,
        spec=find_spec(Path(onnx_path), spec_path, actor.metadata_props),
        onnx_input_width=actor.input_width,
        onnx_output_width=actor.output_width,
        origin=str(onnx_path),
        imu_override=imu_source,
    )
    actor.check_runs()
    return LoadedPolicy(actor=actor, spec=spec)
