"""``python -m verifier``: verify one certificate, check a tree of them, or print the JSON Schema.

Exit codes: 0 verified, 1 violated, 3 unknown, 2 bad input or usage.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from verifier.certificate import Certificate, CertificateError, SeparableLyapunov, load_certificate
from verifier.results import CONDITIONS, Progress, Status, VerificationReport, VerifyOptions

EXIT_BAD_INPUT = 2


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


def _nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _add_solver_flags(p: argparse.ArgumentParser, default_time_limit: float | None) -> None:
    p.add_argument("--mode", choices=("prove", "worst"), default="prove",
                   help="prove: stop at a proof or the first counterexample; worst: the worst-case point")
    p.add_argument("--time-limit", type=_positive_float, default=default_time_limit, metavar="S",
                   help="seconds per condition (default: %(default)s)")
    p.add_argument("--bounds", choices=("ibp", "symbolic", "lp"), default="lp",
                   help="pre-activation bounds (default: lp = symbolic intervals + LP tightening)")
    p.add_argument("--split", choices=("auto", "faces", "none"), default="auto",
                   help="faces: reduce to box faces/slabs where positive homogeneity allows; none: whole box; "
                        "auto (default): race both and take the first conclusive answer")
    p.add_argument("--no-cutoff", action="store_true", help="plain maximisation (the naive baseline)")
    p.add_argument("--no-reductions", action="store_true",
                   help="one binary per unstable neuron, as in the paper (no convex last layer, no shared phases)")
    p.add_argument("--workers", type=_nonnegative_int, default=0,
                   help="sub-problems solved in parallel (threads); 0 = one per CPU core (default)")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="solve sub-problems on a Ray cluster: 'local', 'auto' or ray://host:port")
    p.add_argument("--split-after", type=_positive_float, default=None, metavar="S",
                   help="input-space branch and bound: halve a sub-box whose MILP is not done after S seconds")
    p.add_argument("--tolerance", type=_positive_float, default=1e-6,
                   help="verified means proven max violation <= this (default: %(default)g)")
    p.add_argument("--strategy", choices=("compositional", "monolithic"), default=None,
                   help="separable V: compositional (default) proves the pair MILPs; monolithic expands V into "
                        "one network and solves the whole-platoon MILPs (the cross-check)")
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m verifier", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    v = sub.add_parser("verify", help="verify one certificate")
    v.add_argument("file", help="a lyapcert/v1 JSON certificate")
    v.add_argument("--condition", choices=("positivity", "decrease", "both"), default="both")
    v.add_argument("--json", action="store_true", help="print the report as one JSON object")
    _add_solver_flags(v, None)
    c = sub.add_parser("check", help="verify every *.json certificate under the paths; exit 0 iff all verified")
    c.add_argument("paths", nargs="+")
    _add_solver_flags(c, 1800.0)
    sub.add_parser("schema", help="print the lyapcert/v1 JSON Schema")
    return parser


def _options(args: argparse.Namespace, conditions: tuple[str, ...]) -> VerifyOptions:
    progress = None
    if not args.quiet and sys.stderr.isatty():
        def progress(p: Progress) -> None:
            bound = "-" if p.best_bound is None else f"{p.best_bound:.3g}"
            best = "-" if p.best_violation is None else f"{p.best_violation:.3g}"
            print(f"\r  {p.condition}: {p.elapsed_s:6.1f}s  bound {bound}  best {best}  nodes {p.nodes}   ",
                  end="", file=sys.stderr, flush=True)
    return VerifyOptions(
        conditions=conditions,  # type: ignore[arg-type]
        mode=args.mode, time_limit_s=args.time_limit, tolerance=args.tolerance, bounds=args.bounds,
        use_cutoff=not args.no_cutoff, split=args.split, workers=args.workers, progress=progress,
        leaf_time_s=args.split_after, ray_address=args.ray_address, reduce_binaries=not args.no_reductions,
        strategy=args.strategy or "auto",
    )


def _summary(report: VerificationReport) -> str:
    lines = []
    for name, r in report.conditions.items():
        line = (f"{name:10s} {r.status.value:9s} time {r.solve_time_s:7.2f}s  binaries {r.binaries:5d}  "
                f"nodes {r.nodes:7d}")
        if r.max_violation is not None and r.status is Status.VIOLATED:
            line += f"  max_violation {r.max_violation:.6g} at {[round(v, 6) for v in r.counterexample or []]}"
        elif r.upper_bound is not None:
            line += f"  upper_bound {r.upper_bound:.3g}"
        lines.append(line + f"\n           {r.message}")
        for part in r.parts or []:
            at = "" if part.worst_z is None else f" at z={_fmt(part.worst_z)}"
            if part.kind == "pair" and part.worst_z is not None:
                at = f" at y={_fmt(part.worst_y)} z={_fmt(part.worst_z)}"
            worst = "-" if part.worst_value is None else f"{part.worst_value:.4g}"
            q = "" if part.q is None else f" q={part.q:.4g}"
            lines.append(f"    {part.name:28s} {part.status.value:9s} worst {worst}{at}{q}  "
                         f"{part.solve_time_s:.2f}s {part.binaries} binaries")
    if report.region_of_attraction is not None:
        roa = report.region_of_attraction
        line = f"region of attraction: V(x) <= {roa.rho:.6g} ({100 * roa.box_fraction:.1f}% of the box)"
        if roa.decay_q is not None and roa.vehicle_levels:
            line += (f"; weights decay by q = {roa.decay_q:.4g}: W(x_i) <= rho / c_i from "
                     f"{roa.vehicle_levels[0]:.3g} (vehicle 1) to {roa.vehicle_levels[-1]:.3g} "
                     f"(vehicle {len(roa.vehicle_levels)}), the others at rest")
        lines.append(line)
    lines.append(f"strategy: {report.strategy}")
    lines.append("VERIFIED" if report.verified else "NOT VERIFIED")
    return "\n".join(lines)


def _fmt(v: list[float] | None) -> str:
    return "leader" if v is None else "(" + ", ".join(f"{a:.4g}" for a in v) + ")"


def _strategy_error(cert: Certificate, args: argparse.Namespace) -> str | None:
    if args.strategy == "compositional" and not isinstance(cert.lyapunov, SeparableLyapunov):
        return "--strategy compositional needs a separable V (lyapunov.kind: separable); this V is a network"
    return None


def _verify(args: argparse.Namespace) -> int:
    try:
        cert = load_certificate(args.file)
    except CertificateError as exc:
        if args.json:
            print(json.dumps({"error": str(exc), "fields": [{"field": f, "message": m} for f, m in exc.errors]}))
        print(f"error: {args.file}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    problem = _strategy_error(cert, args)
    if problem is not None:
        print(f"error: {args.file}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    conditions = CONDITIONS if args.condition == "both" else (args.condition,)
    report = _run(cert, _options(args, conditions))
    if args.json:
        print(json.dumps(report.model_dump(mode="json")))
    else:
        print(_summary(report))
    return report.exit_code


def _run(cert, options: VerifyOptions) -> VerificationReport:
    from verifier.verify import verify_certificate

    try:
        return verify_certificate(cert, options)
    finally:
        if options.progress is not None:
            print("", file=sys.stderr)


def _check(args: argparse.Namespace) -> int:
    files: list[Path] = []
    for p in map(Path, args.paths):
        if p.is_dir():
            files.extend(sorted(p.rglob("*.json")))
        elif p.is_file():
            files.append(p)
        else:
            print(f"error: {p}: no such file or directory", file=sys.stderr)
            return EXIT_BAD_INPUT
    if not files:
        print("error: no *.json certificates under " + ", ".join(args.paths), file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"{'certificate':48s} {'system':12s} {'positivity':10s} {'decrease':10s} {'time_s':>8s}  rho")
    worst = 0
    for f in files:
        try:
            cert = load_certificate(f)
        except CertificateError as exc:
            print(f"{str(f):48s} {'-':12s} {'bad input':10s} {'bad input':10s} {'-':>8s}  {exc}")
            worst = EXIT_BAD_INPUT
            continue
        problem = _strategy_error(cert, args)
        if problem is not None:
            print(f"{str(f):48s} {'-':12s} {'bad input':10s} {'bad input':10s} {'-':>8s}  {problem}")
            worst = EXIT_BAD_INPUT
            continue
        system = cert.system.kind + (f" N={cert.system.vehicles}" if cert.system.kind == "platoon" else "")
        t0 = time.perf_counter()
        report = _run(cert, _options(args, CONDITIONS))
        roa = report.region_of_attraction
        rho = "-" if roa is None else f"{roa.rho:.4g} ({100 * roa.box_fraction:.1f}% of box)"
        pos, dec = report.conditions["positivity"].status.value, report.conditions["decrease"].status.value
        print(f"{str(f):48s} {system:12s} {pos:10s} {dec:10s} {time.perf_counter() - t0:8.1f}  {rho}", flush=True)
        if not report.verified and worst == 0:
            worst = report.exit_code
    print("all verified" if worst == 0 else "NOT all verified")
    return worst


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    if args.command == "schema":
        from verifier.certificate import json_schema

        print(json.dumps(json_schema(), indent=1))
        return 0
    if args.command == "verify":
        return _verify(args)
    return _check(args)
