"""The certificate's ``robust_set`` of kind ``polytope``: one coupled polytope over the whole platoon state.

``P = {x in R^2N : C x <= b}``, x the platoon's error state in the verifier's order
``x = (e_p1 [m], e_v1 [m/s], e_p2, e_v2, ..., e_pN, e_vN)`` (vehicle i's pair at columns 2i-2, 2i-1).  ``facets``
(m, 2N) holds the rows ``c_j``, ``offsets`` (m,) the offsets ``b_j`` (> 0: the origin strictly inside P).  P must
be bounded: the largest and smallest of every coordinate over P are finite, checked here by 4N LPs
(``coordinate_lps``, whose optima ``verifier.compiled.joint_set`` turns into certified extents).  Unlike the
product set (``verifier.model.vehicle_polytopes``) P couples the vehicles, so a follower's facet need not absorb
its predecessor's worst command over a whole polygon.  ``verifier.claims.robust_polytope`` proves that P is
invariant for every leader with ``|a_0(k)| <= system.leader_accel_max`` and lies in the region box.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field, PrivateAttr, model_validator

from verifier.model.certificate_systems import STRICT

MAX_FACETS = 4096
"""The most facets the joint polytope may have."""
MAX_VEHICLES = 10
"""The most vehicles (2N = 20 coordinates): one MILP per facet holds N controller copies."""
MAX_VALUE = 1e6
"""The largest magnitude of a facet entry or an offset (the region's scale is metres and m/s)."""


@dataclass(frozen=True)
class CoordinateLps:
    """The 4N LPs ``max x_k`` and ``max -x_k`` over P (order: +x_1, -x_1, +x_2, ...): per LP its optimal point
    (2n, n) and its dual multipliers ``y >= 0`` with ``C^T y ~ +-e_k`` (2n, m)."""

    points: np.ndarray
    duals: np.ndarray


def coordinate_lps(C: np.ndarray, b: np.ndarray) -> CoordinateLps | str:
    """The LPs of ``CoordinateLps`` by scipy's HiGHS, or why P is not bounded (a one-line reason)."""
    from scipy.optimize import linprog  # here, not at import: scipy.optimize costs every CLI start about 0.3 s

    n = C.shape[1]
    points, duals = np.zeros((2 * n, n)), np.zeros((2 * n, C.shape[0]))
    for k in range(n):
        for sign in (1.0, -1.0):
            cost = np.zeros(n)
            cost[k] = -sign  # linprog minimises
            res = linprog(cost, A_ub=C, b_ub=b, bounds=(None, None), method="highs")
            what = f"{'largest' if sign > 0 else 'smallest'} x[{k}] ({'e_p' if k % 2 == 0 else 'e_v'} of vehicle " \
                   f"{k // 2 + 1})"
            if res.status == 3:
                return f"P is unbounded: the {what} over P is infinite; add facets in that direction"
            if res.status != 0:
                return f"the LP for the {what} over P failed ({res.message})"
            row = 2 * k + (0 if sign > 0 else 1)
            points[row] = res.x
            duals[row] = np.maximum(-np.asarray(res.ineqlin.marginals, dtype=np.float64), 0.0)
    return CoordinateLps(points, duals)


class JointPolytope(BaseModel):
    """``robust_set`` (module doc): ``{kind: polytope, facets (m, 2N), offsets (m,)}``."""

    model_config = STRICT
    kind: Literal["polytope"]
    facets: list[list[float]] = Field(
        min_length=3, max_length=MAX_FACETS,
        description="rows c_j of P = {x : C x <= b} over the whole state x = (e_p1 [m], e_v1 [m/s], ..., e_pN, e_vN): "
                    "2N entries each, at least 2N + 1 rows")
    offsets: list[float] = Field(min_length=3, max_length=MAX_FACETS, description="offsets b_j (> 0), one per facet")
    _lps: CoordinateLps | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _shapes(self) -> JointPolytope:
        m, n = len(self.facets), len(self.facets[0])
        if n % 2 or n == 0:
            raise ValueError(f"facets[0]: expected 2N entries (e_p, e_v per vehicle), got {n}")
        if n > 2 * MAX_VEHICLES:
            raise ValueError(f"facets: {n // 2} vehicles, more than the joint polytope's limit {MAX_VEHICLES} "
                             "(one MILP per facet holds every controller copy); use kind vehicle_polytopes")
        for j, row in enumerate(self.facets):
            if len(row) != n:
                raise ValueError(f"facets[{j}]: expected {n} entries (as facets[0]), got {len(row)}")
        if len(self.offsets) != m:
            raise ValueError(f"offsets: expected {m} entries (one per facet), got {len(self.offsets)}")
        if m < n + 1:
            raise ValueError(f"facets: {m} rows bound no polytope in {n} dimensions (at least {n + 1})")
        C, b = self.arrays()
        for name, a in (("facets", C), ("offsets", b)):
            if not np.all(np.isfinite(a)) or float(np.abs(a).max()) > MAX_VALUE:
                raise ValueError(f"{name}: every entry must be finite with magnitude <= {MAX_VALUE:g}")
        zero = np.flatnonzero(~np.any(C != 0.0, axis=1))
        if zero.size:
            raise ValueError(f"facets[{int(zero[0])}]: a zero row bounds nothing")
        if np.any(b <= 0.0):
            j = int(np.flatnonzero(b <= 0.0)[0])
            raise ValueError(f"offsets[{j}] = {b[j]:g}: every offset must be > 0 (the origin strictly inside P)")
        lps = coordinate_lps(C, b)
        if isinstance(lps, str):
            raise ValueError(f"facets: {lps}")
        self._lps = lps
        return self

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(C (m, 2N), b (m,))`` as float64."""
        return np.asarray(self.facets, dtype=np.float64), np.asarray(self.offsets, dtype=np.float64)

    @property
    def vehicles(self) -> int:
        return len(self.facets[0]) // 2

    def lps(self) -> CoordinateLps:
        """The validator's coordinate LPs (solved again where the model was built without validation)."""
        if self._lps is None:
            lps = coordinate_lps(*self.arrays())
            assert not isinstance(lps, str), lps
            self._lps = lps
        return self._lps
