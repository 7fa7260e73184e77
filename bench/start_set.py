"""The start set in pictures and in simulation (issue 22).

``python bench/start_set.py figure CERT --out PNG [--dims I J]``: the box, the certified set
``{x in box : V(x) <= rho}`` (or ``{V <= rho}`` under the box claim), the start box ``s* box`` and simulated
trajectories from its corners and random points, on the 2-D slice of coordinates I, J (the others 0).

``python bench/start_set.py limit CERT``: how far the physics allows: the largest s (bisection) from which no
trajectory (600 steps of the certificate's closed loop in float64) from the corners of ``s * box`` and 300
seeded random points of it leaves the box, and the largest excursion (in units of the box) at a few s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from verifier.compiled.problem import Problem
from verifier.model.certificate_io import load_certificate
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate

STEPS = 600
RANDOM_STARTS = 300


def starts(problem: Problem, s: float, seed: int = 0) -> np.ndarray:
    """The corners of ``s * box`` and ``RANDOM_STARTS`` seeded uniform points of it: shape ``(2^n + 300, n)``."""
    n = problem.state_dim
    corners = np.array(np.meshgrid(*[[0, 1]] * n)).reshape(n, -1).T
    lo, hi = s * problem.lower, s * problem.upper
    X = lo + corners * (hi - lo)
    return np.vstack([X, np.random.default_rng(seed).uniform(lo, hi, size=(RANDOM_STARTS, n))])


def excursion(problem: Problem, X: np.ndarray, steps: int = STEPS) -> float:
    """The largest ``|x_j| / bound_j`` along the trajectories from the rows of ``X`` (1: the box's boundary)."""
    half = np.maximum(np.abs(problem.lower), np.abs(problem.upper))
    worst = 0.0
    for _ in range(steps + 1):
        worst = max(worst, float((np.abs(X) / half).max()))
        X = problem.f(X)
    return worst


def physical_limit(problem: Problem, steps: int = 12) -> float:
    """The largest s (to 2^-steps) whose starts (``starts``) never leave the box in simulation."""
    lo, hi = 0.0, 1.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excursion(problem, starts(problem, mid)) <= 1.0 else (lo, mid)
    return lo


def figure(cert_path: Path, out: Path, dims: tuple[int, int]) -> None:
    """Draw the slice (module doc) into ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cert = load_certificate(cert_path)
    problem = Problem.from_certificate(cert)
    report = verify_certificate(cert, VerifyOptions.of(workers=1))
    roa = report.region_of_attraction
    if roa is None or roa.start_scale is None:
        raise SystemExit(f"{cert_path}: not verified, no certified set to draw")
    i, j = dims
    n = problem.state_dim
    g = 301
    a = np.linspace(problem.lower[i], problem.upper[i], g)
    b = np.linspace(problem.lower[j], problem.upper[j], g)
    A, B = np.meshgrid(a, b)
    X = np.zeros((g * g, n))
    X[:, i], X[:, j] = A.ravel(), B.ravel()
    values = problem.V(X).reshape(g, g)
    names = [f"{'spacing' if k % 2 == 0 else 'velocity'} error {k // 2 + 1} [{'m' if k % 2 == 0 else 'm/s'}]"
             for k in range(n)]
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    ax.contourf(A, B, (values <= roa.rho).astype(float), levels=[0.5, 1.5], colors=["#9ecae1"], alpha=0.8)
    ax.contour(A, B, values, levels=[roa.rho], colors=["#3182bd"], linewidths=1.2)
    box = np.array([[problem.lower[i], problem.lower[j]], [problem.upper[i], problem.lower[j]],
                    [problem.upper[i], problem.upper[j]], [problem.lower[i], problem.upper[j]]])
    ax.plot(*np.vstack([box, box[:1]]).T, "k-", lw=1.5, label="box")
    s = roa.start_scale
    ax.plot(*(s * np.vstack([box, box[:1]])).T, "r-", lw=1.5, label=f"start box s* = {s:.3f}")
    X0 = np.zeros((4 + 12, n))
    X0[:4, i], X0[:4, j] = s * box[:, 0], s * box[:, 1]
    rng = np.random.default_rng(0)
    X0[4:, i] = s * rng.uniform(problem.lower[i], problem.upper[i], 12)
    X0[4:, j] = s * rng.uniform(problem.lower[j], problem.upper[j], 12)
    traj = [X0]
    for _ in range(STEPS):
        traj.append(problem.f(traj[-1]))
    T = np.stack(traj)
    for k in range(len(X0)):
        ax.plot(T[:, k, i], T[:, k, j], "-", color="#636363", lw=0.7)
    ax.plot(X0[:, i], X0[:, j], "o", color="#de2d26", ms=3)
    ax.plot([], [], "s", color="#9ecae1", label="certified set {x in box : V(x) <= rho}")
    ax.plot([], [], "-", color="#636363", label=f"simulated trajectories ({STEPS} steps)")
    ax.set_xlabel(names[i])
    ax.set_ylabel(names[j])
    others = "" if n == 2 else " (the other errors 0)"
    ax.set_title(f"{cert_path.name}: N = {n // 2}, slice of coordinates {i}, {j}{others}", fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    fig = sub.add_parser("figure")
    fig.add_argument("certificate", type=Path)
    fig.add_argument("--out", type=Path, required=True)
    fig.add_argument("--dims", type=int, nargs=2, default=(0, 1))
    lim = sub.add_parser("limit")
    lim.add_argument("certificate", type=Path)
    args = parser.parse_args(argv)
    if args.command == "figure":
        figure(args.certificate, args.out, tuple(args.dims))
        return 0
    problem = Problem.from_certificate(load_certificate(args.certificate))
    table = {f"{s:.2f}": round(excursion(problem, starts(problem, s)), 3) for s in (0.3, 0.4, 0.5, 0.6)}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    print(json.dumps({"certificate": str(args.certificate), "physical_limit_s": physical_limit(problem),
                      "excursion_at_s": table, "commit": commit}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
