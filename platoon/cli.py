"""``python -m platoon``: ``evaluate`` compares controllers as the paper does; ``simulate`` runs one trial.

Exit status: 0 on success, 2 on bad input (unknown scenario or controller, unreadable certificate, bad
option) with a one-line message on stderr, 1 when the outputs cannot be written.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from platoon.scenarios import SCENARIOS
from verifier.cli.table import format_table

log = logging.getLogger("platoon")

EXAMPLE = ("example: python -m platoon evaluate --controllers linear,dmpc,neural:cert.json "
           "--scenario paper-100 --trials 10 --out out/paper-100")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``prog: error: ...``) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _common(p: argparse.ArgumentParser, default_scenario: str) -> None:
    names = ", ".join(f"{n} ({s.description})" for n, s in SCENARIOS.items())
    p.add_argument("--scenario", default=default_scenario, metavar="NAME",
                   help=f"the scenario (default {default_scenario}); one of: {names}")
    p.add_argument("--seed", type=int, default=0, help="seed of the fleet (tau_i) and the noise (default 0)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--vehicles", type=_positive_int, metavar="N", help="override the platoon size N")
    p.add_argument("--duration", type=_positive_float, metavar="SECONDS", help="override the duration [s]")
    p.add_argument("--noise-scale", type=float, metavar="FACTOR",
                   help="multiply every noise standard deviation (0 turns noise off)")
    p.add_argument("--horizon", type=_positive_int, metavar="STEPS", help="DMPC horizon H (default 50)")
    p.add_argument("--no-plots", action="store_true", help="write results.json only")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress on stderr (a bar on a terminal, else a few plain lines)")
    p.add_argument("-v", "--verbose", action="store_true", help="log timings and solver counters")


def build_parser() -> argparse.ArgumentParser:
    """The ``platoon`` argument parser with its two subcommands."""
    parser = _Parser(prog="python -m platoon", epilog=EXAMPLE,
                     description="Simulate vehicle platoons and compare controllers the way the paper does.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{evaluate,simulate}",
                                parser_class=_Parser)
    ev = sub.add_parser(
        "evaluate", help="run several controllers over many trials; results.json and figures",
        description="Simulate each controller on the same fleet and noise for --trials trials; write "
        "DIR/results.json (each controller's source; per-vehicle spacing/velocity RMSE and RMS jerk with 95% "
        "CI half-widths, collisions, minimum gap; for a certificate, the share of states outside its box and "
        "whether its N matches; each static law's form: affine, affine and clamped, or nonlinear), "
        "DIR/trajectories_<controller>.png (trial 0), DIR/rmse.png and DIR/pareto.png (spacing RMSE against RMS "
        "jerk, with the linear family).", epilog=EXAMPLE)
    ev.add_argument("--controllers", default="linear,dmpc", metavar="LIST",
                    help="comma-separated: linear (the paper's u = x_1 + 2 x_2), linear:K1,K2[,UMAX] (u = K1 e_p + "
                    "K2 e_v, clamped to +-UMAX m/s^2), dmpc, neural:PATH (a lyapcert/v1 certificate); default "
                    "linear,dmpc")
    ev.add_argument("--no-front", action="store_true",
                    help="do not simulate the linear family (platoon.pareto) nor draw DIR/pareto.png")
    ev.add_argument("--trials", type=_positive_int, metavar="T", help="trials (default: the scenario's, 10)")
    _common(ev, "paper-100")
    sim = sub.add_parser(
        "simulate", help="run and plot one trial of one controller",
        description="Simulate one trial; write DIR/results.json, DIR/trajectories_<controller>.png and "
        "DIR/rollout.npz (t, p, v, u, tau, reference).")
    sim.add_argument("--controller", default="dmpc", metavar="SPEC",
                     help="linear, linear:K1,K2[,UMAX], dmpc or neural:PATH (default dmpc)")
    _common(sim, "hardware-5")
    return parser


def _fail(message: str, code: int = 2) -> int:
    sys.stderr.write(f"python -m platoon: error: {message}\n")
    return code


def writable_out(out: Path) -> str | None:
    """Why ``out`` cannot take the outputs (None: it can), found before any simulation: the folder is
    created (as ``write_outputs`` would) and a probe file written and removed."""
    probe = out / ".platoon-write-probe"
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return f"cannot write to {out}: {exc.strerror or exc}"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    import numpy as np

    from platoon.controllers.registry import ControllerSpecError, build_controllers, parse_specs
    from platoon.evaluate import run_study, write_outputs
    from platoon.scenarios import UnknownScenarioError, get_scenario
    from verifier.model.certificate_io import CertificateError

    try:
        scenario = get_scenario(args.scenario).with_overrides(
            vehicles=args.vehicles, duration=args.duration, noise_scale=args.noise_scale)
        if args.noise_scale is not None and args.noise_scale < 0:
            raise ValueError(f"--noise-scale must be non-negative, got {args.noise_scale}")
        specs = parse_specs(args.controllers if args.command == "evaluate" else args.controller)
        if args.command == "simulate" and len(specs) != 1:
            raise ControllerSpecError("simulate runs one controller; use evaluate for several")
        controllers = build_controllers(specs, horizon=args.horizon)
    except (UnknownScenarioError, ControllerSpecError, CertificateError, ValueError) as exc:
        return _fail(str(exc))
    problem = writable_out(args.out)
    if problem is not None:
        return _fail(problem, code=1)
    trials = 1 if args.command == "simulate" else (args.trials or scenario.trials)
    front = args.command == "evaluate" and not args.no_front and not args.no_plots
    result = run_study(scenario, controllers, trials=trials, seed=args.seed, progress=not args.no_progress,
                       front=front)
    try:
        paths = write_outputs(result, args.out, controllers, plots=not args.no_plots)
        if args.command == "simulate":
            r = next(iter(result.rollouts.values()))
            paths.append(args.out / "rollout.npz")
            np.savez_compressed(paths[-1], t=r.t, p=r.p[0], v=r.v[0], u=r.u[0], tau=r.tau,
                                p_ref=r.reference.p, v_ref=r.reference.v)
    except OSError as exc:
        return _fail(f"cannot write to {args.out}: {exc.strerror or exc}", code=1)
    _summary(result)
    for path in paths:
        print(f"wrote {path}")
    return 0


SUMMARY_HEADER = (
    "controller", "collisions", "min gap [m]", "spacing RMSE [m]", "last vehicle [m]", "velocity RMSE [m/s]",
    "RMS jerk [m/s^3]", "form", "cert. N", "outside box", "wall [s]",
)
"""The ``evaluate`` table's columns: the controller's name, then right-aligned numbers."""


def _claim_cells(result, name: str) -> tuple[str, str]:  # noqa: ANN001 - platoon.evaluate.StudyResult
    """The certificate columns: its N (with the run's N when they differ) and the share outside its box."""
    cov = result.coverage.get(name)
    if cov is None:
        return "-", "-"
    n = f"{cov.vehicles}" if cov.vehicles_match else f"{cov.vehicles} (run {result.scenario.vehicles})"
    return n, f"{100.0 * cov.outside_share:.3g}%"


def summary_rows(result) -> list[tuple[str, ...]]:  # noqa: ANN001 - platoon.evaluate.StudyResult
    """The table's cells per controller: means over vehicles (last vehicle: vehicle N) of the trials'
    means; the law's form (``verifier.compiled.affinity``; ``-`` for the DMPC); for a certificate its N and the
    share of (vehicle, step) states outside its box."""
    return [(name, f"{m.collisions:d}", f"{m.min_gap:.4g}", f"{m.rmse_spacing_mean:.4g}",
             f"{m.rmse_spacing[-1]:.4g}", f"{m.rmse_velocity_mean:.4g}", f"{m.rms_jerk_mean:.4g}",
             result.forms.get(name, "-"), *_claim_cells(result, name), f"{m.wall_seconds:.2f}")
            for name, m in result.metrics.items()]


def _summary(result) -> None:  # noqa: ANN001 - platoon.evaluate.StudyResult
    """Print the scenario line and the table (each column as wide as its widest cell)."""
    scen = result.scenario
    print(f"{scen.name}: N={scen.vehicles}, {result.trials} trial(s), seed {result.seed}")
    right = tuple(h not in ("controller", "form") for h in SUMMARY_HEADER)
    print(format_table(SUMMARY_HEADER, summary_rows(result), right))
