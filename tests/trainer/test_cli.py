"""The CLI derived from the config dataclasses: help and defaults, --config FILE (TOML), the committed
checkpoints' commands, --resume restoring the verifier options, the token."""

from __future__ import annotations

import json
import logging
import shlex
from dataclasses import fields
from pathlib import Path

import pytest

from trainer.cli.flags import config_from_args, resumed_config
from trainer.cli.main import _command, build_parser, main
from trainer.config import SECTIONS, LossConfig, NetworkConfig, OracleConfig, TrainConfig
from trainer.run.oracle import HttpOracle, InProcessOracle, build_oracle, resolve_token
from trainer.run.state import load_state


def _algorithm_1_command(path: Path) -> bool:
    """Whether ``path`` was written by Algorithm 1's CLI (``python -m trainer ...``): not a separable file, nor
    one of ``trainer.start_set`` (issue 22), ``trainer.robust_set`` (issue 30) or ``trainer.perf_certify``
    (issue 31)."""
    doc = json.loads(path.read_text())
    command = ((doc.get("metadata") or {}).get("trainer") or {}).get("command", "")
    return doc["lyapunov"].get("kind") != "separable" and command.startswith("python -m trainer ")


CHECKPOINTS = sorted(p for p in (Path(__file__).resolve().parents[2] / "checkpoints").glob("*.json")
                     if _algorithm_1_command(p))


def _config(argv: list[str]) -> TrainConfig:
    return config_from_args(build_parser().parse_args(argv))


def test_every_flag_has_help_and_shows_its_default():
    parser = build_parser()
    for action in parser._actions:
        if action.dest == "help":
            continue
        assert action.help, action.option_strings
        assert "(default:" in action.help or action.required, action.option_strings


def test_every_config_field_is_a_flag_with_the_dataclass_default():
    parser = build_parser()
    dests = {a.dest for a in parser._actions}
    for section, cls in [("", TrainConfig), *SECTIONS.items()]:
        for f in fields(cls):
            if f.name in ("vehicles", "box_lower", "box_upper", "plant", *SECTIONS):  # --vehicles, --box, --system
                continue
            assert (f"{section}.{f.name}" if section else f.name) in dests, f.name
    # no flag given: exactly the dataclass defaults (written once, in trainer.config)
    cfg = _config(["--out", "x"])
    assert cfg.nets == NetworkConfig(lyapunov_hidden=8) and cfg.losses == LossConfig()
    assert cfg.oracle == OracleConfig() and cfg.episodes == 50 and cfg.vehicles == 2
    assert cfg.box_upper == (1.0,) * 4


def test_old_and_new_spellings_set_the_same_fields():
    old = _config(["--out", "x", "--gains", "0.5,1.5", "--time-limit", "30", "--u-max", "2.5"])
    new = _config(["--out", "x", "--init-gains", "0.5", "1.5", "--time-limit-s", "30", "--u-max", "2.5"])
    assert old == new
    assert new.nets.gains == (0.5, 1.5) and new.oracle.time_limit_s == 30.0 and new.nets.u_max == 2.5


@pytest.mark.parametrize("path", CHECKPOINTS, ids=lambda p: p.name)
def test_the_committed_checkpoints_commands_give_their_configs(path):
    meta = json.loads(path.read_text())["metadata"]["trainer"]
    argv = shlex.split(meta["command"])[3:]  # after "python -m trainer"
    cfg = _config(argv)
    saved = TrainConfig.from_dict(meta["config"])
    assert cfg.as_dict() | {"oracle": None} == saved.as_dict() | {"oracle": None}
    assert cfg.oracle.time_limit_s == saved.oracle.time_limit_s
    assert cfg.oracle.mode == meta["oracle_mode"]


def test_a_toml_config_with_flags_on_top(tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text(
        'vehicles = 3\nbox = "paper"\nepisodes = 70\nlr = 5e-4\n'
        "[nets]\npole = 0.975\ncontraction_target = 0.985\n"
        "[losses]\ndec_margin = 0.004\nguide_weight = 0.02\n"
        '[oracle]\nmode = "prove"\ntime_limit_s = 300\nworkers = 2\n'
    )
    cfg = _config(["--out", "x", "--config", str(toml), "--eps2", "0.005", "--workers", "1"])
    argv = (
        "--vehicles 3 --box paper --pole 0.975 --contraction-target 0.985 --eps2 0.005 --dec-margin 0.004 "
        "--guide-weight 0.02 --lr 5e-4 --episodes 70 --time-limit 300 --mode prove --out x"
    )
    assert cfg == _config(argv.split())  # the flag --workers 1 beat the file's 2
    assert cfg.oracle.workers == 1 and cfg.lyapunov_hidden == 12


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("hiden = 8\n", "unknown key 'hiden'"),
        ("[nets]\nhiden = 8\n", "unknown key 'hiden' in [nets]"),
        ("[nets]\nhidden = 8.5\n", "nets.hidden: expected int"),
        ('[oracle]\nmode = "fast"\n', "oracle.mode: expected one of worst, prove"),
        ("[nets]\ngains = [1.0]\n", "nets.gains needs 2 numbers"),
        ("episodes = \n", "not TOML"),
    ],
)
def test_a_bad_toml_config_is_exit_2_naming_the_key(tmp_path, capsys, text, message):
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    assert main(["--out", str(tmp_path / "run"), "--config", str(toml), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.slow
def test_resume_restores_the_verifier_options_and_refuses_other_changes(tmp_path, capsys, caplog):
    out = tmp_path / "run"
    argv = ["--out", str(out), "--vehicles", "1", "--box", "0.5", "--episodes", "1", "--inner-steps", "2"]
    argv += ["--train-epochs", "1", "--mode", "prove", "--workers", "2", "--time-limit", "7", "--quiet"]
    main(argv)
    saved = TrainConfig.from_dict(load_state(out)["config"])
    assert saved.oracle == OracleConfig(mode="prove", workers=2, time_limit_s=7.0)
    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert main(["--out", str(out), "--resume", "--episodes", "1", "--quiet"]) == 3
    assert "resumed" in caplog.text and "linear init" not in caplog.text  # the saved networks, no new start
    args = build_parser().parse_args(["--out", str(out), "--resume", "--episodes", "3"])
    cfg = resumed_config(args)
    assert cfg.oracle == saved.oracle and cfg.episodes == 3
    oracle = build_oracle(cfg)
    assert isinstance(oracle, InProcessOracle) and (oracle.mode, oracle.workers, oracle.time_limit_s) == (
        "prove",
        2,
        7.0,
    )
    args = build_parser().parse_args(["--out", str(out), "--resume", "--verifier-url", "http://127.0.0.1:1"])
    assert resumed_config(args).oracle.verifier_url == "http://127.0.0.1:1"
    assert main(["--out", str(out), "--resume", "--lr", "0.1", "--quiet"]) == 2
    assert "cannot change it: lr" in capsys.readouterr().err


def test_the_token_is_never_written_and_has_one_env_name(tmp_path, caplog):
    cfg = _config(["--out", "x", "--verifier-url", "http://127.0.0.1:1", "--token", "s3cret"])
    assert cfg.oracle.token == "s3cret" and "s3cret" not in json.dumps(cfg.as_dict()) and "s3cret" not in repr(cfg)
    assert "s3cret" not in _command(["--token", "s3cret", "--token=s3cret"])
    oracle = build_oracle(cfg, environ={})
    assert isinstance(oracle, HttpOracle) and oracle.headers["Authorization"] == "Bearer s3cret"
    assert resolve_token(None, {"LYAPCERT_API_TOKEN": "a", "LYAPCERT_TOKEN": "b"}) == "a"
    assert resolve_token(None, {"LYAPCERT_TOKEN": "b"}) == "b"
    assert "deprecated" in caplog.text
    assert resolve_token(None, {}) is None


def test_the_documented_toml_file_is_the_n3_checkpoints_command(tmp_path):
    docs = (Path(__file__).resolve().parents[2] / "docs" / "trainer.md").read_text()
    toml = tmp_path / "n3.toml"
    toml.write_text(docs.split("```toml\n", 1)[1].split("```", 1)[0])
    n3 = next(p for p in CHECKPOINTS if p.name == "platoon_n3.json")
    command = json.loads(n3.read_text())["metadata"]["trainer"]["command"]
    assert _config(["--config", str(toml), "--out", "x"]) == _config(shlex.split(command)[3:])
