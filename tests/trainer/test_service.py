"""Against a real server on loopback (``api.testing.serve``): a short run yields a checkpoint the verifier
accepts; the CLI's exit codes and outputs."""

from __future__ import annotations

import json

import pytest

from trainer.cli.main import main
from verifier.model.certificate_io import load_certificate

TINY = [
    "--vehicles",
    "1",
    "--box",
    "0.5",
    "--episodes",
    "6",
    "--inner-steps",
    "10",
    "--train-epochs",
    "2",
    "--initial-scale",
    "0.5",
    "--growth",
    "2",
    "--time-limit",
    "20",
    "--quiet",
    "--retries",
    "2",
]


@pytest.fixture(scope="module")
def server_url():
    testing = pytest.importorskip("api.testing")
    with testing.serve({"workers": 1, "max_time_limit_s": 30}) as url:
        yield url


@pytest.mark.slow
def test_short_run_against_the_service_is_certified(server_url, tmp_path):
    out = tmp_path / "run"
    assert main(["--verifier-url", server_url, "--out", str(out), *TINY]) == 0
    cert = load_certificate(out / "checkpoint.json")
    assert cert.metadata["verified"] is True and cert.metadata["trainer"]["oracle"] == "http"
    assert cert.metadata["trainer"]["command"].startswith("python -m trainer --verifier-url")
    # the verifier re-checks it on its own, as CI does
    from verifier.cli.main import main as verifier_main

    assert verifier_main(["verify", str(out / "checkpoint.json")]) == 0


@pytest.mark.slow
def test_cli_no_verify_and_resume(tmp_path):
    out = tmp_path / "run"
    assert main(["--no-verify", "--out", str(out), *TINY[:-2], "--episodes", "2"]) == 0
    assert len((out / "history.csv").read_text().splitlines()) == 3
    assert main(["--no-verify", "--resume", "--out", str(out), "--episodes", "3", "--quiet"]) == 0
    lines = (out / "history.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in lines[1:]] == ["1", "2", "3"]
    assert json.loads((out / "checkpoint.json").read_text())["metadata"]["verified"] is False


def test_cli_rejects_a_bad_box(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--vehicles", "2", "--box", "1,2,3", "--quiet"]) == 2
    assert "--box needs 1 or 4" in capsys.readouterr().err
