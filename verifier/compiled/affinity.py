"""How far a 2-input controller is from an affine law on its box: is a "learned" controller really learned?

A certificate's controller ``u = clamp(pi(x))`` may be a network that computes an affine law exactly (the
``start_n*`` and ``platoon_n100*`` files carry ``u = 1.2 e_p + 8 e_v`` clamped to +-5 m/s^2).  This module
measures, on the box ``lower <= x <= upper`` (shape (2,) each, [m, m/s]):

* ``max_deviation``: the largest ``|u(x) - (c0 + c . x)|`` [m/s^2] over the evaluated points for the best
  affine fit found (the Chebyshev fit on the points, by LP, or the least-squares fit, whichever deviates
  less), and ``share`` = ``max_deviation / range``, ``range = max u - min u`` over the points;
* the same for the network before its clamp (``raw_deviation``), so that "affine and clamped" is told
  apart from "nonlinear".

The points: a dense ``grid x grid`` grid of the box plus the box's corners and, for the first hidden layer,
where each neuron's switching line ``w . x + b = 0`` crosses the box's edges and the other neurons' lines
(the vertices of the first layer's linear regions; deeper layers' breaks are found only by the grid).
The numbers are measurements on these points, not proofs: the best fit on the whole box can deviate
slightly more than ``max_deviation`` says, never less than the Chebyshev fit's deviation on the points.

``classify`` reads them: ``affine`` (raw and clamped output affine to round-off), ``affine, clamped`` (the
raw output is affine, its clamp is active somewhere on the box), else ``nonlinear``.  Round-off is
``ROUNDOFF`` times the output's scale ``max |u|`` (at least 1 m/s^2).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import ControllerNetwork

ROUNDOFF = 1e-9
"""A deviation below this times ``max(1, max |u|)`` is round-off: the law is affine."""

DEFAULT_GRID = 201
"""Points per axis of the dense grid (201 x 201 = 40,401 points)."""


@dataclass(frozen=True)
class Affinity:
    """The measurement of one controller on one box (module doc).

    ``kind``: ``affine``, ``affine, clamped`` or ``nonlinear``; ``max_deviation`` [m/s^2] and ``share``
    (of ``range``) for the clamped output; ``raw_deviation`` [m/s^2] before the clamp; ``range`` [m/s^2];
    ``fit``: the best fit's ``(c0, c_p, c_v)`` [m/s^2, 1/s^2, 1/s]; ``points``: how many were evaluated.
    """

    kind: str
    max_deviation: float
    share: float
    raw_deviation: float
    range: float
    fit: tuple[float, float, float]
    points: int

    def line(self) -> str:
        """One line for a report, e.g. ``nonlinear: largest deviation from its best affine fit 0.41 m/s^2
        (4.1% of its range 10 m/s^2; before its clamp 0.3 m/s^2)`` or ``affine, clamped: u = 1.2 e_p + 8 e_v
        before its clamp (off by 7e-15 m/s^2)``."""
        if self.kind == "nonlinear":
            return (f"nonlinear: largest deviation from its best affine fit {self.max_deviation:.3g} m/s^2 "
                    f"({100.0 * self.share:.3g}% of its range {self.range:.3g} m/s^2; before its clamp "
                    f"{self.raw_deviation:.3g} m/s^2)")
        c0, cp, cv = self.fit
        law = f"u = {cp:.4g} e_p + {cv:.4g} e_v" + ("" if abs(c0) <= 1e-12 else f" + {c0:.4g}")
        if self.kind == "affine, clamped":
            return f"affine, clamped: {law} before its clamp (off by {self.raw_deviation:.1e} m/s^2)"
        return f"affine: {law} (off by {self.max_deviation:.1e} m/s^2)"

    def to_json(self) -> dict[str, object]:
        return {"kind": self.kind, "max_deviation": self.max_deviation, "share": self.share,
                "raw_deviation": self.raw_deviation, "range": self.range, "fit": list(self.fit),
                "points": self.points}


def evaluation_points(net: CompiledNetwork, lower: np.ndarray, upper: np.ndarray,
                      grid: int = DEFAULT_GRID) -> np.ndarray:
    """The points of the module doc: (M, 2) [m, m/s]."""
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    axes = [np.linspace(lower[j], upper[j], grid) for j in range(2)]
    pts = [np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)]
    pts.append(np.array(list(itertools.product(*zip(lower, upper, strict=True)))))
    W, b = net.layers[0]
    lines = [(w, c) for w, c in zip(W, b, strict=True) if np.any(w != 0.0)]
    for w, c in lines:  # a switching line meets the box's edges
        for j in range(2):
            if w[1 - j] == 0.0:
                continue
            for fixed in (lower[j], upper[j]):
                x = np.empty(2)
                x[j] = fixed
                x[1 - j] = -(c + w[j] * fixed) / w[1 - j]
                pts.append(x[None])
    for (w1, c1), (w2, c2) in itertools.combinations(lines, 2):  # two switching lines meet
        M = np.stack([w1, w2])
        if abs(np.linalg.det(M)) > 1e-12 * np.abs(M).max() ** 2:
            pts.append(np.linalg.solve(M, -np.array([c1, c2]))[None])
    P = np.concatenate(pts)
    inside = np.all(np.abs(P - (lower + upper) / 2) <= (upper - lower) / 2 + 1e-12, axis=1)
    return np.clip(P[inside], lower, upper)


LP_POINTS = 4000
"""The Chebyshev LP sees at most about this many of the points (every k-th); its fit is then re-evaluated on all."""


def best_affine_fit(X: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, float]:
    """The affine fit ``c0 + c . x`` of ``u`` (M,) on ``X`` (M, 2) with the smaller largest deviation of
    the Chebyshev fit (LP, scipy's HiGHS, on every k-th point, ``LP_POINTS``) and the least-squares fit;
    returns ``((c0, c_p, c_v), deviation)``, the deviation re-evaluated in float64 on all M points."""
    from scipy.optimize import linprog

    A = np.column_stack([np.ones(len(X)), X])
    candidates = [np.linalg.lstsq(A, u, rcond=None)[0]]
    # min t subject to -t <= A c - u <= t, variables (c0, c_p, c_v, t)
    step = max(1, len(X) // LP_POINTS)
    As, us = A[::step], u[::step]
    ones = np.ones((len(As), 1))
    res = linprog(np.array([0.0, 0.0, 0.0, 1.0]),
                  A_ub=np.vstack([np.hstack([As, -ones]), np.hstack([-As, -ones])]),
                  b_ub=np.concatenate([us, -us]), bounds=[(None, None)] * 3 + [(0.0, None)], method="highs")
    if res.status == 0:
        candidates.append(res.x[:3])
    devs = [float(np.max(np.abs(A @ c - u))) for c in candidates]
    best = int(np.argmin(devs))
    return candidates[best], devs[best]


def measure(net: ControllerNetwork | CompiledNetwork, lower: np.ndarray, upper: np.ndarray,
            grid: int = DEFAULT_GRID) -> Affinity:
    """The controller's affinity on the box ``lower <= x <= upper`` (shape (2,) each) (module doc)."""
    compiled = net if isinstance(net, CompiledNetwork) else CompiledNetwork.from_model(net)
    if compiled.in_features != 2 or compiled.layers[-1][0].shape[0] != 1:
        raise ValueError("the affinity test takes a controller with 2 inputs and 1 output")
    X = evaluation_points(compiled, lower, upper, grid)
    raw = compiled.raw(X)[:, 0]
    u = compiled(X)[:, 0]
    fit, dev = best_affine_fit(X, u)
    raw_fit, raw_dev = best_affine_fit(X, raw)
    span = float(u.max() - u.min())
    tol = ROUNDOFF * max(1.0, float(np.abs(u).max()))
    raw_tol = ROUNDOFF * max(1.0, float(np.abs(raw).max()))
    if dev <= tol:
        kind = "affine"
    elif raw_dev <= raw_tol:
        kind, fit = "affine, clamped", raw_fit
    else:
        kind = "nonlinear"
    return Affinity(kind=kind, max_deviation=dev, share=dev / span if span > 0 else 0.0, raw_deviation=raw_dev,
                    range=span, fit=(float(fit[0]), float(fit[1]), float(fit[2])), points=len(X))


def controller_box(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box a platoon's controller sees: the hull of every vehicle's slice of the region (2N,) -> (2,)."""
    lo, hi = np.asarray(lower, dtype=np.float64).reshape(-1, 2), np.asarray(upper, dtype=np.float64).reshape(-1, 2)
    return lo.min(axis=0), hi.max(axis=0)


def certificate_affinity(cert, grid: int = DEFAULT_GRID) -> Affinity | None:  # noqa: ANN001 - a Certificate
    """The affinity of a platoon certificate's controller on the hull of its vehicles' boxes; None when
    the system is not a platoon or the controller is not a 2-input, 1-output law (a linear system's report
    keeps to its own words: no spacing or velocity errors, issue 33)."""
    net = cert.controller
    if getattr(cert.system, "kind", None) != "platoon" or net.in_features != 2 or net.out_features != 1:
        return None
    return measure(net, *controller_box(*cert.region.arrays()), grid=grid)
