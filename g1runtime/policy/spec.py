"""The policy contract: everything the runtime must know about a policy before its first command.

A `PolicySpec` is resolved from the ONNX model's mjlab metadata and/or a spec file (TOML, see
`policies/stay_seated_g1.toml`), then validated as a whole: joint names against the G1 table
(mapped by name, never by position), gains and default pose against the joint limits, term names
against what a real G1 can provide, and the term widths against the model's input width. Any
mismatch raises `PolicyError` with what is wrong and what to do; nothing is ever sent on a guess.

Why this module is long: the contract is resolved from two sources (metadata, spec file) and
checked as a whole, and every rule keeps its error message beside it; the pieces that stand alone
live beside it (metadata, observations, command_ranges).
"""

from __future__ import annotations

import logging
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_msgs import g1_joints as gj
from g1runtime.policy.command_ranges import CommandRanges
from g1runtime.policy.metadata import PolicyMetadata
from g1runtime.policy.observations import ImuSource, TermSpec, canonical_term, observation_width

log = logging.getLogger(__name__)

MAX_KP = 500.0
"""Sanity bound on any stiffness a spec may ask for (N·m/rad); the G1's own examples use ≤ 300."""
MAX_KD = 50.0
"""Sanity bound on any damping (N·m·s/rad)."""
GAIN_WARN_RTOL = 0.01
"""Metadata gains more than 1 % away from mjlab's G1 actuator model are reported."""
AGREE_ATOL = 1.5e-3
"""Metadata rounds to 3 decimals: spec and metadata agree within this."""
DEFAULT_MAX_ABS_ACTION = 6.0
"""`[policy] max_abs_action` when a spec does not set it: a raw action beyond this is a fault
(DAMPING). The shipped seated policy peaks at |a| = 2.44 (p99.9 2.20) over 34 g1eval rollouts
(checks, 20 random full-range commands, direction/speed; 31 204 policy steps), the hold policies
at 0; a runaway (constant |a| of 50–99 threw the mirror over in 9–11 ticks) is far above it."""
MAX_ABS_ACTION_CEILING = 100.0
"""No spec may allow more: at 100 the action scale puts any joint far beyond its range."""


class PolicyError(ValueError):
    """The policy or its spec is unusable; the message says what and what to do."""


@dataclass(frozen=True, kw_only=True)
class PolicySpec:
    """A validated policy contract. Vectors named `*_motor` are (29,) in motor order."""

    name: str
    joint_names: tuple[str, ...]
    """Policy joint order (the action and joint-observation order)."""
    joint_index: np.ndarray
    """(n,) motor index of each policy joint."""
    default_q_motor: np.ndarray
    """Seated default posture, rad; joints outside the policy are held here."""
    kp_motor: np.ndarray
    kd_motor: np.ndarray
    action_scale: np.ndarray
    """(n,) rad per unit action, policy order."""
    terms: tuple[TermSpec, ...]
    obs_width: int
    control_period_s: float
    ang_vel_source: ImuSource
    gravity_source: ImuSource
    commands: CommandRanges
    max_abs_action: float = DEFAULT_MAX_ABS_ACTION
    """A raw action element beyond ± this is a fault (the policy has run away)."""
    sources: tuple[str, ...] = field(default=())
    """Where the values came from, e.g. ('metadata', 'spec:policies/x.toml')."""
    imu_origin: str = "spec"
    """Where the IMU choice came from: "spec", "metadata", "--imu-source" or "assumed"."""

    @property
    def n_actions(self) -> int:
        return len(self.joint_names)

    @property
    def default_q(self) -> np.ndarray:
        """(n,) default pose in policy order."""
        return self.default_q_motor[self.joint_index]

    def motor_targets(self, action: np.ndarray, blend: float = 1.0) -> np.ndarray:
        """(29,) targets, rad, motor order, before safety: the default plus blend × scale × (n,) action."""
        target = self.default_q_motor.copy()
        target[self.joint_index] += blend * self.action_scale * action
        return target

    @property
    def needs_torso_imu(self) -> bool:
        names = {canonical_term(t.name) for t in self.terms}
        return ("base_ang_vel" in names and self.ang_vel_source is ImuSource.TORSO) or (
            "projected_gravity" in names and self.gravity_source is ImuSource.TORSO
        )


@dataclass(frozen=True, kw_only=True)
class SpecFile:
    """The raw content of a spec TOML (every field optional)."""

    path: Path
    data: dict

    @classmethod
    def load(cls, path: str | Path) -> SpecFile:
        try:
            text = Path(path).read_text()
        except FileNotFoundError:
            raise PolicyError(f"spec file '{path}' does not exist") from None
        return cls.parse(text, origin=str(path))

    @classmethod
    def parse(cls, text: str, *, origin: str) -> SpecFile:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise PolicyError(f"spec file '{origin}' is not valid TOML: {exc}") from exc
        unknown = set(data) - {"policy", "observation", "command", "joints"}
        if unknown:
            raise PolicyError(f"spec file '{origin}': unknown section(s) {sorted(unknown)}")
        return cls(path=Path(origin), data=data)

    def get(self, section: str, key: str, default=None):
        return self.data.get(section, {}).get(key, default)


def _joint_table(table: dict, names: tuple[str, ...], what: str, default: float | None) -> np.ndarray:
    """Per-joint values from a {name-or-regex: value} table (full match, each key must match)."""
    values = np.full(len(names), np.nan if default is None else default)
    matched_by: dict[str, str] = {}
    for pattern, value in table.items():
        try:
            regex = re.compile(pattern)
        except re.error as exc:
            raise PolicyError(f"[joints.{what}]: '{pattern}' is not a valid regular expression ({exc})") from exc
        hits = [i for i, n in enumerate(names) if regex.fullmatch(n)]
        if not hits:
            raise PolicyError(f"[joints.{what}]: '{pattern}' matches no joint; joint names look like '{names[0]}'")
        for i in hits:
            if names[i] in matched_by and values[i] != float(value):
                raise PolicyError(
                    f"[joints.{what}]: '{names[i]}' is matched by both '{matched_by[names[i]]}' and '{pattern}'"
                )
            matched_by[names[i]] = pattern
            values[i] = float(value)
    if default is None and np.isnan(values).any():
        missing = [n for n, v in zip(names, values) if np.isnan(v)]
        raise PolicyError(f"[joints.{what}] gives no value for {missing}")
    return values


def _mjlab_model(what: str, index: np.ndarray) -> np.ndarray:
    table = {"stiffness": gj.KP_MJLAB, "damping": gj.KD_MJLAB, "action_scale": gj.ACTION_SCALE_MJLAB}[what]
    return table[index]


def _joint_values(spec: SpecFile, what: str, names: tuple[str, ...], index: np.ndarray) -> np.ndarray | None:
    raw = spec.get("joints", what)
    if raw is None:
        return None
    if raw == "mjlab" and what != "default_pos":
        return _mjlab_model(what, index)
    if isinstance(raw, dict):
        return _joint_table(raw, names, what, 0.0 if what == "default_pos" else None)
    if isinstance(raw, list):
        if len(raw) != len(names):
            raise PolicyError(f"[joints] {what}: {len(raw)} values for {len(names)} joints")
        return np.array(raw, dtype=np.float64)
    raise PolicyError(f'[joints] {what} must be "mjlab", a list, or a table by joint name; got {raw!r}')


def _pair(spec: SpecFile, key: str, default: tuple[float, float]) -> tuple[float, float]:
    raw = spec.get("command", key, list(default))
    if not (isinstance(raw, list) and len(raw) == 2 and raw[0] < raw[1]):
        raise PolicyError(f"[command] {key} must be [min, max] with min < max; got {raw!r}")
    return float(raw[0]), float(raw[1])


def _check_agree(name: str, from_meta: np.ndarray, from_spec: np.ndarray | None, joint_names) -> None:
    if from_spec is None:
        return
    bad = np.abs(from_meta - from_spec) > AGREE_ATOL + 1e-3 * np.abs(from_spec)
    if bad.any():
        diffs = ", ".join(
            f"{joint_names[i]}: metadata {from_meta[i]:.4f} vs spec {from_spec[i]:.4f}" for i in np.flatnonzero(bad)[:4]
        )
        raise PolicyError(f"{name} in the ONNX metadata and the spec file disagree ({diffs}); fix one of them")


def _check_against_actuator_model(metadata: PolicyMetadata, index: np.ndarray) -> None:
    """An unreleased mjlab main exported gains in actuator order: catch a permutation, report a deviation."""
    for what, values in (("stiffness", metadata.stiffness), ("damping", metadata.damping)):
        if values is None:
            continue
        model = _mjlab_model(what, index)
        off = np.abs(values - model) > GAIN_WARN_RTOL * model + AGREE_ATOL
        if not off.any():
            continue
        if np.allclose(np.sort(values), np.sort(model), rtol=GAIN_WARN_RTOL, atol=AGREE_ATOL):
            raise PolicyError(
                f"metadata joint_{what} holds mjlab's G1 values but permuted relative to joint_names "
                "(gains in actuator order, as exports from an unreleased mjlab main wrote them; released "
                "mjlab versions write them in joint order); re-export with a released mjlab or give "
                "the gains in a spec file"
            )
        names = [metadata.joint_names[i] for i in np.flatnonzero(off)[:4]]
        log.warning("metadata joint_%s differs from mjlab's G1 actuator model by > 1%% for %s", what, names)


def resolve(
    *,
    metadata: PolicyMetadata | None,
    spec: SpecFile | None,
    onnx_input_width: int,
    onnx_output_width: int,
    origin: str,
    imu_override: ImuSource | None = None,
) -> PolicySpec:
    """Merge metadata and spec file into a validated PolicySpec (see module docstring)."""
    if metadata is None and spec is None:
        raise PolicyError(
            f"'{origin}' has no mjlab metadata and no spec file; pass --spec "
            "policies/stay_seated_g1.toml (or put a .toml with the same name beside the .onnx)"
        )
    spec = spec or SpecFile(path=Path("<none>"), data={})
    sources = tuple(s for s in ("metadata" if metadata else "", f"spec:{spec.path}" if spec.data else "") if s)

    # Joint names and motor mapping.
    spec_names = spec.get("joints", "names")
    if spec_names == "g1_29dof":
        spec_names = list(gj.JOINT_NAMES)
    if metadata is not None:
        joint_names = metadata.joint_names
        if spec_names is not None and tuple(spec_names) != joint_names:
            raise PolicyError("joint_names in the ONNX metadata and [joints] names in the spec file differ")
    elif spec_names is not None:
        joint_names = tuple(spec_names)
    else:
        raise PolicyError(f"spec file '{spec.path}' has no [joints] names and the ONNX has no metadata")
    try:
        index = gj.indices_by_name(joint_names)
    except ValueError as exc:
        raise PolicyError(f"policy joint names: {exc}") from exc
    n = len(joint_names)
    if onnx_output_width != n:
        raise PolicyError(f"the ONNX outputs {onnx_output_width} actions but the policy names {n} joints")

    # Per-joint vectors: metadata first, the spec fills gaps and must agree where both exist.
    vectors: dict[str, np.ndarray] = {}
    for key, meta_value in (
        ("stiffness", metadata.stiffness if metadata else None),
        ("damping", metadata.damping if metadata else None),
        ("default_pos", metadata.default_joint_pos if metadata else None),
        ("action_scale", metadata.action_scale if metadata else None),
    ):
        spec_value = _joint_values(spec, key, joint_names, index)
        if meta_value is not None:
            _check_agree(key, meta_value, spec_value, joint_names)
            vectors[key] = meta_value
        elif spec_value is not None:
            vectors[key] = spec_value
        else:
            raise PolicyError(
                f"no {key} for the policy joints: neither ONNX metadata nor [joints] {key} in a spec file"
            )
    if metadata is not None:
        _check_against_actuator_model(metadata, index)

    kp, kd, scale, q0 = vectors["stiffness"], vectors["damping"], vectors["action_scale"], vectors["default_pos"]
    for name, vec, lo, hi in (
        ("stiffness", kp, 0.0, MAX_KP),
        ("damping", kd, 0.0, MAX_KD),
        ("action_scale", scale, 0.0, 2.0),
    ):
        bad = ~np.isfinite(vec) | (vec < lo) | (vec > hi)
        if bad.any():
            raise PolicyError(f"{name} out of [{lo}, {hi}] for {[joint_names[i] for i in np.flatnonzero(bad)]}")
    outside = (q0 < gj.LOWER_RAD[index]) | (q0 > gj.UPPER_RAD[index])
    if outside.any():
        raise PolicyError(
            f"default pose outside the joint limits for {[joint_names[i] for i in np.flatnonzero(outside)]}"
        )

    # Joints the policy does not drive are held at the spec's default pose with the spec's gains.
    default_q_motor = np.zeros(gj.NUM_JOINTS)
    kp_motor, kd_motor = gj.KP_MJLAB.copy(), gj.KD_MJLAB.copy()
    held = np.setdiff1d(np.arange(gj.NUM_JOINTS), index)
    if held.size:
        all_names = gj.JOINT_NAMES
        default_q_motor[:] = _joint_table(spec.get("joints", "default_pos", {}) or {}, all_names, "default_pos", 0.0)
        log.info("joints not driven by the policy are held at the default pose: %s", [all_names[i] for i in held])
    default_q_motor[index], kp_motor[index], kd_motor[index] = q0, kp, kd

    # Observation terms.
    term_names = tuple(metadata.observation_names) if metadata and metadata.observation_names else None
    spec_terms = spec.get("observation", "terms")
    if term_names is None:
        if spec_terms is None:
            raise PolicyError("no observation term names: neither metadata observation_names nor [observation] terms")
        term_names = tuple(spec_terms)
    elif spec_terms is not None and tuple(spec_terms) != term_names:
        raise PolicyError(f"observation terms differ: metadata {list(term_names)} vs spec {list(spec_terms)}")
    problems = []
    for t in term_names:
        try:
            canonical_term(t)
        except ValueError as exc:
            problems.append(str(exc))
    if problems:
        raise PolicyError(
            f"{len(problems)} of {len(term_names)} observation terms cannot be built: " + "; ".join(problems)
        )
    k = len(term_names)
    scales = (metadata.term_scales if metadata else None) or spec.get("observation", "scale") or [1.0] * k
    clips = (metadata.term_clips if metadata else None) or spec.get("observation", "clip") or [(-np.inf, np.inf)] * k
    history = (metadata.term_history if metadata else None) or spec.get("observation", "history_length") or [0] * k
    for label, seq in (("scales", scales), ("clips", clips), ("history lengths", history)):
        if len(seq) != k:
            raise PolicyError(f"{len(seq)} observation {label} for {k} terms")
    terms = tuple(
        TermSpec(name=t, scale=_term_scale(s), clip=(float(c[0]), float(c[1])), history_length=int(h))
        for t, s, c, h in zip(term_names, scales, clips, history)
    )
    width = observation_width(terms, n)
    if width != onnx_input_width:
        sizes = ", ".join(f"{t.name}" for t in terms)
        raise PolicyError(
            f"the observation terms ({sizes}) make {width} values for {n} joints, but the ONNX input is "
            f"{onnx_input_width} wide; the policy expects a different observation layout"
        )

    (ang_src, grav_src), imu_origin = _imu_sources(spec, metadata, term_names, imu_override)
    period = float(spec.get("policy", "control_period_s", 0.02))
    if not 0.001 <= period <= 0.1:
        raise PolicyError(f"[policy] control_period_s {period} is outside [0.001, 0.1] s")
    max_abs_action = spec.get("policy", "max_abs_action", DEFAULT_MAX_ABS_ACTION)
    if (
        isinstance(max_abs_action, bool)
        or not isinstance(max_abs_action, (int, float))
        or not (0.0 < max_abs_action <= MAX_ABS_ACTION_CEILING)
    ):
        raise PolicyError(
            f"[policy] max_abs_action {max_abs_action!r} must be a number in (0, {MAX_ABS_ACTION_CEILING:g}]; "
            f"omit it for the default {DEFAULT_MAX_ABS_ACTION:g}"
        )
    commands = CommandRanges(
        vx_mps=_pair(spec, "vx_range_mps", (-1.0, 1.0)),
        vy_mps=_pair(spec, "vy_range_mps", (-1.0, 1.0)),
        wz_radps=_pair(spec, "wz_range_radps", (-0.5, 0.5)),
    )
    if not spec.data:
        log.warning(
            "no spec file beside the policy: using defaults for what mjlab metadata lacks (50 Hz, "
            "commands vx/vy ±1 m/s, wz ±0.5 rad/s)"
        )
    return PolicySpec(
        name=str(spec.get("policy", "name", Path(origin).stem)),
        joint_names=joint_names,
        joint_index=index,
        default_q_motor=default_q_motor,
        kp_motor=kp_motor,
        kd_motor=kd_motor,
        action_scale=scale,
        terms=terms,
        obs_width=width,
        control_period_s=period,
        ang_vel_source=ang_src,
        gravity_source=grav_src,
        commands=commands,
        max_abs_action=float(max_abs_action),
        sources=sources,
        imu_origin=imu_origin,
    )


def _term_scale(value: Any) -> float | tuple[float, ...]:
    """A term's scale from metadata or TOML: one number, or one per dimension."""
    if isinstance(value, (int, float, np.number)):
        return float(value)
    return tuple(float(v) for v in value)


IMU_TERMS = {"base_ang_vel": "angular_velocity_source", "projected_gravity": "gravity_source"}


def _imu_source(value: str, where: str) -> ImuSource:
    try:
        return ImuSource(value)
    except ValueError:
        raise PolicyError(
            f"{where}: IMU source must be one of {', '.join(s.value for s in ImuSource)} (got {value!r})"
        ) from None


def _same_imu(a: ImuSource, b: ImuSource) -> bool:
    """torso and torso_from_pelvis are the same physical quantity (one measured, one computed)."""
    torso = {ImuSource.TORSO, ImuSource.TORSO_FROM_PELVIS}
    return a is b or (a in torso and b in torso)


def _imu_sources(
    spec: SpecFile, metadata: PolicyMetadata | None, term_names: tuple[str, ...], override: ImuSource | None
) -> tuple[tuple[ImuSource, ImuSource], str]:
    """Which IMU feeds base_ang_vel and projected_gravity, and where that choice came from.

    The spec file wins, then the metadata; where neither says, the pelvis is used (mjlab's root
    body for gravity; its stock gyro site for angular velocity — that one *loudly*: a policy
    trained on the torso IMU reads a different signal on the pelvis). `override` (`--imu-source`)
    replaces the angular-velocity source; it may swap torso for torso_from_pelvis (same quantity)
    or settle an assumed choice, never contradict a stated one.
    """
    chosen, origins, assumed = [], set(), []
    canonical = {canonical_term(t): t for t in term_names}
    for term, key in IMU_TERMS.items():
        from_spec = spec.get("policy", key)
        from_meta = metadata.imu_source(canonical.get(term, term)) if metadata is not None else None
        if from_spec is not None:
            src = _imu_source(str(from_spec), f"[policy] {key}")
            if from_meta is not None and not _same_imu(_imu_source(from_meta, f"metadata {key}"), src):
                raise PolicyError(
                    f"[policy] {key} = {src.value!r} in the spec file but the ONNX metadata says "
                    f"{from_meta!r}; fix one of them"
                )
            origins.add("spec")
        elif from_meta is not None:
            src = _imu_source(from_meta, f"metadata {key}")
            origins.add("metadata")
        else:
            # mjlab's projected_gravity is always the root body's (the pelvis); which gyro feeds
            # base_ang_vel is the choice that differs between G1 policies (the paper's reads the torso).
            src = ImuSource.PELVIS
            if term == "base_ang_vel" and term in canonical:
                assumed.append(term)
        chosen.append(src)
    origin = "spec" if origins == {"spec"} or not origins else "+".join(sorted(origins))
    if override is not None:
        stated = chosen[0] if "base_ang_vel" not in assumed else None
        if stated is not None and not _same_imu(stated, override):
            raise PolicyError(
                f"--imu-source {override.value} contradicts the policy's contract, which says "
                f"base_ang_vel reads the {stated.value} IMU; only torso ↔ torso_from_pelvis may be swapped"
            )
        log.warning(
            "--imu-source %s: base_ang_vel is read from %s (the contract said %s)",
            override.value,
            override.value,
            stated.value if stated else "nothing",
        )
        chosen[0] = override
        if override is not ImuSource.PELVIS and chosen[1] is ImuSource.TORSO:
            chosen[1] = override
        assumed = [t for t in assumed if t != "base_ang_vel"]
        origin = "--imu-source"
    if assumed:
        log.warning(
            "the policy's contract does not say which IMU feeds %s: ASSUMING the pelvis IMU (mjlab's stock "
            "gyro at imu_in_pelvis). A policy trained on the torso IMU (as the paper's seated actor is) reads a "
            "different signal this way: pass --imu-source torso|torso_from_pelvis|pelvis or set [policy] "
            "angular_velocity_source in a spec file",
            " and ".join(assumed),
        )
        origin = "assumed"
    return (chosen[0], chosen[1]), origin
