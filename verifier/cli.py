"""``python -m verifier``: verify one certificate, check a tree of them, or print the JSON Schema.

Exit codes: 0 verified, 1 violated, 3 unknown (these three only for verdicts), 2 bad input or usage,
4 an internal or environment error (e.g. an unreachable Ray cluster), with a one-line message.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
import typing
from pathlib import Path
from typing import Any

from verifier.certificate import Certificate, CertificateError, SeparableLyapunov, json_schema, load_certificate
from verifier.options import CONDITIONS, GROUPS, BoundsMethod, Mode, SplitKind, Strategy, VerifyOptions
from verifier.problem import Problem
from verifier.ray_executor import ExecutionError
from verifier.results import Progress, Status, VerificationReport
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)

EXIT_BAD_INPUT = 2
EXIT_ERROR = 4
"""Not a verdict: the verifier could not run (environment, e.g. Ray unreachable, or an internal error)."""
CHECK_TIME_LIMIT_S = 1800.0
"""``check``'s default time limit per condition (s): CI must end."""


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


def _nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _flag_spec(f: dataclasses.Field) -> dict[str, Any]:
    """argparse keywords for an options field: choices for a Literal, checked numbers, on/off for a bool."""
    hint = f.type if isinstance(f.type, str) else str(f.type)
    if hint == "bool":
        return {"action": argparse.BooleanOptionalAction}
    if hint.startswith("Literal") or hint in _LITERALS:
        return {"choices": typing.get_args(_LITERALS[hint])}
    if hint.startswith("float"):
        check = _nonnegative_float if f.metadata.get("zero_ok") else _positive_float
        return {"type": check, "metavar": "S" if f.name.endswith("_s") else "X"}
    if hint.startswith("int"):
        return {"type": _nonnegative_int, "metavar": "K"}
    return {"metavar": "ADDR" if "address" in f.name else "VALUE"}


_LITERALS = {"Mode": Mode, "BoundsMethod": BoundsMethod, "SplitKind": SplitKind, "Strategy": Strategy}


def _shown(name: str, default: Any) -> str:
    if default is None:
        return "no limit" if name.endswith("_s") else "none"
    return str(default)


def _add_option_flags(p: argparse.ArgumentParser, defaults: dict[str, Any] | None = None) -> None:
    """One flag per field of the option groups (``--time-limit-s`` for ``time_limit_s``, aliases from
    the field's metadata), defaults from the dataclasses unless ``defaults`` overrides them."""
    defaults = defaults or {}
    for group, cls in GROUPS.items():
        section = p.add_argument_group(f"{group} options")
        for f in dataclasses.fields(cls):
            if not f.metadata.get("flag", True):
                continue
            default = defaults.get(f.name, f.default)
            flags = ["--" + f.name.replace("_", "-"), *f.metadata.get("aliases", ())]
            section.add_argument(*flags, dest=f.name, default=default,
                                 help=f"{f.metadata['help']} (default: {_shown(f.name, default)})",
                                 **_flag_spec(f))
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m verifier", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    v = sub.add_parser("verify", help="verify one certificate")
    v.add_argument("file", help="a lyapcert/v1 JSON certificate")
    v.add_argument("--condition", choices=("positivity", "decrease", "both"), default="both",
                   help="which condition to verify: positivity V(x) >= eps1 ||x||_1, decrease "
                        "V(f(x)) <= (1 - eps2) V(x), or both (default: both)")
    v.add_argument("--json", action="store_true", help="print the report as one JSON object")
    _add_option_flags(v)
    c = sub.add_parser("check", help="verify every *.json certificate under the paths; exit 0 iff all verified")
    c.add_argument("paths", nargs="+")
    _add_option_flags(c, {"time_limit_s": CHECK_TIME_LIMIT_S})
    sub.add_parser("schema", help="print the lyapcert/v1 JSON Schema")
    return parser


def _options(args: argparse.Namespace, conditions: tuple[str, ...]) -> VerifyOptions:
    progress = None
    if not args.quiet and sys.stderr.isatty():
        def progress(p: Progress) -> None:
            bound = "-" if p.best_bound is None else f"{p.best_bound:.3g}"
            best = "none" if p.best_violation is None else f"{p.best_violation:.3g}"
            print(f"\r  {p.condition}: {p.elapsed_s:6.1f}s  bound {bound}  violation {best}  nodes {p.nodes}   ",
                  end="", file=sys.stderr, flush=True)
    values = {
        f.name: getattr(args, f.name)
        for cls in GROUPS.values() for f in dataclasses.fields(cls) if f.metadata.get("flag", True)
    }
    return VerifyOptions.of(conditions=conditions, progress=progress, **values)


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
        if r.proven is not None:
            lines.append(f"           proven: {r.proven.statement}")
    if report.region_of_attraction is not None:
        roa = report.region_of_attraction
        line = f"region of attraction: V(x) <= {roa.rho:.6g} ({100 * roa.box_fraction:.1f}% of the box)"
        if roa.decay_q is not None and roa.vehicle_levels:
            line += (f"; weights decay by q = {roa.decay_q:.4g}: W(x_i) <= rho / c_i from "
                     f"{roa.vehicle_levels[0]:.3g} (vehicle 1) to {roa.vehicle_levels[-1]:.3g} "
                     f"(vehicle {len(roa.vehicle_levels)}), the others at rest")
        lines.append(line)
        if roa.start_claim is not None:  # verifier.start_set
            lines.append(f"start set: {roa.start_claim}")
    lines.append(f"strategy: {report.strategy}")
    lines.append("VERIFIED" if report.verified else "NOT VERIFIED")
    return "\n".join(lines)


def _named(path: str | Path, exc: CertificateError) -> str:
    """The error with the file named once (file-level messages already name it)."""
    text = str(exc)
    return text if str(path) in text else f"{path}: {text}"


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
            print(json.dumps({"error": str(exc), "code": "invalid",
                              "fields": [{"field": f, "message": m} for f, m in exc.errors]}))
        print(f"error: {_named(args.file, exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    problem_text = _strategy_error(cert, args)
    if problem_text is not None:
        print(f"error: {args.file}: {problem_text}", file=sys.stderr)
        return EXIT_BAD_INPUT
    conditions = CONDITIONS if args.condition == "both" else (args.condition,)
    report = _run(cert, _options(args, conditions))
    if args.json:
        print(json.dumps(report.model_dump(mode="json")))
    else:
        print(_summary(report))
    return report.exit_code


def _run(cert: Certificate | Problem, options: VerifyOptions) -> VerificationReport:
    try:
        return verify_certificate(cert, options)
    finally:
        if options.execution.progress is not None:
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
            print(f"{str(f):48s} {'-':12s} {'bad input':10s} {'bad input':10s} {'-':>8s}  -", flush=True)
            print(f"error: {_named(f, exc)}", file=sys.stderr)
            worst = EXIT_BAD_INPUT
            continue
        problem_text = _strategy_error(cert, args)
        if problem_text is not None:
            print(f"{str(f):48s} {'-':12s} {'bad input':10s} {'bad input':10s} {'-':>8s}  {problem_text}")
            worst = EXIT_BAD_INPUT
            continue
        t0 = time.perf_counter()
        problem = Problem.from_certificate(cert)
        system = problem.system
        report = _run(cert, _options(args, CONDITIONS))  # the certificate: a separable V is proven compositionally
        roa = report.region_of_attraction
        rho = "-" if roa is None else f"{roa.rho:.4g} ({100 * roa.box_fraction:.1f}% of box)"
        if roa is not None and roa.start_scale is not None:  # the start set (verifier.start_set)
            rho += f", start set s* {roa.start_scale:.4g}"
        if "invariance" in report.conditions:  # the sublevel claim (verifier.sublevel)
            rho += f" (sublevel claim; invariance {report.conditions['invariance'].status.value})"
        pos, dec = report.conditions["positivity"].status.value, report.conditions["decrease"].status.value
        print(f"{str(f):48s} {system:12s} {pos:10s} {dec:10s} {time.perf_counter() - t0:8.1f}  {rho}", flush=True)
        if not report.verified and worst == 0:
            worst = report.exit_code
    print("all verified" if worst == 0 else "NOT all verified")
    return worst


def _command(args: argparse.Namespace) -> int:
    if args.command == "schema":
        print(json.dumps(json_schema(), indent=1))
        return 0
    if args.command == "verify":
        return _verify(args)
    return _check(args)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (never raises, except for ``SystemExit`` from argparse)."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return _command(args)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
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
