"""Storage built from the controller's impulse response (issue 23): a separable certificate at the
string-stability ceiling ``q*`` (``verifier.claims.string_ceiling``).

For a linear controller ``u = K z`` whose clamp is inactive on the followers' box, with ``F = A - B K``,
``A = [[1, dt], [0, 1]]``, ``B = (0, dt)``, ``s_k(z) = K F^k z`` (so ``s_k(F z + B v) = s_{k+1}(z) + t_k v``,
``t_k = K F^k B``) and F's real modes (left eigenvectors ``w_j``, right ``r_j``, ``w_j . r_j = 1``,
eigenvalues ``l_j``), take ``1 / mu = 1 - eps2 - slack`` and

    W(z) = beta sum_{k<M} mu^k |s_k(z)| + sum_j tau_j |w_j . z|,
    tau_j = beta |K r_j| (mu |l_j|)^M / (1 - mu |l_j|),
    alpha = beta [sum_{k<M} mu^k |t_k| + sum_j |K r_j| |w_j . B| (mu |l_j|)^M / (1 - mu |l_j|)].

The triangle inequality term by term (and ``|s_M(z)| <= sum_j |K r_j| |l_j|^M |w_j . z|`` for the tail)
gives the identity

    W(F z + B v) <= (1 / mu) (W(z) - beta |K z|) + alpha |v|          (all z, v)

so with ``h(z) = alpha |K z| + sigma ||z||_1`` the pair condition of ``verifier.strategies.compositional.milps``
(``W(z') - (1 - eps2) W(z) <= h(y) - q h(z)``, ``z' = F z + B K y``; a clamped predecessor only shrinks
``|v|``) holds for ``q <= decay = beta / (mu alpha)``, which tends to ``q*`` as M grows.  ``slack`` and
``sigma = slack * w_min / 2`` (``W(z) >= w_min ||z||_1``) make it strict: the pair value is at most
``-(slack / 2) W(z) - sigma ||y||_1``, so float64 round-off at ``K y = 0`` or ``z = 0`` (where the bare
construction holds with equality) is never taken for a violation.  Every term is ``|linear|``: W and h
are ``||T z||_1`` for row stacks ``T``, bias-free networks of the ``lyapcert/v1`` separable format.

The decay is then searched by the verifier itself: bisection on q with the compositional proof of the
N-vehicle certificate (``verifier.verify_certificate``), weights ``c_1 = 1``, ``c_2 = q_1`` (vehicle 1's
pair decay, searched by its pair MILP when vehicle 1's box differs), ``c_{i+1} = q c_i``.
``python -m trainer.impulse_storage`` writes one; ``python -m trainer --lyapunov-form separable --storage
impulse`` starts the separable trainer from it (``trainer.forms.separable_form``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trainer.separable import box_from_flags, certified_decay, linear_controller, separable_doc
from verifier.claims.string_ceiling import loop_matrices, q_star, rate, start_allowances
from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json
from verifier.model.known_cases import l1_lyapunov_layers
from verifier.options import VerifyOptions
from verifier.results import VerificationReport
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)

DEFAULT_TERMS = 10
"""M, the impulse-response terms summed exactly (the issue: M = 10 is enough)."""
DEFAULT_SLACK = 2e-5
"""The construction's extra rate (its eps2 is the claim's plus this): makes every pair strict."""


@dataclass(frozen=True)
class ImpulseStorage:
    """W(z) = ||T_w z||_1 (``T_w`` (M + modes, 2)) and h(z) = ||T_h z||_1 (``T_h`` (3, 2): ``alpha K``,
    ``sigma e_1``, ``sigma e_2``); z is (spacing error [m], speed error [m/s]), W and h in the same units.
    ``decay``: the q the identity proves for every pair whose follower's clamp is inactive; ``mu``: the
    construction's rate (``1 / (1 - eps2 - slack)``); ``w_min``: ``W(z) >= w_min ||z||_1``."""

    T_w: np.ndarray
    T_h: np.ndarray
    beta: float
    alpha: float
    sigma: float
    mu: float
    terms: int
    decay: float
    w_min: float

    def w(self, Z: np.ndarray) -> np.ndarray:
        """W at the rows of ``Z`` (n, 2) -> (n,)."""
        return np.abs(Z @ self.T_w.T).sum(axis=1)

    def h(self, Z: np.ndarray) -> np.ndarray:
        """h at the rows of ``Z`` (n, 2) -> (n,)."""
        return np.abs(Z @ self.T_h.T).sum(axis=1)


def real_modes(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(l (2,), R (2, 2) right eigenvectors as columns, Wl (2, 2) left ones as rows, Wl @ R = I)`` of a
    2x2 ``F`` with distinct real eigenvalues; ValueError otherwise (the tail needs real modes)."""
    tr, det = float(np.trace(F)), float(np.linalg.det(F))
    disc = tr * tr - 4.0 * det
    if not disc > 1e-12 * max(1.0, tr * tr):
        raise ValueError("the impulse storage needs F = A - B K with distinct real eigenvalues "
                         f"(discriminant {disc:.3g}); choose other gains")
    lam, R = np.linalg.eig(F)
    lam, R = lam.real, R.real
    return lam, R, np.linalg.inv(R)


def impulse_storage(k: tuple[float, float] | np.ndarray, dt: float, eps2: float, terms: int = DEFAULT_TERMS,
                    slack: float = DEFAULT_SLACK, beta: float = 1.0) -> ImpulseStorage:
    """The module doc's W and h for ``u = K z`` (gains in 1/s^2, 1/s), dt [s], the claim's eps2, M = ``terms``.
    ValueError when F has no distinct real modes or ``mu |l_j| >= 1`` (no storage decays at that rate)."""
    if terms < 1:
        raise ValueError(f"terms must be at least 1, got {terms}")
    K = np.asarray(k, dtype=np.float64).reshape(2)
    _, B, F = loop_matrices(K, dt)
    mu = rate(eps2 + slack)
    lam, R, Wl = real_modes(F)
    g = mu * np.abs(lam)
    if np.any(g >= 1.0):
        raise ValueError(f"mu |l_j| = {g.max():.6f} >= 1: the closed loop decays slower than 1 - eps2 - slack")
    rows, t_sum, Fk = [], 0.0, np.eye(2)
    for j in range(terms):
        rows.append(beta * mu**j * (K @ Fk))
        t_sum += mu**j * abs(float(K @ Fk @ B))
        Fk = F @ Fk
    kr = np.abs(K @ R)  # |K r_j|
    geo = g**terms / (1.0 - g)
    tau = beta * kr * geo
    rows += [tau[j] * Wl[j] for j in range(2)]
    alpha = beta * (t_sum + float(np.sum(kr * np.abs(Wl @ B) * geo)))
    T_w = np.vstack(rows)
    w_min = 1.0 / float(np.abs(np.linalg.pinv(T_w)).sum(axis=0).max())  # ||z||_1 <= ||T^+||_1 ||T z||_1
    sigma = 0.5 * slack * w_min
    T_h = np.vstack([alpha * K, sigma * np.eye(2)])
    return ImpulseStorage(T_w, T_h, beta, alpha, sigma, mu, terms, beta / (mu * alpha), w_min)


def clamp_inactive(k: tuple[float, float] | np.ndarray, half_widths: np.ndarray, u_max: float | None) -> bool:
    """``|K z| <= u_max`` on ``|z| <= half_widths`` (2,) (u_max None: no clamp)."""
    return u_max is None or float(np.abs(np.asarray(k, dtype=np.float64)) @ np.abs(half_widths)) <= u_max


def storage_layers(store: ImpulseStorage, slope: float) -> tuple[list[dict], list[dict]]:
    """W and h as bias-free one-hidden-layer networks (``[T; -T]`` hidden, ``1 / (1 - a)`` out)."""
    return l1_lyapunov_layers(store.T_w, slope), l1_lyapunov_layers(store.T_h, slope)


def weights(vehicles: int, lead_decay: float, decay: float) -> np.ndarray:
    """``c_1 = 1``, ``c_2 = lead_decay``, ``c_{i+1} = decay c_i`` (N,)."""
    c = np.ones(vehicles)
    for i in range(1, vehicles):
        c[i] = c[i - 1] * (lead_decay if i == 1 else decay)
    return c


@dataclass(frozen=True)
class CeilingCertificate:
    """The result of ``build``: the document, its verifier report, the decays and the ceiling."""

    doc: dict
    report: VerificationReport
    lead_decay: float
    decay: float
    construction_decay: float
    q_star: float
    bisection: list[tuple[float, bool]]


def _doc(vehicles: int, w_layers: list[dict], h_layers: list[dict], controller: dict,
         box: tuple[list[float], list[float]], eps2: float, store: ImpulseStorage, lead: float, q: float,
         dt: float, eps1_margin: float) -> dict:
    """The N-vehicle document at decays (lead, q), eps1 = ``eps1_margin w_min min_i c_i`` (W >= w_min ||z||_1)."""
    c = weights(vehicles, lead, q)
    return separable_doc(vehicles, w_layers, h_layers, c, controller, box, eps1_margin * store.w_min * float(c.min()),
                         eps2, dt=dt)


def build(vehicles: int, k: tuple[float, float], clamp: float | None, box: tuple[list[float], list[float]],
          eps2: float, terms: int = DEFAULT_TERMS, slack: float = DEFAULT_SLACK, steps: int = 4,
          dt: float = 0.1, options: VerifyOptions | None = None, eps1_margin: float = 0.5) -> CeilingCertificate:
    """The impulse-storage certificate for ``vehicles`` on ``box`` (vehicle 1's then the followers' (lower,
    upper) of 4, as ``trainer.separable.region``), the decay searched by the verifier: first the
    construction's decay (must verify), then ``steps`` bisection steps on ``[decay, q*]`` with the whole
    compositional proof (``verify_certificate``); the largest verified q is kept.  Vehicle 1's decay: the
    same q when its box is the followers', else the largest its pair MILP proves (``certified_decay``)."""
    options = options or VerifyOptions()
    lo1, hi1 = np.asarray(box[0][:2]), np.asarray(box[1][:2])
    lo, hi = np.asarray(box[0][2:]), np.asarray(box[1][2:])
    if not clamp_inactive(k, np.maximum(-lo, hi), clamp):
        log.warning("the clamp is active on the followers' box: the construction's decay is not guaranteed")
    store = impulse_storage(k, dt, eps2, terms, slack)
    qs = q_star(k, dt, eps2)
    w_layers, h_layers = storage_layers(store, 0.0)
    ctrl = linear_controller(k, clamp)
    same = bool(np.array_equal(lo1, lo) and np.array_equal(hi1, hi))

    def doc(lead: float | None, q: float) -> dict:
        return _doc(vehicles, w_layers, h_layers, ctrl, box, eps2, store, q if lead is None else lead, q, dt,
                    eps1_margin)

    lead: float | None = None
    if not same and vehicles > 1:
        probe = SeparableProblem.from_certificate(Certificate.model_validate(doc(store.decay, store.decay)))
        part = next(p for p in probe.parts if p.kind == "pair" and 1 in p.vehicles)
        lead = certified_decay(probe, part, options)
        log.info("vehicle 1's pair: certified decay %.5f", lead)
    history: list[tuple[float, bool]] = []
    best: tuple[float, VerificationReport, dict] | None = None
    q_lo, q_hi = store.decay, qs
    for step in range(steps + 1):
        q = q_lo if step == 0 else 0.5 * (q_lo + q_hi)
        d = doc(lead, q)
        started = time.perf_counter()
        report = verify_certificate(Certificate.model_validate(d), options)
        history.append((q, report.verified))
        log.info("q = %.6f: %s (%.1f s)", q, "verified" if report.verified else "not verified",
                 time.perf_counter() - started)
        if report.verified:
            best, q_lo = (q, report, d), q
        elif step == 0:
            raise RuntimeError(f"the construction's decay {q:.6f} was not verified: "
                               + "; ".join(f"{n}: {r.status} {r.message[:200]}" for n, r in report.conditions.items()))
        else:
            q_hi = q
    assert best is not None
    q, report, d = best
    return CeilingCertificate(d, report, q if lead is None else lead, q, store.decay, qs, history)


def paper_box_scaled(scale: float) -> tuple[list[float], list[float]]:
    """The paper's box (vehicle 1: 2 m, 5 m/s; others: 2 m, 2 m/s) times ``scale``."""
    return box_from_flags("paper", scale)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trainer.impulse_storage", description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=100)
    p.add_argument("--gains", type=float, nargs=2, default=(1.2, 8.0), metavar=("KP", "KV"),
                   help="u = KP e_p + KV e_v (1/s^2, 1/s)")
    p.add_argument("--clamp", type=float, default=5.0, help="|u| <= clamp [m/s^2]")
    p.add_argument("--box", default="0.5", help="'paper' or a half-width for every vehicle (m and m/s)")
    p.add_argument("--box-scale", type=float, default=None, metavar="S",
                   help="the paper's box times S (overrides --box)")
    p.add_argument("--eps2", type=float, default=0.005)
    p.add_argument("--terms", type=int, default=DEFAULT_TERMS, help="M, impulse-response terms in W")
    p.add_argument("--slack", type=float, default=DEFAULT_SLACK, help="the construction's extra rate")
    p.add_argument("--steps", type=int, default=4, help="bisection steps on q above the construction's")
    p.add_argument("--threads", type=int, default=1, help="HiGHS threads")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    box = box_from_flags(args.box, args.box_scale)
    started = time.perf_counter()
    res = build(args.vehicles, tuple(args.gains), args.clamp, box, args.eps2, args.terms, args.slack, args.steps,
                options=VerifyOptions.of(threads=args.threads))
    wall = time.perf_counter() - started
    doc = res.doc
    roa = res.report.region_of_attraction
    c = np.asarray(doc["lyapunov"]["weights"])
    figures: dict = {}
    if roa is not None:
        lower, upper = np.asarray(doc["region"]["lower"]), np.asarray(doc["region"]["upper"])
        half = np.minimum(-lower, upper).reshape(-1, 2)
        W = CompiledNetwork.from_model(Certificate.model_validate(doc).lyapunov.network)
        allow = start_allowances(roa.rho, c, W, half)
        figures = {"rho": roa.rho, "allowance_vehicle_1": [allow[0].metres, allow[0].mps],
                   "allowance_vehicle_N": [allow[-1].metres, allow[-1].mps]}
    doc["metadata"] = {"separable": {
        "command": "python -m trainer.impulse_storage " + " ".join(sys.argv[1:] if argv is None else argv),
        "storage": "impulse", "terms": args.terms, "slack": args.slack, "gains": list(args.gains),
        "q_star": res.q_star, "construction_decay": res.construction_decay,
        "certified_decays": {"1": res.lead_decay, "2..N": res.decay},
        "level_ratio": float(c[-1] / c[0]), "bisection": [[q, ok] for q, ok in res.bisection],
        "wall_time_s": wall, **figures,
    }, "verified": res.report.verified}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(certificate_to_json(Certificate.model_validate(doc)) + "\n")
    log.info("q* = %.5f, q = %.5f (lead %.5f), level ratio %.3g; wrote %s (%.1f s)%s", res.q_star, res.decay,
             res.lead_decay, c[-1] / c[0], args.out, wall, "" if not figures else " " + json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
