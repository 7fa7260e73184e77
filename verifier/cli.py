"""``python -m verifier``: verify one certificate, check a tree of them, or print the JSON Schema.

Exit codes: 0 verified, 1 violated, 3 unknown (these three only for verdicts), 2 bad input or usage,
4 an internal or environment error (e.g. an unreachable Ray cluster), with a one-line message.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import time
import typing
from pathlib import Path
from typing import Any

from verifier.certificate import Certificate, SeparableLyapunov
from verifier.certificate_io import CertificateError, json_schema, load_certificate
from verifier.options import CONDITIONS, GROUPS, BoundsMethod, Mode, SplitKind, Strategy, VerifyOptions
from verifier.problem import Problem
from verifier.ray_executor import ExecutionError
from verifier.results import ConditionResult, Progress, RegionOfAttraction, Status, VerificationReport
from verifier.roa import SAMPLES
from verifier.table import Table
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)

EXIT_BAD_INPUT = 2
EXIT_ERROR = 4
"""Not a verdict: the verifier could not run (environment, e.g. Ray unreachable, or an internal error)."""
CHECK_TIME_LIMIT_S = 1800.0
"""``check``'s default time limit per condition (s): CI must end."""
EXIT_BROKEN_PIPE = 141
"""stdout closed by its reader (``python -m verifier schema | head``): 128 + SIGPIPE, as a C tool exits."""
PLAIN_EVERY_S = 60.0
"""Without a terminal, a plain progress line about this often (s) per condition (a tenth of the time limit
when that is longer)."""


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
    if isinstance(default, bool):
        return "on" if default else "off"
    return str(default)


def _help(text: str, name: str, default: Any) -> str:
    """A field's help with its default, unless the help already says what the default does."""
    return text if "(default" in text else f"{text} (default: {_shown(name, default)})"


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
                                 help=_help(f.metadata["help"], f.name, default),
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
    c.add_argument("paths", nargs="+", metavar="PATH",
                   help="certificate files, or folders searched for *.json files (recursively)")
    _add_option_flags(c, {"time_limit_s": CHECK_TIME_LIMIT_S})
    sub.add_parser("schema", help="print the lyapcert/v1 JSON Schema")
    return parser


def _terminal_progress(p: Progress) -> None:
    """The live line on a terminal (rewritten in place)."""
    print(f"\r  {p.condition}: {p.elapsed_s:6.1f}s  {_progress_text(p)}   ", end="", file=sys.stderr, flush=True)


def _progress_text(p: Progress) -> str:
    bound = "-" if p.best_bound is None else f"{p.best_bound:.3g}"
    best = "none" if p.best_violation is None else f"{p.best_violation:.3g}"
    return f"bound {bound}  violation {best}  nodes {p.nodes}"


class PlainProgress:
    """Progress without a terminal (a log file, CI): one plain line per condition every ``every_s``
    seconds at most, so a long ``check`` is never silent, and no carriage returns."""

    def __init__(self, every_s: float, stream: Any = None):
        self.every_s, self.stream = every_s, stream
        self.next_at: dict[str, float] = {}

    def __call__(self, p: Progress) -> None:
        due = self.next_at.get(p.condition, self.every_s)
        if p.elapsed_s < due:
            return
        self.next_at[p.condition] = p.elapsed_s + self.every_s
        print(f"  {p.condition}: {p.elapsed_s:.0f} s, {_progress_text(p)}", file=self.stream or sys.stderr,
              flush=True)


def _plain_every(args: argparse.Namespace) -> float:
    limit = args.time_limit_s
    return PLAIN_EVERY_S if limit is None else max(PLAIN_EVERY_S, limit / 10.0)


def _options(args: argparse.Namespace, conditions: tuple[str, ...]) -> VerifyOptions:
    progress = None
    if not args.quiet:
        progress = _terminal_progress if sys.stderr.isatty() else PlainProgress(_plain_every(args))
    values = {
        f.name: getattr(args, f.name)
        for cls in GROUPS.values() for f in dataclasses.fields(cls) if f.metadata.get("flag", True)
    }
    return VerifyOptions.of(conditions=conditions, progress=progress, **values)


def box_share(roa: RegionOfAttraction, samples: int = SAMPLES) -> str:
    """The sampled share of the box inside the region of attraction, as measured: a percentage that is
    never rounded to 0 and the count it comes from, e.g. ``0.005% of the box (1 of 20000 samples)``."""
    hits = round(roa.box_fraction * samples)
    if hits == 0:
        return f"< {100.0 / samples:.2g}% of the box (0 of {samples} samples)"
    pct = 100.0 * hits / samples
    shown = f"{pct:.2g}" if pct < 1.0 else f"{pct:.1f}"
    return f"{shown}% of the box ({hits} of {samples} samples)"


def _summary(report: VerificationReport) -> str:
    lines = []
    for name, r in report.conditions.items():
        line = (f"{name:10s} {r.status.value:9s} time {r.solve_time_s:7.2f}s  binaries {r.binaries:5d}  "
                f"nodes {r.nodes:7d}")
        if r.max_violation is not None and r.status is Status.VIOLATED:
            line += f"  max_violation {r.max_violation:.6g} at {[round(v, 6) + 0.0 for v in r.counterexample or []]}"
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
            lines.append(f"  start allowance: vehicle 1 within {roa.allowance_m[0]:.3g} m and "
                         f"{roa.allowance_mps[0]:.3g} m/s of its reference, vehicle {n} within "
                         f"{roa.allowance_m[-1]:.3g} m and {roa.allowance_mps[-1]:.3g} m/s "
                         "(each alone, the others at rest)")
        if roa.start_claim is not None:  # verifier.start_set
            lines.append(f"start set: {roa.start_claim}")
    elif report.region_note is not None:
        lines.append(f"region of attraction: none reported ({report.region_note})")
    lines.append(f"strategy: {report.strategy}")
    lines.append("VERIFIED" if report.verified else "NOT VERIFIED")
    return "\n".join(lines)


def _named(path: str | Path, exc: CertificateError) -> str:
    """The error with the file named once (file-level messages already name it)."""
    text = str(exc)
    return text if str(path) in text else f"{path}: {text}"


def _fmt(v: list[float] | None) -> str:
    """A point, 4 significant digits, -0 shown as 0 (``z=(0, 0)``, not ``z=(-0, -0)``)."""
    return "leader" if v is None else "(" + ", ".join(_num(a) for a in v) + ")"


def _num(a: float) -> str:
    text = f"{a:.4g}"
    return "0" if text == "-0" else text


def _strategy_error(cert: Certificate, args: argparse.Namespace) -> str | None:
    if args.strategy == "compositional" and not isinstance(cert.lyapunov, SeparableLyapunov):
        return "--strategy compositional needs a separable V (lyapunov.kind: separable); this V is a network"
    return None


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
        print(f"error: {_named(args.file, exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    problem_text = _strategy_error(cert, args)
    if problem_text is not None:
        print(f"error: {args.file}: {problem_text}", file=sys.stderr)
        return EXIT_BAD_INPUT
    conditions = CONDITIONS if args.condition == "both" else (args.condition,)
    report = _run(cert, _options(args, conditions))
    if args.json:
        print(json.dumps(report.json_data(), allow_nan=False))
    else:
        print(_summary(report))
    return report.exit_code


def _run(cert: Certificate | Problem, options: VerifyOptions) -> VerificationReport:
    try:
        return verify_certificate(cert, options)
    finally:
        if options.execution.progress is _terminal_progress:  # end the line rewritten in place
            print("", file=sys.stderr)


CHECK_HEADER = ("certificate", "system", "positivity", "decrease", "time [s]", "region of attraction / note")
CHECK_RIGHT = (False, False, False, False, True, False)
STATUS_WIDTH = max(len("bad input"), *(len(s.value) for s in Status))
"""The widest cell of the two status columns."""


def _check_files(paths: list[str]) -> list[Path] | str:
    """The certificate files under ``paths`` (folders searched for *.json), or the error."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files.extend(sorted(p.rglob("*.json")))
        elif p.is_file():
            files.append(p)
        else:
            return f"{p}: no such file or directory"
    files = list(dict.fromkeys(files))  # a file named twice (or under two paths given) is checked once
    return files or "no *.json certificates under " + ", ".join(paths)


def _why_not(name: str, r: ConditionResult) -> str:
    """Why a condition is not verified, in a few words (the table's note)."""
    if r.status is Status.VIOLATED:
        return f"{name} violated ({r.max_violation:.3g})" if r.max_violation is not None else f"{name} violated"
    bound = "" if r.upper_bound is None else f", bound {r.upper_bound:.3g}"
    if r.ran_out == "time_limit":
        return f"{name}: time limit reached{bound}"
    return f"{name}: {r.message.split(';')[0][:80]}{bound}"


def _next_step(path: Path, name: str, r: ConditionResult, args: argparse.Namespace) -> str:
    """What to run next for a condition left ``unknown``."""
    command = f"python -m verifier verify {path} --condition {name}"
    if r.ran_out == "time_limit" and args.time_limit_s is not None:
        return (f"{path}: {name} ran out of its {args.time_limit_s:g} s; try a longer limit: "
                f"{command} --time-limit-s {2 * args.time_limit_s:g}")
    return f"{path}: {name} is unknown ({r.message.split(';')[0][:120]}); for the whole message: {command}"


def _check(args: argparse.Namespace) -> int:
    """Verify every certificate under ``args.paths``; one table row per certificate as it finishes."""
    files = _check_files(args.paths)
    if isinstance(files, str):
        print(f"error: {files}", file=sys.stderr)
        return EXIT_BAD_INPUT
    loaded: list[tuple[Path, Certificate | CertificateError]] = []
    for f in files:
        try:
            loaded.append((f, load_certificate(f)))
        except CertificateError as exc:
            loaded.append((f, exc))
    systems = [Problem.from_certificate(c).system if isinstance(c, Certificate) else "-" for _, c in loaded]
    table = Table.fit(CHECK_HEADER, [], CHECK_RIGHT, widest=(
        max(len(str(f)) for f, _ in loaded), max(map(len, systems)), STATUS_WIDTH, STATUS_WIDTH, 8, 0))
    print(table.head(), flush=True)
    plain = not args.quiet and not sys.stderr.isatty()
    worst = 0
    hints: list[str] = []
    for k, ((f, cert), system) in enumerate(zip(loaded, systems, strict=True), start=1):
        if isinstance(cert, CertificateError):
            print(table.line([str(f), "-", "bad input", "bad input", "-", "-"]), flush=True)
            print(f"error: {_named(f, cert)}", file=sys.stderr)
            worst = EXIT_BAD_INPUT
            continue
        problem_text = _strategy_error(cert, args)
        if problem_text is not None:
            print(table.line([str(f), system, "bad input", "bad input", "-", problem_text]), flush=True)
            worst = EXIT_BAD_INPUT
            continue
        if plain:
            print(f"check {k} of {len(loaded)}: {f} ({system})", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        report = _run(cert, _options(args, CONDITIONS))  # the certificate: a separable V is proven compositionally
        conds = report.conditions
        roa = report.region_of_attraction
        notes = [_why_not(n, r) for n, r in conds.items() if r.status is not Status.VERIFIED]
        note = "; ".join(notes) if notes else ("-" if roa is None else f"rho {roa.rho:.4g}, {box_share(roa)}")
        if not notes and roa is not None and roa.start_scale is not None:  # the start set (verifier.start_set)
            note += f", start set s* {roa.start_scale:.4g}"
        if "invariance" in conds:  # the sublevel claim (verifier.sublevel)
            note += f" (sublevel claim; invariance {conds['invariance'].status.value})"
        print(table.line([str(f), system, conds["positivity"].status.value, conds["decrease"].status.value,
                          f"{time.perf_counter() - t0:.1f}", note]), flush=True)
        hints += [_next_step(f, n, r, args) for n, r in conds.items() if r.status is Status.UNKNOWN]
        if not report.verified and worst == 0:
            worst = report.exit_code
    print("all verified" if worst == 0 else "NOT all verified")
    for hint in hints:
        print(f"next: {hint}")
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
