"""``python -m trainer``: train a platoon controller and its Lyapunov network (Algorithm 1).

Exit code 0 when the target box is certified (or, with --no-verify, when the episodes ran), 3 when it
is not (the largest certified box, if any, is in DIR/checkpoint.json), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import logging
import os
import shlex
import sys
from pathlib import Path

from trainer.config import LossConfig, NetworkConfig, TrainConfig, paper_box, uniform_box


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.replace(",", " ").split()]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m trainer", description=__doc__.split("\n\n")[0])
    p.add_argument("--verifier-url", help="the service, e.g. http://127.0.0.1:8000 (default: in-process)")
    p.add_argument("--no-verify", action="store_true", help="guide loss and sampled Lyapunov losses only")
    p.add_argument("--vehicles", "-N", type=int, default=2)
    p.add_argument("--episodes", type=int, help="most outer iterations (default 50; with --resume: as saved)")
    p.add_argument("--out", type=Path, required=True, help="run directory")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its state.pt")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hidden", type=int, default=8, help="neurons per hidden layer (two hidden layers)")
    p.add_argument(
        "--lyapunov-hidden",
        type=int,
        help="V's neurons per hidden layer (default: --hidden; the l1-norm start needs 4N)",
    )
    p.add_argument(
        "--mirrored-controller",
        action="store_true",
        help="controller hidden neurons in exact mirrored pairs (bias-free; one verifier binary per pair)",
    )
    p.add_argument(
        "--lyapunov-form",
        choices=["l1", "mlp"],
        default="l1",
        help="l1: V = ||T x||_1 with T trained (tied weights, needs 4N neurons); mlp: a free network",
    )
    p.add_argument("--negative-slope", type=float, default=0.1)
    p.add_argument("--controller-bias", action="store_true", help="biased controller (default: bias-free)")
    p.add_argument("--init", choices=["linear", "random"], default="linear")
    p.add_argument("--gains", help="linear start u = k1 e_p + k2 e_v: 'k1,k2' (default 1,2)")
    p.add_argument(
        "--pole",
        type=float,
        help="linear start with the critically damped gains of this "
        "double closed-loop pole (0.9 gives k = (1, 2) at dt = 0.1)",
    )
    p.add_argument(
        "--contraction-target",
        type=float,
        default=0.95,
        help="the l1-norm start's target ||T M T^-1||_1 (smaller: more ill-conditioned T)",
    )
    p.add_argument("--init-noise", type=float, default=0.0, help="relative noise on the linear start")
    p.add_argument(
        "--box",
        default="1.0",
        help="target box: 'paper' (2 m, 2 m/s; leader 5 m/s), a half-width h for [-h, h]^2N, "
        "or 2N comma-separated half-widths",
    )
    p.add_argument("--initial-scale", type=float, default=0.25, help="first curriculum box / target box")
    p.add_argument("--growth", type=float, default=1.5, help="box scale factor after a certificate")
    p.add_argument("--eps1", type=float, default=0.01)
    p.add_argument("--eps2", type=float, default=0.01)
    p.add_argument("--dt", type=float, default=0.1, help="s")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--inner-steps", type=int, default=60)
    p.add_argument("--train-epochs", type=int, default=30)
    p.add_argument("--guide-weight", type=float, default=0.05)
    p.add_argument("--dec-margin", type=float, default=0.02, help="decrease trained at eps2 + this")
    p.add_argument("--pos-margin", type=float, default=2.0, help="positivity trained at eps1 * this")
    p.add_argument("--weight-decay", type=float, default=1e-6)
    p.add_argument("--clamp-weight", type=float, default=1.0, help="keep the clamp inactive on the box")
    p.add_argument(
        "--rollback-after",
        type=int,
        default=4,
        help="consecutive uncertified episodes before going back to the latest verified networks (0: never)",
    )
    p.add_argument("--rollback-lr-factor", type=float, default=0.5, help="learning-rate factor at a rollback")
    p.add_argument(
        "--jump-to-target",
        action="store_true",
        help="after each certificate on a smaller box, try the same networks on the target box",
    )
    p.add_argument("--time-limit", type=float, default=120.0, help="verifier seconds per condition")
    p.add_argument(
        "--mode",
        choices=["worst", "prove"],
        default="worst",
        help="verifier mode: worst-case counterexamples (the paper), or prove (stop at the first "
        "counterexample: much faster on violated networks)",
    )
    p.add_argument("--workers", type=int, default=1, help="in-process verifier: parallel sub-problems")
    p.add_argument("--token", help="bearer token of the service (default: $LYAPCERT_TOKEN)")
    p.add_argument("--retries", type=int, default=4, help="verifier retries (exponential back-off)")
    p.add_argument("--no-precheck", action="store_true", help="call the verifier even if samples violate")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _box(spec: str, vehicles: int) -> tuple[list[float], list[float]]:
    if spec == "paper":
        return paper_box(vehicles)
    widths = _floats(spec)
    if len(widths) == 1:
        return uniform_box(vehicles, widths[0])
    if len(widths) != 2 * vehicles:
        raise ValueError(f"--box needs 1 or {2 * vehicles} half-widths, got {len(widths)}")
    return [-w for w in widths], widths


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    lower, upper = _box(args.box, args.vehicles)
    gains = (1.0, 2.0)
    if args.gains and args.pole:
        raise ValueError("pass --gains or --pole, not both")
    if args.gains:
        g = _floats(args.gains)
        if len(g) != 2:
            raise ValueError("--gains needs two numbers k1,k2")
        gains = (g[0], g[1])
    elif args.pole:
        from trainer.linear_init import critically_damped_gains

        gains = critically_damped_gains(args.pole, args.dt)
    nets = NetworkConfig(
        gains=gains,
        contraction_target=args.contraction_target,
        hidden=args.hidden,
        lyapunov_hidden=args.lyapunov_hidden
        or max(args.hidden, 4 * args.vehicles if args.lyapunov_form == "l1" else 0),
        lyapunov_form=args.lyapunov_form,
        negative_slope=args.negative_slope,
        controller_bias=args.controller_bias,
        mirrored_controller=args.mirrored_controller,
        init=args.init,
        init_noise=args.init_noise,
    )
    losses = LossConfig(
        guide_weight=args.guide_weight,
        dec_margin=args.dec_margin,
        pos_margin=args.pos_margin,
        weight_decay=args.weight_decay,
        clamp_weight=args.clamp_weight,
    )
    return TrainConfig(
        vehicles=args.vehicles,
        box_lower=tuple(lower),
        box_upper=tuple(upper),
        dt=args.dt,
        eps1=args.eps1,
        eps2=args.eps2,
        episodes=args.episodes or 50,
        seed=args.seed,
        lr=args.lr,
        inner_steps=args.inner_steps,
        train_epochs=args.train_epochs,
        initial_scale=args.initial_scale,
        growth=args.growth,
        precheck=not args.no_precheck,
        verify=not args.no_verify,
        time_limit_s=args.time_limit,
        rollback_after=args.rollback_after,
        rollback_lr_factor=args.rollback_lr_factor,
        jump_to_target=args.jump_to_target,
        nets=nets,
        losses=losses,
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    import torch

    torch.set_num_threads(1)
    from trainer.loop import Trainer
    from trainer.oracle import HttpOracle, InProcessOracle, RetryPolicy
    from trainer.progress import ProgressDisplay

    oracle = None
    if not args.no_verify:
        if args.verifier_url:
            oracle = HttpOracle(
                args.verifier_url,
                time_limit_s=args.time_limit,
                mode=args.mode,
                retry=RetryPolicy(retries=args.retries),
                token=args.token or os.environ.get("LYAPCERT_TOKEN"),
            )
        else:
            oracle = InProcessOracle(time_limit_s=args.time_limit, workers=args.workers, mode=args.mode)
    command = "python -m trainer " + shlex.join(argv)
    try:
        config = None if args.resume else config_from_args(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    display = None if args.quiet else ProgressDisplay(args.episodes or 50)
    try:
        if args.resume:
            trainer = Trainer.resume(args.out, oracle, command, display, episodes=args.episodes)
        else:
            assert config is not None
            trainer = Trainer(config, oracle, args.out, command, display)
        result = trainer.run()
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if display is not None:
            display.close()
    what = (
        f"certified box scale {result.certified_scale:.3f} (episode {result.episode_certified})"
        if result.certified_scale > 0
        else "no certificate"
    )
    print(f"{result.episodes} episodes, {result.wall_s:.1f} s: {what}; {result.checkpoint}", file=sys.stderr)
    if args.no_verify:
        return 0
    return 0 if result.certified and result.certified_scale >= 1.0 else 3
