"""Follow a certificate through ``verify_certificate`` the way a reader does, and count file entries.

A reader follows the certificate: every function it is handed to, in any of its forms (the pydantic
``Certificate``, the compiled ``Problem`` or ``SeparableProblem``, as an argument or as ``self``), read
once, in the order the run first calls it (one worker thread, so that the order is the run's, not the
threads' interleaving).  The run is profiled (``sys.setprofile`` and
``threading.setprofile``, every thread); that sequence of first calls is cut into *stays*: maximal runs
of functions from one file.  A file entered ``k`` times has ``k`` stays; ``returns`` counts the stays in
a file already left once.  Issue 25's target: every file entered at most twice.  ``--all`` counts every
repository function (the encoding layer too: operators, MILP expressions, bounds), property getters and
nested functions excepted.

    PYTHONPATH=. python bench/trace_reading.py checkpoints/platoon_n100_q.json [--all] [--json OUT]
"""

from __future__ import annotations

import argparse
import functools
import inspect
import json
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("verifier", "api", "trainer", "platoon")


def _local(filename: str) -> str | None:
    """The repository-relative path of ``filename`` if it is in one of ``PACKAGES``, else None."""
    try:
        rel = Path(filename).resolve().relative_to(ROOT)
    except ValueError:
        return None
    return str(rel) if rel.parts and rel.parts[0] in PACKAGES else None


def _is_property(frame: Any) -> bool:
    """Whether ``frame`` runs a property getter (looked up on the type of its ``self``)."""
    owner = frame.f_locals.get("self")
    if owner is None:
        return False
    attr = inspect.getattr_static(type(owner), frame.f_code.co_name, None)
    return isinstance(attr, property | functools.cached_property)


FORMS = frozenset({"Certificate", "Problem", "SeparableProblem"})
"""The certificate's forms a reader follows (class names, so that nothing is imported to trace)."""


def _holds_certificate(frame: Any) -> bool:
    """Whether the function of ``frame`` was handed the certificate in one of its ``FORMS``."""
    code = frame.f_code
    names = code.co_varnames[: code.co_argcount + code.co_kwonlyargcount]
    return any(type(frame.f_locals.get(n)).__name__ in FORMS for n in names)


def first_calls(run: Any, everything: bool = False) -> list[tuple[str, str]]:
    """``(file, function)`` of the repository functions the certificate is handed to (``everything``: of
    every repository function), in the order ``run()`` first calls them; property getters and nested
    functions are never counted (an attribute to a reader; read with the function that defines them)."""
    seen: set[Any] = set()
    order: list[tuple[str, str]] = []
    lock = threading.Lock()

    def profile(frame: Any, event: str, arg: Any) -> None:
        if event != "call":
            return
        code = frame.f_code
        with lock:
            if code in seen:
                return
            seen.add(code)
        path = _local(code.co_filename)
        with lock:
            if path is None or code.co_name in ("<module>", "<genexpr>", "<listcomp>", "<dictcomp>"):
                return
            if "<locals>" in code.co_qualname or _is_property(frame):
                return
            if not everything and not _holds_certificate(frame):
                return
            order.append((path, code.co_qualname))

    threading.setprofile(profile)
    sys.setprofile(profile)
    try:
        run()
    finally:
        sys.setprofile(None)
        threading.setprofile(None)  # type: ignore[arg-type]
    return order


def stays(order: list[tuple[str, str]]) -> list[tuple[str, list[str]]]:
    """The sequence cut into maximal runs of one file: ``(file, [functions])``."""
    out: list[tuple[str, list[str]]] = []
    for path, name in order:
        if out and out[-1][0] == path:
            out[-1][1].append(name)
        else:
            out.append((path, [name]))
    return out


def summary(runs: list[tuple[str, list[str]]]) -> dict[str, Any]:
    """Stays, files, returns and the entries per file (most first)."""
    entries = Counter(path for path, _ in runs)
    return {"stays": len(runs), "files": len(entries), "returns": len(runs) - len(entries),
            "entries": dict(entries.most_common())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("certificate", help="a lyapcert/v1 JSON file")
    p.add_argument("--json", help="write the stays and the summary to this file")
    p.add_argument("--time-limit", type=float, default=600.0, help="the verification's time limit, s")
    p.add_argument("--all", action="store_true", help="count every repository function, not only the certificate's")
    args = p.parse_args(argv)
    from verifier.model.certificate_io import load_certificate  # noqa: PLC0415 (outside the trace)
    from verifier.options import VerifyOptions
    from verifier.verify import verify_certificate

    cert = load_certificate(args.certificate)
    options = VerifyOptions.of(time_limit_s=args.time_limit, workers=1)  # one thread: one reading order
    report: list[Any] = []
    order = first_calls(lambda: report.append(verify_certificate(cert, options)), args.all)
    runs = stays(order)
    s = summary(runs)
    verdicts = {c: r.status.value for c, r in report[0].conditions.items()}
    print(f"{args.certificate}: {verdicts}")
    print(f"{s['stays']} stays in {s['files']} files, {s['returns']} returns to a file already left")
    for path, n in s["entries"].items():
        if n > 2:
            print(f"  {path}: entered {n} times")
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": s, "stays": runs}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
