"""``python -m verifier``: verify one certificate, check a tree of them, or print the JSON Schema.

Exit codes: 0 verified, 1 violated, 3 unknown (these three only for verdicts), 2 bad input or usage,
4 an internal or environment error (e.g. an unreachable Ray cluster), with a one-line message.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from verifier.cli.check import CHECK_TIME_LIMIT_S, check, default_jobs
from verifier.cli.flags import (
    EXIT_BAD_INPUT,
    add_option_flags,
    box_share,
    named_error,
    options_from_args,
    run_verification,
    strategy_error,
)
from verifier.cli.from_onnx import add_from_onnx_parser, from_onnx_command
from verifier.compiled.affinity import certificate_affinity
from verifier.model.certificate_io import CertificateError, json_schema, load_certificate
from verifier.options import CONDITIONS
from verifier.results import RobustSetGuarantee, Status, VerificationReport
from verifier.solvers.ray_executor import ExecutionError

log = logging.getLogger(__name__)

EXIT_ERROR = 4
"""Not a verdict: the verifier could not run (environment, e.g. Ray unreachable, or an internal error)."""
EXIT_BROKEN_PIPE = 141
"""stdout closed by its reader (``python -m verifier schema | head``): 128 + SIGPIPE, as a C tool exits."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m verifier", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    v = sub.add_parser("verify", help="verify one certificate")
    v.add_argument("file", help="a lyapcert/v1 JSON certificate")
    v.add_argument("--condition", choices=("positivity", "decrease", "both"), default="both",
                   help="which condition to verify: positivity V(x) >= eps1 ||x||_1, decrease "
                        "V(f(x)) <= (1 - eps2) V(x), or both (default: both)")
    v.add_argument("--json", action="store_true", help="print the report as one JSON object")
    add_option_flags(v)
    c = sub.add_parser("check", help="verify every *.json certificate under the paths; exit 0 iff all verified")
    c.add_argument("paths", nargs="+", metavar="PATH",
                   help="certificate files, or folders searched for *.json files (recursively)")
    c.add_argument("--jobs", type=int, default=default_jobs(), metavar="J",
                   help=f"certificates verified at once, each in its own process (default {default_jobs()}: two where "
                        "the machine has two cores or more; 1: one after the other, in this process); the rows "
                        "keep the files' order")
    add_option_flags(c, {"time_limit_s": CHECK_TIME_LIMIT_S})
    sub.add_parser("schema", help="print the lyapcert/v1 JSON Schema")
    add_from_onnx_parser(sub)
    return parser


def _summary(report: VerificationReport) -> str:
    lines = []
    for name, r in report.conditions.items():
        line = (f"{name:10s} {r.status.value:9s} time {r.solve_time_s:7.2f}s  binaries {r.binaries:5d}  "
                f"nodes {r.nodes:7d}")
        if r.max_violation is not None and r.status is Status.VIOLATED:
            line += f"  max_violation {r.max_violation:.6g} at {[round(v, 6) + 0.0 for v in r.counterexample or []]}"
            if r.disturbance is not None:  # the robust claim: the leader's a_0 (and w) of the counterexample
                line += f" with d = (a_0, w) = {[round(v, 6) + 0.0 for v in r.disturbance]}"
        elif r.upper_bound is not None:
            line += f"  upper_bound {r.upper_bound:.3g}"
        lines.append(line + f"\n           {r.message}")
        for part in r.parts or []:
            at = "" if part.worst_z is None else f" at z={_fmt(part.worst_z)}"
            if part.kind == "pair" and part.worst_z is not None:
                at = f" at y={_fmt(part.worst_y)} z={_fmt(part.worst_z)}"
            worst = "-" if part.worst_value is None else _num(part.worst_value)
            q = "" if part.q is None else f" q={part.q:.4g}"
            lines.append(f"    {part.name:28s} {part.status.value:9s} worst {worst}{at}{q}  "
                         f"{part.solve_time_s:.2f}s {part.binaries} binaries")
        if r.proven is not None:
            lines.append(f"           proven: {r.proven.statement}")
    if report.region_of_attraction is not None:
        roa = report.region_of_attraction
        line = f"region of attraction: V(x) <= {roa.rho:.6g}, {box_share(roa)}"
        if roa.decay_q is not None and roa.vehicle_levels:
            line += (f"; weights decay by q = {roa.decay_q:.4g}: W(x_i) <= rho / c_i from "
                     f"{roa.vehicle_levels[0]:.3g} (vehicle 1) to {roa.vehicle_levels[-1]:.3g} "
                     f"(vehicle {len(roa.vehicle_levels)}), the others at rest")
        if roa.q_star is not None:
            line += f"; string-stability ceiling q* = {roa.q_star:.4g}"
        lines.append(line)
        if roa.allowance_m and roa.allowance_mps:
            n = len(roa.allowance_m)
            lines.append(f"  start allowance, one vehicle at a time (the others at rest; not jointly: all {n} at "
                         f"their allowances together give V up to {n} rho): vehicle 1 within "
                         f"{roa.allowance_m[0]:.3g} m and {roa.allowance_mps[0]:.3g} m/s of its reference, "
                         f"vehicle {n} within {roa.allowance_m[-1]:.3g} m and {roa.allowance_mps[-1]:.3g} m/s; "
                         "every vehicle at once: the start set below"
                         + ("" if roa.start_claim is not None else " (none proven)"))
        if roa.start_claim is not None:  # verifier.claims.start_set, in the system's words (verifier.report_words)
            lines.append(f"start set: {roa.start_claim}")
        if roa.convergence is not None:
            lines.append(f"convergence: {roa.convergence.statement}")
    elif report.region_note is not None:
        lines.append(f"region of attraction: none reported ({report.region_note})")
    if report.guarantee is not None:  # verifier.claims.guarantee: what is guaranteed and assumed
        g = report.guarantee
        lines.append("guarantee" + ("" if g.min_gap_m is None else f": every gap >= {g.min_gap_m:.4g} m")
                     + ", assuming:")
        lines += [f"  - {a}" for a in g.assumptions]
        if g.robust_set is not None:  # verifier.claims.robust_set: the product set P in metres
            lines.append(robust_set_line(g.robust_set))
        if g.leader_ceiling is not None:  # verifier.claims.disturbance_gain: the physics beside the certified a_max
            lines.append(f"leader: {g.leader_ceiling.statement}")
    lines.append(f"strategy: {report.strategy}")
    lines.append("VERIFIED" if report.verified else "NOT VERIFIED")
    return "\n".join(lines)


def robust_set_line(r: RobustSetGuarantee) -> str:
    """The robust set P (product set or joint polytope) in the user's units: s*, and vehicle 1's and vehicle N's
    spacing-error ranges."""
    n = len(r.spacing_min_m)
    last = "" if n == 1 else (f", vehicle {n} within [{r.spacing_min_m[-1]:.4g}, {r.spacing_max_m[-1]:.4g}] m and "
                              f"[{r.speed_error_min_mps[-1]:.4g}, {r.speed_error_max_mps[-1]:.4g}] m/s")
    facets = f"{r.facets} facets per vehicle" if r.kind == "vehicle_polytopes" else f"joint polytope, {r.facets} facets"
    return (f"robust set ({'proven' if r.proven else 'NOT proven'}; {facets}): start box "
            f"s* = {r.start_scale:.4g} of the box; in P vehicle 1 stays within [{r.spacing_min_m[0]:.4g}, "
            f"{r.spacing_max_m[0]:.4g}] m and [{r.speed_error_min_mps[0]:.4g}, {r.speed_error_max_mps[0]:.4g}] m/s"
            + last)


def _fmt(v: list[float] | None) -> str:
    """A point, 4 significant digits, -0 shown as 0 (``z=(0, 0)``, not ``z=(-0, -0)``)."""
    return "leader" if v is None else "(" + ", ".join(_num(a) for a in v) + ")"


def _num(a: float) -> str:
    text = f"{a:.4g}"
    return "0" if text == "-0" else text


def _verify(args: argparse.Namespace) -> int:
    if Path(args.file).is_dir():
        message = (f"{args.file} is a directory; verify takes one certificate file, "
                   f"python -m verifier check {args.file} verifies every *.json under it")
        if args.json:
            print(json.dumps({"error": message, "code": "invalid", "fields": []}))
        print(f"error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        cert = load_certificate(args.file)
    except CertificateError as exc:
        if args.json:
            print(json.dumps({"error": str(exc), "code": "invalid",
                              "fields": [{"field": f, "message": m} for f, m in exc.errors]}))
        print(f"error: {named_error(args.file, exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    problem_text = strategy_error(cert, args)
    if problem_text is not None:
        print(f"error: {args.file}: {problem_text}", file=sys.stderr)
        return EXIT_BAD_INPUT
    conditions = CONDITIONS if args.condition == "both" else (args.condition,)
    report = run_verification(cert, options_from_args(args, conditions))
    if args.json:
        print(json.dumps(report.json_data(), allow_nan=False))
    else:
        form = certificate_affinity(cert)  # is the controller affine on its box? (verifier.compiled.affinity)
        print(("" if form is None else f"controller: {form.line()}\n") + _summary(report))
    return report.exit_code


def _command(args: argparse.Namespace) -> int:
    if args.command == "schema":
        print(json.dumps(json_schema(), indent=1))
        return 0
    if args.command == "verify":
        return _verify(args)
    if args.command == "from-onnx":
        return from_onnx_command(args)
    return check(args)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def _stdout_closed() -> int:
    """The reader of stdout went away (``| head``): nothing more to say; stdout to /dev/null so that the
    interpreter's final flush does not fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    return EXIT_BROKEN_PIPE


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (never raises, except for ``SystemExit`` from argparse)."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        code = _command(args)
        sys.stdout.flush()
        return code
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _stdout_closed()
    except ExecutionError as exc:  # the environment: Ray unreachable or missing
        message = _one_line(exc)
        code = "environment"
    except Exception as exc:  # a bug: one line for the user, the traceback only with --verbose
        log.debug("internal error", exc_info=True)
        message = f"internal error ({type(exc).__name__}): {_one_line(exc)}"
        code = "internal"
        if getattr(args, "verbose", False):
            logging.getLogger("verifier").exception("internal error")
    if getattr(args, "json", False):
        print(json.dumps({"error": message, "code": code}))
    print(f"error: {message}", file=sys.stderr)
    return EXIT_ERROR
