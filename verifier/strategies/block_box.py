"""The block-box plan: a RELATIVE proof of positivity ``V >= eps1 ||x||_1`` (derivation in docs/verifier.md).

The face plan proves ``eps1 ||x||_1 - V(x) <= ub`` in units where V's *largest* value is about 1; when V's
values spread over many decades (vehicle blocks weighted ``q^(i-1)``) the far blocks' margin is far below
HiGHS's tolerances.  Here each face of a block box around the level set ``{V = 1}`` is solved in units where
that face is about 1 (``verifier.strategies.level_units``), with its target relative to eps1
(``prove_positivity_block_box``);
``positivity_result`` turns the faces' bounds into a result and ``block_box_claim`` into the claim proven.

Every point the solver returns is re-evaluated in float64 on the (unscaled) problem, the referee.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import Problem
from verifier.encoding.milp import Expr, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.operators import L1Norm
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, ProvenClaim, Status
from verifier.solvers.highs_backend import HighsSolver, SolveOptions
from verifier.solvers.subproblem import PROVEN
from verifier.strategies.level_units import block_scales, describe_spread, level_points, scale_groups, scaled_loop

MIN_RELATIVE = 1e-8
"""The tightest relative bound asked of HiGHS (ten times its mip_abs_gap, in units where V is about 1)."""


@dataclass(frozen=True)
class BlockBoxOutcome:
    """The block-box positivity plan's answer (problem units): ``delta``: eps1 may be lowered by this
    (rounded up; None: not proven); ``point``/``violation``: the worst float64 point found, moved into the
    region along its ray (None: none); ``scales``: B's half-widths D; ``proven``: every face proven."""

    delta: float | None
    point: np.ndarray | None
    violation: float | None
    proven: bool
    scales: np.ndarray
    nodes: int
    binaries: int
    faces: int
    notes: tuple[str, ...]


def _into_region(problem: Problem, y: np.ndarray) -> np.ndarray:
    """``t y`` with the largest t > 0 keeping it in the region (a box around 0), clipped into it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(y > 0, problem.upper / y, np.where(y < 0, problem.lower / y, np.inf))
    t_min = float(np.min(t))
    return np.clip(y * t_min if np.isfinite(t_min) else y, problem.lower, problem.upper)


def prove_positivity_block_box(problem: Problem, options: VerifyOptions, loss: float,
                               deadline: float | None = None) -> BlockBoxOutcome:
    """Positivity ``V >= eps1 ||x||_1`` on the region (V bias-free, region around 0) from the faces of a
    block box ``B``: per scale group a power-of-two half-width ``D_g``, the extent of sampled points of
    ``{V = 1}`` (on the region's side of 0 in every coordinate; B may reach past the region).  Every x of
    the region but 0 is ``t y``, t > 0, y on a face ``x_j = +-D_j`` of B, where ``||y||_1 >= D_j``; so
    ``eps1 ||y||_1 - V(y) <= u_j`` on that face gives ``V(x) >= (eps1 - max_j u_j / D_j) ||x||_1`` (both
    sides positively homogeneous).  Each face MILP is solved in units ``x = D x'`` (``scaled_loop``) with
    its cutoff at 0 and its target ``loss eps1 D_j``, so the loss is relative to eps1 on every face,
    whatever V's spread."""
    groups = scale_groups(problem)
    pts = level_points(problem, problem.lower, problem.upper, 1.0, inside=False)  # B may reach past the region
    if not pts.size:
        raise ValueError("no sampled direction with V > 0")
    D = block_scales(groups, np.maximum(np.abs(pts).max(axis=0), np.finfo(float).tiny))
    lo_b = np.where(problem.lower < 0.0, -D, 0.0)
    hi_b = np.where(problem.upper > 0.0, D, 0.0)
    loop = scaled_loop(problem, lo_b, hi_b, D, 1.0, np.clip(pts / D, lo_b / D, hi_b / D))
    lo, hi = loop.lower, loop.upper
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions, deadline=deadline)
    x = builder.add_vars(lo, hi)
    V = loop.lyapunov
    Vx, _ = enc.network(V.layers, V.negative_slope, x, lo, hi, "lyapunov(x)", -1.0)
    norm = Expr.constant(np.zeros(1))
    for k in range(problem.state_dim):  # ||D x'||_1 = sum_k D_k |x'_k|, each |x'_k| on its own unit scale
        ak = L1Norm.encode(builder, x.rows(np.array([k])), lo[k: k + 1], hi[k: k + 1], enc.stats)
        norm = norm + ak.scale(problem.eps1 * D[k])
    milp = builder.build(norm + Vx.scale(-1.0))
    solver = HighsSolver(options.execution.verbose)
    delta, proven, nodes, faces = 0.0, True, 0, 0
    best_v, best_p = -np.inf, None
    failed: list[tuple[int, str]] = []  # (coordinate, why) of every face not proven
    for j in range(problem.state_dim):
        for b in (lo[j], hi[j]):
            if b == 0.0:
                continue
            faces += 1
            if deadline is not None and time.perf_counter() >= deadline:
                proven = False
                failed.append((j, "time limit reached"))
                continue
            col_lo, col_hi = milp.col_lower.copy(), milp.col_upper.copy()
            col_lo[j] = col_hi[j] = b
            target = max(loss * problem.eps1 * D[j], MIN_RELATIVE)
            left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
            res = solver.solve(dataclasses.replace(milp, col_lower=col_lo, col_upper=col_hi),
                               SolveOptions(cutoff=0.0, target=target, time_limit_s=left,
                                            threads=options.execution.threads))
            nodes += res.nodes
            if res.solution is not None:
                p = _into_region(problem, np.clip(res.solution[: problem.state_dim], lo, hi) * D)
                v = float(problem.violation("positivity", p)[0])
                if v > best_v:
                    best_v, best_p = v, p
            if res.status not in PROVEN or res.upper_bound is None:
                proven = False
                failed.append((j, "time limit reached" if res.status.value == "time_limit" else res.status.value))
                continue
            if res.upper_bound > target and not best_v > 0.0:
                proven = False
            if res.upper_bound > 0.0:
                delta = max(delta, math.nextafter(res.upper_bound / D[j], math.inf))
            if best_v > 0.0 and options.claim.mode == "prove":
                break
    return BlockBoxOutcome(delta if proven else None, best_p, None if best_p is None else best_v, proven, D,
                           nodes, milp.num_binaries, faces, _face_notes(failed, faces))


def _face_notes(failed: list[tuple[int, str]], faces: int) -> tuple[str, ...]:
    """One short note per reason the faces in ``failed`` ((coordinate, why), 0-based coordinates) were
    not proven, e.g. ``time limit reached on 170 of 400 faces (of x_29 to x_199)``: a count and a range,
    whatever N (a note per face made a 12,664-character message at N = 100)."""
    notes = []
    for why in dict.fromkeys(w for _, w in failed):
        js = [j for j, w in failed if w == why]
        where = f"x_{js[0]}" if min(js) == max(js) else f"x_{min(js)} to x_{max(js)}"
        notes.append(f"{why} on {len(js)} of {faces} faces (of {where})")
    return tuple(notes)


def positivity_result(problem: Problem, options: VerifyOptions, started: float) -> tuple[ConditionResult, float | None]:
    """Positivity by the block-box plan as a result in ``problem``'s units (normalised), and the delta that
    lowers eps1 (None: not proven).  Verified needs every face proven within ``loss eps1 D_j``, i.e.
    ``delta <= loss eps1``, with ``loss`` half of ``max_eps_loss`` (the claim's rounding stays inside)."""
    claim = options.claim
    loss = 0.5 * claim.max_eps_loss
    deadline = None if options.search.time_limit_s is None else started + options.search.time_limit_s
    l1_max = float(np.maximum(-problem.lower, problem.upper).sum())
    common = dict(mode=claim.mode, bounds=options.encoding.bounds, tolerance=loss * problem.eps1 * l1_max)
    try:
        out = prove_positivity_block_box(problem, options, loss, deadline)
    except ValueError as exc:
        return ConditionResult(status=Status.UNKNOWN, solve_time_s=time.perf_counter() - started,
                               message=f"block-box plan not applicable: {exc}", **common), None
    violated = out.violation is not None and out.violation > 0.0
    done = not violated and out.proven and out.delta is not None and out.delta <= loss * problem.eps1
    status = Status.VIOLATED if violated else (Status.VERIFIED if done else Status.UNKNOWN)
    desc = (f"block-box plan: the faces of a box around the level set V = 1 ({describe_spread(out.scales)}; "
            f"{out.faces} face MILPs, cutoff 0, each within {loss:g} eps1 x its half-width, in units where V is "
            f"about 1 on every face; HiGHS mip_abs_gap 1e-09, feasibility tolerance 1e-09)")
    head = {Status.VIOLATED: "a counterexample (not proven worst)", Status.VERIFIED: "proven"}.get(
        status, "; ".join(out.notes) or "not proven within the tolerance")
    point = None if out.point is None else [float(v) for v in out.point]
    return ConditionResult(
        status=status, solve_time_s=time.perf_counter() - started, binaries=out.binaries, nodes=out.nodes,
        subproblems=out.faces, max_violation=out.violation,
        upper_bound=None if out.delta is None else out.delta * l1_max,
        counterexample=point if violated else None, worst_point=None if violated else point,
        ran_out="time_limit" if status is Status.UNKNOWN and any("time limit" in n for n in out.notes) else None,
        message=f"{head}; {desc}", **common), out.delta


def block_box_claim(problem: Problem, delta: float, slack: float) -> ProvenClaim:
    """The positivity claim proven by the block-box plan: eps1 lowered by ``delta`` (V's units per unit of
    ``||x||_1``, rounded up); as stated when ``delta`` is 0.  ``slack``: the additive bound (V's units)."""
    eps1 = problem.eps1
    if delta == 0.0:
        return ProvenClaim(statement=f"V(x) >= {eps1:.6g} ||x||_1 on the region, as stated (block-box plan)",
                           eps=eps1, delta=0.0, slack=0.0, as_stated=True)
    eps = math.nextafter(eps1 - delta, -math.inf)
    return ProvenClaim(statement=(f"V(x) >= {eps:.6g} ||x||_1 on the region (eps1 {eps1:.6g} lowered by {delta:.3g}: "
                                  "the block-box plan's face bounds over the faces' half-widths)"),
                       eps=eps, delta=delta, slack=max(slack, 0.0), as_stated=False)
