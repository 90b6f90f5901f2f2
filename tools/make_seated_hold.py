#!/usr/bin/env python3
"""Build `policies/seated_hold.onnx`: an honest posture-hold policy. It always outputs zero action.

With `q_target = q_default + scale * a` and a = 0, the robot holds the seated default posture of
`policies/stay_seated_g1.toml`. It is a linear layer with all-zero weights over the paper's
96-dim observation, so it has the exact input/output contract of a seated-locomotion actor (and a
NaN in the observation still propagates to the action, where the safety layer catches it). It
does not move the chair; it is the default for dry runs, the stationary power comparison and the
"does not move" baseline of the evaluator. It carries mjlab-style metadata and embeds the spec.

The same construction holds any pose a spec names: `--spec policies/standing_hold.toml -o
policies/standing_hold.onnx` builds the standing hold of the stationary power comparison (the
name inside the ONNX is the spec file's stem; the paper's spec keeps `seated_hold`).

Run: `python tools/make_seated_hold.py [--spec SPEC.toml] [-o policies/seated_hold.onnx]`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from g1runtime.policy import POLICIES_DIR
from g1runtime.policy.export import attach_metadata, contract_metadata, save
from g1runtime.policy.spec import SpecFile, resolve

SPEC = POLICIES_DIR / "stay_seated_g1.toml"


SEATED_DOC = "Seated posture hold: always zero action (holds the seated default). Not a locomotion policy."


def build(spec_path: Path = SPEC, *, name: str = "seated_hold") -> onnx.ModelProto:
    """A zero-action actor for the spec at `spec_path`; `name` names the graph and the run path."""
    spec_text = spec_path.read_text()
    spec = resolve(
        metadata=None,
        spec=SpecFile.parse(spec_text, origin=str(spec_path)),
        onnx_input_width=96,
        onnx_output_width=29,
        origin=str(spec_path),
    )
    weights = numpy_helper.from_array(np.zeros((spec.obs_width, spec.n_actions), dtype=np.float32), "zero_gain")
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "zero_gain"], ["actions"], name="hold_default_posture")],
        name,
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, spec.obs_width])],
        [helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, spec.n_actions])],
        initializer=[weights],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)], producer_name="g1runtime")
    model.ir_version = 9
    model.doc_string = (
        SEATED_DOC
        if name == "seated_hold"
        else (
            f"Posture hold '{spec.name}': always zero action (holds the spec's default pose). Not a locomotion policy."
        )
    )
    return attach_metadata(model, contract_metadata(spec, spec_text, run_path=f"g1runtime/{name}"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--spec", type=Path, default=SPEC, help="policy spec TOML (default: the paper's seated spec)")
    parser.add_argument("-o", "--output", type=Path, default=POLICIES_DIR / "seated_hold.onnx")
    args = parser.parse_args()
    name = "seated_hold" if args.spec.resolve() == SPEC.resolve() else args.spec.stem
    save(build(args.spec, name=name), args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
