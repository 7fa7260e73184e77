"""Algorithm 1 end to end (N=1, tiny box): certified against the in-process verifier, survives a dead
verifier without claiming anything, resumes."""

from __future__ import annotations

import csv
from dataclasses import replace

import pytest
import torch

from tests.trainer.conftest import tiny_config
from tests.trainer.test_oracle import closed_port
from trainer.run.loop import Trainer
from trainer.run.oracle import HttpOracle, InProcessOracle, RetryPolicy, VerifierAnswer
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import load_certificate
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, Status, VerificationReport
from verifier.verify import verify_certificate


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _verify(path):
    return verify_certificate(load_certificate(path), VerifyOptions.of(time_limit_s=30.0))


@pytest.mark.slow
def test_short_run_in_process_is_certified(tmp_path):
    result = Trainer(tiny_config(), InProcessOracle(time_limit_s=20.0), tmp_path).run()
    assert result.certified and result.certified_scale == 1.0
    cert = load_certificate(tmp_path / "checkpoint.json")
    assert cert.metadata["verified"] is True
    assert cert.region.upper == [0.5, 0.5]
    assert _verify(tmp_path / "checkpoint.json").verified
    rows = _rows(tmp_path / "history.csv")
    assert len(rows) == result.episodes and rows[-1]["verified"] == "True"
    assert (tmp_path / "verification.png").stat().st_size > 0
    assert (tmp_path / "state.pt").exists()


@pytest.mark.slow
def test_dead_verifier_pauses_the_run_keeps_progress_and_claims_nothing(tmp_path):
    dead = HttpOracle(
        f"http://127.0.0.1:{closed_port()}", retry=RetryPolicy(retries=1, base_s=0.0), sleep=lambda s: None
    )
    cfg = tiny_config(episodes=2, precheck=False)
    cfg = replace(cfg, oracle=replace(cfg.oracle, outage_wait_s=0.0))
    result = Trainer(cfg, dead, tmp_path).run()
    assert not result.certified and result.certified_scale == 0.0 and result.episodes == 1
    assert "gave no answer in episode 1" in result.stopped
    rows = _rows(tmp_path / "history.csv")
    assert [r["pos_status"] for r in rows] == ["unavailable"]
    assert all(r["verified"] == "False" for r in rows)
    assert load_certificate(tmp_path / "checkpoint.json").metadata["verified"] is False

    # the verifier is back: resume where the run stopped, with more episodes allowed (prove mode: one round
    # of attack per condition, not worst mode's search for the largest violation)
    trainer = Trainer.resume(tmp_path, InProcessOracle(mode="prove", time_limit_s=20.0), episodes=8)
    assert trainer.episode == 1 and trainer.counters.counted == 0
    result = trainer.run()
    assert result.certified and result.episodes > 1 and not result.stopped
    rows = _rows(tmp_path / "history.csv")
    assert [int(r["episode"]) for r in rows] == list(range(1, result.episodes + 1))
    assert _verify(tmp_path / "checkpoint.json").verified


@pytest.mark.slow
def test_no_verify_trains_and_claims_nothing(tmp_path):
    result = Trainer(tiny_config(episodes=3), None, tmp_path).run()
    assert not result.certified and result.episodes == 3
    assert {r["pos_status"] for r in _rows(tmp_path / "history.csv")} <= {"skipped", "sampled", "unchecked"}
    assert load_certificate(tmp_path / "checkpoint.json").metadata["verified"] is False


@pytest.mark.parametrize("bias", [True])
def test_biased_controller_exports_pi_zero_and_trains(tmp_path, bias):
    cfg = tiny_config(episodes=2)
    cfg = replace(cfg, nets=replace(cfg.nets, controller_bias=bias))
    Trainer(cfg, None, tmp_path).run()
    cert = load_certificate(tmp_path / "checkpoint.json")
    assert cert.controller.layers[0].bias is not None
    assert Problem.from_certificate(cert).u([0.0, 0.0]).tolist() == [[0.0]]


class _ScriptedOracle:
    """Answers verified, then violated (with a counterexample) forever."""

    name = "scripted"

    def __init__(self):
        self.calls = 0

    def verify(self, cert):
        self.calls += 1
        ok = self.calls == 1
        res = ConditionResult(
            status=Status.VERIFIED if ok else Status.VIOLATED,
            solve_time_s=0.0,
            mode="worst",
            tolerance=1e-6,
            max_violation=None if ok else 0.5,
            counterexample=None if ok else [0.1] * cert.state_dim,
        )
        report = VerificationReport(verified=ok, conditions={"positivity": res, "decrease": res})
        return VerifierAnswer(report, 0.0)


def test_rollback_to_the_latest_verified_networks(tmp_path):
    cfg = tiny_config(episodes=3, rollback_after=2, precheck=False)
    trainer = Trainer(cfg, _ScriptedOracle(), tmp_path)
    trainer.run_episode()  # verified: the anchor
    anchor = {k: v.clone() for k, v in trainer.form.pi.state_dict().items()}
    trainer.run_episode()  # violated: trains on D, moves away
    assert any(not torch.equal(anchor[k], v) for k, v in trainer.form.pi.state_dict().items())
    record = trainer.run_episode()  # violated again: rolled back
    assert "rolled back to the networks of episode 1" in record.note
    assert all(torch.equal(anchor[k], v) for k, v in trainer.form.pi.state_dict().items())
    assert not record.verified


@pytest.mark.slow
def test_jump_to_target_certifies_the_target_box_early(tmp_path):
    cfg = tiny_config(initial_scale=0.25, growth=1.1, episodes=6, jump_to_target=True)
    result = Trainer(cfg, InProcessOracle(time_limit_s=20.0), tmp_path).run()
    assert result.certified and result.certified_scale == 1.0
    rows = _rows(tmp_path / "history.csv")
    assert "the same networks verified on the target box" in rows[-1]["note"]
    cert = load_certificate(tmp_path / "checkpoint.json")
    assert cert.region.upper == [0.5, 0.5] and cert.metadata["verified"] is True


# -- the loop's own rules, with a scripted form (no networks, no verifier) ---------------------------
class _ScriptedForm:
    """A ``loop.Form`` whose checks follow ``script`` ("fail", "down" or "ok"); it records what the loop
    asked of it."""

    KEYS = ("config",)

    def __init__(self, script):
        self.script, self.calls, self.finished, self.dataset_size = list(script), [], False, 0
        self.certified_scale, self.episode_certified = 0.0, None

    def train(self, episode):
        from trainer.run.loop import Training

        self.calls.append(("train", episode.number))
        return Training(1.0, "scripted", 1, 0.0, 0.0)

    def check(self, episode):
        from trainer.run.outcome import ConditionOutcome, EpisodeCheck

        kind = self.script.pop(0)
        if kind == "down":
            return EpisodeCheck.from_answer(VerifierAnswer(None, 0.0, 1, "unreachable"))
        out = ConditionOutcome(Status.VERIFIED if kind == "ok" else Status.VIOLATED, -1.0 if kind == "ok" else 1.0)
        return EpisodeCheck(out, out, VerifierAnswer(VerificationReport(verified=kind == "ok", conditions={}), 0.0))

    def certify(self, episode, check):
        from trainer.run.loop import Certified

        self.calls.append(("certify", episode.number))
        self.certified_scale, self.episode_certified = 0.5, episode.number
        return Certified(False, "certified")

    def learn(self, check):
        self.calls.append(("learn",))
        return "learnt"

    def rollback(self):
        self.calls.append(("rollback",))
        return self.episode_certified

    def write_final(self, counters, paused):
        self.calls.append(("final", counters.episode, paused))
        return None

    def state_dict(self, counters):
        return {"config": {}, "episode": counters.episode}

    def load_state_dict(self, data):
        raise AssertionError("not resumed here")


def test_the_loop_counts_rolls_back_and_pauses_the_same_for_any_form(tmp_path, monkeypatch):
    import trainer.run.loop as loop

    form = _ScriptedForm(["ok", "fail", "fail", "fail", "down", "ok"])
    monkeypatch.setattr(loop, "build_form", lambda *args: form)
    cfg = tiny_config(episodes=10, rollback_after=2)
    cfg = replace(cfg, oracle=replace(cfg.oracle, outage_wait_s=0.0))
    trainer = loop.Trainer(cfg, _ScriptedOracle(), tmp_path)  # the form asks nothing of this oracle
    result = trainer.run()
    notes = [r["note"] for r in _rows(tmp_path / "history.csv")]
    # verified, failed (learn), failed (rollback to episode 1, no learning), failed (learn), no answer: paused
    assert notes == ["certified", "learnt", "rolled back to the networks of episode 1", "learnt",
                     "unreachable (verifier unavailable: not counted, run paused)"]
    assert [c for c in form.calls if c[0] in ("learn", "rollback")] == [("learn",), ("rollback",), ("learn",)]
    assert trainer.counters.failures == 1 and trainer.counters.unavailable == 1 and trainer.counters.counted == 4
    assert form.calls[-1] == ("final", 5, True)  # the form is told the run paused
    assert result.stopped.startswith("the verifier gave no answer in episode 5 (unreachable)")
    assert result.certified and result.certified_scale == 0.5 and result.episode_certified == 1
    assert torch.load(tmp_path / "state.pt", weights_only=False)["episode"] == 5
