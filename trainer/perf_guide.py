"""Training for what ``python -m platoon evaluate`` measures (issue 31): spacing RMSE at a jerk budget.

The long-platoon guide (``trainer.learning.guide``) shapes the controller on random leaders with hinge terms.  This
module aims the same differentiable fleet rollout (``trainer.learning.guide.rollout``: eq. 1-3 with the sensing and
dynamics noise, every vehicle running ``pi``) at a *scenario* of ``platoon.scenarios``: its leader profile,
its fleet (``tau_i`` drawn by ``Scenario.taus``), its noise levels, the table's own measures:

* ``rmse``: the mean over episodes and vehicles of each vehicle's RMS spacing error over time [m]
  (``platoon.metrics``'s ``rmse_spacing_mean``, over the true errors x_i(k), k = 0..K);
* ``jerk``: the same mean of the RMS jerk ``(u(k) - u(k-1)) / dt`` [m/s^3] (``rms_jerk_mean``);
* ``safety``: ``mean relu(safe_gap - gap)^2`` [m^2] over (episode, step, vehicle).

The loss is ``rmse + w_jerk relu(jerk - jerk_budget)^2 + w_safe safety``: the spacing error is what is
minimised, the jerk only costs above its budget.  The training episodes' noise is drawn from seeds
``noise_seed + j``, apart from ``evaluate``'s (``[seed, 1, trial]`` streams of ``platoon.simulator``), so
that the reported numbers are not those trained on.  Certification is the trainer's job afterwards: the
written document (a controller with the linear start's ``V``, ``metadata.verified = false``) goes to
``python -m trainer --init-controller FILE`` (docs/trainer.md, "Training for the table").
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from platoon.scenarios import Scenario, get_scenario
from trainer.learning.guide import GuideEpisodes, GuideRollout, Policy, rollout
from trainer.model.export import to_certificate
from trainer.model.linear_init import controller_layers, l1_lyapunov, lyapunov_layers
from trainer.model.models import ControllerNet, LyapunovNet
from trainer.model.soft_core_init import ridge_core_layers, soft_core_layers
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PerfTarget:
    """The loss's budget and weights: ``jerk_budget`` [m/s^3], ``w_jerk`` [1/(m/s^3)^2 in m], ``safe_gap``
    [m] and ``w_safe`` [1/m]."""

    jerk_budget: float = 13.0
    w_jerk: float = 0.02
    safe_gap: float = 2.0
    w_safe: float = 10.0


@dataclass(frozen=True)
class PerfTerms:
    """One evaluation (scalar tensors): the table's ``rmse`` [m] and ``jerk`` [m/s^3], ``safety`` [m^2] and
    the weighted ``total``."""

    rmse: torch.Tensor
    jerk: torch.Tensor
    safety: torch.Tensor
    total: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        return {k: float(getattr(self, k).detach()) for k in ("rmse", "jerk", "safety", "total")}


def scenario_episodes(scenario: Scenario, episodes: int, noise_seed: int, fleet_seed: int = 0) -> GuideEpisodes:
    """``episodes`` runs of ``scenario`` from equilibrium: its leader's speeds (E, K+1), its fleet
    ``Scenario.taus(fleet_seed)`` for every episode (E, N), and Gaussian noise at its levels, episode j from
    the seed ``[noise_seed, j]`` (E, K, N, 4)."""
    v = scenario.reference().v
    K, N = scenario.steps, scenario.vehicles
    stds = scenario.noise.stds
    noise = np.stack([np.random.default_rng([noise_seed, j]).standard_normal((K, N, 4)) * stds
                      for j in range(episodes)])
    return GuideEpisodes(leader_v=np.broadcast_to(v, (episodes, K + 1)).copy(),
                         tau=np.broadcast_to(scenario.taus(fleet_seed), (episodes, N)).copy(),
                         noise=noise, x0=np.zeros((episodes, N, 2)))


def perf_terms(traj: GuideRollout, headway: float, dt: float, target: PerfTarget) -> PerfTerms:
    """The module doc's measures and loss for a rollout at step ``dt`` [s] with headway ``headway`` [m]."""
    gap = traj.gaps()
    e_p = gap - headway
    rmse = torch.sqrt(e_p.pow(2).mean(dim=1) + 1e-12).mean()
    jerk_t = torch.diff(traj.u, dim=1) / dt
    jerk = torch.sqrt(jerk_t.pow(2).mean(dim=1) + 1e-12).mean()
    safety = torch.relu(target.safe_gap - gap).pow(2).mean()
    total = rmse + target.w_jerk * torch.relu(jerk - target.jerk_budget).pow(2) + target.w_safe * safety
    return PerfTerms(rmse=rmse, jerk=jerk, safety=safety, total=total)


def perf_loss(pi: Policy, episodes: GuideEpisodes, scenario: Scenario, target: PerfTarget) -> PerfTerms:
    """Roll ``pi`` out on ``episodes`` of ``scenario`` and evaluate ``perf_terms``."""
    return perf_terms(rollout(pi, episodes, scenario.headway, scenario.dt), scenario.headway, scenario.dt, target)


def pin_zeros(pi: torch.nn.Module) -> int:
    """Keep every weight and bias entry of ``pi`` that is 0 now at 0 through training (its gradient is
    masked): the starting network's sparsity pattern is kept.  For the soft core
    (``trainer.model.soft_core_init``) that keeps every kink of the law on a first-layer neuron's line,
    the two through the origin there: the law stays positively homogeneous around the origin (piecewise
    linear through it, on a strip about 1% of the box wide), which the proofs' rates need.  Returns how
    many entries are pinned."""
    pinned = 0
    for param in pi.parameters():
        keep = (param.detach() != 0.0).to(param.dtype)
        pinned += int((keep == 0).sum())
        param.register_hook(lambda grad, keep=keep: grad * keep)
    return pinned


def train_for_performance(
    pi: torch.nn.Module, scenario: Scenario, target: PerfTarget, steps: int, lr: float = 1e-3,
    episodes: int = 2, noise_seed: int = 1000,
) -> list[dict[str, float]]:
    """Adam on ``perf_loss`` for ``steps`` steps, fresh noise each step (seeds ``noise_seed + step``);
    returns each step's terms.  ``pi``'s parameters are updated in place."""
    opt = torch.optim.Adam(pi.parameters(), lr=lr)
    history = []
    for step in range(steps):
        terms = perf_loss(pi, scenario_episodes(scenario, episodes, noise_seed + step), scenario, target)
        opt.zero_grad()
        terms.total.backward()
        opt.step()
        history.append({"step": step, **terms.as_floats()})
        log.info("perf step %d: %s", step, history[-1])
    return history


def controller_document(pi: ControllerNet, gains: tuple[float, float], dt: float,
                        metadata: dict[str, Any]) -> Certificate:
    """A ``lyapcert/v1`` document for N = 1 on the paper's box carrying ``pi`` and the linear start's
    ``V = ||T x||_1`` for ``gains`` (not verified: ``metadata.verified`` false), for ``--init-controller``."""
    lin = l1_lyapunov(1, dt, gains, target=0.985, eps1=0.01)
    V = LyapunovNet(2, 8, pi.negative_slope)
    V.set_weights(lyapunov_layers(lin.T, 8, pi.negative_slope))
    return to_certificate(V, pi, 1, dt, np.array([-2.0, -5.0]), np.array([2.0, 5.0]), 0.01, 0.01,
                          metadata={"verified": False, **metadata})


def origin_slopes(pi: ControllerNet, step: float = 1e-6) -> dict[str, float]:
    """The one-sided slopes of ``pi`` at the origin [m/s^2 per m or per m/s] along +e_p, -e_p, +e_v, -e_v
    (``(pi(h d) - pi(0)) / h`` for the unit d, so a law with feedback at the origin has all four > 0).  A slope
    <= 0 leaves states near 0 with no restoring command: no Lyapunov function with a rate certifies it (measured:
    30 gradient steps from ridge_n1's law moved its +e_p slope to -0.008)."""
    X = torch.tensor([[0.0, 0.0], [step, 0.0], [-step, 0.0], [0.0, step], [0.0, -step]], dtype=torch.float64)
    with torch.no_grad():
        u = pi(X).reshape(-1).double().numpy()
    names = ("+e_p", "-e_p", "+e_v", "-e_v")
    signs = (1.0, -1.0, 1.0, -1.0)
    return {n: float(sg * (u[k + 1] - u[0]) / step) for k, (n, sg) in enumerate(zip(names, signs, strict=True))}


def main(argv: list[str] | None = None) -> int:
    """``python -m trainer.perf_guide``: train a controller for a scenario's table (module doc)."""
    ap = argparse.ArgumentParser(prog="python -m trainer.perf_guide", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-100")
    ap.add_argument("--init-gains", type=float, nargs=2, default=(1.2, 8.0), metavar=("K_P", "K_V"))
    ap.add_argument("--hidden", type=int, default=8)
    ap.add_argument("--no-bias", action="store_true", help="a bias-free controller (positively homogeneous)")
    ap.add_argument("--init-core", type=float, nargs=2, metavar=("D", "R"),
                    help="start from the soft-core law u = z - (1 - R) clip(z, -D, D), z = k_p e_p + k_v e_v "
                         "(D [m/s^2] > 0, 0 < R <= 1; trainer.model.soft_core_init) instead of the linear law")
    ap.add_argument("--init-ridge", type=float, nargs=4, metavar=("W_P", "W_V", "D", "C"),
                    help="start from the ridge core u = k_p e_p + k_v e_v - C clip(W_P e_p + W_V e_v, -D, D) "
                         "(D [m/s^2] > 0, C >= 0, small-signal gains k - C w both positive; "
                         "trainer.model.soft_core_init) instead of the linear law")
    ap.add_argument("--u-max", type=float, default=5.0)
    ap.add_argument("--jerk-budget", type=float, default=13.0)
    ap.add_argument("--w-jerk", type=float, default=0.02)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0, help="torch's seed (the noise seeds are 1000 + step)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.init_core is not None and args.init_ridge is not None:
        ap.error("--init-core and --init-ridge are two starting laws: give one")
    core = "--init-core" if args.init_core is not None else "--init-ridge" if args.init_ridge is not None else None
    if core is not None and args.no_bias:
        ap.error(f"{core} needs the controller's biases (drop --no-bias)")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.manual_seed(args.seed)
    scenario = get_scenario(args.scenario)
    pi = ControllerNet(args.hidden, 0.1, not args.no_bias, args.u_max)
    if core is None:
        pi.set_weights(controller_layers(tuple(args.init_gains), args.hidden, 0.1))
    else:
        try:
            if args.init_core is not None:
                pi.set_weights(*soft_core_layers(tuple(args.init_gains), *args.init_core, args.hidden, 0.1))
                shape = "soft core D = {:g} m/s^2, r = {:g}".format(*args.init_core)
            else:
                w_p, w_v, dead, weight = args.init_ridge
                pi.set_weights(*ridge_core_layers(tuple(args.init_gains), (w_p, w_v), dead, weight, args.hidden,
                                                  0.1))
                shape = "ridge core w = ({:g}, {:g}), D = {:g} m/s^2, C = {:g}".format(*args.init_ridge)
        except ValueError as exc:
            ap.error(str(exc))
        log.info("%s; %d zero entries pinned (the kinks through the origin stay there)", shape, pin_zeros(pi))
    target = PerfTarget(jerk_budget=args.jerk_budget, w_jerk=args.w_jerk)
    start = time.perf_counter()
    history = train_for_performance(pi, scenario, target, args.steps, lr=args.lr, episodes=args.episodes)
    slopes = origin_slopes(pi)
    if min(slopes.values()) <= 0.0:
        log.warning("warning: the trained law has no restoring command at the origin along %s (slopes %s): no "
                    "certificate with a rate can hold for it; fewer steps or a smaller --lr keep the start's core",
                    ", ".join(k for k, v in slopes.items() if v <= 0.0),
                    {k: round(v, 6) for k, v in slopes.items()})
    cert = controller_document(pi, tuple(args.init_gains), scenario.dt, {"perf_guide": {
        "command": "python -m trainer.perf_guide " + " ".join(sys.argv[1:] if argv is None else argv),
        "wall_seconds": time.perf_counter() - start, "first": history[0], "last": history[-1],
        "origin_slopes": slopes}})
    args.out.write_text(certificate_to_json(cert) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
