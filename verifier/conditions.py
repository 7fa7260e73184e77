"""How positivity and decrease are assembled into MILPs (paper eq. 7a and 7b) over a box.

Both are maximisations whose first ``n`` columns are the state x (so a solution's ``x`` is
``solution[:n]``):

* positivity: ``max eps1 * ||x||_1 - V(x)``
* decrease:   ``max V(A x + B u(x)) - (1 - eps2) V(x)``, ``u`` the clamped controller copies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.bounds import interval_affine
from verifier.certificate import Certificate
from verifier.closed_loop import closed_loop
from verifier.encoding import Encoder, EncodingStats
from verifier.milp import Expr, Milp, MilpBuilder
from verifier.results import BoundsMethod, Condition


@dataclass(frozen=True)
class ConditionMilp:
    """A condition's MILP over the box ``[lower, upper]``; ``milp``'s columns ``[:n]`` are x."""

    condition: Condition
    milp: Milp
    n: int
    lower: np.ndarray
    upper: np.ndarray
    stats: EncodingStats


def _lyapunov(enc: Encoder, cert: Certificate, x: Expr, lo: np.ndarray, hi: np.ndarray, name: str,
              objective_sign: float) -> Expr:
    V, _ = enc.network(cert.lyapunov.arrays(), cert.lyapunov.activation.slope, x, lo, hi, name, objective_sign)
    return V


def controller_outputs(
    enc: Encoder, cert: Certificate, x: Expr, lower: np.ndarray, upper: np.ndarray
) -> tuple[Expr, np.ndarray, np.ndarray]:
    """Encode every controller copy with its clamp: the stacked ``u`` and its bounds (shape (m_total,))."""
    loop = closed_loop(cert)
    net = cert.controller
    layers, slope = net.arrays(), net.activation.slope
    outs, los, his = [], [], []
    for j, idx in enumerate(loop.inputs):
        r, (rlo, rhi) = enc.network(layers, slope, x.rows(idx), lower[idx], upper[idx], f"controller[{j}]")
        if net.output_bounds is not None:
            lb = np.asarray(net.output_bounds.lower, dtype=np.float64)
            ub = np.asarray(net.output_bounds.upper, dtype=np.float64)
            r, (rlo, rhi) = enc.clamp(r, rlo, rhi, lb, ub)
        outs.append(r)
        los.append(rlo)
        his.append(rhi)
    return Expr.concat(outs), np.concatenate(los), np.concatenate(his)


def build_condition(
    cert: Certificate,
    condition: Condition,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    method: BoundsMethod = "lp",
    reduce_binaries: bool = True,
) -> ConditionMilp:
    """The MILP of ``condition`` on the box ``[lower, upper]`` (default: the certificate's region).

    A face or slab is a box too (``lower[k] == upper[k]`` fixes x_k).  ``reduce_binaries``: V's last hidden
    layer is encoded without binaries where the objective's sign makes that exact (positivity and the
    ``-(1 - eps2) V(x)`` term for positive output weights, ``V(f(x))`` for negative ones), and parallel
    neurons share phase binaries (see ``verifier.encoding``).
    """
    if lower is None or upper is None:
        lower, upper = cert.region.arrays()
    n = cert.state_dim
    builder = MilpBuilder()
    enc = Encoder(builder, method, reduce_binaries)
    x = builder.add_vars(lower, upper)
    Vx = _lyapunov(enc, cert, x, lower, upper, "lyapunov(x)", -1.0)
    if condition == "positivity":
        objective = enc.l1_norm(x, lower, upper).scale(cert.eps1) + Vx.scale(-1.0)
    elif condition == "decrease":
        loop = closed_loop(cert)
        u, ulo, uhi = controller_outputs(enc, cert, x, lower, upper)
        x_next = x.affine(loop.A) + u.affine(loop.B)
        # IBP of the successor by intervals (the naive bound); the encoder intersects it with the
        # symbolic bound of A x + B u when its method asks.
        AB = np.hstack([loop.A, loop.B])
        nlo, nhi = interval_affine(AB, np.zeros(n), np.concatenate([lower, ulo]), np.concatenate([upper, uhi]))
        if method != "ibp":
            slo, shi = builder.interval(x_next)
            nlo, nhi = np.maximum(nlo, slo), np.minimum(nhi, shi)
        V_next = _lyapunov(enc, cert, x_next, nlo, nhi, "lyapunov(f(x))", 1.0)
        objective = V_next + Vx.scale(-(1.0 - cert.eps2))
    else:
        raise ValueError(f"unknown condition {condition!r}")
    return ConditionMilp(condition, builder.build(objective), n, lower, upper, enc.stats)
