"""``python -m verifier check``: verify every certificate under the paths, one table row each as it finishes.

Exit 0 iff every certificate is verified; otherwise 2 where a file could not be used (unreadable, or a
strategy its V cannot take), else the exit code of the first certificate not verified (``verifier.cli.main``'s
codes); then a hint (``next:``) per condition left unknown.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from verifier.cli.flags import (
    EXIT_BAD_INPUT,
    box_share,
    named_error,
    options_from_args,
    run_verification,
    strategy_error,
)
from verifier.cli.table import Table
from verifier.compiled.problem import Problem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import CertificateError, load_certificate
from verifier.options import CONDITIONS
from verifier.results import ConditionResult, Guarantee, Status

CHECK_TIME_LIMIT_S = 1800.0
"""``check``'s default time limit per condition (s): CI must end."""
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


def _assumed(g: Guarantee | None) -> str:
    """The guarantee's leader bound and gap in a few words (``verifier.claims.guarantee``)."""
    if g is None:
        return ""
    text = "; leader at constant speed" if not g.leader_accel_max else f"; leader |a_0| <= {g.leader_accel_max:g} m/s^2"
    if g.min_gap_m is not None:
        text += f", gap >= {g.min_gap_m:.3g} m"
    return text


def _next_step(path: Path, name: str, r: ConditionResult, args: argparse.Namespace) -> str:
    """What to run next for a condition left ``unknown``."""
    command = f"python -m verifier verify {path} --condition {name}"
    if r.ran_out == "time_limit" and args.time_limit_s is not None:
        return (f"{path}: {name} ran out of its {args.time_limit_s:g} s; try a longer limit: "
                f"{command} --time-limit-s {2 * args.time_limit_s:g}")
    return f"{path}: {name} is unknown ({r.message.split(';')[0][:120]}); for the whole message: {command}"


def default_jobs() -> int:
    """``check``'s default ``--jobs``: two certificates at once where the machine has two cores or more
    (measured on the 2-core machine with one other CPU-bound job: the 30 checkpoints in 57 s against 82 s
    one after the other), else 1."""
    return 2 if (os.cpu_count() or 1) >= 2 else 1


def _row(f: Path, cert: Certificate, system: str, args: argparse.Namespace
         ) -> tuple[list[str], list[str], int]:
    """One certificate verified: ``(table cells, next-step hints, exit code: 0 verified)``."""
    t0 = time.perf_counter()
    # the certificate itself: a separable V is proven compositionally
    report = run_verification(cert, options_from_args(args, CONDITIONS))
    conds = report.conditions
    roa = report.region_of_attraction
    notes = [_why_not(n, r) for n, r in conds.items() if r.status is not Status.VERIFIED]
    note = "; ".join(notes) if notes else ("-" if roa is None else f"rho {roa.rho:.4g}, {box_share(roa)}")
    if not notes and roa is not None and roa.start_scale is not None:  # the start set (verifier.claims.start_set)
        note += f", start set s* {roa.start_scale:.4g}"
    if "invariance" in conds:  # the sublevel claim (verifier.claims.sublevel)
        note += f" (sublevel claim; invariance {conds['invariance'].status.value})"
    if "robust_level" in conds:  # the robust claim (verifier.claims.robust)
        ultimate = "" if "robust_decrease" not in conds else (
            f", robust_decrease {conds['robust_decrease'].status.value}")
        u = None if report.guarantee is None else report.guarantee.ultimate
        if u is not None and u.proven and u.time_s is not None:
            worst = max(max(u.spacing_max_m), -min(u.spacing_min_m))
            ultimate += f"; ultimately |e_p| <= {worst:.4g} m after {u.time_s:.4g} s"
        note += (f" (robust claim; robust_invariance {conds['robust_invariance'].status.value}, robust_level "
                 f"{conds['robust_level'].status.value}{ultimate})")
    if "robust_set_invariance" in conds:  # the product-set claim (verifier.claims.robust_set)
        note = "V's region (leader cruising): " + note
        g = report.guarantee
        s = "" if g is None or g.robust_set is None else f", P's s* {g.robust_set.start_scale:.4g}"
        kind = "product set" if g is None or g.robust_set is None or g.robust_set.kind == "vehicle_polytopes" \
            else "joint polytope"
        note += (f" ({kind}; robust_set_invariance {conds['robust_set_invariance'].status.value}, in box "
                 f"{conds['robust_set_in_box'].status.value}{s})")
    note += _assumed(report.guarantee)
    cells = [str(f), system, conds["positivity"].status.value, conds["decrease"].status.value,
             f"{time.perf_counter() - t0:.1f}", note]
    hints = [_next_step(f, n, r, args) for n, r in conds.items() if r.status is Status.UNKNOWN]
    return cells, hints, 0 if report.verified else report.exit_code


def _quiet_row(f: Path, cert: Certificate, system: str, args: argparse.Namespace
               ) -> tuple[list[str], list[str], int]:
    """``_row`` in a worker process: no progress output (the parent reports each row as it lands)."""
    return _row(f, cert, system, argparse.Namespace(**{**vars(args), "quiet": True}))


def check(args: argparse.Namespace) -> int:
    """Verify every certificate under ``args.paths``; one table row per certificate, in file order, each as
    soon as it and those before it are done (``--jobs`` certificates at once, in separate processes)."""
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
    runnable = sum(isinstance(c, Certificate) and strategy_error(c, args) is None for _, c in loaded)
    # no more processes than certificates to verify: one certificate is verified here (a spawned process
    # imports the verifier again, about a second)
    jobs = min(max(1, int(getattr(args, "jobs", 1) or 1)), runnable)
    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) if jobs > 1 else None
    worst = 0
    hints: list[str] = []
    try:
        pending = {}
        if pool is not None:
            for k, ((f, cert), system) in enumerate(zip(loaded, systems, strict=True)):
                if isinstance(cert, Certificate) and strategy_error(cert, args) is None:
                    pending[k] = pool.submit(_quiet_row, f, cert, system, args)
        for k, ((f, cert), system) in enumerate(zip(loaded, systems, strict=True), start=1):
            if isinstance(cert, CertificateError):
                print(table.line([str(f), "-", "bad input", "bad input", "-", "-"]), flush=True)
                print(f"error: {named_error(f, cert)}", file=sys.stderr)
                worst = EXIT_BAD_INPUT
                continue
            problem_text = strategy_error(cert, args)
            if problem_text is not None:
                print(table.line([str(f), system, "bad input", "bad input", "-", problem_text]), flush=True)
                worst = EXIT_BAD_INPUT
                continue
            if plain:
                print(f"check {k} of {len(loaded)}: {f} ({system})", file=sys.stderr, flush=True)
            cells, more, code = pending[k - 1].result() if k - 1 in pending else _row(f, cert, system, args)
            print(table.line(cells), flush=True)
            hints += more
            if code and worst == 0:
                worst = code
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    print("all verified" if worst == 0 else "NOT all verified")
    for hint in hints:
        print(f"next: {hint}")
    return worst
