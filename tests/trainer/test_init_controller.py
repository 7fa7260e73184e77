"""``--init-controller FILE``: the controller starts from a committed certificate's, exactly, and a file
that does not fit the run's architecture is a one-line error (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from trainer.cli.flags import config_from_args
from trainer.cli.main import build_parser, main
from trainer.model.models import build
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate_io import load_certificate

ROOT = Path(__file__).resolve().parents[2]
PERF_N1 = ROOT / "checkpoints" / "perf_n1.json"
RUN = ["--vehicles", "2", "--box", "0.5", "--init-gains", "1.2", "8", "--u-max", "5", "--mirrored-controller"]


def _networks(argv: list[str]):
    cfg = config_from_args(build_parser().parse_args(["--out", "x", *argv]))
    torch.manual_seed(0)
    return build(cfg)


@pytest.mark.slow
def test_the_controller_is_the_files_exactly():
    pi = _networks([*RUN, "--init-controller", str(PERF_N1)]).pi
    reference = CompiledNetwork.from_model(load_certificate(PERF_N1).controller)
    X = np.random.default_rng(0).uniform([-2.0, -5.0], [2.0, 5.0], size=(5000, 2))
    with torch.no_grad():
        ours = pi(torch.as_tensor(X)).numpy()
    np.testing.assert_allclose(ours, reference(X)[:, 0], rtol=1e-12, atol=1e-12)
    for (W, _), (W_file, _) in zip(pi.arrays(), load_certificate(PERF_N1).controller.arrays(), strict=True):
        np.testing.assert_array_equal(W, W_file)  # the weights themselves, bit for bit
    start = _networks(RUN).pi  # without the flag: the linear start, a different function
    with torch.no_grad():
        assert not np.allclose(start(torch.as_tensor(X)).numpy(), ours)


def _mismatched(tmp_path: Path, change) -> Path:
    doc = json.loads(PERF_N1.read_text())
    change(doc["controller"])
    path = tmp_path / "other.json"
    path.write_text(json.dumps(doc))
    return path


def _drop_pair(ctl: dict) -> None:
    ctl["layers"][0]["weight"][4] = [0.5, 0.5]  # neuron 4 no longer mirrors neuron 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--hidden", "16"], "layer shapes"),
        (["--u-max", "3"], "clamp"),
        (["--negative-slope", "0.2"], "slope"),
    ],
)
def test_a_controller_of_another_architecture_is_exit_2(tmp_path, capsys, argv, message):
    run = [a for a in RUN if a not in ("--u-max", "5")] if "--u-max" in argv else RUN
    code = main(["--out", str(tmp_path / "run"), *run, *argv, "--init-controller", str(PERF_N1), "--quiet",
                 "--episodes", "1"])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err


def test_a_missing_file_or_a_broken_pair_is_exit_2(tmp_path, capsys):
    out = str(tmp_path / "run")
    assert main(["--out", out, *RUN, "--init-controller", str(tmp_path / "none.json"), "--quiet"]) == 2
    assert "no such file" in capsys.readouterr().err
    broken = _mismatched(tmp_path, _drop_pair)
    assert main(["--out", out, *RUN, "--init-controller", str(broken), "--quiet"]) == 2
    assert "mirrored pairs" in capsys.readouterr().err
