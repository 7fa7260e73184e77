"""A run never loses a certified result: a non-empty run directory is refused unless --resume or
--overwrite, a verified checkpoint is never replaced by an unverified one, and an unavailable verifier
is waited for, never counted as a failed verification and never triggers a rollback."""

from __future__ import annotations

import csv
from dataclasses import replace

import pytest

from tests.trainer.conftest import tiny_config
from trainer.cli import main as cli
from trainer.cli.main import main
from trainer.run.checkpoint import RunDirectoryError
from trainer.run.loop import Trainer
from trainer.run.oracle import InProcessOracle, VerifierAnswer
from verifier.model.certificate_io import load_certificate
from verifier.results import ConditionResult, Status, VerificationReport


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _report(ok: bool, dim: int) -> VerificationReport:
    res = ConditionResult(
        status=Status.VERIFIED if ok else Status.VIOLATED,
        solve_time_s=0.0,
        mode="worst",
        tolerance=1e-6,
        max_violation=None if ok else 0.5,
        counterexample=None if ok else [0.1] * dim,
    )
    return VerificationReport(verified=ok, conditions={"positivity": res, "decrease": res})


class _FakeService:
    """An oracle following a script of "ok", "bad" (violated) and "down" (an outage: no answer) per call;
    the last entry repeats."""

    name = "fake"
    mode = "worst"

    def __init__(self, script: list[str]):
        self.script = list(script)
        self.calls: list[str] = []

    def verify(self, cert):
        what = self.script.pop(0) if len(self.script) > 1 else self.script[0]
        self.calls.append(what)
        if what == "down":
            return VerifierAnswer(None, 0.0, 5, "unreachable (ConnectError: refused)")
        return VerifierAnswer(_report(what == "ok", cert.state_dim), 0.0)


def _certified_dir(tmp_path):
    out = tmp_path / "run"
    result = Trainer(tiny_config(), InProcessOracle(time_limit_s=20.0), out).run()
    assert result.certified
    return out, (out / "checkpoint.json").read_text()


@pytest.mark.slow
def test_a_non_empty_run_directory_is_refused(tmp_path, capsys):
    out, before = _certified_dir(tmp_path)
    with pytest.raises(RunDirectoryError, match="--resume .* --overwrite"):
        Trainer(tiny_config(), None, out).run()
    argv = ["--vehicles", "1", "--episodes", "1", "--out", str(out), "--quiet", "--box", "0.5"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "is not empty (its checkpoint.json is verified)" in err and "Traceback" not in err
    assert (out / "checkpoint.json").read_text() == before
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(RunDirectoryError, match="notes.txt"):
        Trainer(tiny_config(), None, tmp_path / "other").run()
    assert main(["--out", str(tmp_path / "other" / "notes.txt"), "--quiet", "--no-verify"]) == 2
    assert "is a file, not a run directory" in capsys.readouterr().err


@pytest.mark.slow
def test_overwrite_never_replaces_a_verified_checkpoint_with_an_unverified_one(tmp_path):
    out, before = _certified_dir(tmp_path)
    result = Trainer(tiny_config(episodes=1), None, out, overwrite=True).run()  # --no-verify: claims nothing
    assert (out / "checkpoint.json").read_text() == before
    assert result.checkpoint == out / "checkpoint.unverified.json"
    assert load_certificate(result.checkpoint).metadata["verified"] is False
    assert len(_rows(out / "history.csv")) == 1  # a new history
    # a verified result of the new run does replace it
    result = Trainer(tiny_config(), _FakeService(["ok"]), out, overwrite=True).run()
    assert result.certified and load_certificate(out / "checkpoint.json").metadata["verified"] is True
    assert (out / "checkpoint.json").read_text() != before
    assert not (out / "checkpoint.unverified.json").exists()


def test_cli_overwrite_and_resume_exclude_each_other(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path), "--resume", "--overwrite"])
    assert exc.value.code == 2


@pytest.mark.slow
def test_an_outage_is_waited_for_with_back_off_and_not_counted(tmp_path):
    sleeps: list[float] = []
    service = _FakeService(["bad", "down", "down", "down", "bad", "ok"])
    cfg = tiny_config(episodes=3, precheck=False, rollback_after=1, initial_scale=1.0)
    trainer = Trainer(cfg, service, tmp_path, sleep=sleeps.append)
    trainer.run_episode()  # episode 1: violated
    assert trainer.counters.failures == 1
    record = trainer.run_episode()  # episode 2: down three times, then an answer (violated)
    assert sleeps == [5.0, 10.0, 20.0] and service.calls == ["bad", "down", "down", "down", "bad"]
    assert record.dec_status == "violated" and record.verifier_s >= 35.0
    assert trainer.counters.unavailable == 0 and trainer.counters.failures == 2


@pytest.mark.slow
def test_a_long_outage_pauses_the_run_without_a_failure_or_a_rollback(tmp_path):
    sleeps: list[float] = []
    service = _FakeService(["ok", "down"])
    cfg = tiny_config(episodes=5, precheck=False, rollback_after=1, initial_scale=0.5)
    cfg = replace(cfg, oracle=replace(cfg.oracle, outage_wait_s=100.0))
    trainer = Trainer(cfg, service, tmp_path, sleep=sleeps.append)
    result = trainer.run()
    assert sum(sleeps) == 100.0 and sleeps[:4] == [5.0, 10.0, 20.0, 40.0]
    assert result.stopped and result.episodes == 2 and trainer.counters.counted == 1
    assert trainer.counters.failures == 0  # an outage is no failed verification: rollback_after=1 did not fire
    rows = _rows(tmp_path / "history.csv")
    assert [r["pos_status"] for r in rows] == ["verified", "unavailable"]
    assert "rolled back" not in rows[-1]["note"] and "not counted" in rows[-1]["note"]
    assert load_certificate(tmp_path / "checkpoint.json").metadata["verified"] is True
    # back again: --resume continues, and the unavailable episode did not use up the budget
    service.script = ["ok"]
    again = Trainer.resume(tmp_path, service, sleep=sleeps.append)
    result = again.run()
    assert result.certified and not result.stopped and again.counters.counted == 2


def test_cli_exit_code_4_when_paused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "build_oracle", lambda cfg: _FakeService(["down"]))
    argv = ["--vehicles", "1", "--box", "0.5", "--episodes", "2", "--inner-steps", "2", "--no-precheck"]
    assert main([*argv, "--out", str(tmp_path / "run"), "--quiet", "--outage-wait-s", "0"]) == 4
    assert "paused:" in capsys.readouterr().err
