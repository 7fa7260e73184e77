"""Performance under the certificate (issue 31): ``trainer.perf_guide``'s loss with the Lyapunov loss and
the verifier's counterexamples, Algorithm 1 in miniature for one vehicle.

Each round: ``steps`` optimiser steps (Adam on pi and V together) of

    perf_loss(pi) + lyap_weight * L_V(V, pi; box samples and the counterexamples D)

(``trainer.perf_guide.perf_loss``: the scenario's spacing RMSE plus its jerk over budget;
``trainer.learning.losses.lyapunov_loss``: paper eq. 8 at the trained margins), each perf step followed by
``lyap_steps`` steps of L_V alone; then the in-process verifier (``verifier.verify``) on the paper's box for
N = 1.  Verified: stop, the certificate is the answer.  Otherwise every counterexample it returns joins D
(re-evaluated in float64 by the verifier; none is trusted from training) and the next round starts.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from platoon.scenarios import get_scenario
from trainer.config import LossConfig
from trainer.learning.losses import lyapunov_loss
from trainer.learning.sampling import on_faces, uniform
from trainer.model.dynamics import PlatoonDynamics
from trainer.model.export import to_certificate
from trainer.model.linear_init import controller_layers, l1_lyapunov, lyapunov_layers
from trainer.model.models import DTYPE, ControllerNet, LyapunovNet
from trainer.perf_guide import PerfTarget, perf_loss, scenario_episodes
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json, load_certificate
from verifier.options import VerifyOptions
from verifier.results import VerificationReport
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)

PAPER_BOX_N1 = (np.array([-2.0, -5.0]), np.array([2.0, 5.0]))
"""The paper's box for N = 1: spacing error 2 m, velocity error 5 m/s (the leader's follower)."""


def symmetric_box(half_widths: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """``[-h, h]`` for the half-widths ``h`` (2N,) [m, m/s, ...], e.g. perf_n2's (2, 4, 2, 2)."""
    h = np.asarray(half_widths, dtype=np.float64)
    if h.ndim != 1 or h.size % 2 or np.any(h <= 0):
        raise ValueError(f"a box is 2N positive half-widths, got {half_widths}")
    return -h, h


@dataclass
class CertifyRun:
    """The loop's settings and state: the margins ``eps1``, ``eps2`` (certified), ``dec_margin`` (trained
    above eps2), the weights, ``samples`` box points per L_V step spread over ``scales`` times the box (half
    inside, half on the faces: a bias lets a controller go slack in a tiny ball around 0 that samples of
    the whole box never see, and the decrease fails there), and D (counterexamples, (m, 2))."""

    eps1: float = 0.01
    eps2: float = 0.002
    dec_margin: float = 0.002
    lyap_weight: float = 1.0
    lyap_steps: int = 5
    samples: int = 512
    scales: tuple[float, ...] = (1.0, 0.1, 0.01)
    D: np.ndarray | None = None

    def points(self, n: int) -> np.ndarray:
        """D as (m, n) (empty at first)."""
        return np.zeros((0, n)) if self.D is None else self.D


def _tensor(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(x, dtype=DTYPE)


def certify(
    pi: ControllerNet, V: LyapunovNet, scenario_name: str, target: PerfTarget, run: CertifyRun, rounds: int,
    steps: int, lr: float, episodes: int = 2, seed: int = 0, time_limit_s: float = 120.0,
    box: tuple[np.ndarray, np.ndarray] = PAPER_BOX_N1, freeze_controller: bool = False,
) -> tuple[Certificate, VerificationReport | None, list[dict[str, float]]]:
    """The module doc's loop on ``box`` (2N,) for N = len(box) / 2 vehicles; returns the last certificate,
    its report (None when no round ran) and the per-step history (perf terms and L_V).
    ``freeze_controller``: train V alone on L_V (no perf steps): certify a given controller for more vehicles."""
    scenario = get_scenario(scenario_name)
    lo, hi = box
    vehicles = lo.size // 2
    dyn = PlatoonDynamics(vehicles, scenario.dt)
    rng = np.random.default_rng(seed)
    lcfg = LossConfig(dec_margin=run.dec_margin)
    params = [*V.parameters()] if freeze_controller else [*pi.parameters(), *V.parameters()]
    opt = torch.optim.Adam(params, lr=lr)
    history: list[dict[str, float]] = []
    report = None
    cert = to_certificate(V, pi, vehicles, scenario.dt, lo, hi, run.eps1, run.eps2)

    def lyap() -> torch.Tensor:
        share = run.samples // (2 * len(run.scales))
        X = np.concatenate([*(uniform(rng, s * lo, s * hi, share) for s in run.scales),
                            *(on_faces(rng, s * lo, s * hi, share) for s in run.scales), run.points(lo.size)])
        return lyapunov_loss(V, pi, dyn, _tensor(X), run.eps1, run.eps2, lcfg)

    step_no = 0
    lv = torch.zeros((), dtype=DTYPE)
    if freeze_controller:  # pi is fixed: its perf terms once, for the history
        with torch.no_grad():
            fixed = perf_loss(pi, scenario_episodes(scenario, episodes, 1000), scenario, target)
    for rnd in range(rounds):
        for _ in range(steps):
            if freeze_controller:
                terms = fixed
            else:
                terms = perf_loss(pi, scenario_episodes(scenario, episodes, 1000 + step_no), scenario, target)
                opt.zero_grad()
                (terms.total + run.lyap_weight * lyap()).backward()
                opt.step()
            for _ in range(run.lyap_steps):
                opt.zero_grad()
                lv = lyap()
                (run.lyap_weight * lv).backward()
                opt.step()
            history.append({"round": rnd, "step": step_no, **terms.as_floats(), "lyapunov": float(lv.detach())})
            log.info("round %d step %d: %s", rnd, step_no, history[-1])
            step_no += 1
        cert = to_certificate(V, pi, vehicles, scenario.dt, lo, hi, run.eps1, run.eps2)
        report = verify_certificate(cert, VerifyOptions.of(mode="prove", time_limit_s=time_limit_s, workers=1))
        status = {n: (r.status.value, r.max_violation, r.counterexample) for n, r in report.conditions.items()}
        log.info("round %d: verifier (status, violation, at) %s", rnd, status)
        if report.verified:
            break
        points = [r.counterexample for r in report.conditions.values() if r.counterexample is not None]
        if points:
            run.D = np.concatenate([run.points(lo.size), np.asarray(points, dtype=np.float64).reshape(-1, lo.size)])
    return cert, report, history


def main(argv: list[str] | None = None) -> int:
    """``python -m trainer.perf_certify``: train for a scenario's table under the N = 1 certificate."""
    ap = argparse.ArgumentParser(prog="python -m trainer.perf_certify", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-100")
    ap.add_argument("--init-gains", type=float, nargs=2, default=(1.2, 8.0), metavar=("K_P", "K_V"))
    ap.add_argument("--init-controller", type=Path, help="start from this document's controller (8 hidden, biased)")
    ap.add_argument("--init-lyapunov", action="store_true", help="also start V from --init-controller's V")
    ap.add_argument("--box", type=float, nargs="+", metavar="H",
                    help="2N half-widths (default: the paper's box for N = 1, 2 5); N = 2: e.g. 2 4 2 2")
    ap.add_argument("--freeze-controller", action="store_true", help="train V alone (certify pi for more vehicles)")
    ap.add_argument("--contraction-target", type=float, default=0.985, help="the linear start's ||T M T^-1||_1")
    ap.add_argument("--jerk-budget", type=float, default=13.0)
    ap.add_argument("--w-jerk", type=float, default=0.05)
    ap.add_argument("--eps2", type=float, default=0.002)
    ap.add_argument("--dec-margin", type=float, default=0.002)
    ap.add_argument("--lyap-weight", type=float, default=1.0)
    ap.add_argument("--lyap-steps", type=int, default=5, help="steps of L_V alone after each perf step")
    ap.add_argument("--scales", type=float, nargs="+", default=(1.0, 0.1, 0.01),
                    help="L_V's samples over these multiples of the box (CertifyRun.scales)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.manual_seed(args.seed)
    scenario = get_scenario(args.scenario)
    gains = (args.init_gains[0], args.init_gains[1])
    pi = ControllerNet(8, 0.1, True, 5.0)
    pi.set_weights(controller_layers(gains, 8, 0.1))
    box = PAPER_BOX_N1 if args.box is None else symmetric_box(args.box)
    vehicles = box[0].size // 2
    hidden = max(8, 4 * vehicles)
    V = LyapunovNet(2 * vehicles, hidden, 0.1)
    V.set_weights(lyapunov_layers(l1_lyapunov(vehicles, scenario.dt, gains, target=args.contraction_target,
                                              eps1=0.01).T, hidden, 0.1))
    if args.init_controller is not None:  # its controller, and its V when it is an N = 1 document of this shape
        doc = load_certificate(args.init_controller)
        pi.set_weights([W for W, _ in doc.controller.arrays()], [b for _, b in doc.controller.arrays()])
        if args.init_lyapunov:
            V.set_weights([W for W, _ in doc.lyapunov.arrays()])
    run = CertifyRun(eps2=args.eps2, dec_margin=args.dec_margin, lyap_weight=args.lyap_weight,
                     lyap_steps=args.lyap_steps, scales=tuple(args.scales))
    start = time.perf_counter()
    cert, report, history = certify(pi, V, args.scenario, PerfTarget(jerk_budget=args.jerk_budget, w_jerk=args.w_jerk),
                                    run, args.rounds, args.steps, args.lr, seed=args.seed, box=box,
                                    freeze_controller=args.freeze_controller)
    verified = bool(report is not None and report.verified)
    meta = {"verified": verified, "perf_certify": {
        "command": "python -m trainer.perf_certify " + " ".join(sys.argv[1:] if argv is None else argv),
        "wall_seconds": time.perf_counter() - start, "rounds": int(history[-1]["round"]) + 1 if history else 0,
        "counterexamples": len(run.points(box[0].size)), "last": history[-1] if history else None,
        "verifier": None if report is None else {n: r.status.value for n, r in report.conditions.items()}}}
    cert = cert.model_copy(update={"metadata": meta})
    args.out.write_text(certificate_to_json(cert) + "\n")
    log.info("%s: %s", args.out, "verified" if verified else "NOT verified")
    return 0 if verified else 1


if __name__ == "__main__":
    raise SystemExit(main())
