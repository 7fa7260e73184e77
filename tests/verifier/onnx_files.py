"""Small ONNX files for the tests, built with ``onnx.helper`` (and torch's exporter where it is there)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def _const(name: str, value: np.ndarray) -> Any:
    return numpy_helper.from_array(np.asarray(value, dtype=np.float32), name)


def chain(path: Path, n_in: int, ops: list[tuple[str, dict[str, Any]]], opset: int = 17) -> Path:
    """A chain of nodes from input ``x`` (batch, n_in) to output ``y``; ``ops`` ``[(op_type, spec)]`` with
    spec keys ``W``/``b`` (Gemm: W (out, in) with transB=1, or MatMul: W (in, out); Add: b), ``attrs``,
    ``min``/``max`` (Clip's constant inputs), ``extra_inputs`` (names used as further inputs)."""
    nodes, inits = [], []
    current = "x"
    for k, (op, spec) in enumerate(ops):
        out = "y" if k == len(ops) - 1 else f"t{k}"
        inputs = [current]
        if op in ("Gemm", "MatMul"):
            inits.append(_const(f"W{k}", spec["W"]))
            inputs.append(f"W{k}")
            if op == "Gemm" and spec.get("b") is not None:
                inits.append(_const(f"b{k}", spec["b"]))
                inputs.append(f"b{k}")
        elif op == "Add":
            inits.append(_const(f"b{k}", spec["b"]))
            inputs = [f"b{k}", current] if spec.get("bias_first") else [current, f"b{k}"]
        elif op == "Clip" and "min" in spec:
            inits += [_const(f"lo{k}", spec["min"]), _const(f"hi{k}", spec["max"])]
            inputs += [f"lo{k}", f"hi{k}"]
        inputs += spec.get("extra_inputs", [])
        attrs = {"transB": 1, **spec.get("attrs", {})} if op == "Gemm" else spec.get("attrs", {})
        nodes.append(helper.make_node(op, inputs, [out], name=f"{op}_{k}", **attrs))
        current = out
    graph = helper.make_graph(nodes, "net", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", n_in])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["batch", None])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def torch_export(module: Any, n_in: int, path: Path) -> Path:
    """torch's own (TorchScript) exporter: a Sequential becomes Gemm / Relu / LeakyRelu / Clip nodes."""
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module.float(), (torch.zeros(1, n_in),), str(path), dynamo=False,
                          input_names=["x"], output_names=["y"], dynamic_axes={"x": {0: "batch"}, "y": {0: "batch"}})
    return path
