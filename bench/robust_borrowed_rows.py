"""A joint robust polytope at N vehicles from the rows of a closed design at fewer (issue 30).

``PYTHONPATH=. python bench/robust_borrowed_rows.py CERT --rows-from SMALL --a-max A --start-scale S --out FILE``

CERT: a platoon certificate with the box claim at N vehicles (as ``trainer.robust_joint`` takes); SMALL: a joint
polytope certificate (``robust_set.kind`` ``polytope``) of the same controller at M < N vehicles.  The rows of P are
the N-vehicle template (``trainer.forms.joint_polytope.template``, without the followers' velocity axes, as
``trainer.robust_joint --no-follower-velocity-axes``), SMALL's rows in place (vehicles 1 to M), and SMALL's rows that
do not read vehicle 1 shifted by 1, ..., N - M vehicles along the platoon (the followers' boxes are alike); unit
length, parallel duplicates once.  The fixed point (``trainer.forms.joint_polytope.grow``) starts from SMALL's
offsets on its rows (the floor of ``S * box`` elsewhere), then ``trainer.robust_joint``'s exact check, the
certificate with ``system.leader_accel_max`` and ``robust_set``, and the verifier.  ``--resume FILE.npy``: the
offsets after every round are written there, and a rerun with the same rows starts from them.  ``--boost W`` and
``--newton``: the fixed point's extrapolation and tangent steps, as ``trainer.robust_joint`` has them (the speed of
the design, never what is proven: the exact check judges the offsets it ends with).

Measured (BENCHMARKS.md, "Other gains, and rows borrowed from the closed N = 2 and N = 3 designs").  Exit 0 written
and proven, 1 written but not proven or no fixed point, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from trainer.forms.joint_oracle import JointLoop, OracleError, extents
from trainer.forms.joint_polytope import GrowSpec, grow, start_scale_of, template
from trainer.robust_joint import certificate_doc, checked, follower_velocity_axes, verify_doc, without_axes
from trainer.robust_product import DesignError, read_setting

log = logging.getLogger("robust_borrowed_rows")

ZERO = 1e-12
"""A row whose vehicle-1 entries are at most this large does not read vehicle 1."""


def borrowed_rows(small: dict, vehicles: int) -> tuple[np.ndarray, np.ndarray]:
    """``(rows (k, 2N), offsets (k,))``: SMALL's facets in place and, where they do not read vehicle 1, shifted
    by 1 .. N - M vehicles (the offsets with them).  Raises ``DesignError`` for a file that is not a joint polytope
    at fewer vehicles."""
    rs = small.get("robust_set") or {}
    M = int(small.get("system", {}).get("vehicles", 0))
    if rs.get("kind") != "polytope" or not 1 <= M < vehicles:
        raise DesignError(f"--rows-from needs a joint polytope certificate at fewer than {vehicles} vehicles "
                          f"(robust_set.kind 'polytope', got {rs.get('kind')!r} at N = {M})")
    F, b = np.asarray(rs["facets"], dtype=np.float64), np.asarray(rs["offsets"], dtype=np.float64)
    no_leader = np.abs(F[:, :2]).max(axis=1) <= ZERO
    rows, offsets = [], []
    for shift in range(vehicles - M + 1):
        keep = np.ones(len(F), dtype=bool) if shift == 0 else no_leader
        R = np.zeros((int(keep.sum()), 2 * vehicles))
        R[:, 2 * shift:2 * shift + 2 * M] = F[keep]
        rows.append(R)
        offsets.append(b[keep])
    return np.vstack(rows), np.concatenate(offsets)


def design_rows(loop: JointLoop, half_widths: np.ndarray, small: dict) -> tuple[np.ndarray, np.ndarray]:
    """The module doc's rows C (m, 2N), unit length and unique, and the start offsets (m,) (0 off SMALL's rows)."""
    C0 = without_axes(template(loop, half_widths), follower_velocity_axes(loop.vehicles))
    R, b = borrowed_rows(small, loop.vehicles)
    C = np.vstack([C0, R])
    start = np.concatenate([np.zeros(len(C0)), b])
    norms = np.linalg.norm(C, axis=1)
    C, start = C / norms[:, None], start / norms
    best: dict[tuple[float, ...], float] = {}
    for r, v in zip(np.round(C, 9), start, strict=True):
        best[tuple(r)] = max(best.get(tuple(r), 0.0), v)
    C = without_axes(C, follower_velocity_axes(loop.vehicles))
    _, first = np.unique(np.round(C, 9), axis=0, return_index=True)
    C = C[np.sort(first)]
    return C, np.array([best.get(tuple(r), 0.0) for r in np.round(C, 9)])


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python bench/robust_borrowed_rows.py", description=__doc__.splitlines()[0])
    p.add_argument("certificate", type=Path, help="a platoon certificate with the box claim at N vehicles")
    p.add_argument("--rows-from", type=Path, required=True, help="a joint polytope certificate at fewer vehicles")
    p.add_argument("--a-max", type=float, required=True, help="the leader bound [m/s^2]")
    p.add_argument("--start-scale", type=float, required=True, help="S: P contains S * box")
    p.add_argument("--lam", type=float, default=GrowSpec.lam)
    p.add_argument("--far", type=float, default=1.002)
    p.add_argument("--boost", type=float, default=GrowSpec.boost, metavar="W",
                   help="extrapolate the slow mode W - 1 cycles at once (trainer.robust_joint --boost; 1: none)")
    p.add_argument("--newton", action="store_true",
                   help="the tangent's fixed point steps (trainer.robust_joint --newton)")
    p.add_argument("--resume", type=Path, metavar="FILE.npy")
    p.add_argument("--no-verify", action="store_true", help="skip the verifier (the exact check still runs)")
    p.add_argument("--out", type=Path, required=True)
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = parser().parse_args(argv)
    if not (args.a_max > 0.0 and 0.0 < args.start_scale <= 1.0 and 0.5 < args.lam < 1.0 and args.far > 1.0
            and 1.0 <= args.boost <= 1e3):
        log.error("error: needs --a-max > 0, --start-scale in (0, 1], --lam in (0.5, 1), --far > 1 and --boost "
                  "in [1, 1000]")
        return 2
    started = time.perf_counter()
    try:
        setting = read_setting(args.certificate)
        small = json.loads(args.rows_from.read_text())
        hw = setting.half_widths.reshape(-1)
        loop = JointLoop(setting.loop.net, setting.vehicles, setting.loop.dt, args.a_max)
        C, start = design_rows(loop, hw, small)
    except (OSError, json.JSONDecodeError, DesignError, KeyError, TypeError, ValueError) as exc:
        log.error("error: %s", exc)
        return 2
    if args.resume is not None and args.resume.exists():
        kept = np.load(args.resume)
        if kept.shape == start.shape:
            start = np.maximum(start, kept)
            log.info("resumed from %s", args.resume)
    log.info("N = %d, %d rows (template and %s's), start scale %g", loop.vehicles, len(C), args.rows_from.name,
             args.start_scale)
    spec = GrowSpec(lam=args.lam, lam_accept=1.0 - 0.5 * (1.0 - args.lam), far=args.far, boost=args.boost,
                    newton=args.newton)

    def report(k: int, worst: float, scale: float, reach: float, row: np.ndarray) -> None:
        log.info("round %d: worst h/b %.5f (facet %s, box-scaled), reach %.4f of the box (%.0f s)", k, worst,
                 np.round(row, 2).tolist(), reach, time.perf_counter() - started)

    def keep(k: int, b: np.ndarray) -> None:
        if args.resume is not None:
            np.save(args.resume, b)

    try:
        design = grow(loop, C, args.start_scale * (np.abs(C) @ hw), hw, spec, start, report, keep)
        if not design.fits:
            log.error("no robust polytope: %s", design.failure)
            return 1
        b, check, tries = checked(loop, C, design, hw, spec)
    except OracleError as exc:
        log.error("error: %s", exc)
        return 2
    meta = {"command": "PYTHONPATH=. python bench/robust_borrowed_rows.py " + " ".join(
                sys.argv[1:] if argv is None else argv),
            "rows_from": args.rows_from.name, "facets": len(C), "lam": spec.lam, "far": spec.far,
            "boost": spec.boost, "newton": spec.newton,
            "a_max": args.a_max, "start_scale": start_scale_of(C, b, hw), "design_rounds": design.rounds,
            "extents": {"lower": extents(C, b)[0].tolist(), "upper": extents(C, b)[1].tolist()},
            "exact_check": {k: check[k] for k in ("holds", "worst_margin", "scale", "milps", "wall_s")} | {
                "tries": tries}}
    doc = certificate_doc(setting.doc, C, b, args.a_max, meta)
    verified: bool | None = None
    if check["holds"] and not args.no_verify:
        verified, summary = verify_doc(doc)
        meta["verify"] = summary
    meta["wall_time_s"] = round(time.perf_counter() - started, 1)
    doc["metadata"]["verified"] = bool(check["holds"]) and verified is True
    doc["metadata"]["robust_joint"] = meta
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    log.info("wrote %s: start scale %.6g, exact check %s, verifier %s (%.0f s)", args.out, meta["start_scale"],
             "holds" if check["holds"] else "FAILS", verified, meta["wall_time_s"])
    return 0 if check["holds"] and verified is not False else 1


if __name__ == "__main__":
    sys.exit(main())
