"""``python -m trainer``: train a platoon controller and its Lyapunov network (Algorithm 1).

Exit code 0 when the target box is certified (or, with --no-verify, when the episodes ran), 3 when it
is not (the largest certified box, if any, is in DIR/checkpoint.json), 2 on bad arguments (a non-empty
DIR without --resume or --overwrite, or a --verifier-url where no service answers ``GET /health``,
included; both found before any work), 4 when the run paused because the verifier gave no answer
(state saved: --resume continues it), 130 when interrupted (Ctrl-C: the figure drawn, the state of the
last finished episode kept for --resume).

Importing this module needs neither torch nor matplotlib (``--help`` is quick); ``main`` imports the
training modules once the arguments are read and the start-up checks passed.

The option flags are derived from the fields of ``trainer.config``'s dataclasses (help text and default
written once, there).  Precedence: the dataclass defaults, then ``--config FILE`` (TOML), then the flags
given.  ``--resume`` continues the saved configuration; only ``--episodes`` and the verifier options
may change then.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import tomllib
import types
import typing
from dataclasses import Field, replace
from pathlib import Path
from typing import Any

from trainer.config import (
    SECTIONS,
    OracleConfig,
    TrainConfig,
    option_fields,
    paper_box,
    uniform_box,
)
from trainer.linear_init import critically_damped_gains
from trainer.oracle import build_oracle

DEFAULT_VEHICLES = 2
EXIT_PAUSED = 4
EXIT_INTERRUPTED = 130
"""Ctrl-C, as the verifier's CLI: 128 + SIGINT."""
DEFAULT_BOX = "1.0"

GROUPS: dict[str, str] = {
    "claim": "platoon and certified claim",
    "training": "training (Algorithm 1)",
    "curriculum": "box curriculum and rollback",
    "nets": "networks and their start",
    "losses": "losses (paper eqs. 8 and 9)",
    "verifier": "verifier",
    "long_guide": "long-platoon guide loss (trainer.guide; TOML table [long_guide])",
}
"""``--help`` sections: a field's ``metadata["group"]``, else its section's name (``SECTIONS``)."""

SECTION_GROUP = {"nets": "nets", "losses": "losses", "oracle": "verifier"}
RESUMABLE = frozenset({"episodes", "verify"} | {f"oracle.{f.name}" for f in option_fields(OracleConfig)})
"""What ``--resume`` may change (dests): the episode budget and whether and how the verifier is reached."""


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.replace(",", " ").split()]


def _all_options() -> list[tuple[str, Field[Any], Any]]:
    """(section, field, type hint) of every option: "" for ``TrainConfig``'s own fields."""
    out: list[tuple[str, Field[Any], Any]] = []
    for section, cls in [("", TrainConfig), *SECTIONS.items()]:
        hints = typing.get_type_hints(cls)
        out += [(section, f, hints[f.name]) for f in option_fields(cls)]
    return out


def _base(hint: Any) -> Any:
    """``X | None`` -> ``X``."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0]
    return hint


def _coerce(hint: Any, value: Any, where: str) -> Any:
    """``value`` (from argparse or TOML) as the field's type; ValueError naming ``where`` otherwise."""
    hint = _base(hint)
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        if value not in typing.get_args(hint):
            raise ValueError(f"{where}: expected one of {', '.join(map(str, typing.get_args(hint)))}, got {value!r}")
        return value
    if origin is tuple:
        items = value if isinstance(value, list | tuple) else [value]
        try:
            numbers = [v for item in items for v in (_floats(item) if isinstance(item, str) else [float(item)])]
        except (TypeError, ValueError):
            raise ValueError(f"{where}: expected numbers, got {value!r}") from None
        args = typing.get_args(hint)
        if args[-1] is not Ellipsis and len(numbers) != len(args):
            raise ValueError(f"{where} needs {len(args)} numbers, got {len(numbers)}")
        return tuple(numbers)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint is str and isinstance(value, str):
        return value
    raise ValueError(f"{where}: expected {hint.__name__}, got {value!r}")


METAVARS: dict[type, str] = {int: "N", float: "X", str: "TEXT"}


def _flag(f: Field[Any]) -> str:
    if "flag" in f.metadata:
        return f.metadata["flag"]
    name = f.name.replace("_", "-")
    return f"--no-{name}" if f.default is True else f"--{name}"


def _shown(default: Any) -> str:
    if isinstance(default, tuple):
        return " ".join(str(v) for v in default)
    return str(default)


def _add_option(group: argparse._ArgumentGroup, section: str, f: Field[Any], hint: Any) -> None:
    dest = f"{section}.{f.name}" if section else f.name
    names = [_flag(f), *f.metadata.get("aliases", ())]
    kwargs: dict[str, Any] = {"dest": dest, "default": argparse.SUPPRESS}
    base = _base(hint)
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
    for section, f, hint in _all_options():
        key = f.metadata.get("group") or SECTION_GROUP.get(section, section)
        if key not in groups:
            groups[key] = p.add_argument_group(key)
        _add_option(groups[key], section, f, hint)
    return p


def _box(spec: Any, vehicles: int) -> tuple[list[float], list[float]]:
    if spec == "paper":
        return paper_box(vehicles)
    if isinstance(spec, str):
        widths = _floats(spec)
    else:
        widths = [float(w) for w in (spec if isinstance(spec, list) else [spec])]
    if len(widths) == 1:
        return uniform_box(vehicles, widths[0])
    if len(widths) != 2 * vehicles:
        raise ValueError(f"--box needs 1 or {2 * vehicles} half-widths, got {len(widths)}")
    return [-w for w in widths], widths


def _toml_values(path: Path) -> dict[str, Any]:
    """The options of a TOML file as ``{dest: value}`` (keys checked, values typed)."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"--config {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"--config {path}: not TOML ({exc})") from None
    hints = {(s, f.name): h for s, f, h in _all_options()}
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in SECTIONS:
            if not isinstance(value, dict):
                raise ValueError(f"{path}: [{key}] must be a table")
            for sub, v in value.items():
                if sub == "pole" and key == "nets":
                    out["pole"] = _coerce(float, v, f"{path}: nets.pole")
                elif (key, sub) in hints:
                    out[f"{key}.{sub}"] = _coerce(hints[(key, sub)], v, f"{path}: {key}.{sub}")
                else:
                    raise ValueError(f"{path}: unknown key {sub!r} in [{key}]")
        elif key == "vehicles":
            out[key] = _coerce(int, value, f"{path}: vehicles")
        elif key == "box":
            out[key] = value
        elif ("", key) in hints:
            out[key] = _coerce(hints[("", key)], value, f"{path}: {key}")
        else:
            raise ValueError(f"{path}: unknown key {key!r} (tables: {', '.join(f'[{s}]' for s in SECTIONS)})")
    return out


def _given(args: argparse.Namespace) -> dict[str, Any]:
    """The option values given on the command line, as ``{dest: typed value}``."""
    hints = {(f"{s}.{f.name}" if s else f.name): (f, h) for s, f, h in _all_options()}
    out: dict[str, Any] = {}
    for dest, value in vars(args).items():
        if dest in hints:
            f, hint = hints[dest]
            out[dest] = _coerce(hint, value, _flag(f))
        elif dest in ("vehicles", "box", "pole"):
            out[dest] = value
    return out


def config_from_values(values: dict[str, Any]) -> TrainConfig:
    """A ``TrainConfig`` from ``{dest: value}`` (``nets.hidden`` etc.; missing ones take the defaults)."""
    vehicles = values.get("vehicles", DEFAULT_VEHICLES)
    lower, upper = _box(values.get("box", DEFAULT_BOX), vehicles)
    sections: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    top: dict[str, Any] = {}
    for dest, value in values.items():
        section, _, name = dest.rpartition(".")
        if section:
            sections[section][name] = value
        elif dest not in ("vehicles", "box", "pole"):
            top[dest] = value
    if "pole" in values:
        if "gains" in sections["nets"]:
            raise ValueError("pass --init-gains or --pole, not both")
        dt = top.get("dt", TrainConfig.__dataclass_fields__["dt"].default)
        sections["nets"]["gains"] = critically_damped_gains(values["pole"], dt)
    return TrainConfig(
        vehicles=vehicles,
        box_lower=tuple(lower),
        box_upper=tuple(upper),
        **top,
        **{name: cls(**sections[name]) for name, cls in SECTIONS.items()},
    )


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Defaults, then ``--config FILE``, then the flags given (not for ``--resume``)."""
    values = _toml_values(args.config) if args.config is not None else {}
    values.update(_given(args))
    return config_from_values(values)


def resumed_config(args: argparse.Namespace) -> TrainConfig:
    """The saved configuration of ``--out`` with the verifier options and ``--episodes`` given."""
    if args.config is not None:
        raise ValueError("--resume continues the saved configuration; it takes no --config")
    from trainer.separable_state import state_form
    from trainer.state import STATE_FILE, load_state

    given = _given(args)
    form = given.pop("nets.lyapunov_form", None)  # allowed when it names the saved form
    fixed = sorted(dest for dest in given if dest not in RESUMABLE)
    if fixed:
        raise ValueError(
            f"--resume continues the saved configuration; these options cannot change it: {', '.join(fixed)}"
        )
    state = load_state(args.out)
    try:
        saved = TrainConfig.from_dict(state["config"])
    except (TypeError, ValueError, KeyError) as exc:
        raise ValueError(f"{args.out / STATE_FILE}: its saved configuration cannot be read ({exc})") from None
    if form is not None and form != saved.nets.lyapunov_form:
        raise ValueError(
            f"{args.out / STATE_FILE} is the state of a --lyapunov-form {saved.nets.lyapunov_form} run, not {form}: "
            "--resume continues it as saved; start a new run with --overwrite"
        )
    written_by = state_form(state)
    if (written_by == "separable") != (saved.nets.lyapunov_form == "separable"):
        raise ValueError(
            f"{args.out / STATE_FILE} is a {written_by} state but its configuration says --lyapunov-form "
            f"{saved.nets.lyapunov_form}: the file is damaged; start a new run with --overwrite"
        )
    oracle = {name.partition(".")[2]: v for name, v in given.items() if name.startswith("oracle.")}
    top = {k: v for k, v in given.items() if "." not in k}
    return replace(saved, **top, oracle=replace(saved.oracle, **oracle))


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
    """A fresh run's ``--out`` checked before any work (``trainer.checkpoint.prepare_run_dir``; with
    ``--overwrite`` it also removes the previous run's files); the error, or None."""
    if args.resume:
        return None
    from trainer.checkpoint import prepare_run_dir

    try:
        prepare_run_dir(args.out, args.overwrite)
    except OSError as exc:
        return f"--out {args.out}: {exc.strerror or exc}"
    except ValueError as exc:  # RunDirectoryError
        return str(exc)
    return None


def _separable(
    config: TrainConfig, oracle: Any, args: argparse.Namespace, command: str, display: Any
) -> int:
    """The separable form's own loop (``trainer.separable_train``): exit 0 when certified (with
    --no-verify: when the episodes ran), 3 when not, 2 on a refused run directory or state, 4 (paused)
    when the verifier gave no answer, 130 when interrupted."""
    from trainer.separable_train import SeparableTrainer

    try:
        if args.resume:
            trainer = SeparableTrainer.resume(args.out, oracle, command, display, config=config)
        else:
            trainer = SeparableTrainer(config, oracle, args.out, command, overwrite=args.overwrite, progress=display)
        result = trainer.run()
    except (ValueError, FileNotFoundError) as exc:  # RunDirectoryError included
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if display is not None:
            display.close()
    if result.interrupted:
        return _interrupted(args.out, result.episodes)
    what = "certified" if result.certified else ("unverified (--no-verify)" if oracle is None else "not certified")
    print(f"separable: {result.episodes} episodes, {result.wall_s:.1f} s: {what}; {result.checkpoint}", file=sys.stderr)
    if result.stopped:
        print(f"paused: {result.stopped}", file=sys.stderr)
        return EXIT_PAUSED
    if oracle is None:
        return 0
    return 0 if result.certified else 3


def _interrupted(out: Path, episodes: int) -> int:
    print(f"interrupted: {out} holds the state after episode {episodes} and its verification.png; "
          "continue with --resume", file=sys.stderr)
    return EXIT_INTERRUPTED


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

    from trainer.loop import Trainer
    from trainer.progress import ProgressDisplay

    torch.set_num_threads(1)
    display = None if args.quiet else ProgressDisplay(config.episodes)
    command = _command(argv)
    if config.nets.lyapunov_form == "separable":
        return _separable(config, oracle, args, command, display)
    try:
        if args.resume:
            trainer = Trainer.resume(args.out, oracle, command, display, config=config)
        else:
            trainer = Trainer(config, oracle, args.out, command, display, overwrite=args.overwrite)
        result = trainer.run()
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if display is not None:
            display.close()
    if result.interrupted:
        return _interrupted(args.out, result.episodes)
    what = (
        f"certified box scale {result.certified_scale:.3f} (episode {result.episode_certified})"
        if result.certified_scale > 0
        else "no certificate"
    )
    print(f"{result.episodes} episodes, {result.wall_s:.1f} s: {what}; {result.checkpoint}", file=sys.stderr)
    if result.stopped:
        print(f"paused: {result.stopped}", file=sys.stderr)
        return EXIT_PAUSED
    if not config.verify:
        return 0
    return 0 if result.certified and result.certified_scale >= 1.0 else 3
