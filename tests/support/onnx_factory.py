"""Builds small real ONNX actors for tests (linear layers, optional NaN after N calls)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from firmware_msgs import g1_joints as gj
from g1runtime.policy.metadata import render

SEATED_DEFAULT = {
    "left_hip_pitch_joint": -1.57,
    "right_hip_pitch_joint": -1.57,
    "left_knee_joint": 1.45,
    "right_knee_joint": 1.45,
    "left_ankle_pitch_joint": 0.1,
    "right_ankle_pitch_joint": 0.1,
    "left_shoulder_pitch_joint": 0.2,
    "right_shoulder_pitch_joint": 0.2,
    "left_shoulder_roll_joint": 0.35,
    "right_shoulder_roll_joint": -0.35,
    "left_elbow_joint": 1.28,
    "right_elbow_joint": 1.28,
}

TERMS_96 = ("base_ang_vel", "projected_gravity", "joint_pos", "joint_vel", "actions", "command")


def linear_actor(
    path: Path,
    *,
    in_width: int = 96,
    out_width: int = 29,
    weights: np.ndarray | None = None,
    bias: np.ndarray | None = None,
    metadata: dict[str, str] | None = None,
    input_name: str = "obs",
    sqrt_of_negative: bool = False,
) -> Path:
    """actions = obs @ W + b (or sqrt(−obs @ W) + b: NaN as soon as obs @ W > 0), saved to `path`."""
    w = np.zeros((in_width, out_width), np.float32) if weights is None else weights.astype(np.float32)
    b = np.zeros(out_width, np.float32) if bias is None else bias.astype(np.float32)
    nodes = [helper.make_node("MatMul", [input_name, "W"], ["xw"])]
    if sqrt_of_negative:
        nodes += [helper.make_node("Neg", ["xw"], ["neg"]), helper.make_node("Sqrt", ["neg"], ["root"])]
    nodes.append(helper.make_node("Add", ["root" if sqrt_of_negative else "xw", "b"], ["actions"]))
    graph = helper.make_graph(
        nodes,
        "actor",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, [1, in_width])],
        [helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, out_width])],
        initializer=[numpy_helper.from_array(w, "W"), numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    for key, value in (metadata or {}).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))
    return path


def mjlab_metadata(
    joint_names: tuple[str, ...] = gj.JOINT_NAMES, terms: tuple[str, ...] = TERMS_96, **overrides
) -> dict[str, str]:
    """Metadata as an mjlab 1.6 export of a seated policy would carry (3 decimals)."""
    idx = gj.indices_by_name(joint_names)
    default = np.array([SEATED_DEFAULT.get(n, 0.0) for n in joint_names])
    props = render(
        joint_names=joint_names,
        stiffness=gj.KP_MJLAB[idx],
        damping=gj.KD_MJLAB[idx],
        default_joint_pos=default,
        action_scale=gj.ACTION_SCALE_MJLAB[idx],
        observation_names=terms,
    )
    for key in ("joint_stiffness", "joint_damping", "default_joint_pos", "action_scale"):
        props[key] = ",".join(f"{float(v):.3f}" for v in props[key].split(","))  # mjlab's rounding
    props.update(overrides)
    return props
