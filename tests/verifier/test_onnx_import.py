"""ONNX networks in (issue 33 item 4): the same functions as onnx's own reference evaluator, one-line refusals."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from onnx.reference import ReferenceEvaluator
from torch import nn

from tests.verifier.onnx_files import chain, torch_export
from verifier import from_onnx
from verifier.cli.main import main
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate_build import ConversionError, OffsetError
from verifier.model.certificate_io import load_certificate
from verifier.model.onnx_import import read_onnx
from verifier.model.system_file import parse_system

SYSTEM = {"system": {"kind": "linear", "A": [[1, 0.1], [0.981, 1]], "B": [[0], [0.1]]},
          "region": {"lower": [-0.5, -0.5], "upper": [0.5, 0.5]}, "eps1": 0.01, "eps2": 0.01}
RNG = np.random.default_rng(0)
X = RNG.uniform(-0.5, 0.5, size=(200, 2))


def _reference(path: Path) -> np.ndarray:
    return ReferenceEvaluator(str(path)).run(None, {"x": X.astype(np.float32)})[0].astype(np.float64)


def _ours(path: Path, clamp_ok: bool = True) -> np.ndarray:
    plain = read_onnx(path, clamp_ok=clamp_ok)
    from verifier.model.certificate_build import controller_network

    return CompiledNetwork.from_model(controller_network(plain, fold=False))(X)


def test_matmul_add_leaky_relu_and_clip_as_onnx_computes_them(tmp_path):
    W1, b1, W2 = RNG.normal(size=(2, 8)), RNG.normal(size=8), RNG.normal(size=(8, 1))
    path = chain(tmp_path / "pi.onnx", 2, [
        ("MatMul", {"W": W1}), ("Add", {"b": b1, "bias_first": True}), ("LeakyRelu", {"attrs": {"alpha": 0.2}}),
        ("MatMul", {"W": W2}), ("Add", {"b": [0.3]}), ("Clip", {"min": -1.0, "max": 1.0})])
    plain = read_onnx(path)
    assert plain.negative_slope == pytest.approx(0.2) and plain.clamp is not None
    np.testing.assert_allclose(_ours(path), _reference(path), rtol=1e-5, atol=1e-5)


def test_gemm_attributes_and_an_old_clip(tmp_path):
    W1, b1, W2 = RNG.normal(size=(2, 6)), RNG.normal(size=6), RNG.normal(size=(1, 6))
    path = chain(tmp_path / "g.onnx", 2, [
        ("Gemm", {"W": W1, "b": b1, "attrs": {"transB": 0, "alpha": 0.5, "beta": 2.0}}), ("Relu", {}),
        ("Gemm", {"W": W2, "b": [0.1], "attrs": {"transB": 1}}), ("Clip", {"attrs": {"min": -0.5, "max": 0.25}})],
        opset=10)
    np.testing.assert_allclose(_ours(path), _reference(path), rtol=1e-5, atol=1e-5)


def test_torch_export_gives_the_same_certificate_as_from_torch(tmp_path):
    from verifier import from_torch

    torch.manual_seed(0)
    pi = nn.Sequential(nn.Linear(2, 16), nn.LeakyReLU(0.1), nn.Linear(16, 1), nn.Hardtanh(-20.0, 20.0))
    V = nn.Sequential(nn.Linear(2, 16, bias=False), nn.LeakyReLU(0.1), nn.Linear(16, 1, bias=False))
    via_torch = from_torch(V, pi, (SYSTEM["system"]["A"], SYSTEM["system"]["B"]),
                           (SYSTEM["region"]["lower"], SYSTEM["region"]["upper"]), 0.01, 0.01, fold_offset=True)
    system = parse_system(SYSTEM)
    cert = from_onnx(torch_export(V, 2, tmp_path / "V.onnx"), torch_export(pi, 2, tmp_path / "pi.onnx"), system,
                     fold_offset=True)
    assert cert.model_dump(exclude={"metadata"}) == via_torch.model_dump(exclude={"metadata"})
    with pytest.raises(OffsetError, match="not an equilibrium"):
        from_onnx(tmp_path / "V.onnx", tmp_path / "pi.onnx", system)


@pytest.mark.parametrize(("ops", "needle", "clamp_ok"), [
    ([("Gemm", {"W": np.ones((4, 2))}), ("Tanh", {}), ("Gemm", {"W": np.ones((1, 4))})],
     "node 1 'Tanh_1' (Tanh): unsupported operator; supported: Gemm, MatMul (+ Add), Relu, LeakyRelu, Clip", True),
    ([("Gemm", {"W": np.ones((4, 2))}), ("Relu", {}), ("Gemm", {"W": np.ones((1, 4))}),
      ("Clip", {"min": -1.0, "max": 1.0})], "node 3 'Clip_3' (Clip): V has no output clamp", False),
    ([("Gemm", {"W": np.ones((4, 2))}), ("Relu", {}), ("Gemm", {"W": np.ones((4, 4))}),
      ("LeakyRelu", {"attrs": {"alpha": 0.1}}), ("Gemm", {"W": np.ones((1, 4))})], "slopes [0.0, 0.1]", True),
    ([("Gemm", {"W": np.ones((4, 2))}), ("Relu", {})], "ends with an activation", True),
    ([("MatMul", {"W": np.ones((2, 2)), "extra_inputs": []}), ("Add", {"b": np.ones(2)}),
      ("Mul", {"extra_inputs": ["t1"]})], "node 2 'Mul_2' (Mul): unsupported operator", True),
])
def test_refusals_name_the_operator(tmp_path, ops, needle, clamp_ok):
    path = chain(tmp_path / "bad.onnx", 2, ops)
    with pytest.raises(ConversionError) as info:
        read_onnx(path, clamp_ok=clamp_ok)
    assert needle in str(info.value) and str(info.value).startswith("bad.onnx: ") and "\n" not in str(info.value)


def _cli(capsys, *args: str) -> SimpleNamespace:
    """``python -m verifier ARGS`` in this process (``verifier.cli.main.main``): returncode, stdout, stderr."""
    code = main(list(args))
    out = capsys.readouterr()
    return SimpleNamespace(returncode=code, stdout=out.out, stderr=out.err)


def test_the_from_onnx_command(tmp_path, capsys):
    T = np.array([[1.0, 0.0], [0.0, 1.0]])
    V = chain(tmp_path / "V.onnx", 2, [("MatMul", {"W": np.hstack([T, -T])}), ("Relu", {}),
                                      ("MatMul", {"W": np.ones((4, 1))})])
    pi = chain(tmp_path / "pi.onnx", 2, [("Gemm", {"W": [[-21.81, -7.0]], "b": [0.05]})])
    sys_path = tmp_path / "system.json"
    sys_path.write_text(json.dumps({**SYSTEM, "output_bounds": {"lower": [-20], "upper": [20]}}))
    out = tmp_path / "cert.json"
    args = ["from-onnx", "--controller", str(pi), "--lyapunov", str(V), "--system", str(sys_path), "--out", str(out)]
    r = _cli(capsys, *args)
    assert r.returncode == 2 and "not an equilibrium of the closed loop: pi(0) = 0.05" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
    r = _cli(capsys, *args, "--fold-offset")
    assert r.returncode == 0, r.stderr
    cert = load_certificate(out)
    assert cert.controller.output_bounds.upper == [20.0] and cert.controller.layers[0].bias == [0.0]
    bad = tmp_path / "bad_system.json"
    bad.write_text(json.dumps({**SYSTEM, "eps2": 1.5}))
    r = _cli(capsys, "from-onnx", "--controller", str(pi), "--lyapunov", str(V), "--system", str(bad),
             "--out", str(out))
    assert r.returncode == 2 and "eps2: Input should be less than 1" in r.stderr
    tanh = chain(tmp_path / "tanh.onnx", 2, [("Gemm", {"W": np.ones((4, 2))}), ("Tanh", {}),
                                             ("Gemm", {"W": np.ones((1, 4))})])
    r = _cli(capsys, "from-onnx", "--controller", str(tanh), "--lyapunov", str(V), "--system", str(sys_path),
             "--out", str(out))
    assert r.returncode == 2 and "tanh.onnx: node 1 'Tanh_1' (Tanh): unsupported operator" in r.stderr
    assert "Traceback" not in r.stderr


def test_without_the_onnx_package_from_onnx_exits_4_in_one_line(tmp_path, capsys, monkeypatch):
    import verifier.model.onnx_import as onnx_import

    def missing():
        raise onnx_import.OnnxMissingError("reading ONNX needs the onnx package: pip install -c requirements.lock "
                                           "'lyapcert[onnx]'")

    monkeypatch.setattr(onnx_import, "_onnx", missing)
    (tmp_path / "system.json").write_text(json.dumps(SYSTEM))
    r = _cli(capsys, "from-onnx", "--controller", "pi.onnx", "--lyapunov", "V.onnx", "--system",
             str(tmp_path / "system.json"), "--out", str(tmp_path / "c.json"))
    assert r.returncode == 4 and r.stderr.strip() == ("error: reading ONNX needs the onnx package: pip install -c "
                                                      "requirements.lock 'lyapcert[onnx]'")
