"""A certificate from ONNX networks: ``python -m verifier from-onnx`` and ``from verifier import from_onnx``.

The format of the field's verification tools (alpha-beta-CROWN, Marabou, NNV, VNN-COMP).  A network is a
chain from its one input ``(batch, n)`` to its one output: ``Gemm`` (``transA = 0``; ``transB``, ``alpha``,
``beta`` honoured) or ``MatMul`` with a constant weight, optionally followed by ``Add`` of a constant bias,
then ``Relu`` or ``LeakyRelu`` (one slope per network), and so on, ending in an affine layer or, for the
controller, a ``Clip`` (the output clamp; bounds as constant inputs, or attributes before opset 11).
Constants are initializers or ``Constant`` nodes; ``Identity`` is skipped.  Any other operator is refused
in one line naming it (``controller.onnx: node 2 'Tanh_1' (Tanh): unsupported operator; ...``).  The
``onnx`` package (the ``onnx`` extra) is imported on first use.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from verifier.model.certificate import Certificate
from verifier.model.certificate_build import ConversionError, OffsetError, PlainNetwork, assemble
from verifier.model.system_file import SystemFile

__all__ = ["ConversionError", "OffsetError", "from_onnx", "read_onnx"]

SUPPORTED = "Gemm, MatMul (+ Add), Relu, LeakyRelu, Clip (the controller's last), Identity"


class OnnxMissingError(RuntimeError):
    """The ``onnx`` package is not installed (an environment problem, not bad input)."""


def _onnx() -> Any:
    try:
        import onnx
    except ImportError:
        raise OnnxMissingError("reading ONNX needs the onnx package: pip install -c requirements.lock "
                               "'lyapcert[onnx]'") from None
    return onnx


class _Graph:
    """The constants and the chain walk of one ONNX graph (``name`` for messages)."""

    def __init__(self, model: Any, name: str):
        onnx = _onnx()
        from onnx import numpy_helper

        self.name, self.helper = name, onnx.helper
        graph = model.graph
        self.consts: dict[str, np.ndarray] = {t.name: numpy_helper.to_array(t).astype(np.float64)
                                              for t in graph.initializer}
        self.nodes = []
        for node in graph.node:
            if node.op_type == "Constant":
                value = next((a for a in node.attribute if a.name in ("value", "value_float", "value_floats")), None)
                if value is None:
                    raise self.fail(node, "a Constant without a numeric value")
                arr = (numpy_helper.to_array(value.t) if value.name == "value"
                       else np.asarray(self.helper.get_attribute_value(value)))
                self.consts[node.output[0]] = np.asarray(arr, dtype=np.float64)
            else:
                self.nodes.append(node)
        inputs = [i for i in graph.input if i.name not in self.consts]
        if len(inputs) != 1 or len(graph.output) != 1:
            raise ConversionError(f"{name}: expected one input and one output, got {len(inputs)} inputs and "
                                  f"{len(graph.output)} outputs")
        self.input, self.output = inputs[0].name, graph.output[0].name

    def fail(self, node: Any, why: str) -> ConversionError:
        k = self.nodes.index(node) if node in self.nodes else -1
        return ConversionError(f"{self.name}: node {k} {node.name!r} ({node.op_type}): {why}")

    def attr(self, node: Any, key: str, default: Any) -> Any:
        """An attribute's value; a float one (float32 in ONNX) as the shortest decimal that float32 rounds to
        it (``LeakyRelu(alpha=0.1)`` is 0.1, as torch's ``LeakyReLU(0.1)``, not 0.10000000149)."""
        for a in node.attribute:
            if a.name == key:
                value = self.helper.get_attribute_value(a)
                return float(str(np.float32(value))) if isinstance(value, float) else value
        return default

    def const(self, node: Any, index: int, what: str) -> np.ndarray:
        name = node.input[index] if index < len(node.input) else ""
        if name not in self.consts:
            raise self.fail(node, f"its {what} must be a constant (an initializer or a Constant node)")
        return self.consts[name]

    def data_input(self, node: Any, current: str) -> int:
        """The index of the input that carries the chain's value (``current``); refuses a branch."""
        hits = [i for i, name in enumerate(node.input) if name == current]
        if len(hits) != 1:
            raise self.fail(node, "not a chain: the network must be one path from its input to its output")
        return hits[0]


def _gemm(g: _Graph, node: Any, current: str) -> tuple[np.ndarray, np.ndarray | None]:
    if g.data_input(node, current) != 0 or g.attr(node, "transA", 0):
        raise g.fail(node, "the input must be Gemm's first operand, untransposed (transA = 0)")
    W = g.const(node, 1, "weight")
    W = W if g.attr(node, "transB", 0) else W.T
    W = float(g.attr(node, "alpha", 1.0)) * W
    b = None
    if len(node.input) > 2 and node.input[2]:
        b = float(g.attr(node, "beta", 1.0)) * np.broadcast_to(g.const(node, 2, "bias"), (W.shape[0],))
    return W, b


def read_onnx(path: str | Path, name: str | None = None, clamp_ok: bool = True) -> PlainNetwork:
    """An ONNX network file as arrays (module doc); raises ``ConversionError`` (one line) naming the first
    operator or structure that does not fit, ``OnnxMissingError`` without the onnx package."""
    onnx = _onnx()
    path = Path(path)
    name = name or path.name
    try:
        model = onnx.load(str(path))
    except FileNotFoundError:
        raise ConversionError(f"{path}: no such file") from None
    except Exception as exc:  # noqa: BLE001 - protobuf's errors vary; one line for the user
        raise ConversionError(f"{path}: not an ONNX model ({type(exc).__name__})") from None
    g = _Graph(model, name)
    layers: list[tuple[np.ndarray, np.ndarray | None]] = []
    slopes: set[float] = set()
    clamp = None
    current = g.input
    after_affine = False  # the last op was an affine one (an Add may still extend it)
    for node in g.nodes:
        op = node.op_type
        if op == "Identity":
            g.data_input(node, current)
        elif clamp is not None:
            raise g.fail(node, "nothing may follow the output Clip")
        elif op == "Gemm":
            layers.append(_gemm(g, node, current))
        elif op == "MatMul":
            if g.data_input(node, current) != 0:
                raise g.fail(node, "the input must be MatMul's first operand (x @ W)")
            layers.append((g.const(node, 1, "weight").T, None))
        elif op == "Add":
            if not after_affine:
                raise g.fail(node, "an Add must follow a Gemm or MatMul (a bias)")
            other = 1 - g.data_input(node, current)
            W, b = layers[-1]
            extra = np.broadcast_to(g.const(node, other, "bias"), (W.shape[0],))
            layers[-1] = (W, extra if b is None else b + extra)
        elif op in ("Relu", "LeakyRelu"):
            g.data_input(node, current)
            if not after_affine:
                raise g.fail(node, "an activation must follow an affine layer")
            slopes.add(float(g.attr(node, "alpha", 0.01)) if op == "LeakyRelu" else 0.0)
            if len(slopes) > 1:
                raise g.fail(node, f"slopes {sorted(slopes)} in one network; lyapcert/v1 has one activation "
                                   "per network")
        elif op == "Clip" and clamp_ok and after_affine:
            g.data_input(node, current)
            lo = g.const(node, 1, "min") if len(node.input) > 1 and node.input[1] else g.attr(node, "min", None)
            hi = g.const(node, 2, "max") if len(node.input) > 2 and node.input[2] else g.attr(node, "max", None)
            if lo is None or hi is None:
                raise g.fail(node, "an output clamp needs both min and max")
            width = layers[-1][0].shape[0]
            clamp = (np.broadcast_to(np.asarray(lo, dtype=np.float64), (width,)).copy(),
                     np.broadcast_to(np.asarray(hi, dtype=np.float64), (width,)).copy())
        elif op == "Clip":
            raise g.fail(node, "a Clip is supported only as the controller's last operator, after an affine layer"
                         if clamp_ok else "V has no output clamp in lyapcert/v1 (a Clip belongs to the controller)")
        else:
            raise g.fail(node, f"unsupported operator; supported: {SUPPORTED}")
        after_affine = op in ("Gemm", "MatMul", "Add") or (op == "Identity" and after_affine)
        current = node.output[0]
    if current != g.output:
        raise ConversionError(f"{name}: the chain of nodes does not end at the graph's output {g.output!r}")
    if not layers:
        raise ConversionError(f"{name}: has no affine layer (Gemm or MatMul)")
    if not after_affine and clamp is None:
        raise ConversionError(f"{name}: ends with an activation; the last operator must be affine"
                              + (" (or a Clip after it)" if clamp_ok else ""))
    slope = slopes.pop() if slopes else 0.0
    if not 0.0 <= slope < 1.0:
        raise ConversionError(f"{name}: LeakyRelu alpha {slope} is outside [0, 1), which lyapcert/v1 needs")
    return PlainNetwork(tuple(layers), slope, clamp)


def from_onnx(lyapunov: str | Path, controller: str | Path, system: SystemFile, *, fold_offset: bool = False,
              metadata: dict[str, Any] | None = None) -> Certificate:
    """The certificate of the ONNX networks V and pi for ``system`` (a ``verifier.model.system_file.SystemFile``:
    the system, box, margins and, if the controller has no ``Clip``, its ``output_bounds``).
    ``fold_offset`` as in ``verifier.from_torch`` (the certified controller is then ``pi(x) - pi(0)``)."""
    V = read_onnx(lyapunov, clamp_ok=False)
    pi = read_onnx(controller, clamp_ok=True)
    bounds = None if system.output_bounds is None else (system.output_bounds.lower, system.output_bounds.upper)
    return assemble(V, pi, system.system, system.region, system.eps1, system.eps2, fold=fold_offset,
                    metadata=metadata, output_bounds=bounds)
