"""Training for the start set (issue 22): a polyhedral V for a fixed controller, grown towards ``s_target * box``.

``python -m trainer.start_set --vehicles N --box paper --start-set-target S --out FILE`` fits
``V(x) = max_j |c_j . x|`` (``verifier.model.polyhedral``: an exact bias-free ReLU network; the start: the facets of
the unclamped loop's maximal contractive set in the box, ``contractive_forms``) for the clamped linear
controller ``u = k . x_i`` (default k = (1.2, 8), |u| <= 5 m/s^2: the perf controllers' start, collision-free
on paper-100) and certifies it with the sublevel claim (``verifier.claims.sublevel``) at level rho = 1:

* start:      points of ``s_target * box`` (uniform and its corners) pushed inside ``{V <= 1 - margin}``;
* decrease:   ``V(f(x)) <= (1 - eps2 - margin) V(x)`` on S = ``{x in box : V(x) <= 1}``, sampled uniformly and
              on the level set's boundary (rays from 0), plus the verifier's counterexamples;
* invariance: ``|f(x)_j| <= (1 - margin) b_j`` on S (the box is symmetric, half-widths b);
* positivity: ``V(x) >= (eps1 + margin) ||x||_1`` on the box;
* robust (``--leader-accel-max A`` > 0, issue 30): ``V(f(x, a_0)) <= 1 - margin`` and ``|f(x, a_0)_j| <= (1 -
              margin) b_j`` on S for ``a_0`` in {-A, +A} and one uniform a_0 of [-A, A] per point (and, for a
              verifier counterexample, its own a_0), on the points ``x / V(x)`` of S's boundary (scaled into the
              box; differentiable in V: where V(f) is convex in x the level's worst case is there) and on
              the counterexamples in S; the decrease also on those boundary points scaled by U(0, 1) towards 0
              (relative to V there); ``f(x, a_0) = f(x) + dt a_0 e_{x_12}`` (the leader's
              acceleration enters vehicle 1's speed error, ``verifier.compiled.disturbance``).  The certificate declares
              ``system.leader_accel_max: A`` and the verifier proves the robust claim (``robust_invariance``,
              ``robust_level``: S invariant for every leader with ``|a_0(k)| <= A``) besides the three above,
              whose decrease is then the leader-cruising one (a_0 = 0).  A = 0 (the default) is today's fit.

All hinge losses, Adam on C in float64.  Each round then picks the largest level rho <= 1 at which a dense
sample of S shows no violation, runs the verifier in process on the sublevel certificate, and, where it
finds a counterexample, adds it (and its neighbourhood) to the training points for the next round (the
curriculum: the target grows from ``--initial-target`` to ``--start-set-target`` over the rounds).
Progress: every 200 Adam steps a line with the losses and the corner s* (= 1 / max over the box corners of
V, a sampled estimate); after each verification a line ``round R/ROUNDS, level try T/TRIES: ...`` with the
start-set target of the round, the level rho tried, the verdicts and the verifier's proven s*.  Within a
round the level is bisected with the verifier: a verified level is raised towards the last refuted one (or
the sampled level), a refuted one lowered below its counterexample's V, until the two are within 2% or
``--level-tries`` verifications are spent.  The certificate's metadata holds the command and configuration
(``round`` and ``attempt`` counted from 0).
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
import time
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

from trainer.learning.dataset import ViolationSet
from trainer.start_set_config import StartSetConfig, config_error, paper_half_widths
from verifier.claims.robust import ROBUST_LEVEL
from verifier.claims.sublevel import invariance_violation, sample_sublevel
from verifier.compiled.disturbance import grid
from verifier.compiled.linear import platoon_matrices
from verifier.compiled.problem import Problem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json, parse_certificate
from verifier.model.polyhedral import max_abs, max_abs_network
from verifier.options import VerifyOptions
from verifier.results import Status, VerificationReport
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)


def certificate(C: np.ndarray, rho: float, config: StartSetConfig, metadata: dict | None = None) -> Certificate:
    """The sublevel certificate of ``V = max_j |C[j] x|`` (``C`` (J, 2N)) at level ``rho`` on the paper's box;
    with ``leader_accel_max`` > 0 the system declares it (the robust claim)."""
    b = paper_half_widths(config.vehicles)
    system: dict = {"kind": "platoon", "vehicles": config.vehicles, "dt": config.dt}
    if config.leader_accel_max > 0.0:
        system["leader_accel_max"] = config.leader_accel_max
    return polyhedral_certificate(C, b, system, config.gains, config.u_max, config.eps1, config.eps2, rho, metadata)


def polyhedral_certificate(C: np.ndarray, b: np.ndarray, system: dict, gains: tuple[float, float], u_max: float,
                           eps1: float, eps2: float, rho: float, metadata: dict | None = None) -> Certificate:
    """The sublevel certificate (level ``rho``) of ``V = max_j |C[j] x|`` for the clamped linear controller
    ``u = clamp(gains . x_i, +-u_max)`` on the box ``[-b, b]`` (``b`` shape (2N,)), ``system`` the platoon's
    document (shared by the start-set and the robust-set trainers)."""
    doc = {
        "system": system,
        "lyapunov": json.loads(max_abs_network(C).model_dump_json()),
        "controller": {"activation": {"kind": "leaky_relu", "negative_slope": 0.0},
                       "layers": [{"weight": [list(gains)]}],
                       "output_bounds": {"lower": [-u_max], "upper": [u_max]}},
        "region": {"lower": [float(-v) for v in b], "upper": [float(v) for v in b]},
        "eps1": eps1, "eps2": eps2,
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


def robust_sample_violation(problem: Problem, X: np.ndarray, level: bool = True) -> float:
    """The largest float64 robust violation at the states ``X`` (shape ``(k, n)``) of S over the disturbances
    of ``verifier.compiled.disturbance.grid`` (a_0 on 9 values of [-a_max, a_max], the ends among them): ``max(V(f(x,
    d)) - rho, f(x, d) outside the box)`` (``level`` False: the box only); 0 without a disturbance or states
    (a sample, not a proof)."""
    if problem.disturbance is None or len(X) == 0:
        return 0.0
    assert problem.level is not None
    F, worst = problem.f(X), -np.inf
    for d in grid(problem.disturbance):  # f(x, d) = f(x) + E d (``Problem.f_disturbed``), f computed once
        Fd = F + problem.disturbance.offset(d[None, :])
        out = np.maximum(Fd - problem.upper, problem.lower - Fd).max()
        worst = max(worst, float((problem.V(Fd) - problem.level).max()) if level else -np.inf, float(out))
    return worst


def sampled_level(problem: Problem, count: int = 100000) -> float:
    """The largest level in (0, 1] (bisection, 20 steps) at which ``count`` sampled points of S show no
    decrease or invariance violation, nor (where the problem declares a disturbance) a successor ``f(x, d)``
    outside the box (``robust_sample_violation``: not its level, which a smaller S does not help; the
    verifier and the level's bisection in ``run`` decide it).  A candidate for the verifier, not a proof."""
    lo, hi = 0.0, 1.0
    for level in [1.0] + [None] * 20:
        mid = level if level is not None else 0.5 * (lo + hi)
        p = Problem(**{**problem.__dict__, "level": mid})
        X = sample_sublevel(p, count, seed=7)
        ok = len(X) == 0 or (p.decrease_violation(X).max() <= 0.0 and invariance_violation(p, X).max() <= 0.0
                             and robust_sample_violation(p, X, level=False) <= 0.0)
        if level is not None:
            if ok:
                return 1.0
            continue
        lo, hi = (mid, hi) if ok else (lo, mid)
    return lo


def fit(C0: np.ndarray, config: StartSetConfig, target: float, extra: ViolationSet | np.ndarray,
        seed: int) -> np.ndarray:
    """Adam on the forms ``C`` (``(J, 2N)``) against the hinge losses of the module doc; ``extra``: the
    verifier's counterexamples (and their neighbourhoods) with their leader accelerations a_0 (NaN: none)."""
    import torch

    if isinstance(extra, np.ndarray):  # points without recorded disturbances
        points, extra = extra, ViolationSet(C0.shape[1], max_size=10**7, disturbance_dim=config.vehicles + 1)
        extra.add(points)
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
    extra_t = torch.tensor(extra.points)
    a_max = config.leader_accel_max
    extra_a = torch.tensor(np.nan_to_num(extra.disturbances[:, 0], nan=0.0)) if a_max > 0.0 \
        else torch.zeros(len(extra), dtype=torch.float64)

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
        rob = torch.zeros((), dtype=torch.float64)
        if a_max > 0.0:  # a_0 in {-a_max, +a_max}, one uniform a_0 per point, a counterexample's own a_0
            ray = X / V(X)[:, None]  # on S's boundary V = 1 (differentiable in C), scaled into the box
            with torch.no_grad():
                into = torch.minimum(torch.ones(len(X), dtype=torch.float64), 1.0 / (ray.abs() / b).max(dim=1).values)
            Xr = torch.cat([ray * into[:, None], extra_t])
            Fr = f(Xr)
            held = torch.cat([torch.ones(len(X), dtype=torch.float64), (V(extra_t) <= 1.0).to(torch.float64)])
            own = torch.rand(len(X), generator=gen, dtype=torch.float64) * 2 * a_max - a_max
            for a0 in (torch.full((len(Xr),), -a_max, dtype=torch.float64),
                       torch.full((len(Xr),), a_max, dtype=torch.float64), torch.cat([own, extra_a])):
                Fa = Fr.clone()
                Fa[:, 1] = Fa[:, 1] + config.dt * a0
                out = torch.relu(V(Fa) - 1 + m) + torch.relu(Fa.abs() / b - 1 + m).max(dim=1).values
                rob = rob + (out * held).mean()
            # the decrease near 0 too (the leader's term bends V, and uniform points of a 2N-box seldom fall there)
            Xn = (ray * into[:, None]).detach() * torch.rand((len(X), 1), generator=gen, dtype=torch.float64)
            vn = V(Xn)
            rob = rob + (torch.relu(V(f(Xn)) - (1 - e2 - m) * vn) / vn.clamp_min(1e-9)).mean()
            loss = loss + 100 * rob
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 200 == 0 or step == config.steps - 1:
            with torch.no_grad():
                s = 1.0 / float(V(corners).max())
            robust = f"  robust {rob.item():.2e}" if a_max > 0.0 else ""
            log.info("  step %4d  loss %.5f  dec %.2e  inv %.2e  start %.2e  pos %.2e%s  corner s* %.4f", step,
                     loss.item(), dec.item(), inv.item(), start.item(), pos.item(), robust, s)
    return C.detach().numpy()


def verified_metadata(report: VerificationReport) -> dict:
    """What every committed certificate's metadata carries (``trainer.run.checkpoint.metadata``): ``verified``
    and the verifier's verdict per condition."""
    return {"verified": bool(report.verified), "verifier": {
        name: {"status": r.status.value, "max_violation": r.max_violation, "upper_bound": r.upper_bound,
               "solve_time_s": r.solve_time_s, "mode": r.mode}
        for name, r in report.conditions.items()}}


def counterexamples(report: VerificationReport) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """The report's counterexamples ``(x, d)``: the state (n,) and, for a robust condition, its disturbance
    ``d = (a_0, w_1..w_N)`` (N + 1,) (None for the nominal ones)."""
    return [(np.asarray(res.counterexample), None if res.disturbance is None else np.asarray(res.disturbance))
            for res in report.conditions.values() if res.status is Status.VIOLATED and res.counterexample is not None]


def run(config: StartSetConfig, out: Path, command: str) -> tuple[Certificate | None, VerificationReport | None]:
    """Rounds of fit, sampled level and verification (module doc); writes the best verified certificate."""
    rng = np.random.default_rng(config.seed)
    C = initial_forms(config, rng)
    extra = ViolationSet(2 * config.vehicles, max_size=10**7, disturbance_dim=config.vehicles + 1)
    leader = f" (leader |a_0| <= {config.leader_accel_max:g} m/s^2)" if config.leader_accel_max > 0.0 else ""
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
            log.info("round %d/%d: start-set target %.3f of the box: sampled violations at every level: not "
                     "verified", r + 1, config.rounds, target)
            continue
        robust = config.leader_accel_max > 0.0
        lo, hi = 0.0, 1.0 if robust else level
        for attempt in range(config.level_tries):
            meta = {"trainer": {"command": command, "config": asdict(config), "round": r, "attempt": attempt,
                                "wall_time_s": round(time.perf_counter() - started, 1)}}
            cert = certificate(C, level, config, meta)
            report = verify_certificate(cert, options)
            roa = report.region_of_attraction
            s = 0.0 if roa is None or roa.start_scale is None else roa.start_scale
            verdicts = ", ".join(f"{k} {v.status.value}" for k, v in report.conditions.items())
            log.info("round %d/%d, level try %d/%d: start-set target %.3f of the box, level rho %.4f%s: %s; "
                     "proven s* %.4f", r + 1, config.rounds, attempt + 1, config.level_tries, target, level,
                     leader, verdicts, s)
            if report.verified and (best is None or s > best[0]):
                cert = cert.model_copy(update={"metadata": {**meta, **verified_metadata(report)}})
                best = (s, cert, report)
                out.write_text(certificate_to_json(cert) + "\n")
            found = counterexamples(report)
            for x, d in found:
                extra.add(np.vstack([x, x * (1 + 0.02 * rng.normal(size=(64, x.size)))]), d)
            if report.verified:  # bisection on the level with the verifier: try higher
                lo = level
                if hi - lo < 0.02 * hi:
                    break
                level = 0.5 * (lo + hi)
                continue
            if not found:
                break
            refuted = {k for k, v in report.conditions.items() if v.status is Status.VIOLATED}
            if robust and refuted == {ROBUST_LEVEL}:  # the leader pushes V over a level too small: try higher
                lo = level
                if hi - lo < 0.02 * hi:
                    break
                level = 0.5 * (lo + hi)
                continue
            # a counterexample x of S: below V(x) it is left out; bisect between the last verified level and it
            hi = min(hi, min(float(max_abs(C, x[None, :])[0]) for x, _ in found))
            level = 0.5 * (lo + hi) if lo > 0.0 else min(0.5 * level, 0.99 * hi)
    return (None, None) if best is None else (best[1], best[2])


PROGRESS_HELP = """progress:
  every 200 Adam steps: 'step S  loss L  dec D  inv I  start T  pos P  corner s* C', the four hinge losses
    and C = 1 / max of V over the box corners (a sampled estimate of s*);
  after each verification: 'round R/ROUNDS, level try T/TRIES: start-set target G of the box, level rho L:
    VERDICTS; proven s* S'.  Within a round the level rho of the sublevel claim is bisected with the
    verifier: the first try is the largest level <= 1 at which 100,000 sampled points of S show no
    violation; a verified level is raised halfway towards the lowest refuted one, a refuted one lowered
    below its counterexample's V (halfway down to the last verified level), until the two are within 2%
    or --level-tries verifications are spent.  The best verified certificate (largest proven s*) is
    written to --out; its metadata counts round and attempt from 0."""


def build_parser() -> argparse.ArgumentParser:
    """The command line: one flag per ``StartSetConfig`` field, with its help and its default."""
    parser = argparse.ArgumentParser(prog="python -m trainer.start_set", description=__doc__.split("\n")[0],
                                     epilog=PROGRESS_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in fields(StartSetConfig):
        flag = "--" + f.name.replace("_", "-")
        shown = " ".join(f"{v:g}" for v in f.default) if isinstance(f.default, tuple) else f"{f.default:g}"
        extra = {"type": float, "nargs": len(f.default), "metavar": f.metadata["metavar"]} \
            if isinstance(f.default, tuple) else {"type": type(f.default)}
        parser.add_argument(flag, default=f.default, help=f"{f.metadata['help']} (default: {shown})", **extra)
    parser.add_argument("--box", choices=["paper"], default="paper",
                        help="the region: the paper's box, (2 m, 5 m/s) for vehicle 1 and (2 m, 2 m/s) for the "
                             "followers (the only one; default: paper)")
    parser.add_argument("--out", type=Path, required=True,
                        help="the certificate file to write (required; its folder is created if missing, before "
                             "any training)")
    return parser


def prepare_out(out: Path) -> str | None:
    """Why the certificate cannot be written to ``out`` (None: it can), found before any training: its folder
    is created where missing and a probe file written and removed."""
    if out.is_dir():
        return f"--out {out} is a folder; give the certificate's file name, e.g. {out / 'start.json'}"
    probe = out.parent / f".{out.name}.write-probe"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return f"--out {out}: cannot write to {out.parent}: {exc.strerror or exc}"
    return None


def main(argv: list[str] | None = None) -> int:
    """The command line (flags derived from ``StartSetConfig``); exit 0 with a verified certificate written,
    1 without one, 2 for bad input (a one-line error before any training)."""
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in vars(args).items() if k not in ("box", "out")}
    config = StartSetConfig(**values)
    problem = config_error(config) or prepare_out(args.out)
    if problem is not None:
        print(f"python -m trainer.start_set: error: {problem}", file=sys.stderr)
        return 2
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
