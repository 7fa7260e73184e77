"""What the command line's two commands share: one flag per option field, the parsed flags as options, the run.

``add_option_flags`` derives the flags from the option groups of ``verifier.options`` (``--time-limit-s``
for ``time_limit_s``, checked numbers, choices for a Literal, on/off for a bool; defaults written once, in
the dataclasses); ``options_from_args`` turns the parsed flags back into ``VerifyOptions``, with progress on
stderr (a live line on a terminal, a plain line now and then otherwise); ``run_verification`` runs one
certificate.  Also the checks and texts ``verify`` (``verifier.cli.main``) and ``check`` (``verifier.cli.check``)
share: a strategy the certificate cannot take, a file's error, the sampled share of the region of attraction.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

from verifier.claims.roa import SAMPLES
from verifier.compiled.problem import Problem
from verifier.model.certificate import Certificate, SeparableLyapunov
from verifier.model.certificate_io import CertificateError
from verifier.options import GROUPS, BoundsMethod, Mode, SplitKind, Strategy, VerifyOptions
from verifier.results import Progress, RegionOfAttraction, VerificationReport
from verifier.verify import verify_certificate

EXIT_BAD_INPUT = 2
"""Bad input or usage (the verdicts exit 0, 1 or 3; ``verifier.cli.main``)."""
PLAIN_EVERY_S = 60.0
"""Without a terminal, a plain progress line about this often (s) per condition (a tenth of the time limit
when that is longer)."""


def _checked(cast: Callable[[str], Any], kind: str, ok: Callable[[Any], bool], rule: str
             ) -> Callable[[str], Any]:
    """An argparse type: ``cast`` the text (else ``not {kind}``), then ``ok`` or ``must be {rule}``."""

    def parse(text: str) -> Any:
        try:
            value = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {kind}: {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"must be {rule}, got {text if cast is float else value}")
        return value

    return parse


_positive_float = _checked(float, "a number", lambda v: v > 0 and v != float("inf"), "a positive finite number")
_nonnegative_float = _checked(float, "a number", lambda v: 0 <= v < float("inf"), "a finite number >= 0")
_nonnegative_int = _checked(int, "an integer", lambda v: v >= 0, ">= 0")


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


def add_option_flags(p: argparse.ArgumentParser, defaults: dict[str, Any] | None = None) -> None:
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


def options_from_args(args: argparse.Namespace, conditions: tuple[str, ...]) -> VerifyOptions:
    """The parsed flags (``add_option_flags``) as options for ``conditions``, with the progress reporter
    (none with ``--quiet``)."""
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


def named_error(path: str | Path, exc: CertificateError) -> str:
    """The error with the file named once (file-level messages already name it)."""
    text = str(exc)
    return text if str(path) in text else f"{path}: {text}"


def strategy_error(cert: Certificate, args: argparse.Namespace) -> str | None:
    """Why ``--strategy`` cannot be used on ``cert`` (None: it can)."""
    if args.strategy == "compositional" and not isinstance(cert.lyapunov, SeparableLyapunov):
        return "--strategy compositional needs a separable V (lyapunov.kind: separable); this V is a network"
    if (isinstance(cert.lyapunov, SeparableLyapunov) and args.strategy == "monolithic"
            and getattr(cert.system, "leader_accel_max", None) and cert.robust_set is None):
        return ("--strategy monolithic on a separable V under the leader's motion (leader_accel_max) needs the "
                "sublevel claim of an expanded V; the compositional strategy proves the robust claim")
    return None


def run_verification(cert: Certificate | Problem, options: VerifyOptions) -> VerificationReport:
    """``verify_certificate``, the live progress line ended after it."""
    try:
        return verify_certificate(cert, options)
    finally:
        if options.execution.progress is _terminal_progress:  # end the line rewritten in place
            print("", file=sys.stderr)

