"""A certificate's robust product set (issue 30) and its closed loop in float64, read from the JSON itself.

The set (the certificate's ``robust_set``, ``kind: vehicle_polytopes``)::

    P = {x : c_j . x_i <= b_ij for every vehicle i and facet j}

``facets`` C (m, 2): rows ``c_j = (c_jp [1/m], c_jv [s/m])``; ``offsets`` b (N, m), every ``b_ij > 0`` (the
origin inside P); ``x_i = (e_p [m], e_v [m/s])`` (paper eq. 5).  The loop, written here from the certificate's
model (not from the verifier's disturbance matrices, so the two can be compared)::

    x_i(k+1) = A x_i(k) + B (u_(i-1)(k) - u_i(k)),  A = [[1, dt], [0, 1]],  B = (0, dt),
    u_0 = a_0 (the leader, |a_0| <= a_max = system.leader_accel_max),  u_i = pi(x_i) (clamped by output_bounds).

``s*``: the largest s with ``s * box`` inside P (box = the certificate's region), at most 1.  Used by
``bench/robust_product_sim.py``; the verifier's own code is not needed (``robust_set`` is stripped before the
pydantic model reads the rest).
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import PlatoonSystem
from verifier.model.certificate_io import parse_certificate

SYSTEM_NUMBERS = ("leader_accel_max", "velocity_disturbance_max", "headway", "min_gap")
"""The platoon system's disturbance and safety fields [m/s^2, m/s, m, m], read from the JSON by ``load``."""


@dataclass(frozen=True)
class ProductSet:
    """``facets`` (m, 2) and ``offsets`` (N, m) of P (module doc)."""

    facets: np.ndarray
    offsets: np.ndarray

    @classmethod
    def from_json(cls, doc: dict) -> ProductSet:
        """From a ``robust_set`` object; ``ValueError`` naming the field on bad input."""
        if not isinstance(doc, dict) or doc.get("kind") != "vehicle_polytopes":
            raise ValueError("robust_set.kind must be 'vehicle_polytopes'")
        try:
            C = np.asarray(doc["facets"], dtype=np.float64)
            b = np.asarray(doc["offsets"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"robust_set needs numeric 'facets' (m x 2) and 'offsets' (N x m): {exc}") from None
        if C.ndim != 2 or C.shape[1] != 2 or len(C) == 0:
            raise ValueError(f"robust_set.facets must be m x 2 (c_p, c_v), got shape {C.shape}")
        if not np.all(np.any(C != 0.0, axis=1)):
            raise ValueError(f"robust_set.facets[{int(np.argmin(np.any(C != 0.0, axis=1)))}] is zero")
        if b.ndim != 2 or b.shape[1] != C.shape[0]:
            raise ValueError(f"robust_set.offsets must be N x {C.shape[0]} (one per vehicle and facet), got {b.shape}")
        if not (np.all(np.isfinite(C)) and np.all(np.isfinite(b))):
            raise ValueError("robust_set.facets and offsets must be finite")
        if not np.all(b > 0.0):
            i, j = np.argwhere(b <= 0.0)[0]
            raise ValueError(f"robust_set.offsets[{i}][{j}] = {b[i, j]:g} <= 0: the origin must be inside P")
        return cls(C, b)

    @property
    def vehicles(self) -> int:
        return self.offsets.shape[0]

    def ratio(self, X: np.ndarray) -> np.ndarray:
        """``max_j (c_j . x_i - b_ij) / b_ij`` for X of shape (batch, N, 2): shape (batch, N); > 0: x_i outside
        P_i."""
        return ((X @ self.facets.T - self.offsets) / self.offsets).max(axis=-1)

    def start_scale(self, lower: np.ndarray, upper: np.ndarray) -> float:
        """s* (module doc): ``min_ij b_ij / max_{x_i in box_i} c_j . x_i``, at most 1 (``lower``, ``upper``: the
        region, shape (2N,))."""
        lo, hi = lower.reshape(-1, 1, 2), upper.reshape(-1, 1, 2)
        C = self.facets[None]
        top = np.maximum(C * lo, C * hi).sum(axis=-1)  # (N, m)
        with np.errstate(divide="ignore"):
            s = np.where(top > 0.0, self.offsets / np.where(top > 0.0, top, 1.0), np.inf)
        return float(min(1.0, s.min()))

    def vertices(self, i: int) -> np.ndarray:
        """The vertices of P_i (shape (v, 2), counter-clockwise), from the pairwise intersections of its facet
        lines; ``ValueError`` where P_i is unbounded."""
        C, b = self.facets, self.offsets[i]
        if _unbounded(C):
            raise ValueError(f"P_{i + 1} is unbounded: add facets that bound e_p and e_v")
        j, k = np.triu_indices(len(C), 1)
        det = C[j, 0] * C[k, 1] - C[j, 1] * C[k, 0]
        ok = np.abs(det) > 1e-12 * np.linalg.norm(C[j], axis=1) * np.linalg.norm(C[k], axis=1)
        j, k, det = j[ok], k[ok], det[ok]
        x = np.stack([(b[j] * C[k, 1] - b[k] * C[j, 1]) / det, (C[j, 0] * b[k] - C[k, 0] * b[j]) / det], axis=1)
        inside = np.all(x @ C.T <= b * (1.0 + 1e-9), axis=1)
        V = x[inside]
        if len(V) < 3:
            raise ValueError(f"P_{i + 1} is empty or unbounded: its facets do not enclose the origin")
        V = np.unique(np.round(V, 12), axis=0)
        centre = V.mean(axis=0)
        return V[np.argsort(np.arctan2(V[:, 1] - centre[1], V[:, 0] - centre[0]))]

    def spacing_bounds(self, i: int) -> tuple[float, float]:
        """The smallest and largest spacing error [m] on P_i."""
        V = self.vertices(i)
        return float(V[:, 0].min()), float(V[:, 0].max())

    def sample(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` points uniform in P (each vehicle independently uniform in P_i, by rejection from P_i's
        bounding box): shape (count, N, 2)."""
        out = np.empty((count, self.vehicles, 2))
        for i in range(self.vehicles):
            V = self.vertices(i)
            lo, hi = V.min(axis=0), V.max(axis=0)
            got = np.empty((0, 2))
            while len(got) < count:
                Y = rng.uniform(lo, hi, size=(4 * count, 2))
                got = np.vstack([got, Y[np.all(self.offsets[i] >= Y @ self.facets.T, axis=1)]])
            out[:, i] = got[:count]
        return out

    def scaled(self, factor: np.ndarray | float) -> ProductSet:
        """The same facets with every offset times ``factor`` (a scalar or shape (N, 1) / (N, m))."""
        return ProductSet(self.facets, self.offsets * factor)

    def to_json(self) -> dict:
        return {"kind": "vehicle_polytopes", "facets": self.facets.tolist(), "offsets": self.offsets.tolist()}


def _unbounded(C: np.ndarray) -> bool:
    """Whether the cone ``{d : C d <= 0}`` has a nonzero direction (then every P_i is unbounded).  In the plane
    such a cone's edge rays lie on lines ``c_j . d = 0``, so the perpendiculars ``+-(c_jv, -c_jp)`` decide."""
    D = np.vstack([np.stack([C[:, 1], -C[:, 0]], axis=1), np.stack([-C[:, 1], C[:, 0]], axis=1)])
    D = D / np.linalg.norm(D, axis=1, keepdims=True)
    Cn = C / np.linalg.norm(C, axis=1, keepdims=True)
    return bool(np.any(np.all(D @ Cn.T <= 1e-12, axis=1)))


@dataclass(frozen=True)
class Loop:
    """The certificate's closed loop (module doc): ``controller`` pi (2 -> 1, clamped), ``dt`` [s], ``a_max``
    [m/s^2], the region ``lower``/``upper`` (shape (N, 2)), ``headway``/``min_gap`` [m] (None: not declared)."""

    controller: CompiledNetwork
    vehicles: int
    dt: float
    a_max: float
    lower: np.ndarray
    upper: np.ndarray
    headway: float | None
    min_gap: float | None

    @property
    def controller_width(self) -> int:
        """The widest layer of pi (neurons)."""
        return max(W.shape[0] for W, _ in self.controller.layers)

    def step(self, X: np.ndarray, a0: np.ndarray) -> np.ndarray:
        """One step: X (batch, N, 2), a0 (batch,) [m/s^2] -> (batch, N, 2)."""
        batch = X.shape[0]
        U = self.controller(X.reshape(-1, 2)).reshape(batch, self.vehicles)
        prev = np.concatenate([a0[:, None], U[:, :-1]], axis=1)
        out = np.empty_like(X)
        out[..., 0] = X[..., 0] + self.dt * X[..., 1]
        out[..., 1] = X[..., 1] + self.dt * (prev - U)
        return out

    def outside_box(self, X: np.ndarray) -> np.ndarray:
        """Per vehicle, whether x_i is outside the region (tolerance 1e-9 of the bound): (batch, N) bool."""
        tol = 1e-9 * np.maximum(np.abs(self.lower), np.abs(self.upper))
        return np.any((self.lower - tol > X) | (self.upper + tol < X), axis=-1)


@dataclass(frozen=True)
class Loaded:
    """A certificate file: its loop, its product set (None where it has no ``robust_set``) and its document."""

    loop: Loop
    product: ProductSet | None
    doc: dict


def load(path: str | Path) -> Loaded:
    """Read a platoon certificate; ``ValueError`` (one line) on a file that is not one."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the certificate: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a certificate is a JSON object")
    rest = copy.deepcopy(doc)
    raw = rest.pop("robust_set", None)
    system_doc = rest.get("system")
    if not isinstance(system_doc, dict) or system_doc.get("kind") != "platoon":
        raise ValueError(f"{path}: a platoon certificate is needed (system.kind platoon)")
    # the claim and the disturbance/safety fields are read here, not by the model: its rules for them (which
    # claim a disturbance needs) are the verifier's business, and the bench must run before and after them
    numbers = {key: system_doc.pop(key, None) for key in SYSTEM_NUMBERS}
    rest.pop("claim", None)
    try:
        cert = parse_certificate(rest)
    except Exception as exc:  # pydantic's ValidationError or the io layer's ValueError: one line either way
        raise ValueError(f"{path}: not a valid certificate: {str(exc).splitlines()[0]}") from None
    for key, value in numbers.items():
        ok = value is None or (isinstance(value, int | float) and not isinstance(value, bool)
                               and np.isfinite(value) and value >= 0.0)
        if not ok:
            raise ValueError(f"{path}: system.{key} must be a number >= 0, got {value!r}")
    system = cert.system
    assert isinstance(system, PlatoonSystem)
    product = None if raw is None else ProductSet.from_json(raw)
    if product is not None and product.vehicles != system.vehicles:
        raise ValueError(f"{path}: robust_set.offsets has {product.vehicles} rows for {system.vehicles} vehicles")
    lower, upper = (a.reshape(system.vehicles, 2) for a in cert.region.arrays())
    loop = Loop(CompiledNetwork.from_model(cert.controller), system.vehicles, float(system.dt),
                float(numbers["leader_accel_max"] or 0.0), lower, upper, numbers["headway"], numbers["min_gap"])
    return Loaded(loop, product, doc)
