"""mjlab's ONNX `metadata_props`: parse them, and write them (for policies this project exports).

mjlab (`rl/exporter_utils.py`) stores every value as a string: a list is comma-joined with numbers
formatted `{:.3f}`; a nested list (a [min, max] clip, a per-dimension scale) is joined with `;`;
booleans become numbers ("1.000"). Older exports (mjlab 0.1) carry only joint names, gains,
default pose, command names, observation names and action scale; PR mujocolab/mjlab#903 added
per-term scale/history/clip, first spelled `observation_term_clip` with `[-inf, inf]` values, later
`observation_terms_clip` with `-inf;inf`. Both forms are accepted, also mixed in one value (one
mjlab version writes plain scalars beside bracketed groups: `0.25,1.0,[2.0, 2.0, 0.25]`); the
newer keys are optional.

Which IMU feeds `base_ang_vel` / `projected_gravity` is not part of mjlab's metadata. An export
may say it with `angular_velocity_source` / `gravity_source` (our exports write them) or per term
with `observation_terms_sensor` (a sensor or site name per term, e.g. `imu_in_torso/gyro`);
`imu_sources` reads whichever is there, and the contract says loudly when neither is.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

_CLIP_KEYS = ("observation_terms_clip", "observation_term_clip")
_SCALE_KEYS = ("observation_terms_scale", "observation_term_scale")
_HISTORY_KEYS = ("observation_terms_history_length", "observation_term_history_length")
_SENSOR_KEYS = ("observation_terms_sensor", "observation_term_sensor")
IMU_KEYS = {"base_ang_vel": "angular_velocity_source", "projected_gravity": "gravity_source"}
"""Term → the metadata key that may name its IMU ("pelvis", "torso", "torso_from_pelvis")."""


@dataclass(frozen=True, kw_only=True)
class PolicyMetadata:
    """What an mjlab export says about itself. Joint vectors are in the export's joint order."""

    joint_names: tuple[str, ...]
    stiffness: np.ndarray | None = None
    damping: np.ndarray | None = None
    default_joint_pos: np.ndarray | None = None
    action_scale: np.ndarray | None = None
    observation_names: tuple[str, ...] = ()
    term_scales: tuple[float | tuple[float, ...], ...] | None = None
    term_clips: tuple[tuple[float, float], ...] | None = None
    term_history: tuple[int, ...] | None = None
    command_names: tuple[str, ...] = ()
    term_sensors: tuple[str, ...] | None = None
    """Per-term sensor/site names, where the export gives them."""
    run_path: str = ""
    raw: dict[str, str] | None = None

    def imu_source(self, term: str) -> str | None:
        """What the export says feeds `term` ("pelvis", "torso", …), or None if it does not say.

        An explicit key wins; otherwise a per-term sensor name containing "torso" or "pelvis".
        """
        explicit = (self.raw or {}).get(IMU_KEYS.get(term, ""), "").strip()
        if explicit:
            return explicit
        if self.term_sensors and term in self.observation_names:
            sensor = self.term_sensors[self.observation_names.index(term)].lower()
            for site in ("torso", "pelvis"):
                if site in sensor:
                    return site
        return None


class MetadataError(ValueError):
    """Metadata present but not parseable."""


def _number(text: str, key: str) -> float:
    t = text.strip().lower()
    if t in ("inf", "+inf", "infinity"):
        return math.inf
    if t in ("-inf", "-infinity"):
        return -math.inf
    try:
        return float(t)
    except ValueError:
        raise MetadataError(f"metadata '{key}': '{text}' is not a number") from None


def _numbers(value: str, key: str) -> np.ndarray:
    return np.array([_number(v, key) for v in value.split(",") if v.strip()], dtype=np.float64)


def _names(value: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in value.split(",") if v.strip())


def _per_term_groups(value: str, key: str = "") -> list[str]:
    """Split a per-term list at top-level commas: '[a, b],[c, d]' (older form), 'a;b,c;d' (newer
    form), or both mixed ('0.25,[2.0, 2.0, 0.25]'); a bracketed group is one term."""
    groups: list[str] = []
    current: list[str] = []
    depth = 0
    for ch in value:
        if ch == "[":
            depth += 1
            if depth > 1:
                raise MetadataError(f"metadata '{key}': nested brackets in {value!r}")
        elif ch == "]":
            depth -= 1
            if depth < 0:
                raise MetadataError(f"metadata '{key}': unbalanced ']' in {value!r}")
        if ch == "," and depth == 0:
            groups.append("".join(current))
            current = []
        else:
            current.append(ch)
    if depth != 0:
        raise MetadataError(f"metadata '{key}': unbalanced '[' in {value!r}")
    groups.append("".join(current))
    return [g.strip().strip("[]").strip() for g in groups if g.strip()]


def _clips(value: str, key: str) -> tuple[tuple[float, float], ...]:
    out = []
    for group in _per_term_groups(value, key):
        parts = [p for p in re.split(r"[;,]", group) if p.strip()]
        if len(parts) != 2:
            raise MetadataError(f"metadata '{key}': clip '{group}' is not a [min, max] pair")
        out.append((_number(parts[0], key), _number(parts[1], key)))
    return tuple(out)


def _scales(value: str, key: str) -> tuple[float | tuple[float, ...], ...]:
    out: list[float | tuple[float, ...]] = []
    for group in _per_term_groups(value, key):
        parts = [_number(p, key) for p in re.split(r"[;,]", group) if p.strip()]
        out.append(parts[0] if len(parts) == 1 else tuple(parts))
    return tuple(out)


def _first(props: dict[str, str], keys: tuple[str, ...]) -> tuple[str, str] | None:
    for key in keys:
        if key in props:
            return key, props[key]
    return None


def parse(props: dict[str, str]) -> PolicyMetadata | None:
    """PolicyMetadata of an ONNX model's custom metadata, or None if it has no mjlab keys."""
    if "joint_names" not in props:
        return None
    joint_names = _names(props["joint_names"])

    def joint_vector(key: str) -> np.ndarray | None:
        if key not in props:
            return None
        vec = _numbers(props[key], key)
        if vec.size == 1:  # a scalar applies to every joint (mjlab writes float scales this way)
            vec = np.full(len(joint_names), vec[0])
        if vec.size != len(joint_names):
            raise MetadataError(f"metadata '{key}' has {vec.size} values for {len(joint_names)} joint_names")
        return vec

    scales = _first(props, _SCALE_KEYS)
    clips = _first(props, _CLIP_KEYS)
    history = _first(props, _HISTORY_KEYS)
    sensors = _first(props, _SENSOR_KEYS)
    return PolicyMetadata(
        joint_names=joint_names,
        stiffness=joint_vector("joint_stiffness"),
        damping=joint_vector("joint_damping"),
        default_joint_pos=joint_vector("default_joint_pos"),
        action_scale=joint_vector("action_scale"),
        observation_names=_names(props.get("observation_names", "")),
        term_scales=_scales(scales[1], scales[0]) if scales else None,
        term_clips=_clips(clips[1], clips[0]) if clips else None,
        term_history=tuple(int(round(v)) for v in _numbers(history[1], history[0])) if history else None,
        command_names=_names(props.get("command_names", "")),
        term_sensors=_names(sensors[1]) if sensors else None,
        run_path=props.get("run_path", ""),
        raw=dict(props),
    )


def _fmt(values) -> str:
    # mjlab writes 3 decimals; 6 keep sim2sim parity exact and parse the same way.
    return ",".join(f"{float(v):.6g}" for v in values)


def render(
    *,
    joint_names: tuple[str, ...],
    stiffness: np.ndarray,
    damping: np.ndarray,
    default_joint_pos: np.ndarray,
    action_scale: np.ndarray,
    observation_names: tuple[str, ...],
    history_length: tuple[int, ...] | None = None,
    imu_sources: dict[str, str] | None = None,
    run_path: str = "local",
) -> dict[str, str]:
    """Metadata in mjlab 1.6's keys and separators (our exports load through the same path as mjlab's)."""
    n_terms = len(observation_names)
    history = history_length or (0,) * n_terms
    return {
        "run_path": run_path,
        "joint_names": ",".join(joint_names),
        "joint_stiffness": _fmt(stiffness),
        "joint_damping": _fmt(damping),
        "default_joint_pos": _fmt(default_joint_pos),
        "command_names": "twist",
        "observation_names": ",".join(observation_names),
        "observation_terms_scale": _fmt([1.0] * n_terms),
        "observation_terms_flatten_history_dim": _fmt([1.0] * n_terms),
        "observation_terms_history_length": _fmt(history),
        "observation_terms_clip": ",".join(["-inf;inf"] * n_terms),
        "action_scale": _fmt(action_scale),
        **{IMU_KEYS[t]: src for t, src in (imu_sources or {}).items() if t in IMU_KEYS},
    }
