"""The worked example of docs/own_system.md (issue 33 item 6): the pendulum built in torch gets the same
verdict through ``from_torch``, through ONNX (``python -m verifier from-onnx``) and on the CLI; the service's
half is ``tests/api/test_own_system.py``."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path
from types import ModuleType

import pytest

from verifier.cli.main import main
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import load_certificate

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "pendulum.py"
DOC = ROOT / "docs" / "own_system.md"


def example() -> ModuleType:
    spec = importlib.util.spec_from_file_location("pendulum_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_example(out: Path, eps2: float) -> int:
    """The example's three steps into ``out``; its exit code (0: verified through from_torch)."""
    return example().main([str(out), "--eps2", str(eps2)])


@pytest.mark.parametrize(("eps2", "verdict"), [(0.01, 0), (0.35, 1)])
def test_from_torch_onnx_and_the_cli_give_one_verdict(tmp_path, capsys, eps2, verdict):
    """eps2 0.01 holds (the closed loop contracts ||T x||_1 by 0.7); 0.35 does not (1 - 0.35 < 0.7)."""
    assert run_example(tmp_path, eps2) == verdict
    onnx_cert = tmp_path / "cert_onnx.json"
    assert main(["from-onnx", "--controller", str(tmp_path / "pi.onnx"), "--lyapunov", str(tmp_path / "V.onnx"),
                 "--system", str(tmp_path / "system.json"), "--out", str(onnx_cert), "--fold-offset"]) == 0
    via_torch, via_onnx = load_certificate(tmp_path / "cert_torch.json"), load_certificate(onnx_cert)
    assert via_torch.model_dump(exclude={"metadata"}) == via_onnx.model_dump(exclude={"metadata"})
    capsys.readouterr()
    reports = []
    for path in (tmp_path / "cert_torch.json", onnx_cert):
        assert main(["verify", str(path), "--json", "--quiet"]) == verdict
        reports.append(json.loads(capsys.readouterr().out))
    assert [r["verified"] for r in reports] == [verdict == 0] * 2
    statuses = [{k: c["status"] for k, c in r["conditions"].items()} for r in reports]
    assert statuses[0] == statuses[1]
    if verdict:  # the counterexample, re-evaluated in float64 outside the solver, violates the claim
        x = reports[1]["conditions"]["decrease"]["counterexample"]
        assert Problem.from_certificate(via_onnx).decrease_violation(x)[0] > 0


def test_the_docs_code_is_the_examples_code():
    """Every line of the doc's Python blocks appears in examples/pendulum.py (the doc cannot drift)."""
    script = {line.strip() for line in EXAMPLE.read_text().splitlines()}
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert blocks
    missing = [line for block in blocks for line in block.splitlines()
               if line.strip() and not line.strip().startswith("#") and line.strip() not in script]
    assert not missing, missing
