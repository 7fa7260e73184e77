"""How networks become MILP constraints: each layer's affine map, its bounds, then its activation.

The operators themselves (forward, interval bound, MILP encoding side by side) are in
``verifier.encoding.operators``; where bounds come from is ``verifier.encoding.bounds``.  ``Encoder.network`` chains
them
layer by layer: ``z = W y + b`` (an affine expression, no variable), sound bounds of ``z``
(``bounds.tighten``), then ``y = sigma(z)`` (a binary only for unstable neurons, see
``operators.LeakyReLU.encode``).  A layer after one with mirrored pre-activations starts from the paired
interval (``bounds.paired_interval``), which is never looser than IBP.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from verifier.encoding.bounds import LpSolver, paired_interval, tighten
from verifier.encoding.milp import Expr, MilpBuilder
from verifier.encoding.operators import Affine, EncodingStats, LeakyReLU
from verifier.options import BoundsMethod
from verifier.solvers.highs_backend import HighsSolver


@dataclass
class Encoder:
    """Encodes networks into ``builder`` with bounds from ``method`` (see ``verifier.encoding.bounds``; LP bounds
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
        ``objective_sign * net(x)`` (with ``self.reductions``), hidden neurons in which the objective is
        non-increasing (``monotone_neurons``) get no binary (see ``LeakyReLU.encode``).
        Returns the output expression and its bounds.
        """
        act = LeakyReLU(negative_slope)
        lower, upper = x_lower, x_upper
        relaxable = None
        if self.reductions and objective_sign is not None:
            relaxable = monotone_neurons(layers, objective_sign)
        previous = None
        for k, (W, b) in enumerate(layers):
            op = Affine(W, b)
            z = op.encode(x)
            ibp = op.interval(lower, upper)
            if previous is not None:
                plo, phi = paired_interval(W, b, *previous, negative_slope)
                ibp = np.maximum(ibp[0], plo), np.minimum(ibp[1], phi)
            zlo, zhi = self.bounds(z, ibp, f"{name}.layers[{k}]")
            if k == len(layers) - 1:
                return z, (zlo, zhi)
            convex_ok = None if relaxable is None else relaxable[k]
            x = act.encode(self.builder, z, zlo, zhi, self.stats, convex_ok, share_phases=self.reductions)
            lower, upper = act.interval(zlo, zhi)
            previous = (z, zlo, zhi)
        raise AssertionError("unreachable: a network has at least one layer")


def monotone_neurons(layers: list[tuple[np.ndarray, np.ndarray]] | tuple[tuple[np.ndarray, np.ndarray], ...],
                     objective_sign: float) -> list[np.ndarray]:
    """Per hidden layer, the neurons in which a maximised ``objective_sign * net(x)`` is non-increasing.

    Last hidden layer: ``objective_sign * w_L[j] <= 0``.  Earlier layer k: every neuron ``i`` of layer k+1
    that reads neuron j (``W_{k+1}[i, j] != 0``) does so with a positive weight and is itself such a
    neuron.  For these neurons ``y >= z, y >= a z`` alone is exact (``LeakyReLU.encode``'s ``convex_ok``):
    lowering a relaxed ``y_j`` onto ``sigma(z_j)`` lowers the pre-activations of its readers, whose true
    values (sigma is monotone) then lie below their relaxed ones, and so on to the output, so the true
    point at the same x is feasible and its objective is no smaller.  The maximum is unchanged, and every
    relaxed point has a network output no smaller than the true one at its x."""
    W_last = layers[-1][0]
    flags = [np.asarray(objective_sign * W_last[0] <= 0.0)] if W_last.shape[0] == 1 else [
        np.zeros(W_last.shape[1], bool)]
    for k in range(len(layers) - 2, 0, -1):
        W = layers[k][0]  # reads layer k-1
        reads = W != 0.0
        ok = ~reads | ((W > 0.0) & flags[0][:, None])
        flags.insert(0, ok.all(axis=0))
    return flags
