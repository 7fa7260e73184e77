"""The attack: counterexamples by sampling and projected gradient ascent on the float64 forward pass.

Run before the MILPs (issue 15), as the strongest network verifiers do (alpha-beta-CROWN runs PGD before
its branch and bound): a point found here ends a prove-mode run at once, and in worst mode it is the
MILP's starting solution and cutoff, so branch and bound only has to beat it.  Soundness is untouched:
the attack only ever *proposes* points; every point it returns is re-evaluated in float64 by
``Problem.violation`` (the same function the solver's points are checked with).

The search, all vectorised with numpy (the service image has no torch):

1. ``SAMPLES`` seeded uniform points of the box plus random corners (violations of piecewise-linear
   conditions on a box are often at corners);
2. projected sign-gradient ascent (the l_inf PGD of Madry et al.) from the best ``STARTS`` of them,
   steps ``step * (upper - lower)`` decaying geometrically, projection by clipping to the box; the
   gradients are exact almost everywhere (the networks are piecewise linear) and hand-written below;
3. a coordinate search from the best points: each coordinate moved to its bounds, or by +-half of the
   last step, kept when the float64 violation improves;

repeated with fresh samples until the time budget is spent (prove mode: until a violation > 0).  The
budget is a deadline inside a round as well: PGD's schedule is shortened to the steps that fit and the
coordinate search stops at it (a 200-dimensional N = 100 certificate used to spend 42 s of a 4 s budget in
one round), so where time is short the points found depend on the machine's speed, never their re-check.

``polish`` then (worst mode) searches neighbourhoods of the best point exactly: the condition's MILP on
the box ``x* +- rho (upper - lower)`` (intersected with the region) for growing rho, recentred at every
improvement.  Small boxes have few unstable neurons, so these MILPs solve in milliseconds to a second;
measured on the reference certificates, sampling and PGD alone stop 4% below the worst of t05 (a local
maximum), the neighbourhood MILPs reach it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.encoding.conditions import build_condition
from verifier.options import Condition
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

SAMPLES = 4096
CORNERS = 1024
STARTS = 64
STEPS = 120
STEP0, STEP_END = 0.05, 5e-4
POLISH_RADII = (0.05, 0.1, 0.2, 0.4)  # neighbourhood half-widths, fractions of the box's widths
POLISH_SOLVE_S = 2.0  # time limit of one neighbourhood MILP
POLISH_GAIN = 1e-9  # a neighbourhood's point counts as better if it gains this much (units where V ~ 1)


class _Net:
    """A network's float64 forward pass on a batch with the vector-Jacobian product (piecewise linear)."""

    def __init__(self, net: CompiledNetwork):
        self.layers = net.layers
        self.slope = net.negative_slope
        self.clamp = None if net.clamp is None else (net.clamp.lower, net.clamp.upper)

    def forward(self, X: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """``net(X)`` (clamped, if a clamp is given) for ``X`` of shape ``(b, in)``; returns the output
        ``(b, out)`` and the slopes of every activation (and of the clamp), for ``vjp``."""
        masks = []
        Y = X
        for k, (W, b) in enumerate(self.layers):
            Y = Y @ W.T + b
            if k < len(self.layers) - 1:
                m = np.where(Y >= 0.0, 1.0, self.slope)
                masks.append(m)
                Y = Y * m
        if self.clamp is not None:
            lo, hi = self.clamp
            masks.append(((lo < Y) & (hi > Y)).astype(np.float64))
            Y = np.clip(Y, lo, hi)
        return Y, masks

    def vjp(self, G: np.ndarray, masks: list[np.ndarray]) -> np.ndarray:
        """``G @ d net / d X`` for the cotangent ``G`` of shape ``(b, out)``: shape ``(b, in)``."""
        if self.clamp is not None:
            G = G * masks[-1]
        hidden = masks[: len(self.layers) - 1]
        for k in range(len(self.layers) - 1, -1, -1):
            G = G @ self.layers[k][0]
            if k > 0:
                G = G * hidden[k - 1]
        return G


class Objective:
    """A condition's violation ``L(X)`` (shape ``(b,)``) and its gradient (shape ``(b, n)``) in float64.

    The controller copies run as one batch: ``(b, n)`` states give ``(b * copies, in)`` controller inputs
    (row ``r * copies + j`` is copy j of state r) when every copy sees as many inputs, as in a platoon."""

    def __init__(self, problem: Problem, condition: Condition):
        self.problem, self.condition = problem, condition
        self.V = _Net(problem.lyapunov)
        self.pi = _Net(problem.controller)
        self.A, self.B, self.inputs = problem.A, problem.B, problem.inputs
        self.m = problem.controller.layers[-1][0].shape[0]
        same = len({len(idx) for idx in self.inputs}) == 1
        self.index = np.stack(self.inputs) if same else None  # (copies, in), or None: one copy at a time

    def _controls(self, X: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """The stacked controls ``(b, copies * m)`` and the controller's slopes (rows as in the class doc)."""
        b = X.shape[0]
        if self.index is not None:
            U, mu = self.pi.forward(X[:, self.index].reshape(b * len(self.inputs), -1))
            return U.reshape(b, -1), mu
        copies = len(self.inputs)
        U, mu = self.pi.forward(np.concatenate([X[:, idx] for idx in self.inputs], axis=0))
        return np.concatenate([U[j * b:(j + 1) * b] for j in range(copies)], axis=1), mu

    def _controls_vjp(self, gU: np.ndarray, mu: list[np.ndarray], grad: np.ndarray) -> None:
        """Add ``gU @ d u / d X`` (``gU``: ``(b, copies * m)``) to ``grad`` ``(b, n)`` in place."""
        b, copies = gU.shape[0], len(self.inputs)
        if self.index is not None:
            gX = self.pi.vjp(gU.reshape(b * copies, self.m), mu).reshape(b, copies, -1)
            np.add.at(grad, (slice(None), self.index), gX)
            return
        gXc = self.pi.vjp(np.concatenate([gU[:, j * self.m:(j + 1) * self.m] for j in range(copies)], axis=0), mu)
        for j, idx in enumerate(self.inputs):
            grad[:, idx] += gXc[j * b:(j + 1) * b]

    def values(self, X: np.ndarray) -> np.ndarray:
        """``L(X)`` without the gradient (the fast pass; ``value`` is the reference)."""
        Vx = self.V.forward(X)[0][:, 0]
        if self.condition == "positivity":
            return self.problem.eps1 * np.abs(X).sum(axis=1) - Vx
        Xn = X @ self.A.T + self._controls(X)[0] @ self.B.T
        return self.V.forward(Xn)[0][:, 0] - (1.0 - self.problem.eps2) * Vx

    def value_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = X.shape[0]
        Vx, mx = self.V.forward(X)
        ones = np.ones((b, 1))
        gVx = self.V.vjp(ones, mx)
        if self.condition == "positivity":
            eps1 = self.problem.eps1
            return eps1 * np.abs(X).sum(axis=1) - Vx[:, 0], eps1 * np.sign(X) - gVx
        U, mu = self._controls(X)
        Xn = X @ self.A.T + U @ self.B.T
        Vn, mn = self.V.forward(Xn)
        gVn = self.V.vjp(ones, mn)  # (b, n)
        grad = gVn @ self.A - (1.0 - self.problem.eps2) * gVx
        self._controls_vjp(gVn @ self.B, mu, grad)
        return Vn[:, 0] - (1.0 - self.problem.eps2) * Vx[:, 0], grad

    def value(self, X: np.ndarray) -> np.ndarray:
        """The reference float64 violation (``Problem.violation``), the one every answer is judged by."""
        return self.problem.violation(self.condition, X)


@dataclass(frozen=True)
class AttackResult:
    """The best point found (shape ``(n,)``, in the box; None if nothing was evaluated), its float64
    violation (``Problem.violation``), the number of points evaluated and the seconds spent."""

    point: np.ndarray | None
    violation: float
    evaluations: int
    time_s: float
    first_violation_s: float | None  # seconds to the first point with violation > 0 (None: none found)


def _values(obj: Objective, X: np.ndarray) -> np.ndarray:
    """The objective's fast values of ``X`` (an objective without ``values`` computes its gradient too)."""
    values = getattr(obj, "values", None)
    return values(X) if values is not None else obj.value_and_grad(X)[0]


def _pgd(obj: Objective, X: np.ndarray, lo: np.ndarray, hi: np.ndarray, steps: int,
         deadline: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """Projected sign-gradient ascent from every row of ``X``; returns each start's best point and value.
    The step decays from ``STEP0`` to ``STEP_END`` over ``steps`` steps; past ``deadline``
    (``time.perf_counter()``) no further step is taken."""
    width = hi - lo
    best_x, best_v = X.copy(), np.full(X.shape[0], -np.inf)
    decay = (STEP_END / STEP0) ** (1.0 / max(steps - 1, 1))
    step = STEP0
    for _ in range(steps):
        v, g = obj.value_and_grad(X)
        better = v > best_v
        best_x[better], best_v[better] = X[better], v[better]
        if time.perf_counter() >= deadline:
            return best_x, best_v
        X = np.clip(X + step * width * np.sign(g), lo, hi)
        step *= decay
    v = _values(obj, X)
    better = v > best_v
    best_x[better], best_v[better] = X[better], v[better]
    return best_x, best_v


def _coordinate_search(obj: Objective, X: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                       deadline: float = math.inf) -> np.ndarray:
    """Greedy passes over the coordinates of every row of ``X``: try the two bounds and +-STEP_END of the
    width (the four moves of a coordinate in one batch), keep what improves the violation; stops at
    ``deadline``."""
    b, n = X.shape
    best = _values(obj, X)
    for _ in range(2):
        improved = False
        for k in range(n):
            if time.perf_counter() >= deadline:
                return X
            delta = STEP_END * (hi[k] - lo[k])
            Y = np.tile(X, (4, 1))
            Y[:b, k], Y[b:2 * b, k] = lo[k], hi[k]
            Y[2 * b:, k] = np.clip(Y[2 * b:, k] + np.repeat([delta, -delta], b), lo[k], hi[k])
            v = _values(obj, Y).reshape(4, b)
            move = np.argmax(v, axis=0)
            gain = v[move, np.arange(b)]
            better = gain > best
            if better.any():
                improved = True
                rows = np.flatnonzero(better)
                X[rows], best[rows] = Y[move[rows] * b + rows], gain[rows]
        if not improved:
            break
    return X


def attack(problem: Problem, condition: Condition, lower: np.ndarray, upper: np.ndarray, time_s: float,
           stop_at_violation: bool = False, seed: int = 0, rounds: int | None = None,
           patience: int | None = None, on_improve: Callable[[float], None] | None = None,
           objective: Objective | None = None) -> AttackResult:
    """Search the box ``[lower, upper]`` for the largest violation of ``condition`` within ``time_s``
    seconds (at most ``rounds`` rounds, and no more after ``patience`` rounds in a row that did not improve
    the best).  The budget holds inside a round too: the first round's samples are always evaluated, then
    PGD takes as many steps as the time left allows (its step schedule shortened to fit) and the coordinate
    search stops at the deadline, so a large network (N = 100: a gradient step of 8 to 150 ms) overruns
    ``time_s`` by at most one step.  ``stop_at_violation``: return at the first point with violation > 0
    (prove mode).  The returned violation is the reference float64 value at the returned point.
    ``on_improve(violation)`` is called at every improvement of the best.  ``objective``: the violation and
    its gradient (default ``Objective(problem, condition)``; a separable V brings its own,
    ``verifier.strategies.compositional.separable_attack``)."""
    start = time.perf_counter()
    deadline = start + time_s
    obj = objective if objective is not None else Objective(problem, condition)
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    n = lo.shape[0]
    best_x: np.ndarray | None = None
    best_v = -np.inf
    evaluations = 0
    first: float | None = None
    done = stale = 0

    def offer(X: np.ndarray, v: np.ndarray) -> bool:
        """Keep the best row (re-evaluated by the reference pass); True if it violates."""
        nonlocal best_x, best_v, first
        i = int(np.argmax(v))
        x = X[i].copy()
        ref = float(obj.value(x)[0])
        if ref > best_v:
            best_x, best_v = x, ref
            if on_improve is not None:
                on_improve(ref)
        if first is None and best_v > 0.0:
            first = time.perf_counter() - start
        return best_v > 0.0

    while True:
        before = best_v
        corners = np.where(rng.random((CORNERS, n)) < 0.5, lo, hi)
        X = np.vstack([rng.uniform(lo, hi, size=(SAMPLES, n)), corners])
        v = _values(obj, X)
        evaluations += X.shape[0]
        if offer(X, v) and stop_at_violation:
            break
        top = np.argsort(v)[-STARTS:]
        starts = X[top]
        if best_x is not None:
            starts[0] = best_x
        t_step = time.perf_counter()
        obj.value_and_grad(starts)
        t_step = time.perf_counter() - t_step
        steps = int(min(STEPS, max(1, 0.8 * (deadline - time.perf_counter()) / max(t_step, 1e-6))))
        P, pv = _pgd(obj, starts, lo, hi, steps, deadline)
        evaluations += STARTS * (steps + 1)
        if offer(P, pv) and stop_at_violation:
            break
        keep = np.argsort(pv)[-8:]
        C = _coordinate_search(obj, P[keep], lo, hi, deadline)
        evaluations += 8 * 4 * n * 2
        if offer(C, _values(obj, C)) and stop_at_violation:
            break
        done += 1
        stale = stale + 1 if best_v <= before else 0
        if time.perf_counter() >= deadline or (rounds is not None and done >= rounds):
            break
        if patience is not None and stale >= patience:
            break
    return AttackResult(best_x, best_v, evaluations, time.perf_counter() - start, first)


def polish(problem: Problem, condition: Condition, found: AttackResult, lower: np.ndarray, upper: np.ndarray,
           time_s: float, on_improve: Callable[[float], None] | None = None) -> AttackResult:
    """Improve ``found`` by exact MILPs on neighbourhoods of its point (module doc) for about ``time_s``
    seconds: radii ``POLISH_RADII`` in turn, the same radius again after an improvement, stopping at a
    neighbourhood MILP that runs out of time.  Returns ``found`` itself if nothing better was found; the
    violation is, as always, the reference float64 value at the point."""
    if found.point is None or not time_s > 0.0:
        return found
    start = time.perf_counter()
    x, v = found.point, found.violation
    evaluations = 0
    solver = HighsSolver()
    radii = list(POLISH_RADII)
    while radii:
        left = time_s - (time.perf_counter() - start)
        if left <= 0.0:
            break
        rho = radii[0]
        lo = np.maximum(lower, x - rho * (upper - lower))
        hi = np.minimum(upper, x + rho * (upper - lower))
        built = build_condition(problem, condition, lo, hi, "symbolic")
        result = solver.solve(built.milp, SolveOptions(cutoff=v, start=x, time_limit_s=min(POLISH_SOLVE_S, left)))
        evaluations += 1
        improved = False
        if result.solution is not None:
            p = np.clip(result.solution[: built.n], lo, hi)
            pv = float(problem.violation(condition, p)[0])
            if pv > v + POLISH_GAIN * max(1.0, abs(v)):  # not the same optimum, re-evaluated a hair higher
                x, v, improved = p, pv, True
                if on_improve is not None:
                    on_improve(pv)
        if result.status is SolveStatus.TIME_LIMIT and not improved:
            break
        if not improved:
            radii.pop(0)
    if v <= found.violation:
        return found
    return AttackResult(x, v, found.evaluations + evaluations, found.time_s + time.perf_counter() - start,
                        found.first_violation_s)
