"""The SQLite job store's transitions, recovery, retention and bad paths (in-process)."""

from __future__ import annotations

import json
import os
import random
import sqlite3

import pytest

from api.jobs.store import JobStore
from api.jobs.store_file import StoreError
from api.workers.tasks import TaskSpec, compress_certificate


def _spec(payload_bytes: int = 100, seed: int = 0) -> TaskSpec:
    rng = random.Random(seed)
    doc = {"weights": [rng.random() for _ in range(max(1, payload_bytes // 20))]}
    return TaskSpec(compress_certificate(json.dumps(doc).encode()), ("decrease",), "prove", 1.0, neurons=3)


def _blob_spec(stored_bytes: int, seed: int = 0) -> TaskSpec:
    """A job whose stored certificate is ``stored_bytes`` of random bytes, standing in for a large
    compressed certificate (the store keeps the bytes as given and never decodes them); cheap to make,
    unlike ``_spec`` of the same stored size (``_spec(2_000_000)`` stores about 958 kB)."""
    return TaskSpec(random.Random(seed).randbytes(stored_bytes), ("decrease",), "prove", 1.0, neurons=3)


def _file_bytes(path) -> int:
    return sum(p.stat().st_size for p in path.parent.glob(path.name + "*"))


def test_transitions_have_one_winner(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3")
    store.create("a", _spec())
    assert store.mark_running("a") and not store.mark_running("a")
    store.set_progress("a", {"condition": "decrease", "elapsed_s": 1.0})
    assert store.finish("a", "cancelled")
    assert not store.finish("a", "done", result={"verified": True})  # the cancel won
    job = store.get("a")
    assert job is not None and job.status == "cancelled" and job.result is None and job.attempts == 1
    assert store.counts() == {"cancelled": 1}


def test_spec_is_stored_once_and_dropped_when_the_job_finishes(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3")
    spec = _spec(1000)
    record = store.create("a", spec)
    assert record.spec_bytes == len(spec.certificate) and record.conditions == ["decrease"]
    assert store.spec(record) == spec
    assert store.spec(record).document() == spec.document()
    store.finish("a", "done", result={"verified": True})
    assert store.spec(store.get("a")) is None and store.get("a").result == {"verified": True}


def test_recover_requeues_then_fails_interrupted_jobs(tmp_path):
    path = tmp_path / "jobs.sqlite3"
    store = JobStore(path)
    for job_id in ("queued", "running", "done"):
        store.create(job_id, _spec())
    store.mark_running("running")
    store.mark_running("done")
    store.finish("done", "done", result={"verified": True})
    store.close()

    store = JobStore(path)  # "restart": one attempt used, two allowed
    requeued, failed = store.recover(max_attempts=2)
    assert [j.id for j in requeued] == ["queued", "running"] and failed == 0
    assert all(store.spec(j) is not None for j in requeued)
    assert store.get("done").result == {"verified": True}
    store.mark_running("running")  # second attempt, interrupted again
    requeued, failed = store.recover(max_attempts=2)
    assert [j.id for j in requeued] == ["queued"] and failed == 1
    job = store.get("running")
    assert job.status == "failed" and job.error["code"] == "interrupted" and store.spec(job) is None


def test_finished_jobs_expire(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3", result_ttl_s=10)
    store.create("old", _spec(), now=0)
    store.create("live", _spec(), now=0)
    store.finish("old", "done", result={}, now=100)
    assert store.get("old", now=105) is not None
    assert store.get("old", now=111) is None
    assert store.get("live", now=1e9) is not None  # unfinished jobs never expire
    assert store.purge(now=111) == 1 and store.counts() == {"queued": 1}


def test_submit_and_cancel_gives_the_space_back(tmp_path):
    """issue 11 item 3: 10 submit-and-cancel cycles of a 2 MB specification (958 kB stored) used to add
    ~97 MB."""
    path = tmp_path / "jobs.sqlite3"
    store = JobStore(path)
    store.purge()
    empty = _file_bytes(path)
    for i in range(10):
        store.create(f"job{i}", _blob_spec(958_000, seed=i))
        store.finish(f"job{i}", "cancelled")
    store.purge()
    assert _file_bytes(path) - empty < 200_000, (_file_bytes(path), empty)
    assert store.counts() == {"cancelled": 10}


def test_size_retention_deletes_the_oldest_finished_jobs(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3", max_bytes=1024 * 1024)
    big = {"counterexample": [random.Random(0).random() for _ in range(4000)]}  # ~80 kB of JSON per result
    for i in range(40):
        store.create(f"job{i:02d}", _spec(), now=i)
        store.finish(f"job{i:02d}", "done", result=big, now=i)
    store.create("active", _spec(), now=100)
    removed = store.purge(now=100)
    assert removed > 0 and store.size_bytes() <= 1024 * 1024
    assert store.get("job00") is None and store.get("job39") is not None  # oldest first
    assert store.get("active") is not None  # active jobs are never deleted


def test_status_reads_do_not_load_the_specification(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3")
    store.create("a", _blob_spec(1_440_000))  # what _spec(3_000_000) stores
    statements: list[str] = []
    store._db.set_trace_callback(statements.append)
    store.get("a")
    store.counts()
    assert statements and not any("specs" in s or "certificate" in s for s in statements)


def test_a_version_1_store_is_upgraded(tmp_path):
    path = tmp_path / "jobs.sqlite3"
    db = sqlite3.connect(path)
    db.executescript(
        "CREATE TABLE jobs (id TEXT PRIMARY KEY, status TEXT NOT NULL, request TEXT NOT NULL, created_at REAL "
        "NOT NULL, started_at REAL, finished_at REAL, attempts INTEGER NOT NULL DEFAULT 0, progress TEXT, "
        "result TEXT, error TEXT);"
    )
    request = json.dumps({"certificate": {}, "conditions": ["decrease"], "mode": "prove", "time_limit_s": 1.0})
    db.execute("INSERT INTO jobs VALUES ('old', 'done', ?, 0, 1, 2, 1, NULL, '{\"verified\": true}', NULL)",
               (request,))
    db.execute("INSERT INTO jobs VALUES ('open', 'queued', ?, 0, NULL, NULL, 0, NULL, NULL, NULL)", (request,))
    db.commit()
    db.close()
    store = JobStore(path)
    assert store.get("old").result == {"verified": True} and store.get("old").conditions == ["decrease"]
    assert store.get("open").status == "failed" and store.get("open").error["code"] == "interrupted"


@pytest.mark.parametrize("case", ["directory", "under-a-file", "read-only-file"])
def test_bad_paths_raise_one_clear_error(tmp_path, case):
    if case == "directory":
        path = tmp_path / "store"
        path.mkdir()
    elif case == "under-a-file":
        (tmp_path / "file").write_text("x")
        path = tmp_path / "file" / "jobs.sqlite3"
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes read-only files; covered for other users")
        path = tmp_path / "jobs.sqlite3"
        JobStore(path).close()
        path.chmod(0o444)
    with pytest.raises(StoreError) as info:
        JobStore(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
