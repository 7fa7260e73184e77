"""From the command line and a TOML file to a ``TrainConfig``: ``python -m trainer``'s option values.

The option flags are derived from the fields of ``trainer.config``'s dataclasses (``all_options``,
``flag_of``; help text and default written once, there).  Precedence: the dataclass defaults, then
``--config FILE`` (TOML), then the flags given (``config_from_args``).  ``--resume`` continues the saved
configuration; only ``--episodes``, ``--no-verify`` and the verifier options may change then
(``resumed_config``).  Importing this module needs neither torch nor matplotlib.
"""

from __future__ import annotations

import argparse
import tomllib
import types
import typing
from dataclasses import Field, replace
from pathlib import Path
from typing import Any

from trainer.cli.own_system import system_values
from trainer.config import SECTIONS, OracleConfig, TrainConfig, option_fields, paper_box, uniform_box
from trainer.model.linear_init import critically_damped_gains

DEFAULT_VEHICLES = 2
DEFAULT_BOX = "1.0"
RESUMABLE = frozenset({"episodes", "verify"} | {f"oracle.{f.name}" for f in option_fields(OracleConfig)})
"""What ``--resume`` may change (dests): the episode budget and whether and how the verifier is reached."""


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.replace(",", " ").split()]


def all_options() -> list[tuple[str, Field[Any], Any]]:
    """(section, field, type hint) of every option: "" for ``TrainConfig``'s own fields."""
    out: list[tuple[str, Field[Any], Any]] = []
    for section, cls in [("", TrainConfig), *SECTIONS.items()]:
        hints = typing.get_type_hints(cls)
        out += [(section, f, hints[f.name]) for f in option_fields(cls)]
    return out


def base_type(hint: Any) -> Any:
    """``X | None`` -> ``X``."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0]
    return hint


def _coerce(hint: Any, value: Any, where: str) -> Any:
    """``value`` (from argparse or TOML) as the field's type; ValueError naming ``where`` otherwise."""
    hint = base_type(hint)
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




def flag_of(f: Field[Any]) -> str:
    if "flag" in f.metadata:
        return f.metadata["flag"]
    name = f.name.replace("_", "-")
    return f"--no-{name}" if f.default is True else f"--{name}"



def dest_flag(dest: str) -> str:
    """The flag of an option's dest (``nets.u_max`` -> ``--u-max``), for messages."""
    for section, f, _ in all_options():
        if (f"{section}.{f.name}" if section else f.name) == dest:
            return flag_of(f)
    return "--" + dest.replace("_", "-")


def _box(spec: Any, vehicles: int) -> tuple[list[float], list[float]]:
    if isinstance(spec, tuple):  # (lower, upper), from --system SYSTEM.json (trainer.cli.own_system)
        return spec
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
    hints = {(s, f.name): h for s, f, h in all_options()}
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
    hints = {(f"{s}.{f.name}" if s else f.name): (f, h) for s, f, h in all_options()}
    out: dict[str, Any] = {}
    for dest, value in vars(args).items():
        if dest in hints:
            f, hint = hints[dest]
            out[dest] = _coerce(hint, value, flag_of(f))
        elif dest in ("vehicles", "box", "pole", "system"):
            out[dest] = value
    return out


def config_from_values(values: dict[str, Any]) -> TrainConfig:
    """A ``TrainConfig`` from ``{dest: value}`` (``nets.hidden`` etc.; missing ones take the defaults)."""
    if "system" in values:
        values = system_values(values, dest_flag)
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
    from trainer.run.state import STATE_FILE, load_state, saved_config

    given = _given(args)
    form = given.pop("nets.lyapunov_form", None)  # allowed when it names the saved form
    fixed = sorted(dest for dest in given if dest not in RESUMABLE)
    if fixed:
        raise ValueError(
            f"--resume continues the saved configuration; these options cannot change it: {', '.join(fixed)}"
        )
    saved = saved_config(load_state(args.out), args.out / STATE_FILE)
    if form is not None and form != saved.nets.lyapunov_form:
        raise ValueError(
            f"{args.out / STATE_FILE} is the state of a --lyapunov-form {saved.nets.lyapunov_form} run, not {form}: "
            "--resume continues it as saved; start a new run with --overwrite"
        )
    oracle = {name.partition(".")[2]: v for name, v in given.items() if name.startswith("oracle.")}
    top = {k: v for k, v in given.items() if "." not in k}
    return replace(saved, **top, oracle=replace(saved.oracle, **oracle))
