"""The region of attraction a compositional proof certifies, and its start set s* (issues 19, 22, 23).

rho comes from W's floors on the faces (``verifier.strategies.compositional.floors``); the start set s* from a proven
upper bound of W on each distinct vehicle box; the string-stability ceiling q* and each vehicle's start
allowance in m and m/s from ``verifier.claims.string_ceiling``.
"""

from __future__ import annotations

import numpy as np

from verifier.claims.roa import FACE_TIME_LIMIT_S, SAMPLES
from verifier.claims.start_set import start_words
from verifier.claims.string_ceiling import ceiling_figures
from verifier.compiled.separable_parts import box_key
from verifier.compiled.separable_problem import SeparableProblem
from verifier.encoding.splitting import origin_off_interior
from verifier.options import VerifyOptions
from verifier.results import RegionOfAttraction, StartBox
from verifier.solvers.deadline import deadline_left
from verifier.strategies.compositional.floors import network_bound
from verifier.strategies.compositional.proof import Floors


def certified_region(problem: SeparableProblem, floors: Floors, options: VerifyOptions, deadline: float | None
                     ) -> RegionOfAttraction | None:
    """The region of attraction (``region_from_floors``) with its start set s* where one is proven."""
    region = region_from_floors(problem, floors)
    if region is None:
        return None
    s = separable_start_scale(problem, region.rho, options, deadline)
    if s is None or not s > 0.0:
        return region
    return region.model_copy(update={
        "start_scale": s,
        "start_box": StartBox(lower=[float(v) for v in s * problem.lower], upper=[float(v) for v in s * problem.upper]),
        "start_claim": start_words(s, problem.lower, problem.upper)})


def region_from_floors(problem: SeparableProblem, floors: Floors) -> RegionOfAttraction | None:
    """rho = min_i c_i m_i (W >= 0 on every box, m_i > 0 its floor on the faces): a boundary point has some
    x_i on the boundary of B_i, so V >= c_i m_i there; the sampled fraction, the per-vehicle levels, and in
    the user's units each vehicle's start allowance and the string-stability ceiling q*
    (``verifier.claims.string_ceiling``)."""
    if not floors.rate_possible or origin_off_interior(problem.lower, problem.upper) is not None:  # rule 4
        return None
    c = problem.weights
    rho = float(np.min(c * floors.m))
    rho = float(np.nextafter(rho, -np.inf))
    if not np.isfinite(rho) or rho <= 0.0:
        return None
    rng = np.random.default_rng(0)
    X = rng.uniform(problem.lower, problem.upper, size=(SAMPLES, problem.state_dim))
    fraction = float(np.mean(problem.V(X) <= rho))
    q = float(problem.decay_ratios[:-1].max()) if c.shape[0] > 1 else 0.0
    levels = [float(rho / ci) for ci in c]
    fig = ceiling_figures(problem, rho)
    ceiling = "" if fig.q_star is None else f" (this controller's string-stability ceiling is q* = {fig.q_star:.4g})"
    return RegionOfAttraction(
        rho=rho, box_fraction=fraction, decay_q=q, vehicle_levels=levels, q_star=fig.q_star,
        allowance_m=fig.allowance_m, allowance_mps=fig.allowance_mps,
        claim=(
            "{x : V(x) <= rho} lies in the box, is forward invariant and converges exponentially to 0; "
            f"vehicle i alone (the others at rest) may start anywhere with W(x_i) <= rho / c_i, from "
            f"{levels[0]:.3g} (vehicle 1) to {levels[-1]:.3g} (vehicle {c.shape[0]}), since the weights "
            f"decay by q = {q:.4g}{ceiling}; in the user's units vehicle 1 may start within "
            f"{fig.allowance_m[0]:.3g} m and {fig.allowance_mps[0]:.3g} m/s of its reference, vehicle "
            f"{c.shape[0]} within {fig.allowance_m[-1]:.3g} m and {fig.allowance_mps[-1]:.3g} m/s, one vehicle at a "
            "time (every vehicle at once: start_box) "
            f"(box_fraction from {SAMPLES} uniform samples, seed 0)"
        ),
    )


def separable_start_scale(problem: SeparableProblem, rho: float, options: VerifyOptions, deadline: float | None
                          ) -> float | None:
    """s*, the largest s with ``s * region`` inside ``{V <= rho}``, soundly from below: V is bias-free and the
    region contains 0, so ``max_{s region} V = s max_region V <= s sum_i c_i U_i`` with ``U_i`` a proven upper
    bound of W on vehicle i's box (one 2-variable MILP per distinct box, in units where the box and W are
    about 1); None where a MILP proved nothing in time."""
    upper: dict[bytes, float] = {}
    for (lo, hi), _ in problem.distinct_boxes():
        units, nproblem = problem.box_problems[box_key((lo, hi))][0]
        left = deadline_left(deadline)
        limit = FACE_TIME_LIMIT_S if left is None else min(FACE_TIME_LIMIT_S, left)
        u = network_bound(nproblem.W, lo / units.x_scale, hi / units.x_scale, options, limit, upper=True)
        if u is None:
            return None
        upper[box_key((lo, hi))] = u * units.w_scale
    total = float(sum(c * upper[box_key(b)] for c, b in zip(problem.weights, problem.boxes, strict=True)))
    if not total > 0.0:
        return None
    return float(np.nextafter(min(rho / np.nextafter(total, np.inf), 1.0), -np.inf))
