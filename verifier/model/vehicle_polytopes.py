"""The certificate's optional ``robust_set``: one polygon per vehicle, the product set the robust claim keeps.

``P = {x : c_j . x_i <= b_ij for every vehicle i and facet j}``, ``x_i = (e_p [m], e_v [m/s])`` vehicle i's
error state.  ``facets`` (m, 2) holds the rows ``c_j``, shared by every vehicle; ``offsets`` (N, m) the
offsets ``b_ij`` in the facets' units (metres where ``c_j`` is unitless on e_p).  Every offset is > 0, so
the origin lies strictly inside every polygon, and the facets' normals leave no gap of half a turn or more,
so every polygon is bounded.  ``verifier.claims.robust_set`` proves that P is invariant for every leader
with ``|a_0(k)| <= system.leader_accel_max`` and lies in the region box.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator

from verifier.model.certificate_systems import STRICT

MAX_FACETS = 256
"""The most facets a vehicle's polygon may have."""
MAX_OFFSETS = 100_000
"""The most offsets (vehicles times facets) a certificate may carry."""
MAX_VALUE = 1e6
"""The largest magnitude of a facet entry or an offset (the region's scale is metres and m/s)."""


def _largest_gap(C: np.ndarray) -> float:
    """The largest angle [rad] between consecutive facet normals, sorted by angle (2 pi for one normal)."""
    angles = np.sort(np.arctan2(C[:, 1], C[:, 0]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * math.pi]))
    return float(gaps.max())


class VehiclePolytopes(BaseModel):
    """``robust_set`` (module doc): ``{kind: vehicle_polytopes, facets (m, 2), offsets (N, m)}``."""

    model_config = STRICT
    kind: Literal["vehicle_polytopes"]
    facets: list[list[float]] = Field(
        min_length=3, max_length=MAX_FACETS,
        description="rows c_j = (c_p [1/m], c_v [s/m]) of every vehicle's polygon {z : c_j . z <= b_ij}")
    offsets: list[list[float]] = Field(
        min_length=1, description="offsets b_ij (> 0), one row of m per vehicle i = 1..N")

    @model_validator(mode="after")
    def _shapes(self) -> VehiclePolytopes:
        m = len(self.facets)
        for j, row in enumerate(self.facets):
            if len(row) != 2:
                raise ValueError(f"facets[{j}]: expected 2 entries (e_p, e_v), got {len(row)}")
        for i, row in enumerate(self.offsets):
            if len(row) != m:
                raise ValueError(f"offsets[{i}]: expected {m} entries (one per facet), got {len(row)}")
        if len(self.offsets) * m > MAX_OFFSETS:
            raise ValueError(f"offsets: {len(self.offsets)} x {m} entries, more than the limit {MAX_OFFSETS}")
        C, b = self.arrays()
        for name, a in (("facets", C), ("offsets", b)):
            if not np.all(np.isfinite(a)) or float(np.abs(a).max()) > MAX_VALUE:
                raise ValueError(f"{name}: every entry must be finite with magnitude <= {MAX_VALUE:g}")
        if np.any(np.hypot(C[:, 0], C[:, 1]) == 0.0):
            j = int(np.argmin(np.hypot(C[:, 0], C[:, 1])))
            raise ValueError(f"facets[{j}]: a zero row bounds nothing")
        if np.any(b <= 0.0):
            i, j = (int(t) for t in np.argwhere(b <= 0.0)[0])
            raise ValueError(f"offsets[{i}][{j}] = {b[i, j]:g}: every offset must be > 0 (the origin strictly inside "
                             "every polygon)")
        if _largest_gap(C) >= math.pi * (1.0 - 1e-9):
            raise ValueError("facets: the polygons are unbounded (two consecutive facet normals are half a turn or "
                             "more apart); add facets in every direction")
        return self

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(C (m, 2), b (N, m))`` as float64."""
        return np.asarray(self.facets, dtype=np.float64), np.asarray(self.offsets, dtype=np.float64)

    @property
    def vehicles(self) -> int:
        return len(self.offsets)
