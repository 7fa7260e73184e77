"""A coupled polytope's facets from the loop's own reachable states (issue 30): the convex closure.

``template`` (``trainer.forms.joint_polytope``) takes its directions from the controller's linearisation; for a
controller far from affine (perf_n1's: 39% of its range) the template hull wraps the true reachable set badly
(at N = 2 it left the box at s = 0.14, where simulated trajectories from ``0.3 box`` reach 0.56 of it).  This
module builds the facets from the loop instead.  Every convex set P that contains ``s box`` and is invariant for
every ``|a_0| <= a_max`` contains every state reachable from ``s box`` (the set R), hence ``conv(R)``, hence
``f(conv(R), a_0)``, and so on.  So

    V_0 = vertices of simulated states from the corners of ``s box``,
    V_(k+1) = vertices of V_k, the images f(x*, +-a_max) of the points x* of conv(V_k) that maximise each facet
              of conv(V_k) after one step (``JointLoop.support``, LP relaxation: points of conv(V_k)), and the
              simulated futures of those images (under the first ``IMAGE_LEADERS`` leaders, half the steps)

grows inside the least convex invariant set containing ``s box`` (every point is an image of a point of the
last hull, or a simulated trajectory from one).  ``closure`` stops where no such image leaves conv(V_k) by more
than ``accept`` of its facet's offset, or after ``rounds``; the facets of the last hull (qhull, in the box's
scaled coordinates) are the template, their offsets the start of ``trainer.forms.joint_polytope.grow``.
Where a kept state leaves the box the round raises ``ClosureError``: in round 0 (simulated trajectories from
``s box`` only) no invariant set inside the box contains ``s box``; later, no *convex* one does (the state is
the float64 future of an image of a point of a hull of reachable states: evidence to re-check, not a proof,
since the hull's points come from the LP relaxation's solutions within its tolerances).

The leaders simulated: constant ``+-a_max``, bang-bang at ``PERIODS`` steps, and seeded random switching
sequences (dwell 1 to 60 steps): ``LEADERS`` sequences in all.  Shapes: states (k, 2N) in the order of
``verifier.compiled.problem.Problem``; units the certificate's (m, m/s, m/s^2).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from trainer.forms.joint_oracle import JointLoop, OracleError

log = logging.getLogger(__name__)

PERIODS = (2, 5, 10, 20, 50, 100)
LEADERS = 60
DIRECTIONS = 2000
"""Random unit directions whose maximisers stand for a point set's hull vertices (a subset of them)."""
MAX_CORNERS = 4096
MERGE_STEP_DEG = 0.5
"""The step by which ``Hull.facets`` widens the merging angle until its rows fit ``most``."""
IMAGE_LEADERS = 16
"""The leaders (the first of ``leaders``: constants, bang-bangs, two random) that drive the images' futures."""


class ClosureError(ValueError):
    """The closure cannot be built (an image outside the box, or a degenerate hull)."""


@dataclass(frozen=True)
class Closure:
    """The closure's last hull: rows C (m, 2N) of unit length, offsets b (m,) (``C x <= b`` on every kept
    state), its vertices (k, 2N), the rounds taken and the last round's largest image ratio ``h / b``."""

    C: np.ndarray
    b: np.ndarray
    vertices: np.ndarray
    rounds: int
    worst: float


def loop_key(loop: JointLoop, **settings: object) -> str:
    """A digest of the loop (its controller's arrays and clamp, N, dt, a_max) and ``settings``: what a cached
    closure (``save`` / ``load``) must match."""
    h = hashlib.sha256()
    for W, b in loop.net.layers:
        h.update(np.ascontiguousarray(W, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(b, dtype=np.float64).tobytes())
    if loop.net.clamp is not None:
        h.update(np.concatenate([loop.net.clamp.lower, loop.net.clamp.upper]).astype(np.float64).tobytes())
    h.update(json.dumps({"vehicles": loop.vehicles, "dt": loop.dt, "a_max": loop.a_max,
                         "slope": loop.net.negative_slope, **settings}, sort_keys=True, default=str).encode())
    return h.hexdigest()


def save(path: Path, found: Closure, key: str) -> None:
    """``found`` as a ``.npz`` at ``path`` with ``key`` (``loop_key``), written whole or not at all."""
    tmp = path.with_name(path.name + ".part")
    with tmp.open("wb") as f:
        np.savez(f, C=found.C, b=found.b, vertices=found.vertices, rounds=found.rounds, worst=found.worst,
                 key=np.array(key))
    tmp.replace(path)


def load(path: Path, key: str) -> Closure | None:
    """The closure cached at ``path``, or None where there is none; raises ``ClosureError`` where the file is
    not a cached closure or was made for another loop or other settings (``key``)."""
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            if str(z["key"]) != key:
                raise ClosureError(f"{path} holds the closure of another loop or other settings: remove it or "
                                   "give another --closure-cache")
            return Closure(z["C"], z["b"], z["vertices"], int(z["rounds"]), float(z["worst"]))
    except (OSError, ValueError, KeyError) as exc:
        raise ClosureError(f"{path} is not a cached closure: {exc}") from exc


def leaders(steps: int, a_max: float, count: int = LEADERS, seed: int = 0) -> np.ndarray:
    """The leader sequences of the module doc, shape (count, steps) [m/s^2]."""
    t = np.arange(steps)
    seqs = [np.full(steps, a_max), np.full(steps, -a_max)]
    for p in PERIODS:
        wave = np.where((t // p) % 2 == 0, a_max, -a_max)
        seqs += [wave, -wave]
    rng = np.random.default_rng(seed)
    while len(seqs) < count:
        dwell = rng.integers(1, 61, size=steps)
        signs = np.resize([1.0, -1.0], steps) * rng.choice([-1.0, 1.0])
        seqs.append(np.repeat(signs, dwell)[:steps] * a_max)
    return np.array(seqs[:count])


class Hull:
    """Hull vertices and facets of point sets, in the box's scaled coordinates.  ``vertices`` keeps the
    maximisers of ``DIRECTIONS`` random directions (vertices of the hull: a cheap filter for the many states of
    simulated trajectories); ``exact_vertices`` keeps every vertex of the hulls ``facets`` builds (qhull), so a
    point that is a vertex is never lost."""

    def __init__(self, half_widths: np.ndarray, seed: int = 1) -> None:
        self.hw = np.asarray(half_widths, dtype=np.float64)
        D = np.random.default_rng(seed).normal(size=(DIRECTIONS, len(self.hw)))
        self.D = D / np.linalg.norm(D, axis=1, keepdims=True)

    def vertices(self, X: np.ndarray) -> np.ndarray:
        Z = X / self.hw
        idx = np.unique(np.concatenate([np.argmax(Z @ self.D[i: i + 200].T, axis=0)
                                        for i in range(0, len(self.D), 200)]))
        return X[idx]

    def exact_vertices(self, X: np.ndarray, pairs: bool = False, span: int = 1) -> np.ndarray:
        """The states of X (k, 2N) that are vertices of its hull, or with ``pairs`` of some projection's hull
        (``span``: ``_groups``)."""
        keep = np.zeros(len(X), bool)
        for idx in _groups(X.shape[1], pairs, span):
            keep[_qhull(X[:, idx] / self.hw[idx]).vertices] = True
        return X[keep]

    def facets(self, V: np.ndarray, pairs: bool = False, merge_deg: float = 0.0, span: int = 1,
               most: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(C, b)``: unit rows in x, ``C x <= b`` on every state of V (k, 2N), each offset the largest value
        over V (every row a supporting plane); raises ``ClosureError`` where a hull is flat.  Plain: the facets
        of conv(V).  ``pairs``: the facets of the 4-D hulls of V's projections on each two vehicles at most
        ``span`` apart (1: consecutive), lifted (a polytope containing conv(V), with far fewer facets than conv(V)
        has in 6 or more dimensions).
        ``merge_deg`` > 0: a facet whose normal (in the box's scaled coordinates) lies within that angle of one
        kept before it is dropped (a polytope containing the first's, with fewer rows).  ``most``: where more
        rows than that remain, the angle grows by ``MERGE_STEP_DEG`` until they fit (the claim's facet limit)."""
        n = V.shape[1]
        rows = []
        for idx in _groups(n, pairs, span):
            eq = _qhull(V[:, idx] / self.hw[idx]).equations
            Z = np.zeros((len(eq), n))
            Z[:, idx] = eq[:, :-1] / np.linalg.norm(eq[:, :-1], axis=1, keepdims=True)
            rows.append(Z)
        Z = full = np.vstack(rows)
        deg = merge_deg
        if deg > 0.0:
            Z = _spread(full, float(np.cos(np.radians(deg))))
        while most is not None and len(Z) > most:
            deg += MERGE_STEP_DEG
            Z = _spread(full, float(np.cos(np.radians(deg))))
        C = Z / self.hw
        C /= np.linalg.norm(C, axis=1, keepdims=True)
        return C, np.max(V @ C.T, axis=0)


def uses_pairs(vehicles: int, pairs: bool | None) -> bool:
    """Whether the closure's hulls are pairwise (``pairs``; None: the default, pairwise from N = 3 on)."""
    return vehicles >= 3 if pairs is None else pairs


def _groups(n: int, pairs: bool, span: int = 1) -> list[np.ndarray]:
    """The coordinates of each hull: all n, or (n >= 6 and ``pairs``) those of each two vehicles i < j with
    ``j - i <= span`` (1: each two consecutive vehicles)."""
    if not pairs or n <= 4:
        return [np.arange(n)]
    vehicles = n // 2
    return [np.array([2 * i, 2 * i + 1, 2 * j, 2 * j + 1]) for i in range(vehicles)
            for j in range(i + 1, min(i + span, vehicles - 1) + 1)]


def _qhull(Z: np.ndarray) -> ConvexHull:
    """qhull's hull of Z; once more with joggled input (``QJ``) after a topology error of nearly coplanar
    points; ``ClosureError`` where the points span no full-dimensional hull."""
    try:
        return ConvexHull(Z)
    except QhullError:
        try:
            return ConvexHull(Z, qhull_options="QJ")
        except QhullError as exc:
            raise ClosureError(f"the reachable states span no full-dimensional hull: {str(exc).splitlines()[0]}"
                               ) from exc


def inside(X: np.ndarray, C: np.ndarray, b: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """X (k, n) pulled towards ``centre`` (a point with ``C centre < b``) just enough to satisfy ``C x <= b``:
    the LP's points, which may sit outside P by the solver's tolerance, made points of P (up to rounding)."""
    slack = b - C @ centre
    over = (X - centre) @ C.T
    t = np.min(np.where(over > slack, slack / np.maximum(over, 1e-300), 1.0), axis=1)
    return centre + (X - centre) * np.clip(t, 0.0, 1.0)[:, None]


def _spread(Z: np.ndarray, cos_min: float) -> np.ndarray:
    """The rows of Z (unit, (m, n)) kept greedily in order: one is dropped where its cosine with a kept row
    exceeds ``cos_min``."""
    kept: list[int] = []
    for j in range(len(Z)):
        if not kept or float(np.max(Z[kept] @ Z[j])) <= cos_min:
            kept.append(j)
    return Z[kept]


def simulate(loop: JointLoop, X0: np.ndarray, seqs: np.ndarray, hull: Hull) -> np.ndarray:
    """The hull vertices of every state of the trajectories from each start of X0 (k, 2N) under each leader of
    ``seqs`` (m, T), starts included."""
    X = np.repeat(X0, len(seqs), axis=0)
    A = np.tile(seqs, (len(X0), 1))
    kept = [hull.vertices(X0)]
    for k in range(seqs.shape[1]):
        X = loop.step(X, A[:, k])
        kept.append(hull.vertices(X))
    return hull.vertices(np.vstack(kept))


def closure(loop: JointLoop, half_widths: np.ndarray, s: float, rounds: int = 12, steps: int = 200,
            accept: float = 1.01, seed: int = 0, pairs: bool | None = None, merge_deg: float = 0.0,
            span: int = 1, most: int | None = None) -> Closure:
    """The closure of the module doc at start scale s (progress logged every round); ``pairs`` (None: for N >= 3),
    ``span``, ``merge_deg`` and ``most`` (the most rows): the polytope of each round from ``Hull.facets`` so (a
    superset of the hull: a state out of the box after round 0 then says only that this closure fails, not that
    every convex set does)."""
    hw = np.asarray(half_widths, dtype=np.float64)
    n = len(hw)
    hull = Hull(hw, seed + 1)
    seqs = leaders(steps, loop.a_max, seed=seed)
    corners = np.array(list(itertools.islice(itertools.product((-1.0, 1.0), repeat=n), MAX_CORNERS))) * hw * s
    started = time.perf_counter()
    V = simulate(loop, corners, seqs, hull)
    pairs = uses_pairs(loop.vehicles, pairs)
    V = hull.exact_vertices(V, pairs, span)
    exact_hull = not pairs and merge_deg <= 0.0
    worst = np.inf
    for k in range(rounds):
        out = np.max(np.abs(V) / hw, axis=1)
        if np.any(out > 1.0):
            j = int(np.argmax(out))
            if k == 0:  # round 0 keeps simulated states only
                raise ClosureError(f"no invariant set in the box contains {s:g} * box: the state {V[j].tolist()} "
                                   "(a simulated trajectory from it) leaves the box")
            if exact_hull:
                raise ClosureError(f"no convex invariant set in the box contains {s:g} * box: the state "
                                   f"{V[j].tolist()} (the future of an image of a point of the hull of reachable "
                                   "states) leaves the box")
            raise ClosureError(f"the closure at {s:g} * box leaves the box: the state {V[j].tolist()} (the future "
                               "of an image of a point of a polytope around the reachable states: pairwise hulls or "
                               "merged facets, so this says nothing of other invariant sets)")
        C, b = hull.facets(V, pairs, merge_deg, span, most)
        try:
            sup = loop.support(C, b, lower=True)
        except OracleError as exc:
            raise ClosureError(f"the oracle failed on the closure's hull: {exc}") from exc
        worst = float(np.max(sup.h / b))
        log.info("closure round %d: %d vertices, %d facets, extent / box %s, worst image %.4f of its facet "
                 "(%.0f s)", k, len(V), len(C), np.round(np.max(np.abs(V), axis=0) / hw, 3).tolist(), worst,
                 time.perf_counter() - started)
        if worst <= accept:
            return Closure(C, b, V, k, worst)
        X = inside(sup.points, C, b, V.mean(axis=0))
        images = np.vstack([loop.step(X, a) for a in (-loop.a_max, loop.a_max)])
        futures = simulate(loop, images, seqs[:IMAGE_LEADERS, : steps // 2], hull)
        V = hull.exact_vertices(np.vstack([V, images, futures]), pairs, span)
    C, b = hull.facets(V, pairs, merge_deg, span, most)
    return Closure(C, b, V, rounds, worst)
