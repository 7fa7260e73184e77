"""What ``python -m trainer`` checks before any work, and how it stops (issue 21 items 4, 5, 6, 9): a
non-empty ``--out`` and a ``--verifier-url`` without a service are refused at once (exit 2, one line
naming the flag); Ctrl-C draws the figure, keeps the state, says ``interrupted`` and exits 130."""

from __future__ import annotations

import logging
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import trainer.run.loop
from trainer.cli.main import main, quiet_http_logs
from trainer.run.oracle import HttpOracle

QUICK = ["--vehicles", "1", "--box", "0.5", "--inner-steps", "2", "--train-epochs", "1", "--quiet"]


def _dead_url() -> str:
    """A loopback port nobody listens on (bound, then closed)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"http://127.0.0.1:{port}"


@pytest.fixture
def no_training(monkeypatch):
    """Building a trainer (the networks, the linear init) fails the test: the CLI must refuse first."""

    def refuse(*args, **kwargs):
        raise AssertionError("the trainer was built before the start-up checks")

    monkeypatch.setattr(trainer.run.loop.Trainer, "__init__", refuse)  # the one loop of both forms


@pytest.mark.parametrize("form", ["mlp", "separable"])
def test_a_non_empty_out_is_refused_before_any_work(tmp_path, capsys, no_training, form):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("someone else's")
    assert main(["--no-verify", "--out", str(out), "--lyapunov-form", form, *QUICK]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is not empty" in err and "--resume" in err and "--overwrite" in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_dead_verifier_url_is_refused_at_once_naming_the_flag(tmp_path, capsys, no_training):
    url = _dead_url()
    assert main(["--verifier-url", url, "--out", str(tmp_path / "run"), *QUICK]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: --verifier-url {url}: no service answers GET {url}/health")
    assert "Traceback" not in err and not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_resumed_runs_saved_url_is_checked_and_the_message_says_to_pass_it_again(tmp_path, capsys):
    import torch

    out = tmp_path / "run"
    assert main(["--no-verify", "--out", str(out), "--episodes", "1", *QUICK]) == 0
    state = torch.load(out / "state.pt", weights_only=False)
    url = _dead_url()
    state["config"]["verify"] = True
    state["config"]["oracle"]["verifier_url"] = url  # a run started against a service that is gone
    torch.save(state, out / "state.pt")
    capsys.readouterr()
    assert main(["--resume", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--verifier-url {url} (saved with the run)" in err
    assert "python -m trainer --resume --out DIR --verifier-url URL" in err


@pytest.fixture(scope="module")
def service_url():
    testing = pytest.importorskip("api.testing")
    with testing.serve({"workers": 1, "max_time_limit_s": 10, "access_log": False}) as url:
        yield url


@pytest.mark.slow
def test_the_health_check_against_a_real_service(service_url, tmp_path, capsys, no_training):
    """The service's own URL passes; a wrong path on the same server (``.../api``) fails at once."""
    assert HttpOracle(service_url).health_error() is None
    assert HttpOracle(service_url + "/").health_error() is None
    wrong = f"{service_url}/api"
    assert main(["--verifier-url", wrong, "--out", str(tmp_path / "run"), *QUICK]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--verifier-url {wrong}: GET {wrong}/health answered HTTP 404" in err


def test_httpx_request_lines_stay_out_of_the_progress():
    quiet_http_logs()
    assert not logging.getLogger("httpx").isEnabledFor(logging.INFO)
    assert not logging.getLogger("httpcore").isEnabledFor(logging.INFO)


@pytest.mark.slow
def test_ctrl_c_draws_the_figure_keeps_the_state_and_exits_130(tmp_path):
    """Issue 21 item 4: a 30 to 70 line KeyboardInterrupt traceback and no verification.png."""
    out = tmp_path / "run"
    argv = [sys.executable, "-X", "faulthandler", "-m", "trainer", "--no-verify", "--out", str(out), "--episodes",
            "100000", *QUICK[:-1]]  # progress on: plain lines on the pipe; stacks on SIGABRT (below)
    # a user's Ctrl-C reaches a process whose SIGINT is not ignored; a job that a non-interactive shell put
    # in the background (``cmd &``, as CI scripts do) ignores it, and so would the trainer it starts
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    deadline = time.monotonic() + 240
    while not any(line.startswith("ep 1 ") for line in lines) and time.monotonic() < deadline:
        assert proc.poll() is None, "".join(lines)
        time.sleep(0.1)
    assert any(line.startswith("ep 1 ") for line in lines), "no first episode: " + "".join(lines)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=120)
    except subprocess.TimeoutExpired:  # say where it is (seen when SIGINT was ignored, before preexec_fn)
        proc.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack on stderr
        proc.wait(timeout=30)
        reader.join(timeout=10)
        raise AssertionError("no exit 120 s after SIGINT; the trainer's threads:\n" + "".join(lines[-200:])) from None
    assert code == 130
    reader.join(timeout=10)
    err = "".join(lines)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert "interrupted" in err and "continue with --resume" in err
    assert (out / "verification.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "state.pt").exists()
    assert main(["--resume", "--out", str(out), "--episodes", "1", "--quiet"]) == 0  # state usable


@pytest.mark.slow
def test_help_imports_neither_torch_nor_matplotlib():
    """Issue 21 item 9: ``--help`` took 5.8 s (torch and matplotlib at import)."""
    for module in ("trainer", "verifier", "platoon"):
        code = (f"import runpy, sys; sys.argv = ['{module}', '--help']\n"
                "try:\n"
                f"    runpy.run_module('{module}', run_name='__main__')\n"
                "except SystemExit:\n"
                "    pass\n"
                "print(sorted(m for m in ('torch', 'matplotlib') if m in sys.modules), file=sys.stderr)")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                           cwd=Path(__file__).resolve().parents[2])
        assert r.returncode == 0 and "usage:" in r.stdout, r.stderr
        assert r.stderr.strip().splitlines()[-1] == "[]", (module, r.stderr)
