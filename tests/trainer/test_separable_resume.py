"""The separable form's ``--no-verify``, ``--resume`` and progress lines (issue 13, "The trainer").

Independent evidence: the sampled checks are compared with numpy evaluations of the certificate written
and with a MILP proof (sampling never contradicts it); an interrupted and resumed run is compared with an
uninterrupted one bit for bit (networks, Adam's state, D, both RNGs)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from trainer import separable as separable_mod
from trainer.cli import main as cli
from trainer.cli.main import main
from trainer.config import LossConfig, NetworkConfig, OracleConfig, SeparableConfig, TrainConfig, uniform_box
from trainer.forms.separable_form import SeparableForm
from trainer.forms.separable_state import FORM
from trainer.run.loop import Trainer
from trainer.run.oracle import VerifierAnswer
from trainer.run.state import STATE_FILE
from trainer.separable import build, sampled_parts
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import load_certificate
from verifier.options import VerifyOptions
from verifier.strategies.compositional.milps import pair_values
from verifier.verify import verify_certificate

TINY = ["--lyapunov-form", "separable", "--vehicles", "5", "--box", "0.3", "--init-gains", "1.2", "8", "--u-max",
        "5", "--eps2", "0.005", "--inner-steps", "3", "--hidden", "4", "--lyapunov-hidden", "4", "--supply-hidden",
        "4", "--sampled-checks", "256", "--neighbourhood", "4"]
"""A tiny separable run; ``--decay 0.95`` is above what the modal start allows (0.866), so the pair
checks fail, D fills and the networks move."""


def _config(**top) -> TrainConfig:
    lo, hi = uniform_box(5, 0.3)
    base = dict(vehicles=5, box_lower=tuple(lo), box_upper=tuple(hi), eps2=0.005, episodes=3, inner_steps=3,
                batch=32, sampled_checks=256, neighbourhood=4, verify=False,
                nets=NetworkConfig(lyapunov_form="separable", gains=(1.2, 8.0), u_max=5.0, hidden=4,
                                   lyapunov_hidden=4),
                losses=LossConfig(guide_weight=0.01), separable=SeparableConfig(decay=0.95, supply_hidden=4))
    base.update(top)
    return TrainConfig(**base)


def _no_milp(monkeypatch):
    """Any MILP the trainer tries to solve fails the test (--no-verify must solve none)."""
    def refuse(*args, **kwargs):
        raise AssertionError("a MILP was solved under --no-verify")
    monkeypatch.setattr(separable_mod, "solve_part", refuse)


def _same_state(a: dict, b: dict) -> None:
    """Two separable states hold the same networks, optimiser, D, RNGs and episode, bit for bit."""
    assert a["form"] == b["form"] == FORM and a["episode"] == b["episode"]
    for key in ("W", "pi"):
        assert a[key].keys() == b[key].keys()
        for name in a[key]:
            assert torch.equal(a[key][name], b[key][name]), (key, name)
    sa, sb = a["opt"]["state"], b["opt"]["state"]
    assert sa.keys() == sb.keys() and sa
    for k in sa:
        for name in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(sa[k][name], sb[k][name]), (k, name)
    np.testing.assert_array_equal(np.asarray(a["D"]), np.asarray(b["D"]))
    assert a["np_rng"] == b["np_rng"]
    assert torch.equal(a["torch_rng"], b["torch_rng"])


def _state(out) -> dict:
    return torch.load(out / STATE_FILE, weights_only=False)


def _networks(path) -> dict:
    doc = json.loads(path.read_text())
    return {"W": doc["lyapunov"]["layers"], "h": doc["lyapunov"]["supply"], "pi": doc["controller"],
            "c": doc["lyapunov"]["weights"]}


# -- --no-verify ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_no_verify_writes_an_unverified_document_that_says_what_was_checked(tmp_path, monkeypatch, capsys):
    _no_milp(monkeypatch)
    out = tmp_path / "run"
    assert main([*TINY, "--decay", "0.95", "--episodes", "3", "--no-verify", "--out", str(out)]) == 0
    cert = load_certificate(out / "checkpoint.json")
    meta = cert.metadata
    assert meta["verified"] is False and cert.system.vehicles == 5 and cert.lyapunov.kind == "separable"
    checks = meta["checks"]
    assert checks["milp"].startswith("none: --no-verify")
    names = set(checks["sampled"]["worst_values"])
    assert {"pair vehicle 1", "supply vehicles 1-5", "positivity vehicles 1-5"} <= names  # vehicle 5 in the 2..5 group
    assert set(checks["sampled"]["violated"]) == {n for n, v in checks["sampled"]["worst_values"].items() if v > 0}
    # the weights follow the trained decays: c_{i+1} = 0.95 c_i
    np.testing.assert_allclose(cert.lyapunov.weights, 0.95 ** np.arange(5), rtol=1e-15)
    assert meta["trainer"]["episode"] == 3 and "--no-verify" in meta["trainer"]["command"]
    rows = (out / "history.csv").read_text().splitlines()
    assert len(rows) == 4 and all(",skipped," in r for r in rows[1:])
    err = capsys.readouterr().err
    episodes = [line.split()[1] for line in err.splitlines() if line.startswith("ep ")]
    assert episodes == ["1", "2", "3"]
    assert "unverified (--no-verify)" in err


@pytest.mark.slow
def test_quiet_prints_no_progress_lines(tmp_path, capsys):
    assert main([*TINY, "--episodes", "2", "--no-verify", "--quiet", "--out", str(tmp_path / "run")]) == 0
    assert not [line for line in capsys.readouterr().err.splitlines() if line.startswith("ep ")]


@pytest.mark.slow
def test_sampled_parts_agree_with_numpy_and_never_contradict_a_milp_proof():
    rng = np.random.default_rng(3)
    doc, _ = build(4, (1.2, 8.0), 5.0, (1.0, 2.0), (0.01, 1.8), ([-0.3] * 4, [0.3] * 4), 0.005)
    cert = Certificate.model_validate(doc)
    assert verify_certificate(cert, VerifyOptions()).verified
    parts = sampled_parts(cert, 2000, rng)
    assert {p.kind for p in parts} == {"pair", "supply", "positivity"}
    tol = 1e-9
    assert all(p.value <= tol for p in parts), [(p.name, p.value) for p in parts]
    pair = next(p for p in parts if p.kind == "pair" and p.y is not None)
    sp = SeparableProblem.from_certificate(cert)
    q = next(p.q for p in sp.parts if p.name == pair.name)
    assert pair.value == pytest.approx(float(pair_values(sp, pair.y[None], pair.z[None], q)[0]), abs=1e-15)
    # a failing twin: the supply negated, so h <= 0 and the supply part fails wherever h > 0 did
    bad = json.loads(json.dumps(doc))
    last = bad["lyapunov"]["supply"]["layers"][-1]
    last["weight"] = [[-w for w in row] for row in last["weight"]]
    supply = next(p for p in sampled_parts(Certificate.model_validate(bad), 500, rng) if p.kind == "supply")
    layers = [np.asarray(layer["weight"]) for layer in doc["lyapunov"]["supply"]["layers"]]
    a = supply.z
    for W in layers[:-1]:  # bias-free ReLU layers (negative slope 0)
        a = np.maximum(W @ a, 0.0)
    h = float((layers[-1] @ a)[0])  # the original h(z) > 0
    assert supply.violated and supply.value == pytest.approx(h, rel=1e-12)


# -- --resume ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_an_interrupted_run_resumed_gives_the_uninterrupted_weights(tmp_path, monkeypatch):
    _no_milp(monkeypatch)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    Trainer(_config(), None, whole).run()

    class InterruptError(Exception):
        pass

    def stop_after_first(record):
        if record.episode == 1:
            raise InterruptError

    with pytest.raises(InterruptError):
        Trainer(_config(), None, cut, progress=stop_after_first).run()
    assert _state(cut)["episode"] == 1 and not (cut / "checkpoint.json").exists()
    torch.manual_seed(12345)  # the resumed run must not depend on the process's RNG
    np.random.seed(54321)
    resumed = Trainer.resume(cut, None)
    assert resumed.episode == 1 and resumed.form.dataset_size == len(_state(cut)["D"])
    result = resumed.run()
    assert result.episodes == 3
    a, b = _state(whole), _state(cut)
    assert len(a["D"]) > 0  # the sampled pair checks failed and fed D: the test covers D and its RNG draws
    _same_state(a, b)
    assert _networks(whole / "checkpoint.json") == _networks(cut / "checkpoint.json")
    assert len((cut / "history.csv").read_text().splitlines()) == 4


@pytest.mark.slow
def test_resume_with_the_pair_milps_as_oracle_matches_the_uninterrupted_run(tmp_path, capsys):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main([*TINY, "--decay", "0.95", "--episodes", "2", "--time-limit", "30", "--out", str(whole)]) == 3
    assert main([*TINY, "--decay", "0.95", "--episodes", "1", "--time-limit", "30", "--out", str(cut)]) == 3
    assert main(["--resume", "--episodes", "2", "--out", str(cut), "--quiet"]) == 3
    _same_state(_state(whole), _state(cut))
    assert _networks(whole / "checkpoint.json") == _networks(cut / "checkpoint.json")
    meta = load_certificate(cut / "checkpoint.json").metadata
    assert meta["verified"] is False and "probe's parts at episode 2" in meta["checks"]["milp"]
    assert "violated" in meta["checks"]["milp"]
    rows = (cut / "history.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]


@pytest.mark.slow
def test_a_finished_run_resumed_stops_at_once(tmp_path, capsys):
    out = tmp_path / "run"
    Trainer(_config(episodes=1), None, out).run()
    state = _state(out)
    state["done"], state["final_verified"] = True, True  # as a proven run leaves it
    torch.save(state, out / STATE_FILE)
    before = (out / "history.csv").read_text()
    # --lyapunov-form may be given when it names the saved form
    assert main(["--resume", "--lyapunov-form", "separable", "--episodes", "5", "--out", str(out), "--quiet"]) == 0
    assert (out / "history.csv").read_text() == before


# -- refusals ---------------------------------------------------------------------------------------
def _refused(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1 and needle in err, err


@pytest.mark.slow
def test_resume_refuses_missing_corrupt_and_other_form_states(tmp_path, capsys):
    out = tmp_path / "run"
    _refused(capsys, ["--resume", "--out", str(out)], "no resumable state")
    Trainer(_config(episodes=1), None, out).run()
    good = (out / STATE_FILE).read_bytes()
    _refused(capsys, ["--resume", "--lyapunov-form", "l1", "--out", str(out)],
             "state of a --lyapunov-form separable run, not l1")
    (out / STATE_FILE).write_bytes(good[: len(good) // 2])
    _refused(capsys, ["--resume", "--out", str(out)], "not a readable state file")
    (out / STATE_FILE).write_bytes(b"not a state")
    _refused(capsys, ["--resume", "--out", str(out)], "not a readable state file")
    # a separable state whose keys went missing
    state = torch.load(_save(good, tmp_path), weights_only=False)
    del state["opt"]
    torch.save(state, out / STATE_FILE)
    _refused(capsys, ["--resume", "--out", str(out)], "missing: opt")
    # networks that do not fit the saved configuration
    state = torch.load(_save(good, tmp_path), weights_only=False)
    state["config"]["separable"]["supply_hidden"] = 6
    torch.save(state, out / STATE_FILE)
    _refused(capsys, ["--resume", "--out", str(out)], "the saved networks do not fit its configuration")
    # a separable state that says it is monolithic (form removed): damaged
    state = torch.load(_save(good, tmp_path), weights_only=False)
    del state["form"]
    torch.save(state, out / STATE_FILE)
    _refused(capsys, ["--resume", "--out", str(out)], "the file is damaged")
    # the intact state resumes as the separable form, whatever the caller expected
    (out / STATE_FILE).write_bytes(good)
    assert isinstance(Trainer.resume(out, None).form, SeparableForm)


def _save(data: bytes, tmp_path):
    path = tmp_path / "copy.pt"
    path.write_bytes(data)
    return path


def test_a_monolithic_state_is_not_resumed_as_separable(tmp_path, capsys):
    out = tmp_path / "mono"
    out.mkdir()
    lo, hi = uniform_box(1, 0.5)
    torch.save({"config": TrainConfig(vehicles=1, box_lower=tuple(lo), box_upper=tuple(hi)).as_dict()},
               out / STATE_FILE)
    _refused(capsys, ["--resume", "--lyapunov-form", "separable", "--out", str(out)],
             "state of a --lyapunov-form l1 run, not separable")
    with pytest.raises(ValueError, match="not a complete l1 state"):  # only a configuration: not resumable
        Trainer.resume(out, None)
    state = torch.load(out / STATE_FILE, weights_only=False)
    state["form"] = FORM  # a monolithic configuration in a file marked separable: damaged
    torch.save(state, out / STATE_FILE)
    _refused(capsys, ["--resume", "--out", str(out)], "the file is damaged")


@pytest.mark.slow
def test_overwrite_never_replaces_a_verified_checkpoint_with_an_unverified_one(tmp_path, capsys):
    out = tmp_path / "run"
    Trainer(_config(episodes=1), None, out).run()
    doc = json.loads((out / "checkpoint.json").read_text())
    doc["metadata"]["verified"] = True  # stands for a verified certificate (only the flag is read)
    (out / "checkpoint.json").write_text(json.dumps(doc))
    kept = (out / "checkpoint.json").read_text()
    _refused(capsys, [*TINY, "--episodes", "1", "--no-verify", "--out", str(out)], "is not empty")
    assert main([*TINY, "--episodes", "1", "--no-verify", "--overwrite", "--quiet", "--out", str(out)]) == 0
    assert (out / "checkpoint.json").read_text() == kept
    assert load_certificate(out / "checkpoint.unverified.json").metadata["verified"] is False
    assert _state(out)["episode"] == 1 and len((out / "history.csv").read_text().splitlines()) == 2


class _Down:
    """An oracle that is never reachable (an outage: no answer, transient)."""

    name = "down"
    mode = "prove"

    def __init__(self):
        self.calls = 0

    def verify(self, cert):
        self.calls += 1
        return VerifierAnswer(None, 0.0, 1, "unreachable (ConnectError: refused)")


@pytest.mark.slow
def test_an_outage_pauses_the_run_and_resume_continues_it(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    sleeps: list[float] = []
    down = _Down()
    cfg = _config(verify=True, episodes=3, oracle=OracleConfig(outage_wait_s=30.0))
    result = Trainer(cfg, down, out, sleep=sleeps.append).run()
    assert result.stopped and "--resume" in result.stopped and not result.certified
    assert result.episodes == 1 and sum(sleeps) == 30.0 and sleeps[:2] == [5.0, 10.0] and down.calls == 4
    assert not (out / "checkpoint.json").exists()  # nothing is claimed or written for a paused run
    rows = (out / "history.csv").read_text().splitlines()
    assert len(rows) == 2 and ",unavailable," in rows[1] and "not counted" in rows[1]
    assert _state(out)["episode"] == 1
    # through the CLI: exit 4 and a one-line "paused:"
    monkeypatch.setattr(cli, "build_oracle", lambda config: _Down())
    assert main([*TINY, "--decay", "0.95", "--episodes", "2", "--outage-wait-s", "0", "--out",
                 str(tmp_path / "cli"), "--quiet"]) == 4
    assert "paused:" in capsys.readouterr().err
    # the verifier is back: --resume goes on from episode 1 (here: without it, the sampled checks)
    monkeypatch.setattr(cli, "build_oracle", lambda config: None)
    again = Trainer.resume(out, None)
    assert again.episode == 1 and not again.stopped
    assert again.run().episodes == 3


class _Crashed(_Down):
    """An in-process verifier that crashes (no answer, not transient: asking again would crash again)."""

    def verify(self, cert):
        self.calls += 1
        return VerifierAnswer(None, 0.0, 1, "RuntimeError: solver crashed", transient=False)


@pytest.mark.slow
def test_a_crashed_verifier_pauses_the_run_at_once_as_in_the_network_form(tmp_path):
    out = tmp_path / "run"
    crashed = _Crashed()
    result = Trainer(_config(verify=True, episodes=3), crashed, out, sleep=lambda s: None).run()
    assert crashed.calls == 1 and result.episodes == 1 and "solver crashed" in result.stopped
    assert not (out / "checkpoint.json").exists()
    assert ",unavailable," in (out / "history.csv").read_text().splitlines()[1]
