"""Robust product-set certificates (issue 30): per-vehicle polygons invariant under the leader's motion.

``python -m trainer.robust_product CERT (--a-max A | --start-scale S) [--facets M] [--headway D --min-gap G]
--out FILE`` takes a platoon certificate with the box claim (any N, any 2-input controller network with its
clamp) and writes the same certificate with ``system.leader_accel_max`` and a top-level

    "robust_set": {"kind": "vehicle_polytopes", "facets": C (m x 2), "offsets": b (N x m)}

the product set ``P = {x : c_j . x_i <= b_ij}`` built by ``trainer.forms.vehicle_chain`` (each vehicle's
polygon invariant for its input range: the leader's ``|a_0| <= a_max`` for vehicle 1, its predecessor's command
range over P_(i-1) for the others; ``trainer.forms.vehicle_polytopes`` has the exact polygon maths).  With
``--a-max`` it finds the largest start scale s* (``s * box`` inside P) at that leader bound; with
``--start-scale`` the largest a_max whose s* reaches S.  The search uses the design's own exact float64 check;
the verifier (``verifier.verify.verify_certificate``) then judges the written certificate, and where it does
not verify, the searched number is lowered step by step (1%, 2%, 4%, ... below the design) until it does.
The directions: m / 2 uniform angles in the box's scaled coordinates and m / 2 in those of the unit polygon's
own extents (``fitted_directions``), which is what keeps the command range (the per-vehicle gain) tight.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from trainer.forms.vehicle_chain import Chain, ChainSpec, build, largest_a_max, largest_start_scale, unit_polygon
from trainer.forms.vehicle_polytopes import VehicleLoop, directions, polygon
from verifier.claims.disturbance_gain import linearisation
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import Certificate
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)

AUTO_SCALED_ABOVE = 10
"""``--mode auto`` builds the scaled chain above this many vehicles (homogeneous controllers), else per vehicle."""


class DesignError(ValueError):
    """A one-line reason why no product set can be designed (the CLI prints it and exits 2)."""


@dataclass(frozen=True)
class Setting:
    """A certificate read for the design: its JSON document, controller loop, box half-widths (N, 2)."""

    doc: dict[str, Any]
    loop: VehicleLoop
    half_widths: np.ndarray

    @property
    def vehicles(self) -> int:
        return len(self.half_widths)


def read_setting(path: Path) -> Setting:
    """The certificate at ``path``; raises ``DesignError`` for a missing file, bad JSON, a non-platoon
    system, a claim other than the box claim, or a controller that is not a 2-input network."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DesignError(f"cannot read {path}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("system", {}).get("kind") != "platoon":
        raise DesignError(f"{path}: not a platoon certificate (system.kind must be 'platoon')")
    if doc.get("claim") is not None:
        raise DesignError(f"{path}: declares a claim ({doc['claim'].get('kind', '?')}); the product set needs the box "
                          "claim (no claim field)")
    try:
        cert = Certificate.model_validate({k: v for k, v in doc.items() if k != "robust_set"})
    except ValueError as exc:
        raise DesignError(f"{path}: not a valid lyapcert/v1 certificate: {str(exc).splitlines()[0]}") from None
    net = CompiledNetwork.from_model(cert.controller)
    if net.in_features != 2 or net.layers[-1][0].shape[0] != 1:
        raise DesignError(f"{path}: the controller must map one vehicle's 2 states to 1 command")
    lo, hi = np.asarray(cert.region.lower).reshape(-1, 2), np.asarray(cert.region.upper).reshape(-1, 2)
    if not np.allclose(lo, -hi):
        raise DesignError(f"{path}: the region box must be symmetric about the origin")
    return Setting(doc, VehicleLoop(net, float(cert.system.dt)), hi)


def gain_directions(K: np.ndarray, dt: float, terms: int) -> np.ndarray:
    """``+-K F^t`` (t < terms) and ``+-`` F's real left eigenvectors, unit length (rows), for the gain K
    (2,) of the linearised loop ``F = A - B K``: with these facets the template telescopes,
    ``b_(K F^t) = b_(K F^(t+1)) + |K F^t B|``, so the command range over P_unit is the loop's l1 gain
    ``kappa = sum_t |K F^t B|`` up to the tail, not the template's round-off of it."""
    F = np.array([[1.0, dt], [0.0, 1.0]]) - np.outer([0.0, dt], K)
    rows: list[np.ndarray] = []
    c = np.asarray(K, dtype=np.float64)
    for _ in range(terms):
        if np.linalg.norm(c) == 0.0:
            break
        rows += [c, -c]
        c = c @ F
    eigenvalues, vectors = np.linalg.eig(F.T)
    for j in range(2):
        if abs(eigenvalues[j].imag) < 1e-12:
            rows += [vectors[:, j].real, -vectors[:, j].real]
    R = np.array(rows)
    return R / np.linalg.norm(R, axis=1, keepdims=True)


def fitted_directions(setting: Setting, m: int, terms: int = 20) -> np.ndarray:
    """The shared directions C: m / 2 angles scaled by the followers' box, m / 2 by the extents of the unit
    polygon on those, and ``gain_directions`` of the controller's linearisation
    (``verifier.claims.disturbance_gain.linearisation``) with ``terms`` terms, scaled to the box's facets
    (parallel duplicates kept once; m a multiple of 8)."""
    if m < 8 or m % 8:
        raise DesignError(f"--facets must be a multiple of 8, at least 8, got {m}")
    hw = setting.half_widths[-1]
    first = directions(m // 2, tuple(hw))
    try:
        ext = np.abs(polygon(first, unit_polygon(setting.loop, first))).max(axis=0)
    except ValueError as exc:
        raise DesignError(f"the controller's loop has no invariant polygon: {exc}") from None
    parts = [first, directions(m // 2, tuple(ext))]
    if terms > 0:
        K, _ = linearisation(setting.loop.net, hw)
        parts.append(gain_directions(K, setting.loop.dt, terms) / float(np.min(hw)))
    C = np.vstack(parts)
    unit = C / np.linalg.norm(C, axis=1, keepdims=True)
    keep = [j for j in range(len(C)) if not np.any(np.all(np.abs(unit[:j] - unit[j]) < 1e-9, axis=1))]
    return C[keep]


def choose_mode(setting: Setting, mode: str) -> str:
    """``auto``: the scaled chain for a homogeneous controller above ``AUTO_SCALED_ABOVE`` vehicles."""
    if mode != "auto":
        return mode
    return "scaled" if (not setting.loop.net.has_bias and setting.vehicles > AUTO_SCALED_ABOVE) else "per_vehicle"


def certificate_doc(setting: Setting, C: np.ndarray, chain: Chain, a_max: float, headway: float | None,
                    min_gap: float | None, metadata: dict[str, Any]) -> dict[str, Any]:
    """The input certificate with the leader bound, the safety data and ``robust_set`` (a plain JSON dict)."""
    doc = json.loads(json.dumps(setting.doc))
    doc["system"]["leader_accel_max"] = float(a_max)
    if headway is not None:
        doc["system"]["headway"] = float(headway)
    if min_gap is not None:
        doc["system"]["min_gap"] = float(min_gap)
    doc["robust_set"] = {"kind": "vehicle_polytopes", "facets": C.tolist(), "offsets": chain.offsets.tolist()}
    doc["metadata"] = {**(doc.get("metadata") or {}), "verified": False, "robust_product": metadata}
    return doc


def chain_summary(chain: Chain) -> list[dict[str, float]]:
    """Per vehicle: its start scale, spacing-error range [m] and command range [m/s^2]."""
    return [{"start_scale": float(s), "spacing_min_m": float(sp[0]), "spacing_max_m": float(sp[1]),
             "command_min": float(u[0]), "command_max": float(u[1])}
            for s, sp, u in zip(chain.start_scales, chain.spacing_ranges, chain.command_ranges, strict=True)]


def verify_doc(doc: dict[str, Any]) -> tuple[bool | None, dict[str, Any]]:
    """The verifier's verdict on the written certificate and a summary for the metadata (None: this
    verifier does not know ``robust_set`` yet, so nothing was verified)."""
    if "robust_set" not in Certificate.model_fields:
        return None, {"note": "not verified: this verifier does not know robust_set"}
    cert = Certificate.model_validate(doc)
    started = time.perf_counter()
    report = verify_certificate(cert)
    data = report.json_data()
    summary = {"verified": report.verified, "wall_s": round(time.perf_counter() - started, 2),
               "conditions": {k: v["status"] for k, v in data["conditions"].items()},
               "guarantee": data.get("guarantee")}
    return report.verified, summary


def _design(setting: Setting, C: np.ndarray, spec: ChainSpec, mode: str, search: str,
            unit: np.ndarray | None) -> Chain:
    if search == "start_scale":
        return largest_start_scale(setting.loop, C, spec, mode, unit=unit)
    return largest_a_max(setting.loop, C, spec, mode, unit=unit)


def design_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """The flags every robust-set design CLI starts with: the certificate and ``--a-max`` or ``--start-scale``."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("certificate", type=Path, help="a platoon lyapcert/v1 file with the box claim")
    goal = p.add_mutually_exclusive_group(required=True)
    goal.add_argument("--a-max", type=float, help="the leader bound [m/s^2]: find the largest start scale")
    goal.add_argument("--start-scale", type=float, help="the start scale: find the largest leader bound")
    return p


def add_output_flags(p: argparse.ArgumentParser, margin: float, verify_help: str) -> None:
    """The flags every robust-set design CLI ends with: ``--margin`` (default ``margin``), ``--no-verify``,
    ``--out``."""
    p.add_argument("--margin", type=float, default=margin, help="relative margin inside the box")
    p.add_argument("--no-verify", action="store_true", help=verify_help)
    p.add_argument("--out", type=Path, required=True)


def parser() -> argparse.ArgumentParser:
    p = design_parser("python -m trainer.robust_product", __doc__.splitlines()[0])
    p.add_argument("--facets", type=int, default=32, help="m, the facets shared by every vehicle (multiple of 8)")
    p.add_argument("--gain-facets", type=int, default=20, metavar="T",
                   help="add the directions +-K F^t, t < T, of the controller's linearisation (0: none)")
    p.add_argument("--mode", choices=("auto", "per_vehicle", "scaled"), default="auto")
    p.add_argument("--headway", type=float, help="d [m], written into system.headway")
    p.add_argument("--min-gap", type=float, help="g [m], written into system.min_gap (needs --headway)")
    p.add_argument("--delta", type=float, default=ChainSpec.delta, help="relative widening of each input range")
    add_output_flags(p, ChainSpec.margin, "write the design without running the verifier")
    return p


def parse_design_args(p: argparse.ArgumentParser, argv: list[str] | None,
                      check: Callable[[argparse.Namespace], str | None], logger: logging.Logger
                      ) -> argparse.Namespace | None:
    """A robust-set design CLI's start: ``argv`` parsed by ``p``, INFO logging of bare messages set up, and the
    flags judged by ``check`` (a one-line reason, or None); None where it finds one, logged to ``logger`` as
    ``error: ...`` (the CLI exits 2)."""
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    bad = check(args)
    if bad:
        logger.error("error: %s", bad)
        return None
    return args


def _check_flags(args: argparse.Namespace) -> str | None:
    if args.a_max is not None and not args.a_max >= 0.0:
        return f"--a-max must be >= 0, got {args.a_max}"
    if args.start_scale is not None and not 0.0 <= args.start_scale <= 1.0:
        return f"--start-scale must be in [0, 1], got {args.start_scale}"
    if args.min_gap is not None and args.headway is None:
        return "--min-gap needs --headway"
    if args.headway is not None and not args.headway > 0.0:
        return f"--headway must be > 0, got {args.headway}"
    if args.min_gap is not None and not 0.0 <= args.min_gap < args.headway:
        return f"--min-gap must be in [0, headway), got {args.min_gap}"
    return None


def main(argv: list[str] | None = None) -> int:
    """The CLI of the module doc; exit 0 written (and verified where the verifier knows robust_set), 1 written
    but not verified, 2 bad input or no design."""
    args = parse_design_args(parser(), argv, _check_flags, log)
    if args is None:
        return 2
    started = time.perf_counter()
    search = "start_scale" if args.a_max is not None else "a_max"
    try:
        setting = read_setting(args.certificate)
        mode = choose_mode(setting, args.mode)
        C = fitted_directions(setting, args.facets, args.gain_facets)
        floor = None if args.headway is None else (args.min_gap or 0.0) - args.headway
        spec = ChainSpec(a_max=args.a_max or 0.0, start_scale=args.start_scale or 0.0,
                         half_widths=setting.half_widths, spacing_floor=floor, delta=args.delta, margin=args.margin)
        unit = unit_polygon(setting.loop, C, spec.lam) if mode == "scaled" else None
        log.info("N = %d, %d facets, %s chain; searching the largest %s", setting.vehicles, len(C), mode, search)
        chain = _design(setting, C, spec, mode, search, unit)
    except ValueError as exc:
        log.error("error: %s", exc)
        return 2
    a_max = chain.spec.a_max
    verified, summary, tries = None, {}, []
    for k in range(7):
        found = chain.start_scale if search == "start_scale" else a_max
        log.info("design: a_max %.6g m/s^2, start scale %.6g (%.1f s)", a_max, chain.start_scale,
                 time.perf_counter() - started)
        meta = {"command": "python -m trainer.robust_product " + " ".join(sys.argv[1:] if argv is None else argv),
                "mode": mode, "facets": len(C), "gain_facets": args.gain_facets,
                "delta": spec.delta, "margin": spec.margin, "lam": spec.lam,
                "a_max": a_max, "start_scale_design": chain.start_scale, "vehicles": chain_summary(chain)}
        doc = certificate_doc(setting, C, chain, a_max, args.headway, args.min_gap, meta)
        if args.no_verify:
            break
        verified, summary = verify_doc(doc)
        tries.append({"a_max": a_max, "start_scale": chain.start_scale, **summary})
        log.info("verify: %s", json.dumps({k2: v for k2, v in summary.items() if k2 != "guarantee"}))
        if verified is not False:
            break
        lower = found * (1.0 - 0.01 * 2 ** k)  # the verifier refused: step the searched number down
        target = replace(spec, start_scale=lower) if search == "start_scale" else replace(spec, a_max=lower)
        chain = build(setting.loop, C, target, mode, unit)
        if search == "a_max":
            a_max = lower
        if not chain.fits:
            log.error("error: the design at %g does not fit: %s", lower, chain.failure)
            return 2
    doc["metadata"]["robust_product"].update({"verify": summary, "verify_tries": tries,
                                             "wall_time_s": round(time.perf_counter() - started, 1)})
    doc["metadata"]["verified"] = bool(verified)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    log.info("wrote %s: a_max %.6g m/s^2, start scale %.6g, verified %s (%.1f s)", args.out, a_max,
             chain.start_scale, verified, time.perf_counter() - started)
    return 0 if verified is not False else 1


if __name__ == "__main__":
    sys.exit(main())
