"""Audit: the committed certificates (checkpoints/*.json) hold at 500k sampled states per condition.

Evidence only from the JSON and the independent float64 forward pass of ``tests/verifier/independent.py``
(no verifier code).  Every committed checkpoint is claimed verified (CI re-verifies them), so a sampled
state where a claim fails beyond float64 rounding is a soundness bug.  ``LYAPCERT_AUDIT_CERTS`` (paths
separated by ``os.pathsep``) adds certificates, e.g. another branch's checkpoints.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from tests.verifier import independent as ind

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = 500_000


def certificate_paths() -> list[Path]:
    paths = sorted((ROOT / "checkpoints").glob("*.json"))
    extra = os.environ.get("LYAPCERT_AUDIT_CERTS", "")
    paths += [Path(p) for p in extra.split(os.pathsep) if p]
    return paths


PATHS = certificate_paths()


def _id(p: Path) -> str:
    return p.name


@pytest.mark.slow
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
@pytest.mark.parametrize("path", PATHS, ids=_id)
def test_checkpoint_claim_holds_at_samples(path: Path, condition: str) -> None:
    doc = ind.load(path)
    excess, point = ind.search_violation(doc, condition, SAMPLES, seed=1)
    assert excess <= 0.0, (f"{path.name}: {condition} fails by {excess:.3g} beyond rounding at "
                           f"x = {None if point is None else point.tolist()}")


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in PATHS if ind.sublevel_rho(ind.load(p)) is not None], ids=_id)
def test_sublevel_checkpoint_stays_in_its_box_at_samples(path: Path) -> None:
    """The sublevel claim's invariance (issue 22): f(x) in the box for sampled x of the box with V <= rho."""
    excess, point = ind.search_violation(ind.load(path), "invariance", SAMPLES, seed=1)
    assert excess <= 0.0, f"{path.name}: f(x) leaves the box by {excess:.3g} at x = {point}"


def test_the_audit_can_fail() -> None:
    """A deliberately broken certificate: the same checker finds the violation at once."""
    path = next((p for p in PATHS if not ind.is_separable(ind.load(p))), None)
    if path is None:
        pytest.skip("no network-V checkpoint to break")
    doc = ind.load(path)
    doc["eps2"] = 0.5  # V(f) <= 0.5 V cannot hold for these slow loops
    excess, point = ind.search_violation(doc, "decrease", 20_000)
    assert excess > 0.0 and point is not None
    doc = ind.load(path)
    doc["eps1"] = 10.0 * float(doc["eps1"]) + 1.0
    assert ind.search_violation(doc, "positivity", 20_000)[0] > 0.0


def test_sparse_windows_agree_with_full_states() -> None:
    """The exact sparse-state shortcut used at large N equals the full 2N-state evaluation."""
    docs = [ind.load(p) for p in PATHS]
    docs = [d for d in docs if ind.is_separable(d) and ind.vehicles(d) > 3]
    if not docs:
        pytest.skip("no separable checkpoint with more than 3 vehicles (no `separable` kind on this branch)")
    rng = np.random.default_rng(3)
    for doc in docs:
        N = ind.vehicles(doc)
        lo, hi = ind.region_arrays(doc)
        for start, width in [(0, 1), (0, 2), (1, 2), (N // 2, 2), (N - 2, 2), (N - 1, 1)]:
            cols = slice(2 * start, 2 * (start + width))
            Xw = rng.uniform(lo[cols], hi[cols], size=(50, 2 * width))
            full = np.zeros((50, 2 * N))
            full[:, 2 * start: 2 * (start + width)] = Xw
            for condition in ("positivity", "decrease"):
                fast, _ = ind.sparse_violation(doc, condition, start, Xw)
                slow, r = ind.violation_and_roundoff(doc, condition, full)
                np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=float(r.max()))
