"""Settings from environment variables and flags (in-process: no server needed)."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from api.__main__ import build_parser, main
from api.settings import Settings, env_name


def test_defaults_are_bounded():
    s = Settings()
    assert s.workers >= 1 and s.token is None
    assert s.time_limit_default_s == s.max_time_limit_s


def test_environment_then_overrides():
    env = {env_name("workers"): "3", env_name("token"): "abc", env_name("access_log"): "false",
           env_name("max_time_limit_s"): "12.5", env_name("default_time_limit_s"): "", "OTHER": "x"}
    s = Settings.from_env(env, workers=5)
    assert s.workers == 5 and s.token is not None and s.token.get_secret_value() == "abc"
    assert s.access_log is False and s.max_time_limit_s == 12.5 and s.default_time_limit_s is None
    assert "abc" not in repr(s)


@pytest.mark.parametrize(
    "values",
    [{"workers": 0}, {"max_time_limit_s": -1}, {"default_time_limit_s": 10, "max_time_limit_s": 5},
     {"verify_target": "no colon"}, {"log_level": "loud"}, {"unknown": 1}],
)
def test_invalid_settings_are_rejected(values):
    with pytest.raises(ValidationError):
        Settings.model_validate(values)


def test_every_setting_is_a_flag():
    args = build_parser().parse_args(["--workers", "4", "--max-time-limit-s", "9", "--no-access-log",
                                      "--token", "t", "--db-path", "/tmp/x.sqlite3"])
    assert (args.workers, args.max_time_limit_s, args.access_log, args.token) == (4, 9.0, False, "t")
    dests = {a.dest for a in build_parser()._actions}
    assert set(Settings.model_fields) <= dests


def test_bad_flag_values_exit_nonzero(capsys):
    """``python -m api --workers 0``, run as its ``main`` in this process (no interpreter to start)."""
    assert main(["--workers", "0"]) == 2
    assert "workers" in capsys.readouterr().err
