"""Training for the start set (issue 22): a polyhedral V for a fixed controller, grown towards ``s_target * box``.

``python -m trainer.start_set --vehicles N --box paper --start-set-target S --out FILE`` fits
``V(x) = max_j |c_j . x|`` (``verifier.polyhedral``: an exact bias-free ReLU network; the start: the facets of
the unclamped loop's maximal contractive set in the box, ``contractive_forms``) for the clamped linear
controller ``u = k . x_i`` (default k = (1.2, 8), |u| <= 5 m/s^2: the perf controllers' start, collision-free
on paper-100) and certifies it with the sublevel claim (``verifier.sublevel``) at level rho = 1:

* start:      points of ``s_target * box`` (uniform and its corners) pushed inside ``{V <= 1 - margin}``;
* decrease:   ``V(f(x)) <= (1 - eps2 - margin) V(x)`` on S = ``{x in box : V(x) <= 1}``, sampled uniformly and
              on the level set's boundary (rays from 0), plus the verifier's counterexamples;
* invariance: ``|f(x)_j| <= (1 - margin) b_j`` on S (the box is symmetric, half-widths b);
* positivity: ``V(x) >= (eps1 + margin) ||x||_1`` on the box.

All hinge losses, Adam on C in float64.  Each round then picks the largest level rho <= 1 at which a dense
sample of S shows no violation, runs the verifier in process on the sublevel certificate, and, where it
finds a counterexample, adds it (and its neighbourhood) to the training points for the next round (the
curriculum: the target grows from ``--initial-target`` to ``--start-set-target`` over the rounds).
Progress lines show the round, the losses, s* (= rho / max over the box corners of V, the verifier's
proven s* is printed after each verification) and the verdict.  The certificate's metadata holds the
command and configuration.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from verifier.certificate import Certificate
from verifier.certificate_io import certificate_to_json, parse_certificate
from verifier.linear import platoon_matrices
from verifier.options import VerifyOptions
from verifier.polyhedral import max_abs, max_abs_network
from verifier.problem import Problem
from verifier.results import Status, VerificationReport
from verifier.sublevel import invariance_violation, sample_sublevel
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StartSetConfig:
    """The fit's settings (defaults written once; the flags are derived from these fields)."""

    vehicles: int = 1
    start_set_target: float = 0.5
    initial_target: float = 0.3
    forms: int = 0  # random rows added to the contractive facets
    gains: tuple[float, float] = (1.2, 8.0)
    u_max: float = 5.0
    dt: float = 0.1
    eps1: float = 0.04
    eps2: float = 0.005
    margin: float = 0.004
    steps: int = 600
    rounds: int = 4
    samples: int = 4096
    lr: float = 3e-3
    seed: int = 0
    time_limit_s: float = 300.0
    level_tries: int = 8


def paper_half_widths(vehicles: int) -> np.ndarray:
    """The paper's box: (2 m, 5 m/s) for vehicle 1, (2 m, 2 m/s) for the followers; shape ``(2N,)``."""
    return np.array([2.0, 5.0] + [2.0, 2.0] * (vehicles - 1))


def certificate(C: np.ndarray, rho: float, config: StartSetConfig, metadata: dict | None = None) -> Certificate:
    """The sublevel certificate of ``V = max_j |C[j] x|`` (``C`` (J, 2N)) at level ``rho`` on the paper's box."""
    b = paper_half_widths(config.vehicles)
    doc = {
        "system": {"kind": "platoon", "vehicles": config.vehicles, "dt": config.dt},
        "lyapunov": json.loads(max_abs_network(C).model_dump_json()),
        "controller": {"activation": {"kind": "leaky_relu", "negative_slope": 0.0},
                       "layers": [{"weight": [list(config.gains)]}],
                       "output_bounds": {"lower": [-config.u_max], "upper": [config.u_max]}},
        "region": {"lower": [float(-v) for v in b], "upper": [float(v) for v in b]},
        "eps1": config.eps1, "eps2": config.eps2,
        "claim": {"kind": "sublevel", "rho": rho},
        "metadata": metadata,
    }
    return parse_certificate(doc)


def contractive_forms(config: StartSetConfig, lam: float, horizon: int = 1000,
                      directions: int = 200000) -> np.ndarray:
    """The facets of the maximal lam-contractive set of the unclamped closed loop ``M`` in the box:
    ``{x : |M^k x|_j <= lam^k b_j for all k}``, rows ``e_j^T M^k / (lam^k b_j)``, the redundant ones dropped
    (kept: a row that attains the max in some of ``directions`` seeded Gaussian directions).  Its gauge
    V satisfies ``V(M x) <= lam V(x)`` exactly; shape ``(J, 2N)``."""
    A, B = platoon_matrices(config.vehicles, config.dt)
    M = A + B @ np.kron(np.eye(config.vehicles), np.asarray(config.gains)[None, :])
    b = paper_half_widths(config.vehicles)
    rows, P = [], np.eye(2 * config.vehicles)
    for k in range(horizon):
        rows.append(P / b[:, None] / lam ** k)
        P = M @ P
    F = np.vstack(rows)
    # a row shorter than 1 / (sqrt(n) max b) is never above the box gauge rows (k = 0): never active
    F = F[np.linalg.norm(F, axis=1) >= 1.0 / (np.sqrt(F.shape[1]) * b.max())]
    D = np.random.default_rng(0).normal(size=(directions, F.shape[1]))
    active = np.concatenate([np.argmax(np.abs(D[i: i + 2000] @ F.T), axis=1) for i in range(0, directions, 2000)])
    return F[np.unique(active)]


def initial_forms(config: StartSetConfig, rng: np.random.Generator) -> np.ndarray:
    """The facets of the unclamped loop's maximal ``(1 - eps2 - margin)``-contractive set in the box
    (``contractive_forms``), each row scaled so that the box gauge part puts V = 1 on
    ``initial_target * box`` at most, plus ``--forms`` small random rows (0: none)."""
    F = contractive_forms(config, 1.0 - config.eps2 - config.margin)
    extra = rng.normal(scale=0.1, size=(config.forms, F.shape[1])) / paper_half_widths(config.vehicles)
    return np.vstack([F, extra])


def sampled_level(problem: Problem, count: int = 100000) -> float:
    """The largest level in (0, 1] (bisection, 20 steps) at which ``count`` sampled points of S show no
    decrease or invariance violation (a candidate for the verifier, not a proof)."""
    lo, hi = 0.0, 1.0
    for level in [1.0] + [None] * 20:
        mid = level if level is not None else 0.5 * (lo + hi)
        p = Problem(**{**problem.__dict__, "level": mid})
        X = sample_sublevel(p, count, seed=7)
        ok = len(X) == 0 or (p.decrease_violation(X).max() <= 0.0 and invariance_violation(p, X).max() <= 0.0)
        if level is not None:
            if ok:
                return 1.0
            continue
        lo, hi = (mid, hi) if ok else (lo, mid)
    return lo


def fit(C0: np.ndarray, config: StartSetConfig, target: float, extra: np.ndarray, seed: int) -> np.ndarray:
    """Adam on the forms ``C`` (``(J, 2N)``) against the four hinge losses of the module doc."""
    import torch

    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(seed)
    A, B = (torch.tensor(m) for m in platoon_matrices(config.vehicles, config.dt))
    N, n = config.vehicles, 2 * config.vehicles
    k = torch.tensor(config.gains, dtype=torch.float64)
    b = torch.tensor(paper_half_widths(N))
    C = torch.tensor(C0, requires_grad=True)
    opt = torch.optim.Adam([C], lr=config.lr)
    m, e2, e1 = config.margin, config.eps2, config.eps1
    corners = torch.tensor(np.array(np.meshgrid(*[[-1.0, 1.0]] * n)).reshape(n, -1).T) * b
    extra_t = torch.tensor(extra) if len(extra) else torch.zeros((0, n), dtype=torch.float64)

    def f(X: torch.Tensor) -> torch.Tensor:
        u = torch.clamp(X.view(-1, N, 2) @ k, -config.u_max, config.u_max)
        return X @ A.T + u @ B.T

    def V(X: torch.Tensor) -> torch.Tensor:
        return (X @ C.T).abs().max(dim=1).values

    for step in range(config.steps):
        X = (torch.rand((config.samples, n), generator=gen, dtype=torch.float64) * 2 - 1) * b
        with torch.no_grad():  # rays onto the level set, scaled into the box
            ray = X / V(X)[:, None].clamp_min(1e-9)
            scale = torch.minimum(torch.ones(len(X), dtype=torch.float64), 1.0 / (ray.abs() / b).max(dim=1).values)
        Xs = torch.cat([X, ray * scale[:, None], extra_t])
        v = V(Xs)
        inside = (v <= 1.0) & ((Xs.abs() <= b).all(dim=1))
        F = f(Xs)
        dec = torch.relu(V(F) - (1 - e2 - m) * v)[inside].mean()
        inv = torch.relu(F.abs() / b - 1 + m).max(dim=1).values[inside].mean()
        start = torch.relu(V(target * X) - 1 + m).mean() + torch.relu(V(target * corners) - 1 + m).mean()
        pos = torch.relu((e1 + m) * X.abs().sum(dim=1) - V(X)).mean()
        loss = 100 * dec + 100 * inv + 10 * start + 100 * pos
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 200 == 0 or step == config.steps - 1:
            with torch.no_grad():
                s = 1.0 / float(V(corners).max())
            log.info("  step %4d  loss %.5f  dec %.2e  inv %.2e  start %.2e  pos %.2e  corner s* %.4f", step,
                     loss.item(), dec.item(), inv.item(), start.item(), pos.item(), s)
    return C.detach().numpy()


def run(config: StartSetConfig, out: Path, command: str) -> tuple[Certificate | None, VerificationReport | None]:
    """Rounds of fit, sampled level and verification (module doc); writes the best verified certificate."""
    rng = np.random.default_rng(config.seed)
    C = initial_forms(config, rng)
    extra = np.zeros((0, 2 * config.vehicles))
    best: tuple[float, Certificate, VerificationReport] | None = None
    options = VerifyOptions.of(workers=1, time_limit_s=config.time_limit_s)
    started = time.perf_counter()
    for r in range(config.rounds):
        frac = 1.0 if config.rounds == 1 else r / (config.rounds - 1)
        target = config.initial_target + frac * (config.start_set_target - config.initial_target)
        if config.steps > 0:
            C = fit(C, config, target, extra, config.seed + r)
        level = sampled_level(Problem.from_certificate(certificate(C, 1.0, config)))
        if not level > 0.0:
            log.info("round %d: target %.3f  sampled violations at every level: not verified", r, target)
            continue
        lo, hi = 0.0, level
        for attempt in range(config.level_tries):
            meta = {"trainer": {"command": command, "config": asdict(config), "round": r, "attempt": attempt,
                                "wall_time_s": round(time.perf_counter() - started, 1)}}
            cert = certificate(C, level, config, meta)
            report = verify_certificate(cert, options)
            roa = report.region_of_attraction
            s = 0.0 if roa is None or roa.start_scale is None else roa.start_scale
            verdicts = ", ".join(f"{k} {v.status.value}" for k, v in report.conditions.items())
            log.info("round %d.%d: target %.3f  level %.4f  %s  proven s* %.4f", r, attempt, target, level,
                     verdicts, s)
            if report.verified and (best is None or s > best[0]):
                best = (s, cert, report)
                out.write_text(certificate_to_json(cert) + "\n")
            found = [np.asarray(res.counterexample) for res in report.conditions.values()
                     if res.status is Status.VIOLATED and res.counterexample is not None]
            for x in found:
                extra = np.vstack([extra, x, x * (1 + 0.02 * rng.normal(size=(64, x.size)))])
            if report.verified:  # bisection on the level with the verifier: try higher
                lo = level
                if hi - lo < 0.02 * hi:
                    break
                level = 0.5 * (lo + hi)
                continue
            if not found:
                break
            # a counterexample x of S: below V(x) it is left out; bisect between the last verified level and it
            hi = min(hi, min(float(max_abs(C, x[None, :])[0]) for x in found))
            level = 0.5 * (lo + hi) if lo > 0.0 else min(0.5 * level, 0.99 * hi)
    return (None, None) if best is None else (best[1], best[2])


def main(argv: list[str] | None = None) -> int:
    """The command line (flags derived from ``StartSetConfig``)."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m trainer.start_set", description=__doc__.split("\n")[0])
    defaults = StartSetConfig()
    for name, value in asdict(defaults).items():
        flag = "--" + name.replace("_", "-")
        if isinstance(value, tuple):
            parser.add_argument(flag, type=float, nargs=len(value), default=value)
        else:
            parser.add_argument(flag, type=type(value), default=value)
    parser.add_argument("--box", choices=["paper"], default="paper", help="the paper's box (the only one)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in vars(args).items() if k not in ("box", "out")}
    config = StartSetConfig(**values)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    command = "python -m trainer.start_set " + shlex.join(argv)
    cert, report = run(config, args.out, command)
    if cert is None or report is None:
        log.info("no verified certificate")
        return 1
    log.info("wrote %s", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
