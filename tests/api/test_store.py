"""The SQLite job store's transitions, recovery and expiry (in-process)."""

from __future__ import annotations

from api.store import JobStore

REQUEST = {"certificate": {}, "conditions": ["decrease"], "mode": "prove", "time_limit_s": 1.0}


def test_transitions_have_one_winner(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3")
    store.create("a", REQUEST)
    assert store.mark_running("a") and not store.mark_running("a")
    store.set_progress("a", {"condition": "decrease", "elapsed_s": 1.0})
    assert store.finish("a", "cancelled")
    assert not store.finish("a", "done", result={"verified": True})  # the cancel won
    job = store.get("a")
    assert job is not None and job.status == "cancelled" and job.result is None and job.attempts == 1
    assert store.counts() == {"cancelled": 1}


def test_recover_requeues_then_fails_interrupted_jobs(tmp_path):
    path = tmp_path / "jobs.sqlite3"
    store = JobStore(path)
    for job_id in ("queued", "running", "done"):
        store.create(job_id, REQUEST)
    store.mark_running("running")
    store.mark_running("done")
    store.finish("done", "done", result={"verified": True})
    store.close()

    store = JobStore(path)  # "restart": one attempt used, two allowed
    requeued, failed = store.recover(max_attempts=2)
    assert [j.id for j in requeued] == ["queued", "running"] and failed == 0
    assert store.get("done").result == {"verified": True}
    store.mark_running("running")  # second attempt, interrupted again
    requeued, failed = store.recover(max_attempts=2)
    assert [j.id for j in requeued] == ["queued"] and failed == 1
    job = store.get("running")
    assert job.status == "failed" and job.error["code"] == "interrupted"


def test_finished_jobs_expire(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3", result_ttl_s=10)
    store.create("old", REQUEST, now=0)
    store.create("live", REQUEST, now=0)
    store.finish("old", "done", result={}, now=100)
    assert store.get("old", now=105) is not None
    assert store.get("old", now=111) is None
    assert store.get("live", now=1e9) is not None  # unfinished jobs never expire
    assert store.purge(now=111) == 1 and store.counts() == {"queued": 1}
