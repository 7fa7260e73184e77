"""Robust coupled polytopes (issue 30): one polytope over the whole platoon state, invariant under the leader.

``python -m trainer.robust_joint CERT (--a-max A | --start-scale S) [--terms T ...] [--angles M] --out FILE``
takes a platoon certificate with the box claim (any N, a 2-input controller network with its clamp, a
symmetric box) and writes the same certificate with ``system.leader_accel_max`` and a top-level

    "robust_set": {"kind": "polytope", "facets": C (m x 2N), "offsets": b (m,)}

``P = {x : C x <= b}``, x = (e_p1 [m], e_v1 [m/s], e_p2, e_v2, ...), robustly invariant for every leader with
``|a_0| <= a_max`` and inside the box (``trainer.forms.joint_polytope``: the template, the fixed point and the
bisection; ``trainer.forms.joint_oracle``: the clamped closed loop's support by HiGHS).  With ``--a-max`` it
finds the largest start scale s* (``s * box`` inside P) at that leader bound; with ``--start-scale`` the
largest a_max whose P contains ``S * box``.  With ``--a-max A --closure S`` it designs one P containing
``S * box`` whose facets are those of the convex closure of the loop's reachable states
(``trainer.forms.joint_closure``) beside the template's, no bisection: for a controller far from affine.
The design is then checked exactly: every facet's MILP bound
(widened by the solver's resolution) at most ``b_j - tol s_P |c_j|`` (tol 1e-6, s_P P's power-of-two scale,
the verifier's rule) and P's extents inside the box; where that check fails, b is raised to the MILP's
bounds over ``lam`` and checked again (up to ``CHECK_ROUNDS`` times).  Where the verifier knows the
``polytope`` kind it judges the written file too (``verifier.verify.verify_certificate``); until then the
exact check above is the evidence, and the metadata says so.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from trainer.forms.joint_closure import ClosureError, closure, load, loop_key, save, uses_pairs
from trainer.forms.joint_oracle import JointLoop, OracleError, extents
from trainer.forms.joint_polytope import (
    DEFAULT_TERMS,
    Design,
    GrowSpec,
    box_failure,
    grow,
    largest_start_scale,
    start_scale_of,
    template,
    with_loop,
)
from trainer.forms.offsets_store import load_offsets, offsets_key, save_offsets
from trainer.robust_product import DesignError, add_output_flags, design_parser, parse_design_args, read_setting
from verifier.claims.robust_set import pow2_at_least
from verifier.model.certificate import Certificate
from verifier.model.joint_polytope import MAX_FACETS
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)

CHECK_ROUNDS = 4
AXIS_COS = 0.999
"""A unit row with a coordinate at least this large counts as that coordinate's axis (``without_axes``)."""
TOLERANCE = 1e-6
"""The exact check's tolerance, relative to P's power-of-two scale (the verifier's ``claim.tolerance``)."""


def exact_check(loop: JointLoop, C: np.ndarray, b: np.ndarray, half_widths: np.ndarray, margin: float
                ) -> dict[str, Any]:
    """The exact check of the module doc at b: ``{"holds", "worst_margin" (max over facets of bound - b + tol,
    in P's units; <= 0 holds), "scale", "h" (m,), "box": why P leaves the box or None, "wall_s"}``."""
    started = time.perf_counter()
    lo, hi = extents(C, b)
    box = box_failure(lo, hi, half_widths, margin)
    scale = pow2_at_least(float(np.max(np.maximum(-lo, hi))))
    h = loop.support(C, b, exact=True, bounds=(lo, hi)).h
    tol = TOLERANCE * scale * np.linalg.norm(C, axis=1)
    worst = float(np.max(h - b + tol))
    return {"holds": worst <= 0.0 and box is None, "worst_margin": worst, "scale": scale, "h": h, "box": box,
            "milps": len(C), "wall_s": round(time.perf_counter() - started, 2)}


def checked(loop: JointLoop, C: np.ndarray, design: Design, half_widths: np.ndarray, spec: GrowSpec
            ) -> tuple[np.ndarray, dict[str, Any], list[dict[str, Any]]]:
    """b after the exact check of the module doc (raised where a facet fails), its last check and every try."""
    b = design.b
    tries: list[dict[str, Any]] = []
    for _ in range(CHECK_ROUNDS):
        check = exact_check(loop, C, b, half_widths, spec.margin)
        tries.append({k: v for k, v in check.items() if k != "h"})
        log.info("exact check: worst facet margin %.3g (<= 0 holds), box %s, %d MILPs in %.1f s",
                 check["worst_margin"], check["box"] or "ok", check["milps"], check["wall_s"])
        if check["holds"] or check["box"] is not None:
            return b, check, tries
        b = np.maximum(b, check["h"] / spec.lam)
    return b, check, tries


def certificate_doc(doc: dict[str, Any], C: np.ndarray, b: np.ndarray, a_max: float, meta: dict[str, Any]
                    ) -> dict[str, Any]:
    """The input certificate with the leader bound and ``robust_set`` of kind ``polytope`` (a JSON dict)."""
    out = json.loads(json.dumps(doc))
    out["system"]["leader_accel_max"] = float(a_max)
    out["robust_set"] = {"kind": "polytope", "facets": C.tolist(), "offsets": b.tolist()}
    out["metadata"] = {**(out.get("metadata") or {}), "verified": False, "robust_joint": meta}
    return out


def verify_doc(doc: dict[str, Any]) -> tuple[bool | None, dict[str, Any]]:
    """The verifier's verdict on the written certificate and a summary (None: this verifier does not take
    the ``polytope`` kind yet, so only the design's exact check stands)."""
    try:
        cert = Certificate.model_validate(doc)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        return None, {"note": f"not verified by the verifier (it does not take this robust_set yet: {where}: "
                              f"{first['msg']}); the design's exact check is the evidence"}
    started = time.perf_counter()
    report = verify_certificate(cert)
    data = report.json_data()
    return report.verified, {"verified": report.verified, "wall_s": round(time.perf_counter() - started, 2),
                             "conditions": {k: v["status"] for k, v in data["conditions"].items()},
                             "guarantee": data.get("guarantee")}


def follower_velocity_axes(vehicles: int) -> tuple[int, ...]:
    """The coordinates of the followers' velocity errors e_v2, ..., e_vN (x's order)."""
    return tuple(2 * i + 1 for i in range(1, vehicles))


def without_axes(C: np.ndarray, coords: tuple[int, ...]) -> np.ndarray:
    """C without its rows along +-e_k for k in ``coords`` (|c_k| >= AXIS_COS of a unit row).  A follower's velocity
    error is a *neutral* direction where it and its predecessor sit at the same clamp: ``e_vi' = e_vi + dt (u_(i-1)
    - u_i) = e_vi``, so an axis row's maximiser there maps onto its own face (h = b whatever b is) and the
    verifier's margin is never reached (measured: N = 2, linear (1.2, 8), s 0.3; without those rows the same design
    passes the exact check)."""
    if not coords:
        return C
    return C[np.max(np.abs(C[:, list(coords)]), axis=1) < AXIS_COS]


def closure_design(loop: JointLoop, C: np.ndarray, half_widths: np.ndarray, s: float, spec: GrowSpec,
                   rounds: int, pairs: bool | None = None, merge_deg: float = 0.0, drop: tuple[int, ...] = (),
                   span: int = 1, max_rows: int = MAX_FACETS, cache: Path | None = None,
                   resume: Path | None = None) -> tuple[Design, np.ndarray, dict[str, Any]]:
    """One design at start scale s: the template rows C and the closure's facets (``trainer.forms.joint_closure``),
    the fixed point started from the closure's offsets (a lower bound of it on its own facets); raises
    ``DesignError`` where it does not fit.  Returns the design, the rows and the closure's record (metadata).
    ``cache``: a ``.npz`` where the closure is read from if it was made there for this loop and these settings,
    and written to otherwise (``trainer.forms.joint_closure.save``).  ``resume``: a ``.npz`` the fixed point's
    offsets are written to after every round, and started from where it holds this design's (the same closure key
    and rows: ``trainer.forms.offsets_store``)."""
    if max_rows <= len(C) + 2 * len(half_widths):
        raise DesignError(f"--max-facets {max_rows} leaves no room for the closure beside {len(C)} template rows")
    key = loop_key(loop, s=s, rounds=rounds, pairs=pairs, merge_deg=merge_deg, span=span, most=max_rows - len(C),
                   half_widths=np.asarray(half_widths, dtype=np.float64).tolist())
    found = load(cache, key) if cache is not None else None
    if found is not None:
        log.info("closure: read from %s", cache)
    else:
        found = closure(loop, half_widths, s, rounds, pairs=pairs, merge_deg=merge_deg, span=span,
                        most=max_rows - len(C))
        if cache is not None:
            save(cache, found, key)
    rows = np.vstack([C, without_axes(found.C, drop)])
    start = np.max(found.vertices @ rows.T, axis=0)
    keep: Callable[[int, np.ndarray], None] | None = None
    done = 0
    if resume is not None:
        resume_key = offsets_key(key, rows)
        kept = load_offsets(resume, resume_key, len(rows))
        if kept is not None:
            start, done = np.maximum(start, kept[0]), kept[1]
            log.info("fixed point: resumed from %s (%d rounds behind it)", resume, done)

        def keep(k: int, b: np.ndarray) -> None:
            save_offsets(resume, b, resume_key, done + k + 1)
    log.info("closure: %d facets after %d rounds (worst image %.4f); %d rows in all", len(found.C), found.rounds,
             found.worst, len(rows))
    started = time.perf_counter()
    design = grow(loop, rows, s * (np.abs(rows) @ half_widths), half_widths, spec, start,
                  lambda k, worst, scale, reach, row: log.info(
                      "  round %d: worst h/b %.5f (facet %s, box-scaled), P's start scale %.4f, reach %.4f of the "
                      "box (%.0f s)", k, worst, np.round(row, 2).tolist(), scale, reach, time.perf_counter() - started),
                  keep)
    if not design.fits:
        raise DesignError(f"the closure's polytope at start scale {s:g} does not close: {design.failure}")
    record = {"start_scale": s, "facets": len(found.C), "rounds": found.rounds, "worst_image": found.worst,
              "template_rows": len(C), "pairs": uses_pairs(loop.vehicles, pairs),
              "merge_deg": merge_deg, "pair_span": span, "max_rows": max_rows, "resumed_after_rounds": done}
    return design, rows, record


def largest_a_max(loop: JointLoop, C: np.ndarray, half_widths: np.ndarray, s: float, spec: GrowSpec,
                  rel: float = 5e-3) -> tuple[float, Design]:
    """The largest a_max (to ``rel``) whose least fixed point above ``s * box`` fits, by doubling then bisection."""
    floor = s * (np.abs(C) @ half_widths)

    def fits(a: float) -> Design:
        design = grow(with_loop(loop, a), C, floor, half_widths, spec)
        log.info("a_max %.5g: %s (%d rounds)", a, "fits" if design.fits else design.failure, design.rounds)
        return design

    lo, best = 0.0, fits(1e-6)
    if not best.fits:
        raise DesignError(f"no invariant polytope contains {s:g} * box even at a_max = 1e-6 m/s^2: {best.failure}")
    hi = 1.0
    while (d := fits(hi)).fits:
        lo, best, hi = hi, d, 2.0 * hi
        if hi > 1e3:
            raise DesignError("a_max grows without bound: the design fits at every leader bound tried")
    while hi - lo > rel * hi:
        mid = 0.5 * (lo + hi)
        d = fits(mid)
        lo, hi, best = (mid, hi, d) if d.fits else (lo, mid, best)
    return lo, best


def parser() -> argparse.ArgumentParser:
    p = design_parser("python -m trainer.robust_joint", __doc__.splitlines()[0])
    p.add_argument("--closure", type=float, metavar="S",
                   help="with --a-max: one design at start scale S whose facets include the convex closure of the "
                        "loop's reachable states (trainer.forms.joint_closure); no bisection")
    p.add_argument("--closure-rounds", type=int, default=12, help="--closure: the most closure rounds")
    p.add_argument("--merge", type=float, default=0.0, metavar="DEG",
                   help="--closure: drop a closure facet whose normal (box-scaled) is within DEG degrees of one kept")
    p.add_argument("--full-hull", action="store_true",
                   help="--closure at N >= 3: the hull in all 2N dimensions (default: the 4-D hulls of each two "
                        "consecutive vehicles, lifted; a 6-D hull has tens of thousands of facets)")
    p.add_argument("--pair-span", type=int, default=1, metavar="K",
                   help="--closure at N >= 3 without --full-hull: a 4-D hull for each two vehicles at most K apart "
                        "(1: consecutive; 2 at N = 3: every pair, which ties vehicle 3 to vehicle 1)")
    p.add_argument("--max-facets", type=int, default=MAX_FACETS, metavar="M",
                   help=f"--closure: the most rows of P in all (template and closure; the closure's merging angle "
                        f"widens until they fit; at most the claim's {MAX_FACETS})")
    p.add_argument("--closure-cache", type=Path, metavar="FILE.npz",
                   help="--closure: read the closure from FILE where it was made for this loop and these settings, "
                        "else write it there (a rerun of the fixed point skips the closure)")
    p.add_argument("--resume", type=Path, metavar="FILE.npz",
                   help="--closure: write the fixed point's offsets to FILE after every round, and start from them "
                        "where FILE holds this design's (the same loop, closure and rows; the iteration's flags may "
                        "differ): a stopped design goes on where it stopped")
    p.add_argument("--no-follower-velocity-axes", action="store_true",
                   help="leave out the rows along +-e_v2 ... +-e_vN (neutral where a follower and its predecessor "
                        "are at the same clamp: no margin there)")
    p.add_argument("--terms", type=int, nargs="+", default=list(DEFAULT_TERMS), metavar="T",
                   help="the powers t of the template's K F^t and e_k F^t rows")
    p.add_argument("--angles", type=int, default=16, help="uniform angles per vehicle plane (a multiple of 4)")
    p.add_argument("--no-eigen", action="store_true", help="leave F's left eigenvectors out of the template")
    p.add_argument("--low", type=float, default=0.0, help="--a-max: the bisection's lowest start scale")
    p.add_argument("--high", type=float, default=1.0, help="--a-max: the bisection's highest start scale")
    p.add_argument("--rel", type=float, default=5e-3, help="the bisection's relative precision")
    p.add_argument("--budget-s", type=float, help="--a-max: start no bisection trial after this many seconds")
    p.add_argument("--lam", type=float, default=GrowSpec.lam, help="the iteration's b <- max(b, h(b) / lam)")
    p.add_argument("--far", type=float, default=GrowSpec.far, metavar="F",
                   help="after a round whose worst h/b exceeds F, the next round solves no MILP (the LP's points' "
                        "float64 values for the loose facets: cheap rounds far from the fixed point)")
    p.add_argument("--boost", type=float, default=GrowSpec.boost, metavar="W",
                   help="near the fixed point, a round that solves MILPs also takes W - 1 more times the growth since "
                        "the last such round (extrapolation along the slow mode; 1: none)")
    p.add_argument("--newton", action="store_true",
                   help="near the fixed point, each round also takes the fixed point of h's tangent (policy "
                        "iteration; slopes from the LPs with the binaries fixed at each facet's maximiser) after "
                        "each round that may solve MILPs, capped at 1.05 times the plain step, never out of the "
                        "box; best from a resumed design near its fixed point")
    add_output_flags(p, GrowSpec.margin, "skip the verifier (the exact check still runs)")
    return p


def _check_flags(args: argparse.Namespace) -> str | None:
    if args.a_max is not None and not args.a_max > 0.0:
        return f"--a-max must be > 0, got {args.a_max}"
    if args.start_scale is not None and not 0.0 < args.start_scale <= 1.0:
        return f"--start-scale must be in (0, 1], got {args.start_scale}"
    if args.angles < 4 or args.angles % 4:
        return f"--angles must be a multiple of 4, at least 4, got {args.angles}"
    if any(t < 0 for t in args.terms):
        return f"--terms must be >= 0, got {args.terms}"
    if args.closure is not None and (args.a_max is None or not 0.0 < args.closure <= 1.0):
        return f"--closure needs --a-max and a start scale in (0, 1], got {args.closure}"
    if not 0.0 <= args.merge < 45.0:
        return f"--merge must be in [0, 45) degrees, got {args.merge}"
    if args.resume is not None and args.closure is None:
        return "--resume needs --closure (the bisection's trials have no one fixed point to resume)"
    if args.closure_rounds < 1:
        return f"--closure-rounds must be >= 1, got {args.closure_rounds}"
    if not 16 <= args.max_facets <= MAX_FACETS:
        return f"--max-facets must be in [16, {MAX_FACETS}], got {args.max_facets}"
    if args.pair_span < 1:
        return f"--pair-span must be >= 1, got {args.pair_span}"
    if not args.far > 1.0:
        return f"--far must be > 1, got {args.far}"
    if not 1.0 <= args.boost <= 1e3:
        return f"--boost must be in [1, 1000], got {args.boost}"
    if not 0.5 < args.lam < 1.0:
        return f"--lam must be in (0.5, 1), got {args.lam}"
    if not 0.0 <= args.low < args.high <= 1.0:
        return f"--low and --high must satisfy 0 <= low < high <= 1, got {args.low}, {args.high}"
    return None


def main(argv: list[str] | None = None) -> int:
    """The CLI of the module doc; exit 0 written and proven (the exact check, and the verifier where it takes the
    file), 1 written but not proven, 2 bad input or no design."""
    args = parse_design_args(parser(), argv, _check_flags, log)
    if args is None:
        return 2
    started = time.perf_counter()
    closure_record: dict[str, Any] | None = None
    spec = GrowSpec(lam=args.lam, lam_accept=1.0 - 0.5 * (1.0 - args.lam), margin=args.margin, far=args.far,
                    boost=args.boost, newton=args.newton)
    try:
        setting = read_setting(args.certificate)
        hw = setting.half_widths.reshape(-1)
        loop = JointLoop(setting.loop.net, setting.vehicles, setting.loop.dt, args.a_max or 1.0)
        drop = follower_velocity_axes(setting.vehicles) if args.no_follower_velocity_axes else ()
        C = without_axes(template(loop, hw, tuple(args.terms), not args.no_eigen, args.angles), drop)
        goal = (f"one design at start scale {args.closure:g} (the closure)" if args.closure is not None
                else "searching the largest " + ("start scale" if args.a_max is not None else "a_max"))
        log.info("N = %d, %d template facets; %s", setting.vehicles, len(C), goal)
        if args.closure is not None:
            design, C, closure_record = closure_design(loop, C, hw, args.closure, spec, args.closure_rounds,
                                                              False if args.full_hull else None, args.merge, drop,
                                                              args.pair_span, args.max_facets, args.closure_cache,
                                                              args.resume)
        elif args.a_max is not None:
            _, design = largest_start_scale(loop, C, hw, spec, args.low, args.high, args.rel, args.budget_s)
        else:
            a_max, design = largest_a_max(loop, C, hw, args.start_scale, spec, args.rel)
            loop = with_loop(loop, a_max)
        design_wall = time.perf_counter() - started
        b, check, tries = checked(loop, C, design, hw, spec)
    except (ValueError, OracleError, ClosureError) as exc:
        log.error("error: %s", exc)
        return 2
    s_star = start_scale_of(C, b, hw)
    meta = {"command": "python -m trainer.robust_joint " + " ".join(sys.argv[1:] if argv is None else argv),
            "facets": len(C), "terms": list(args.terms),
            "follower_velocity_axes": not args.no_follower_velocity_axes, "angles": args.angles,
            "eigen": not args.no_eigen,
            "lam": spec.lam, "boost": spec.boost, "newton": spec.newton, "margin": spec.margin,
            "far": None if np.isinf(spec.far) else spec.far,
            "a_max": loop.a_max, "start_scale": s_star, "closure": closure_record,
            "design_rounds": design.rounds, "design_wall_s": round(design_wall, 1),
            "extents": {"lower": extents(C, b)[0].tolist(), "upper": extents(C, b)[1].tolist()},
            "exact_check": {"holds": check["holds"], "worst_margin": check["worst_margin"], "scale": check["scale"],
                            "milps": check["milps"], "wall_s": check["wall_s"], "tries": tries}}
    doc = certificate_doc(setting.doc, C, b, loop.a_max, meta)
    verified: bool | None = None
    if check["holds"] and not args.no_verify:
        verified, summary = verify_doc(doc)
        meta["verify"] = summary
        log.info("verify: %s", json.dumps({k: v for k, v in summary.items() if k != "guarantee"}))
    meta["wall_time_s"] = round(time.perf_counter() - started, 1)
    proven = bool(check["holds"]) and verified is not False
    doc["metadata"]["verified"] = bool(check["holds"]) and verified is True
    doc["metadata"]["robust_joint"] = meta
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    log.info("wrote %s: a_max %.6g m/s^2, start scale %.6g, exact check %s, verifier %s (%.1f s)", args.out,
             loop.a_max, s_star, "holds" if check["holds"] else "FAILS", verified, time.perf_counter() - started)
    return 0 if proven else 1


if __name__ == "__main__":
    sys.exit(main())
