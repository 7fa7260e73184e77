"""Separable certificates (issue 13): ``V(x) = sum_i c_i W(x_i)`` with a supply network h, proven by the
pair MILPs of ``verifier.strategies.compositional.milps`` whatever N is.

This module holds what does not depend on training: the closed loop's modal start (W and h as weighted
l1 norms in the modal coordinates of a linear controller ``u = k^T x``), the decays ``Q`` the pair MILPs
certify for given (W, h, pi) (bisection on q, one small MILP per step), and the certificate for any N
with weights ``c_{i+1} = (1 - margin) Q_i c_i``.  ``python -m trainer.separable`` writes one.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trainer.learning.sampling import on_faces, uniform
from verifier.compiled.scaling import power_of_two
from verifier.compiled.separable_parts import Part, part_scale
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json
from verifier.model.known_cases import l1_lyapunov_layers, modal_transform
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.strategies.compositional.milps import pair_values, solve_part

log = logging.getLogger(__name__)

PAPER_BOX = ([-2.0, -5.0, -2.0, -2.0], [2.0, 5.0, 2.0, 2.0])
"""Vehicle 1's box then the others': spacing error [m], speed error [m/s] (the paper's region)."""


def region(vehicles: int, box: tuple[list[float], list[float]]) -> dict:
    """The region of ``vehicles`` from (vehicle 1's box, the others' box), each ``(lower, upper)`` of 4."""
    lo, hi = box
    return {"lower": list(lo[:2]) + list(lo[2:]) * (vehicles - 1),
            "upper": list(hi[:2]) + list(hi[2:]) * (vehicles - 1)}


def separable_doc(vehicles: int, w_layers: list[dict], h_layers: list[dict], weights: np.ndarray,
                  controller: dict, box: tuple[list[float], list[float]], eps1: float, eps2: float,
                  slope: float = 0.0, dt: float = 0.1) -> dict:
    """A separable ``lyapcert/v1`` document (W and h share the activation ``slope``)."""
    act = {"kind": "leaky_relu", "negative_slope": slope}
    return {
        "format": "lyapcert/v1",
        "system": {"kind": "platoon", "vehicles": vehicles, "dt": dt},
        "lyapunov": {"kind": "separable", "activation": act, "layers": w_layers,
                     "weights": [float(c) for c in weights], "supply": {"activation": act, "layers": h_layers}},
        "controller": controller,
        "region": region(vehicles, box),
        "eps1": eps1, "eps2": eps2,
    }


def modal_start(k: tuple[float, float], w_modes: tuple[float, float], h_modes: tuple[float, float],
                dt: float = 0.1) -> tuple[list[dict], list[dict]]:
    """W = ||diag(w_modes) T z||_1 and h = ||diag(h_modes) T z||_1 (T: the modal coordinates of
    ``A - B k^T``, slow mode first) as ReLU layers."""
    T = modal_transform(dt, k)
    return (l1_lyapunov_layers(np.diag(w_modes) @ T, 0.0), l1_lyapunov_layers(np.diag(h_modes) @ T, 0.0))


def box_from_flags(box: str, box_scale: float | None) -> tuple[list[float], list[float]]:
    """The per-vehicle-pair box of the separable CLIs: ``--box-scale S`` (the paper's box times S), else
    ``--box paper`` or ``--box H`` (``[-H, H]^2`` for every vehicle): (lower, upper), each of length 4."""
    if box_scale is not None:
        return [box_scale * v for v in PAPER_BOX[0]], [box_scale * v for v in PAPER_BOX[1]]
    if box == "paper":
        return PAPER_BOX
    b = float(box)
    return [-b] * 4, [b] * 4


def linear_controller(k: tuple[float, float], clamp: float | None) -> dict:
    """``u = clamp(k^T z, -clamp, clamp)`` [m/s^2] as a one-layer network."""
    out: dict = {"layers": [{"weight": [list(map(float, k))], "bias": None}]}
    if clamp is not None:
        out["output_bounds"] = {"lower": [-clamp], "upper": [clamp]}
    return out


SMALLEST_DECAY = 1e-9
"""``certified_decay`` looks no lower for a pair decay (the weights ``c_(i+1) = Q c_i`` would vanish within a few
vehicles)."""


def certified_decay(problem: SeparableProblem, part: Part, options: VerifyOptions, tol: float | None = None,
                    steps: int = 11, hi: float = 1.0, lo: float | None = None) -> float:
    """The largest q in ``[lo, hi]`` (to ``(hi - lo) / 2^steps``) whose pair MILP for ``part``'s boxes is
    proven within ``tol`` (W's units; default ``1e-6`` times the part's scale, the verifier's relative
    default: an absolute tolerance below HiGHS's resolution in the part's units proves nothing, issue 19).
    ``lo``: a decay already proven (None: 0 is tried first, and 0 is returned when even q = 0 fails: then
    the pair condition cannot hold for this W, h, pi).  Where q = 0 holds but no q of the bisection does (the
    decay is below its resolution), q is halved from there down to ``SMALLEST_DECAY`` and the first q proven is
    refined by ``steps`` bisection steps in ``[q, 2 q]``: measured, ``ridge_n1``'s V as W certifies 8.4e-5 where
    the bisection alone said 0."""
    if tol is None:
        tol = relative_tolerance(problem, part)

    def holds(q: float) -> bool:
        return solve_part(problem, Part("pair", part.vehicles, part.pred, part.box, q=q), options, tol, None,
                          cutoff=True).status is Status.VERIFIED

    if lo is None:
        if not holds(0.0):
            return 0.0
        lo = 0.0
    top = hi
    for _ in range(steps):
        q = 0.5 * (lo + hi)
        lo, hi = (q, hi) if holds(q) else (lo, q)
    if lo > 0.0:
        return lo
    q = 0.5 * hi  # hi itself failed in the bisection
    while q > SMALLEST_DECAY and not holds(q):
        q *= 0.5
    if q <= SMALLEST_DECAY:
        return 0.0
    lo, hi = q, min(2.0 * q, top)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return lo


def relative_tolerance(problem: SeparableProblem, part: Part, relative: float = 1e-6) -> float:
    """``relative`` times the part's scale (a power of two, ``verifier.compiled.separable_parts.part_scale``), W's
    units."""
    return relative * power_of_two(part_scale(problem.W, problem.h,
                                              Part("pair", part.vehicles, part.pred, part.box, q=1.0)))


def decays(doc: dict, options: VerifyOptions | None = None) -> dict[tuple[int, ...], float]:
    """Per pair group (its vehicles) of a separable document, the certified decay Q."""
    options = options or VerifyOptions()
    problem = SeparableProblem.from_certificate(Certificate.model_validate(doc))
    return {p.vehicles: certified_decay(problem, p, options) for p in problem.parts if p.kind == "pair"}


@dataclass(frozen=True)
class SampledPart:
    """The worst sampled value of one part of the theorem (``SeparableProblem.parts``), in
    float64 and the units of W: > 0 is a real violation of that part at ``(y, z)`` (a part, not the claim:
    the parts are sufficient, not necessary).  ``y`` None: vehicle 1 (or a supply/positivity part)."""

    name: str
    kind: str
    vehicles: tuple[int, ...]
    value: float
    y: np.ndarray | None
    z: np.ndarray

    @property
    def violated(self) -> bool:
        return self.value > 0.0


def _points(rng: np.random.Generator, box: tuple[np.ndarray, np.ndarray], count: int) -> np.ndarray:
    """``count`` points of a vehicle's box (2,): half interior, half on its faces: (count, 2)."""
    lo, hi = np.asarray(box[0], dtype=np.float64), np.asarray(box[1], dtype=np.float64)
    return np.concatenate([uniform(rng, lo, hi, count - count // 2), on_faces(rng, lo, hi, count // 2)])


def sampled_parts(cert: Certificate, count: int, rng: np.random.Generator) -> list[SampledPart]:
    """Every part of ``cert``'s compositional proof evaluated on ``count`` sampled points (per pair: ``count``
    pairs (y, z)); falsifies, never proves.  Pair: ``g(y, z) - h(y) + q h(z)``; supply: ``-h(z)``;
    positivity: ``(eps1 / c) ||z||_1 - W(z)`` (``verifier.strategies.compositional.milps``'s values)."""
    problem = SeparableProblem.from_certificate(cert)
    W, h = problem.W, problem.h
    out = []
    for part in problem.parts:
        Z = _points(rng, part.box, count)
        Y = None
        if part.kind == "pair":
            Y = None if part.pred is None else _points(rng, part.pred, count)
            values = pair_values(problem, Y, Z, part.q)
        elif part.kind == "supply":
            values = -h(Z)[:, 0]
        else:
            values = part.scale * np.abs(Z).sum(axis=1) - W(Z)[:, 0]
        k = int(np.argmax(values))
        out.append(SampledPart(part.name, part.kind, part.vehicles, float(values[k]),
                               None if Y is None else Y[k].copy(), Z[k].copy()))
    return out


def weights_from_decays(vehicles: int, groups: dict[tuple[int, ...], float], margin: float) -> np.ndarray:
    """``c_1 = 1``, ``c_{i+1} = (1 - margin) Q_i c_i`` with ``Q_i`` the decay of vehicle i's group."""
    Q = np.zeros(vehicles)
    for members, q in groups.items():
        Q[np.asarray(members) - 1] = q
    c = np.ones(vehicles)
    for i in range(1, vehicles):
        c[i] = c[i - 1] * (1.0 - margin) * Q[i - 1]
    return c


def positivity_eps1(doc: dict, options: VerifyOptions | None = None, margin: float = 0.5,
                    steps: int = 20) -> float:
    """``margin`` times the largest eps1 the positivity MILPs prove: per distinct box, the largest s with
    ``W(z) >= s ||z||_1`` (bisection from a sampled upper bound), times the box's smallest ``c_i``."""
    options = options or VerifyOptions()
    problem = SeparableProblem.from_certificate(Certificate.model_validate(doc))
    c = problem.weights
    rng = np.random.default_rng(0)
    best = np.inf
    for part in problem.parts:
        if part.kind != "positivity":
            continue
        Z = rng.uniform(part.box[0], part.box[1], size=(4096, 2))
        lo, hi = 0.0, float(np.min(problem.W(Z)[:, 0] / np.abs(Z).sum(axis=1)))
        for _ in range(steps):
            s = 0.5 * (lo + hi)
            probe = Part("positivity", part.vehicles, None, part.box, scale=s)
            tol = 1e-7 * power_of_two(part_scale(problem.W, problem.h, probe))  # relative: 10x HiGHS's resolution
            res = solve_part(problem, probe, options, tol, None, cutoff=True)
            lo, hi = (s, hi) if res.status is Status.VERIFIED else (lo, s)
        best = min(best, lo * float(c[np.asarray(part.vehicles) - 1].min()))
    return float(margin * best)


def sampled_eps1(doc: dict, count: int, rng: np.random.Generator, margin: float = 0.5) -> float:
    """``margin`` times the smallest sampled ``c_i W(z) / ||z||_1`` over the vehicles' boxes (``count``
    points each, half on the faces): an estimate for an unverified document, never a proven eps1; 0 when a
    sampled ``W(z) <= 0``."""
    problem = SeparableProblem.from_certificate(Certificate.model_validate(doc))
    W, c = problem.W, problem.weights
    best = np.inf
    for part in problem.parts:
        if part.kind != "positivity":
            continue
        Z = _points(rng, part.box, count)
        Z = Z[np.abs(Z).sum(axis=1) > 0]
        ratio = float(np.min(W(Z)[:, 0] / np.abs(Z).sum(axis=1)))
        best = min(best, ratio * float(c[np.asarray(part.vehicles) - 1].min()))
    return float(max(margin * best, 0.0))


def search_modes(k: tuple[float, float], clamp: float | None, box: tuple[list[float], list[float]], eps2: float,
                 candidates: int, seed: int) -> tuple[tuple[float, float], tuple[float, float], float]:
    """Random search (log-uniform) over the modal weights of W (slow mode 1, fast mode in [e^-2, e^2]) and
    h (slow in [e^-6, e], fast in [e^-3, e^2]) for the largest decay of the followers' pair (vehicles 3..N,
    the one that sets c_N); the lead's modal start (1, 2), (0.01, 1.8) is the first candidate."""
    rng = np.random.default_rng(seed)
    cands: list[tuple[tuple[float, float], tuple[float, float]]] = [((1.0, 2.0), (0.01, 1.8))]
    for _ in range(candidates):
        w_fast = float(np.exp(rng.uniform(-2, 2)))
        h_slow, h_fast = float(np.exp(rng.uniform(-6, 1))), float(np.exp(rng.uniform(-3, 2)))
        cands.append(((1.0, w_fast), (h_slow, h_fast)))
    best = (cands[0][0], cands[0][1], -1.0)
    options = VerifyOptions()
    for j, (w_modes, h_modes) in enumerate(cands):
        w_layers, h_layers = modal_start(k, w_modes, h_modes)
        cert = Certificate.model_validate(separable_doc(3, w_layers, h_layers, np.ones(3),
                                                        linear_controller(k, clamp), box, 1e-3, eps2))
        problem = SeparableProblem.from_certificate(cert)
        part = next(p for p in problem.parts if p.kind == "pair" and 3 in p.vehicles)
        q = certified_decay(problem, part, options, steps=11)
        if q > best[2]:
            best = (w_modes, h_modes, q)
            log.info("candidate %d: W modes %s, h modes %s: q = %.4f", j, w_modes, h_modes, q)
    return best


def build(vehicles: int, k: tuple[float, float], clamp: float | None, w_modes: tuple[float, float],
          h_modes: tuple[float, float], box: tuple[list[float], list[float]], eps2: float,
          margin: float = 0.02) -> tuple[dict, dict[tuple[int, ...], float]]:
    """The separable certificate of the modal start: decays certified on 3 vehicles (the groups do not
    depend on N), weights for ``vehicles``, eps1 at half the positivity limit."""
    w_layers, h_layers = modal_start(k, w_modes, h_modes)
    ctrl = linear_controller(k, clamp)
    probe = separable_doc(3, w_layers, h_layers, np.ones(3), ctrl, box, 1e-3, eps2)
    groups3 = decays(probe)
    by_vehicle = {i: q for members, q in groups3.items() for i in members}
    groups: dict[tuple[int, ...], float] = {}
    for i in range(1, vehicles + 1):
        groups[(i,)] = by_vehicle[min(i, 3)]
    c = weights_from_decays(vehicles, groups, margin)
    doc = separable_doc(vehicles, w_layers, h_layers, c, ctrl, box, 1e-3, eps2)
    doc["eps1"] = positivity_eps1(doc)
    return doc, groups3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trainer.separable", description=__doc__)
    p.add_argument("--vehicles", type=int, default=100)
    p.add_argument("--gains", type=float, nargs=2, default=(1.2, 8.0), metavar=("KP", "KV"))
    p.add_argument("--clamp", type=float, default=5.0, help="|u| <= clamp [m/s^2]")
    p.add_argument("--w-modes", type=float, nargs=2, default=(1.0, 2.0), metavar=("SLOW", "FAST"))
    p.add_argument("--h-modes", type=float, nargs=2, default=(0.01, 1.8), metavar=("SLOW", "FAST"))
    p.add_argument("--box", default="paper", help="'paper' or a half-width for every vehicle")
    p.add_argument("--box-scale", type=float, default=None, metavar="S",
                   help="the paper's box times S (vehicle 1's speed box scaled alike); overrides --box")
    p.add_argument("--eps2", type=float, default=0.005)
    p.add_argument("--margin", type=float, default=0.02, help="c_{i+1} = (1 - margin) Q c_i")
    p.add_argument("--search", type=int, default=0, metavar="K",
                   help="first search K random modal weights for the best decay (overrides --w-modes/--h-modes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.box_scale is not None and not args.box_scale > 0.0:
        p.error("--box-scale must be > 0")
    box = box_from_flags(args.box, args.box_scale)
    started = time.perf_counter()
    if args.search:
        args.w_modes, args.h_modes, q = search_modes(tuple(args.gains), args.clamp, box, args.eps2, args.search,
                                                     args.seed)
        log.info("search: W modes %s, h modes %s, q = %.4f", args.w_modes, args.h_modes, q)
    doc, groups = build(args.vehicles, tuple(args.gains), args.clamp, tuple(args.w_modes), tuple(args.h_modes),
                        box, args.eps2, args.margin)
    doc["metadata"] = {"separable": {
        "command": "python -m trainer.separable " + " ".join(sys.argv[1:] if argv is None else argv),
        "certified_decays": {",".join(map(str, v)): q for v, q in groups.items()},
        "w_modes": list(args.w_modes), "h_modes": list(args.h_modes),
        "margin": args.margin, "wall_time_s": time.perf_counter() - started,
    }}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(certificate_to_json(Certificate.model_validate(doc)) + "\n")
    log.info("decays %s; c_N = %.3g; eps1 = %.3g; wrote %s (%.1f s)", json.dumps(
        {",".join(map(str, v)): round(q, 5) for v, q in groups.items()}), doc["lyapunov"]["weights"][-1],
        doc["eps1"], args.out, time.perf_counter() - started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
