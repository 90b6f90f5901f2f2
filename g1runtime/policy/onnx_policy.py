"""Running an actor exported to ONNX (mjlab / rsl_rl convention: input `obs` [1, N] → `actions` [1, n]).

The observation normaliser of an mjlab export is baked into the graph, so the runtime feeds raw
observations and never normalises again. One intra-op thread and sequential execution: the actor
is a small MLP, and a thread pool only adds jitter to a 50 Hz loop.

`bind()` gives the hot path's form: input and output bound once to preallocated arrays
(ONNX Runtime's IOBinding), so a tick writes the observation in place and reads the action in
place, with no feed dict, no output list and no new arrays (~3.5 µs instead of ~7 µs per call).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnxruntime as ort

from g1runtime.policy.shipped import missing_hint
from g1runtime.policy.spec import PolicyError


def _static_width(shape, what: str, origin: str) -> int:
    if len(shape) != 2:
        raise PolicyError(f"'{origin}': {what} has shape {shape}; expected [1, N]")
    batch, width = shape
    if isinstance(batch, int) and batch != 1:
        raise PolicyError(f"'{origin}': {what} batch dimension is {batch}; expected 1 or dynamic")
    if not isinstance(width, int):
        raise PolicyError(f"'{origin}': {what} width is dynamic ({width}); the contract needs a fixed width")
    return width


class OnnxPolicy:
    """A loaded ONNX actor: `policy(obs)` → raw action (n,) float32."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        origin = str(self.path)
        if not self.path.is_file():
            raise PolicyError(f"policy file '{origin}' does not exist{missing_hint(self.path)}")
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(origin, sess_options=options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises several private exception types
            raise PolicyError(f"'{origin}' is not a loadable ONNX model: {exc}") from exc
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        if len(inputs) != 1:
            names = [i.name for i in inputs]
            raise PolicyError(
                f"'{origin}' has inputs {names}; expected one observation input "
                "(recurrent or multi-input policies are not supported)"
            )
        self.input_name = inputs[0].name
        self.output_name = "actions" if any(o.name == "actions" for o in outputs) else outputs[0].name
        for tensor in (inputs[0], next(o for o in outputs if o.name == self.output_name)):
            if tensor.type != "tensor(float)":
                raise PolicyError(f"'{origin}': {tensor.name} is {tensor.type}; expected tensor(float)")
        self.input_width = _static_width(inputs[0].shape, f"input '{self.input_name}'", origin)
        self.output_width = _static_width(
            next(o for o in outputs if o.name == self.output_name).shape, f"output '{self.output_name}'", origin
        )
        self._input = np.zeros((1, self.input_width), dtype=np.float32)
        self.metadata_props: dict[str, str] = dict(self._session.get_modelmeta().custom_metadata_map)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Raw action (output_width,) float32 for one observation (input_width,)."""
        self._input[0] = obs
        return self._session.run([self.output_name], {self.input_name: self._input})[0][0]

    def bind(self) -> BoundPolicy:
        """The same actor with its input and output bound to fixed arrays (see `BoundPolicy`)."""
        return BoundPolicy(self._session, self.input_name, self.output_name, self.input_width, self.output_width)

    def check_runs(self) -> None:
        """One inference on a zero observation: the graph must run and give finite actions."""
        try:
            out = self(np.zeros(self.input_width, dtype=np.float32))
        except Exception as exc:
            raise PolicyError(f"'{self.path}' failed to run: {exc}") from exc
        if out.shape != (self.output_width,) or not np.all(np.isfinite(out)):
            raise PolicyError(f"'{self.path}' gave a non-finite or mis-shaped action on a zero observation")


class BoundPolicy:
    """An ONNX actor bound to one input and one output array: write `obs`, `run()`, read `action`.

    `obs` (input_width,) and `action` (output_width,) float32 are views of the bound buffers and
    keep their identity for the life of the object; `run()` computes the same numbers as
    `OnnxPolicy.__call__` (tested).
    """

    def __init__(self, session: ort.InferenceSession, input_name: str, output_name: str, n_in: int, n_out: int):
        self._input = np.zeros((1, n_in), dtype=np.float32)
        self._output = np.zeros((1, n_out), dtype=np.float32)
        self._session = session
        self._binding = session.io_binding()
        self._binding.bind_cpu_input(input_name, self._input)
        self._binding.bind_output(output_name, "cpu", 0, np.float32, self._output.shape, self._output.ctypes.data)
        self.obs = self._input[0]
        self.action = self._output[0]
        # The C++ session's own call: the Python wrapper adds graph-capture bookkeeping (for WebGPU)
        # that a CPU session never uses, ~2 µs a tick. The public call where the internals differ.
        inner, bound = getattr(session, "_sess", None), getattr(self._binding, "_iobinding", None)
        self._run: Callable[..., object] = session.run_with_iobinding
        self._args: tuple[object, ...] = (self._binding,)
        if inner is not None and bound is not None and hasattr(inner, "run_with_iobinding"):
            self._run, self._args = inner.run_with_iobinding, (bound, None)

    def run(self) -> np.ndarray:
        """Run on `obs`; returns `action` (the bound output, overwritten by the next run)."""
        self._run(*self._args)
        return self.action
