"""An independent second formulation of the two MILPs through CVXPY (HiGHS as its solver).

Written separately from ``verifier.encoding.operators`` and ``verifier.encoding.network`` on purpose (neuron by neuron,
with explicit variables for every layer and IBP bounds only) so that the tests can cross-check the
native formulation against it.  It is slow by design and only meant for small networks.  CVXPY turns
the maximisation into a minimisation and drops the constant offset; we only read ``problem.value``
(which includes it) and the variables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import Problem
from verifier.encoding.bounds import ibp_network
from verifier.encoding.operators import interval_affine
from verifier.model.certificate import Certificate
from verifier.options import Condition


@dataclass(frozen=True)
class CvxpyResult:
    """The optimum of the maximisation, its maximiser x, and the solver status string."""

    value: float
    x: np.ndarray
    status: str


def _leaky(cp, z, lo: np.ndarray, hi: np.ndarray, negative_slope: float, cons: list):
    """``y = max(negative_slope z, z)`` elementwise, with a binary per neuron with lo < 0 < hi."""
    ys = []
    for i in range(lo.shape[0]):
        if lo[i] >= 0:
            ys.append(z[i])
        elif hi[i] <= 0:
            ys.append(negative_slope * z[i])
        else:
            y = cp.Variable()
            d = cp.Variable(boolean=True)
            cons += [y >= z[i], y >= negative_slope * z[i],
                     y <= negative_slope * z[i] + (1 - negative_slope) * hi[i] * d,
                     y <= z[i] - (1 - negative_slope) * lo[i] * (1 - d)]
            ys.append(y)
    return cp.hstack(ys)


def _network(cp, layers, negative_slope, x, lo, hi, cons):
    bounds = ibp_network(layers, negative_slope, lo, hi)
    y = x
    for k, (W, b) in enumerate(layers):
        z = W @ y + b
        if k == len(layers) - 1:
            return z, bounds[k]
        y = _leaky(cp, z, bounds[k][0], bounds[k][1], negative_slope, cons)
    raise AssertionError("unreachable")


def _clamp(cp, r, rlo, rhi, lower, upper, cons):
    """``min(max(r, lower), upper)`` with binaries where the bounds straddle a limit."""
    s = _leaky(cp, r - lower, rlo - lower, rhi - lower, 0.0, cons) + lower
    slo, shi = np.maximum(rlo, lower), np.maximum(rhi, lower)
    t = _leaky(cp, upper - s, upper - shi, upper - slo, 0.0, cons)
    return upper - t, (np.minimum(slo, upper), np.minimum(shi, upper))


def solve_with_cvxpy(cert: Certificate, condition: Condition) -> CvxpyResult:
    """Maximise the violation of ``condition`` over the region with CVXPY + HiGHS (IBP bounds)."""
    import cvxpy as cp  # optional (dev extra), only for this cross-check

    problem = Problem.from_certificate(cert)
    lower, upper = problem.lower, problem.upper
    n = lower.shape[0]
    x = cp.Variable(n)
    cons: list = [x >= lower, x <= upper]
    V = problem.lyapunov
    Vx, _ = _network(cp, list(V.layers), V.negative_slope, x, lower, upper, cons)
    if condition == "positivity":
        ts = []
        for i in range(n):
            if lower[i] >= 0:
                ts.append(x[i])
            elif upper[i] <= 0:
                ts.append(-x[i])
            else:
                t = cp.Variable()
                a = cp.Variable(boolean=True)
                cons += [t >= x[i], t >= -x[i], t <= x[i] + 2 * lower[i] * (a - 1), t <= 2 * upper[i] * a - x[i]]
                ts.append(t)
        objective = problem.eps1 * cp.sum(cp.hstack(ts)) - Vx[0]
    else:
        net = problem.controller
        us, ulo, uhi = [], [], []
        for idx in problem.inputs:
            r, (rlo, rhi) = _network(cp, list(net.layers), net.negative_slope, x[idx], lower[idx], upper[idx], cons)
            if net.clamp is not None:
                r, (rlo, rhi) = _clamp(cp, r, rlo, rhi, net.clamp.lower, net.clamp.upper, cons)
            us.append(r)
            ulo.append(rlo)
            uhi.append(rhi)
        u = cp.hstack(us)
        x_next = problem.A @ x + problem.B @ u
        AB = np.hstack([problem.A, problem.B])
        nlo, nhi = interval_affine(AB, np.zeros(n), np.concatenate([lower, *ulo]), np.concatenate([upper, *uhi]))
        Vn, _ = _network(cp, list(V.layers), V.negative_slope, x_next, nlo, nhi, cons)
        objective = Vn[0] - (1 - problem.eps2) * Vx[0]
    problem = cp.Problem(cp.Maximize(objective), cons)
    problem.solve(solver=cp.HIGHS, mip_rel_gap=0.0, mip_abs_gap=1e-9)
    return CvxpyResult(float(problem.value), np.asarray(x.value, dtype=np.float64), str(problem.status))
