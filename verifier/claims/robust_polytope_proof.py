"""The joint-polytope robust claim's proof (``verifier.claims.robust_polytope``): the MILP and the verdicts.

One model in units ``x = s y`` (s: P's power-of-two scale): ``y`` (2N) with ``C y <= b / s`` and its certified
extents as column bounds, ``a_0`` a column in ``[-a_max, a_max]`` [m/s^2], and the N clamped controller copies
``u_i = pi(s y_i)`` (``encode_copy``, the first layer scaled exactly by s).  With ``g_ji = dt c_j,(e_v of i) / s``,

    c_j . f(x, a_0) / s = (c_j A) . y + g_j1 a_0 + sum_(i < N) (g_j,i+1 - g_ji) u_i - g_jN u_N,

one objective per facet on the same model (``HighsSolver.solve_objectives``, re-costed in place), one model
per set of copies the facets read (``groups``: a copy no objective reads is left out; a dense facet reads all
N, a facet over vehicles i-1 and i two).  Every facet is first bounded by the model's LP relaxation (which
contains every point of the MILP, so its bound is valid); only the facets it does not prove are solved as
MILPs (a model of at most 6 binaries enumerated by LPs).  HiGHS's bound is widened by its resolution and mapped
back by s.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from verifier.claims.robust_polytope import PolytopeCheck, polytope_in_box
from verifier.claims.robust_set import ROBUST_SET_IN_BOX, ROBUST_SET_INVARIANCE, excess_rounded_up
from verifier.claims.robust_set_proof import _solve_all, _Tally
from verifier.compiled.problem import CompiledNetwork
from verifier.encoding.conditions import encode_copy
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, Status


def _weights(check: PolytopeCheck) -> tuple[np.ndarray, np.ndarray]:
    """``(G, D)``, each (m, N): ``g_ji`` of the module doc (a_0's coefficient is ``G[:, 0]``) and u_i's
    coefficient ``D[:, i]`` in ``c_j . f / s``."""
    G = check.dt * check.set.C[:, 1::2] / check.scale
    return G, np.hstack([G[:, 1:] - G[:, :-1], -G[:, -1:]])


def groups(D: np.ndarray) -> dict[tuple[int, ...], np.ndarray]:
    """The facets (indices) by the controller copies their objective reads (``D[j, i] != 0``).  A copy only
    defines u_i from x_i (feasible for every x_i in its bounds), so a copy no objective reads changes no maximum
    and is left out of that group's model: a facet over vehicles i-1, i holds two copies, whatever N is."""
    out: dict[tuple[int, ...], list[int]] = {}
    for j, row in enumerate(D != 0.0):
        out.setdefault(tuple(int(i) for i in np.flatnonzero(row)), []).append(j)
    return {k: np.array(v) for k, v in out.items()}


def _model(check: PolytopeCheck, options: VerifyOptions, copies: tuple[int, ...], facets: np.ndarray
           ) -> tuple[Milp, list[tuple[np.ndarray, float]]]:
    """The model of the module doc with only the controller copies ``copies`` (``groups``) and a zero objective,
    and one ``(coefficients, constant)`` objective (``c_j . f / s``) per facet of ``facets``."""
    C, b, s, n = check.set.C, check.set.b, check.scale, check.set.C.shape[1]
    ylo, yhi = check.set.lo / s, check.set.hi / s
    pad = 1e-6 * np.maximum(np.abs(ylo), np.abs(yhi)) + 1e-12
    ylo, yhi = ylo - pad, yhi + pad
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions)  # type: ignore[arg-type]
    y = builder.add_vars(ylo, yhi)
    builder.add_constraints(y.affine(C), -np.inf, b / s)
    a0 = builder.add_vars(np.array([-check.a_max]), np.array([check.a_max]))
    pi = check.controller
    scaled = CompiledNetwork(((pi.layers[0][0] * s, pi.layers[0][1]),) + pi.layers[1:], pi.negative_slope, pi.clamp)
    us = [encode_copy(enc, scaled, None, y.rows(slice(2 * i, 2 * i + 2)), ylo[2 * i: 2 * i + 2],
                      yhi[2 * i: 2 * i + 2], f"pi(x_{i + 1})")[0] for i in copies]
    milp = builder.build(Expr(np.zeros((1, builder.num_cols)), np.zeros(1)))
    cols = milp.num_cols
    A = np.eye(n)
    A[np.arange(0, n, 2), np.arange(1, n, 2)] = check.dt
    G, D = _weights(check)
    G, D = G[facets], D[facets][:, list(copies)]
    coef = (C[facets] @ A) @ y.padded(cols) + np.outer(G[:, 0], a0.padded(cols)[0])
    const = np.zeros(len(facets))
    if copies:
        U = Expr.concat(us)
        coef, const = coef + D @ U.padded(cols), D @ U.const
    return milp, [(coef[k], float(const[k])) for k in range(len(facets))]


def _bounds(check: PolytopeCheck, options: VerifyOptions, deadline: float | None, tally: _Tally, tol: np.ndarray
            ) -> tuple[list[tuple[float | None, np.ndarray | None]], int, int]:
    """Per facet (the widened bound in y units or None, the solver's point), by one model per ``groups`` entry:
    the LP relaxation first (a valid bound: it contains every MILP point), the MILP only for the facets it does
    not prove (a model without binaries is not split: it is one LP per facet).  Also the most binaries of a
    model and the facets solved as MILPs."""
    m = check.set.C.shape[0]
    answers: list[tuple[float | None, np.ndarray | None]] = [(None, None)] * m
    most = exact = 0
    whole = (tuple(range(check.vehicles)), np.arange(m))
    first = _model(check, options, *whole)
    # without binaries (a controller affine on P) every facet is an LP: one model, no split
    split = groups(_weights(check)[1]) if first[0].num_binaries else dict([whole])
    for copies, facets in split.items():
        milp, objectives = first if copies == whole[0] and len(facets) == m else _model(check, options, copies,
                                                                                          facets)
        most = max(most, milp.num_binaries)
        relaxed = dataclasses.replace(milp, integrality=np.zeros_like(milp.integrality))
        for j, answer in zip(facets, _solve_all(relaxed, objectives, options, deadline, tally), strict=True):
            answers[j] = answer
        if milp.num_binaries:
            left = np.flatnonzero(_margins([answers[j] for j in facets], check.scale, check.set.b[facets],
                                           tol[facets]) > 0.0)
            exact += left.size
            if left.size:
                solved = _solve_all(milp, [objectives[k] for k in left], options, deadline, tally)
                for k, answer in zip(left, solved, strict=True):
                    answers[facets[k]] = answer
    return answers, most, exact


def _margins(answers: list[tuple[float | None, np.ndarray | None]], s: float, b: np.ndarray, tol: np.ndarray
             ) -> np.ndarray:
    """Per facet ``bound_j - b_j + tol_j`` (rounded up; inf where a solve proved nothing), bound_j = s times the
    widened bound in y units."""
    bound = np.array([np.inf if bd is None else math.nextafter(bd * s, math.inf) for bd, _ in answers])
    return excess_rounded_up(bound, b) + tol


def _violated(check: PolytopeCheck, x: np.ndarray, a0: float, value: float, why: str, common: dict
              ) -> ConditionResult:
    return ConditionResult(status=Status.VIOLATED, max_violation=value, counterexample=[float(t) for t in x],
                           disturbance=[float(a0)] + [0.0] * check.vehicles, **common,
                           message=f"a state of P and a_0 = {a0:.6g} m/s^2 where f(x, a_0) leaves P by {value:.4g} "
                                   f"(float64 re-checked; {why})")


def polytope_results(check: PolytopeCheck, options: VerifyOptions, deadline: float | None
                     ) -> dict[str, ConditionResult]:
    """``robust_set_invariance`` and ``robust_set_in_box`` of the joint polytope (module doc of
    ``verifier.claims.robust_polytope``)."""
    started = time.perf_counter()
    in_box = polytope_in_box(check, options, started)
    started = time.perf_counter()
    common: dict = dict(mode=options.claim.mode, tolerance=options.claim.tolerance, scale=1.0,
                        bounds=options.encoding.bounds)
    x, a0, value = check.worst(check.attack_points())
    if value > check.margin(ROBUST_SET_INVARIANCE, x, a0):
        return {ROBUST_SET_INVARIANCE: _violated(check, x, a0, value, "found by the attack, no MILP solved",
                                                 dict(common, solve_time_s=time.perf_counter() - started,
                                                      subproblems=0)),
                ROBUST_SET_IN_BOX: in_box}
    tally = _Tally()
    s, C, b = check.scale, check.set.C, check.set.b
    tol = options.claim.tolerance * s * np.linalg.norm(C, axis=1)
    answers, most, exact_facets = _bounds(check, options, deadline, tally, tol)
    margin = _margins(answers, s, b, tol)
    failed = np.flatnonzero(~(margin <= 0.0))
    bound = np.array([np.inf if bd is None else bd for bd, _ in answers])
    worst = float(margin.max())
    stats = dict(common, solve_time_s=time.perf_counter() - started, nodes=tally.nodes, binaries=tally.binaries,
                 subproblems=tally.solved, ran_out="time_limit" if tally.ran_out and failed.size else None)
    if not failed.size:
        j = int(np.argmax(margin))
        return {ROBUST_SET_INVARIANCE: ConditionResult(
            status=Status.VERIFIED, upper_bound=worst, **stats,
            message=(f"{C.shape[0]} facets over P (the controller copies each facet reads, at most {most} binaries; "
                     f"the LP relaxation, then the MILP for {exact_facets}; |a_0| <= {check.a_max:g} m/s^2): every "
                     f"facet holds with tolerance {options.claim.tolerance:g} "
                     f"of P's scale {s:g}; closest facet {j} ({-float(margin[j]) / max(abs(float(b[j])), 1e-300):.3g} "
                     "of its offset inside)")),
            ROBUST_SET_IN_BOX: in_box}
    pts = [sol[: C.shape[1]] * s for _, sol in answers if sol is not None]
    X = check.set.pull_inside(np.array(pts)) if pts else np.zeros((0, C.shape[1]))
    x, a0, value = check.worst(np.vstack([X, check.attack_points()]))
    j = int(failed[0])
    why = (f"facet {j}'s MILP proved nothing in time" if bound[j] == np.inf
           else f"{failed.size} facet bounds exceed their offsets")
    if value > check.margin(ROBUST_SET_INVARIANCE, x, a0):
        result = _violated(check, x, a0, value, why, stats)
    else:
        result = ConditionResult(status=Status.UNKNOWN, upper_bound=worst if np.isfinite(worst) else None, **stats,
                                 message=f"not proven: {why} (tolerance included); no float64 counterexample found")
    return {ROBUST_SET_INVARIANCE: result, ROBUST_SET_IN_BOX: in_box}

