"""The floors a compositional proof rests on (issue 19; ``verifier.strategies.compositional.proof``'s module doc).

For the decrease: the homogeneous hole of the closed loop (``verifier.encoding.splitting.homogeneous_scale``) and,
per distinct vehicle box, a proven lower bound of W on its faces at non-zero bounds; for the supply the
same of h.  Each face MILP is a scalar network over a 1-variable-fixed box (``network_bound``), solved in
units where the box and the network are about 1 (``SeparableProblem.box_problems``).  Where a floor is high
enough, a positivity or supply part is proven from it without its MILP (``positivity_from_floor``,
``supply_from_floor``).
"""

from __future__ import annotations

import numpy as np

from verifier.claims.roa import FACE_TIME_LIMIT_S
from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.separable_parts import Part, box_key
from verifier.compiled.separable_problem import SeparableProblem
from verifier.encoding.milp import MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.splitting import homogeneous_scale, slab_boxes
from verifier.kinds import Condition
from verifier.options import VerifyOptions
from verifier.results import PartResult, Status
from verifier.solvers.deadline import deadline_left
from verifier.solvers.highs_backend import MIP_FEASIBILITY_TOL, HighsSolver, SolveOptions
from verifier.strategies.compositional.proof import Floors


def measure_floors(problem: SeparableProblem, conditions: list[Condition], options: VerifyOptions,
                   deadline: float | None) -> tuple[Floors, np.ndarray | None]:
    """W's floors (and, for the decrease, the hole) and, for a decrease with followers, h's floors per
    vehicle (shape (N,), nan where unknown): what ``conditions`` (the ones still open) need."""
    decrease = "decrease" in conditions
    w_floors = floors_by_box(problem, face_minima(problem, options, deadline))
    h_floors = None
    if decrease and problem.vehicles > 1:
        h_floors = floors_by_box(problem, face_minima(problem, options, deadline, supply=True))
    hole = homogeneous_scale(problem, options.encoding.bounds, deadline) if decrease else 0.0  # type: ignore[arg-type]
    return Floors(w_floors, hole), h_floors


def face_minima(problem: SeparableProblem, options: VerifyOptions, deadline: float | None, supply: bool = False
                ) -> dict[bytes, float | None]:
    """Per distinct vehicle box, a proven lower bound of W (``supply``: of h) on its faces at non-zero bounds
    (None where HiGHS proved nothing in time), each face MILP in units where the box and W (h) are about 1
    (``problem.box_problems``)."""
    out: dict[bytes, float | None] = {}
    for (lo, hi), _ in problem.distinct_boxes():
        units, nproblem = problem.box_problems[box_key((lo, hi))][1 if supply else 0]
        net = nproblem.h if supply else nproblem.W
        f_min: float | None = np.inf
        for flo, fhi in slab_boxes(lo, hi, 1.0):
            left = deadline_left(deadline)
            if left is not None and left <= 1e-3:
                f_min = None
                break
            limit = FACE_TIME_LIMIT_S if left is None else min(FACE_TIME_LIMIT_S, left)
            f = network_bound(net, flo / units.x_scale, fhi / units.x_scale, options, limit, upper=False)
            if f is None:
                f_min = None
                break
            f_min = min(f_min, f * units.w_scale)
        out[box_key((lo, hi))] = f_min
    return out


def floors_by_box(problem: SeparableProblem, min_on_faces: dict[bytes, float | None]) -> np.ndarray:
    """Per vehicle, its box's proven floor (nan where unknown): shape (N,)."""
    return np.array([np.nan if min_on_faces.get(box_key(b)) is None else float(min_on_faces[box_key(b)])  # type: ignore[arg-type]
                     for b in problem.boxes])



def network_bound(net: CompiledNetwork, lo: np.ndarray, hi: np.ndarray, options: VerifyOptions,
                  time_limit_s: float, upper: bool) -> float | None:
    """A proven bound of a scalar network over the box: ``upper`` an upper bound of ``max net``, else a
    lower bound of ``min net``; None if HiGHS proved nothing in time.  Widened by HiGHS's feasibility
    tolerance: its bounds hold up to it (measured: the monolithic face MILPs of a 5-vehicle twin put
    min V 0.8e-9 above a sampled boundary point of V = 4.7e-9)."""
    sign = 1.0 if upper else -1.0
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions)
    z = builder.add_vars(lo, hi)
    value, _ = enc.network(net.layers, net.negative_slope, z, lo, hi, "W(z)", sign)
    solver = HighsSolver(verbose=options.execution.verbose)
    result = solver.solve(builder.build(value if upper else value.scale(-1.0)),
                          SolveOptions(time_limit_s=time_limit_s, threads=options.execution.threads))
    if result.upper_bound is None:
        return None
    widen = MIP_FEASIBILITY_TOL * (1.0 + abs(result.upper_bound))
    return result.upper_bound + widen if upper else -result.upper_bound - widen


def positivity_from_floor(problem: SeparableProblem, part: Part, floors: Floors | None, tol: float
                          ) -> PartResult | None:
    """A positivity part proven without its MILP, where W's floor on the faces pays for it: W >= m on the faces
    of B and ``||z||_1 <= L`` on B (L = sum of the largest |bounds|), so ``W >= (m / L) ||z||_1`` on the faces
    and, W being positively homogeneous, on all of B; ``eps1 / c <= m / L`` then proves the part with bound
    0.  None where it does not (the part's MILP decides)."""
    if part.kind != "positivity" or floors is None:
        return None
    idx = np.asarray(part.vehicles) - 1
    m = float(floors.m[idx].min())
    lo, hi = part.box
    L = float(np.maximum(np.abs(lo), np.abs(hi)).sum())
    if not (np.isfinite(m) and m > 0.0 and L > 0.0) or not part.scale * L <= m:
        return None
    return PartResult(name=part.name, kind="positivity", vehicles=list(part.vehicles), status=Status.VERIFIED,
                      upper_bound=0.0, tolerance=tol,
                      message=(f"no MILP: W >= {m:.3g} on the box's faces and ||z||_1 <= {L:.3g}, so W >= "
                               f"{m / L:.3g} ||z||_1 >= eps1 / c ||z||_1 = {part.scale:.3g} ||z||_1 on the box"))


def supply_from_floor(part: Part, h_floors: np.ndarray | None, tol: float) -> PartResult | None:
    """A supply part proven without its MILP: h >= m_h > 0 on the faces of the box and h is positively
    homogeneous, so h >= 0 on the whole box (bound 0).  None where it does not."""
    if part.kind != "supply" or h_floors is None:
        return None
    m = float(h_floors[np.asarray(part.vehicles) - 1].min())
    if not (np.isfinite(m) and m >= 0.0):
        return None
    return PartResult(name=part.name, kind="supply", vehicles=list(part.vehicles), status=Status.VERIFIED,
                      upper_bound=0.0, tolerance=tol,
                      message=f"no MILP: h >= {m:.3g} >= 0 on the box's faces, so h >= 0 on the box (homogeneity)")
