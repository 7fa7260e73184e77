"""How networks become MILP constraints: each layer's affine map, its bounds, then its activation.

The operators themselves (forward, interval bound, MILP encoding side by side) are in
``verifier.operators``; where bounds come from is ``verifier.bounds``.  ``Encoder.network`` chains them
layer by layer: ``z = W y + b`` (an affine expression, no variable), sound bounds of ``z``
(``bounds.tighten``), then ``y = sigma(z)`` (a binary only for unstable neurons, see
``operators.LeakyReLU.encode``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from verifier.bounds import LpSolver, tighten
from verifier.highs_backend import HighsSolver
from verifier.milp import Expr, MilpBuilder
from verifier.operators import Affine, EncodingStats, LeakyReLU
from verifier.options import BoundsMethod


@dataclass
class Encoder:
    """Encodes networks into ``builder`` with bounds from ``method`` (see ``verifier.bounds``; LP bounds
    are solved by ``lp_solver``); ``reductions`` allows binary-free last layers where the objective's
    sign makes them exact and shared phase binaries between parallel neurons (False: one binary per
    unstable neuron, the paper's)."""

    builder: MilpBuilder
    method: BoundsMethod = "lp"
    reductions: bool = True
    lp_solver: LpSolver = field(default_factory=HighsSolver)
    stats: EncodingStats = field(default_factory=EncodingStats)
    deadline: float | None = None  # a time.perf_counter() value: no LP bounds after it (see bounds.tighten)

    def bounds(self, z: Expr, ibp: tuple[np.ndarray, np.ndarray], name: str) -> tuple[np.ndarray, np.ndarray]:
        """Sound bounds of ``z`` (recorded in ``stats.layer_bounds`` under ``name``)."""
        lower, upper = tighten(self.method, self.builder, z, ibp, self.lp_solver, self.stats, self.deadline)
        self.stats.layer_bounds.append((name, lower, upper))
        return lower, upper

    def network(
        self,
        layers: list[tuple[np.ndarray, np.ndarray]] | tuple[tuple[np.ndarray, np.ndarray], ...],
        negative_slope: float,
        x: Expr,
        x_lower: np.ndarray,
        x_upper: np.ndarray,
        name: str,
        objective_sign: float | None = None,
    ) -> tuple[Expr, tuple[np.ndarray, np.ndarray]]:
        """Encode ``net(x)``; ``[x_lower, x_upper]`` bounds ``x`` (IBP starts there).

        ``objective_sign``: for a scalar network whose output enters the maximised objective only as
        ``objective_sign * net(x)`` (with ``self.reductions``), last-layer neurons whose output weight
        makes the objective non-increasing in them get no binary (see ``LeakyReLU.encode``).
        Returns the output expression and its bounds.
        """
        act = LeakyReLU(negative_slope)
        lower, upper = x_lower, x_upper
        for k, (W, b) in enumerate(layers):
            op = Affine(W, b)
            z = op.encode(x)
            zlo, zhi = self.bounds(z, op.interval(lower, upper), f"{name}.layers[{k}]")
            if k == len(layers) - 1:
                return z, (zlo, zhi)
            convex_ok = None
            if self.reductions and objective_sign is not None and k == len(layers) - 2:
                convex_ok = objective_sign * layers[-1][0][0] <= 0.0
            x = act.encode(self.builder, z, zlo, zhi, self.stats, convex_ok, share_phases=self.reductions)
            lower, upper = act.interval(zlo, zhi)
        raise AssertionError("unreachable: a network has at least one layer")
