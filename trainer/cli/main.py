"""``python -m trainer``: train a platoon controller and its Lyapunov network (Algorithm 1); ``--system SYSTEM.json``:
the same for an own linear system (``trainer.cli.own_system``, ``trainer.model.linear_plant``).

Exit code 0 when the target box is certified (or, with --no-verify, when the episodes ran), 3 when it
is not (the largest certified box, if any, is in DIR/checkpoint.json), 2 on bad arguments (a non-empty
DIR without --resume or --overwrite, or a --verifier-url where no service answers ``GET /health``,
included; both found before any work), 4 when the run paused because the verifier gave no answer
(state saved: --resume continues it), 130 when interrupted (Ctrl-C: the figure drawn, the state of the
last finished episode kept for --resume).

Importing this module needs neither torch nor matplotlib (``--help`` is quick); ``main`` imports the
training modules once the arguments are read and the start-up checks passed.  The options become a
``TrainConfig`` in ``trainer.cli.flags``; both forms of V run in the one loop ``trainer.run.loop.Trainer``.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import typing
from dataclasses import Field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trainer.cli.flags import (
    DEFAULT_BOX,
    DEFAULT_VEHICLES,
    all_options,
    base_type,
    config_from_args,
    flag_of,
    resumed_config,
)
from trainer.config import TrainConfig
from trainer.run.oracle import build_oracle

if TYPE_CHECKING:
    from trainer.run.loop import TrainResult

EXIT_PAUSED = 4
EXIT_INTERRUPTED = 130
"""Ctrl-C, as the verifier's CLI: 128 + SIGINT."""

GROUPS: dict[str, str] = {
    "claim": "platoon and certified claim",
    "training": "training (Algorithm 1)",
    "curriculum": "box curriculum and rollback",
    "nets": "networks and their start",
    "losses": "losses (paper eqs. 8 and 9)",
    "verifier": "verifier",
    "long_guide": "long-platoon guide loss (trainer.learning.guide; TOML table [long_guide])",
}
"""``--help`` sections: a field's ``metadata["group"]``, else its section's name (``SECTIONS``)."""

SECTION_GROUP = {"nets": "nets", "losses": "losses", "oracle": "verifier"}

METAVARS: dict[type, str] = {int: "N", float: "X", str: "TEXT"}


def _shown(default: Any) -> str:
    if isinstance(default, tuple):
        return " ".join(str(v) for v in default)
    return str(default)


def _add_option(group: argparse._ArgumentGroup, section: str, f: Field[Any], hint: Any) -> None:
    dest = f"{section}.{f.name}" if section else f.name
    names = [flag_of(f), *f.metadata.get("aliases", ())]
    kwargs: dict[str, Any] = {"dest": dest, "default": argparse.SUPPRESS}
    base = base_type(hint)
    shown = f.metadata.get("shown", _shown(f.default))
    if base is bool:
        kwargs.update(action="store_const", const=not f.default)
        shown = "on; this flag turns it off" if f.default else "off"
    elif typing.get_origin(base) is typing.Literal:
        kwargs["choices"] = typing.get_args(base)
    elif typing.get_origin(base) is tuple:
        kwargs.update(nargs="+", metavar=f.metadata.get("metavar", "X"))
    else:
        kwargs.update(type=base, metavar=f.metadata.get("metavar", METAVARS[base]))
    group.add_argument(*names, help=f"{f.metadata['help']} (default: {shown})", **kwargs)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m trainer",
        description=__doc__.split("\n\n")[0],
        epilog="Flags, TOML keys and the config fields are the same names (TOML tables: [nets], [losses], "
        "[oracle]); see docs/trainer.md.",
    )
    run = p.add_argument_group("run directory and output")
    run.add_argument("--out", type=Path, required=True, help="run directory (required)")
    start = run.add_mutually_exclusive_group()
    start.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its state.pt (either --lyapunov-form) (default: off)",
    )
    start.add_argument(
        "--overwrite",
        action="store_true",
        help="start a new run in a non-empty --out, replacing its history and state; a verified checkpoint.json "
        "is only replaced by a verified one (default: off: a non-empty --out is refused)",
    )
    run.add_argument(
        "--config", type=Path, metavar="FILE", help="TOML file of options; flags given override it (default: none)"
    )
    run.add_argument("--quiet", action="store_true", help="no progress display (default: off)")
    run.add_argument("-v", "--verbose", action="store_true", help="debug logging (default: off)")
    groups = {key: p.add_argument_group(title) for key, title in GROUPS.items()}
    claim = groups["claim"]
    claim.add_argument(
        "--vehicles", "-N", type=int, default=argparse.SUPPRESS, help=f"platoon size N (default: {DEFAULT_VEHICLES})"
    )
    claim.add_argument(
        "--system",
        type=Path,
        metavar="SYSTEM.json",
        default=argparse.SUPPRESS,
        help="an own system instead of the platoon: A, B, the box, eps1, eps2 and optionally the clamp "
        "(output_bounds) in the format of docs/own_system.md; the platoon-only options are refused with it "
        "(default: the platoon)",
    )
    claim.add_argument(
        "--box",
        default=argparse.SUPPRESS,
        help="target box: 'paper' (2 m, 2 m/s; leader 5 m/s), a half-width h for [-h, h]^2N, "
        f"or 2N comma-separated half-widths (default: {DEFAULT_BOX})",
    )
    groups["nets"].add_argument(
        "--pole",
        type=float,
        default=argparse.SUPPRESS,
        help="linear start with the critically damped gains of this double closed-loop pole "
        "(0.9 gives k = (1, 2) at dt = 0.1; instead of --init-gains) (default: none)",
    )
    for section, f, hint in all_options():
        key = f.metadata.get("group") or SECTION_GROUP.get(section, section)
        if key not in groups:
            groups[key] = p.add_argument_group(key)
        _add_option(groups[key], section, f, hint)
    return p


def _command(argv: list[str]) -> str:
    """The command line as recorded in the metadata, without the token's value."""
    shown = list(argv)
    for i, arg in enumerate(shown):
        if arg == "--token" and i + 1 < len(shown):
            shown[i + 1] = "***"
        elif arg.startswith("--token="):
            shown[i] = "--token=***"
    return "python -m trainer " + shlex.join(shown)


def verifier_url_error(config: TrainConfig, oracle: Any, saved: bool) -> str | None:
    """One line naming ``--verifier-url`` when no lyapcert service answers ``GET URL/health`` there (a dead
    port, a wrong path); None when it does or the verifier runs in process.  ``saved``: the URL is the one
    saved with a resumed run (not given again), so the line says to pass it again."""
    check = getattr(oracle, "health_error", None)
    if check is None:
        return None
    why = check()
    if why is None:
        return None
    url = config.oracle.verifier_url
    if saved:
        return (f"--verifier-url {url} (saved with the run): {why}; pass the service's URL again: "
                "python -m trainer --resume --out DIR --verifier-url URL")
    return (f"--verifier-url {url}: {why}; start the service (python -m api) or pass its base URL with "
            "--verifier-url (e.g. http://127.0.0.1:8000)")


def _refuse_run_dir(args: argparse.Namespace) -> str | None:
    """A fresh run's ``--out`` checked before any work (``trainer.run.checkpoint.prepare_run_dir``; with
    ``--overwrite`` it also removes the previous run's files); the error, or None."""
    if args.resume:
        return None
    from trainer.run.checkpoint import prepare_run_dir

    try:
        prepare_run_dir(args.out, args.overwrite)
    except OSError as exc:
        return f"--out {args.out}: {exc.strerror or exc}"
    except ValueError as exc:  # RunDirectoryError
        return str(exc)
    return None


def _interrupted(out: Path, episodes: int) -> int:
    print(f"interrupted: {out} holds the state after episode {episodes} and its verification.png; "
          "continue with --resume", file=sys.stderr)
    return EXIT_INTERRUPTED


def _summary(result: TrainResult, config: TrainConfig) -> str:
    """The last line on stderr: episodes, wall seconds, what was certified, the checkpoint."""
    if config.nets.lyapunov_form == "separable":
        what = "certified" if result.certified else ("unverified (--no-verify)" if not config.verify else
                                                     "not certified")
        return f"separable: {result.episodes} episodes, {result.wall_s:.1f} s: {what}; {result.checkpoint}"
    what = (
        f"certified box scale {result.certified_scale:.3f} (episode {result.episode_certified})"
        if result.certified_scale > 0
        else "no certificate"
    )
    return f"{result.episodes} episodes, {result.wall_s:.1f} s: {what}; {result.checkpoint}"


def quiet_http_logs() -> None:
    """httpx and httpcore log every request at INFO (``HTTP Request: POST ...``), between the progress
    lines; the oracle logs what matters (retries, outages) itself."""
    for name in ("httpx", "httpcore"):
        logging.getLogger(name).setLevel(logging.WARNING)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (Ctrl-C: 130 and one line, never a traceback)."""
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    try:
        return _main(args, argv)
    except KeyboardInterrupt:  # before the episodes started, or a second Ctrl-C while closing
        print("\ninterrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _main(args: argparse.Namespace, argv: list[str]) -> int:
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    quiet_http_logs()
    try:
        config = resumed_config(args) if args.resume else config_from_args(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    oracle = build_oracle(config)
    saved_url = args.resume and "oracle.verifier_url" not in vars(args)
    problem = verifier_url_error(config, oracle, saved_url) or _refuse_run_dir(args)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    import torch

    from trainer.run.loop import Trainer
    from trainer.run.progress import ProgressDisplay

    torch.set_num_threads(1)
    display = None if args.quiet else ProgressDisplay(config.episodes)
    command = _command(argv)
    try:
        if args.resume:
            trainer = Trainer.resume(args.out, oracle, command, display, config=config)
        else:
            trainer = Trainer(config, oracle, args.out, command, display, overwrite=args.overwrite)
        result = trainer.run()
    except (ValueError, FileNotFoundError) as exc:  # RunDirectoryError and refused states included
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if display is not None:
            display.close()
    if result.interrupted:
        return _interrupted(args.out, result.episodes)
    print(_summary(result, config), file=sys.stderr)
    if result.stopped:
        print(f"paused: {result.stopped}", file=sys.stderr)
        return EXIT_PAUSED
    if not config.verify:
        return 0
    return 0 if result.certified and result.certified_scale >= 1.0 else 3
