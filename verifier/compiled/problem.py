"""A certificate compiled once into arrays: the networks, the closed loop, the region and the claim.

``Problem.from_certificate`` reads the ``Certificate`` (the single source of truth for the format) once
(a separable V becomes its exact expansion into one network, ``separable_network``);
everything downstream (encoders, splitting, the region of attraction, the API's limits, the trainer's
sampled check) takes the ``Problem``.  Its plain float64 evaluations are what every solver answer is
re-checked against.  Batches ``X`` have shape ``(batch, n)``; a single point of shape ``(n,)`` is promoted.

The closed loop is ``f(x) = A x + B u(x)``, ``u(x)`` stacking the outputs of ``len(inputs)`` copies of
the controller, copy j seeing ``x[inputs[j]]``.  For a platoon (paper eq. 5) there are N copies, copy i
sees ``x_i = x[2i:2i+2]`` and ``B`` is ``B_bar`` of ``verifier.compiled.linear.platoon_matrices``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from verifier.compiled.disturbance import Disturbance, Safety, from_certificate
from verifier.compiled.linear import platoon_matrices
from verifier.encoding.operators import Clamp, L1Norm, LeakyReLU, interval_affine, network_forward
from verifier.model.certificate import Certificate, ControllerNetwork, Network, PlatoonSystem, SeparableLyapunov
from verifier.options import Condition


def _batch(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    return X[None, :] if X.ndim == 1 else X


FORWARD_CHUNK = 4096
"""Rows per chunk of a large batch in ``CompiledNetwork.raw``."""


@dataclass(frozen=True)
class CompiledNetwork:
    """A network as float64 arrays: ``layers[k] = (W (out, in), b (out,))``, leaky ReLU of slope
    ``negative_slope`` after every layer but the last, and an optional output ``clamp``."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    negative_slope: float
    clamp: Clamp | None = None

    @classmethod
    def from_model(cls, net: Network) -> CompiledNetwork:
        clamp = None
        if isinstance(net, ControllerNetwork) and net.output_bounds is not None:
            clamp = Clamp(np.asarray(net.output_bounds.lower, dtype=np.float64),
                          np.asarray(net.output_bounds.upper, dtype=np.float64))
        return cls(tuple(net.arrays()), net.activation.slope, clamp)

    @property
    def in_features(self) -> int:
        return self.layers[0][0].shape[1]

    @property
    def has_bias(self) -> bool:
        return any(bool(np.any(b != 0.0)) for _, b in self.layers)

    @property
    def hidden_neurons(self) -> int:
        """Activated neurons (all layers but the last)."""
        return sum(W.shape[0] for W, _ in self.layers[:-1])

    def raw(self, X: np.ndarray) -> np.ndarray:
        """``net(X)`` before the clamp: shape ``(batch, out)``.  A batch of more than ``FORWARD_CHUNK`` rows
        runs in chunks of exactly that many (the last one overlapping its predecessor), so that the
        intermediate arrays stay in cache: a region's 20,000 samples at N = 100, 2 million rows of a
        24-neuron W, took 3.6 s in one batch and 0.4 s in chunks, the same values bit for bit."""
        X = _batch(X)
        layers, n = list(self.layers), X.shape[0]
        if n <= FORWARD_CHUNK:
            return network_forward(layers, self.negative_slope, X)
        parts = []
        for i in range(0, n, FORWARD_CHUNK):
            start = min(i, n - FORWARD_CHUNK)
            parts.append(network_forward(layers, self.negative_slope, X[start:start + FORWARD_CHUNK])[i - start:])
        return np.concatenate(parts)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``clamp(net(X))``: shape ``(batch, out)``."""
        Y = self.raw(X)
        return Y if self.clamp is None else self.clamp.forward(Y)

    def interval(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sound bounds of ``clamp(net(x))`` for ``lower <= x <= upper``, by IBP (shapes ``(out,)``)."""
        act = LeakyReLU(self.negative_slope)
        for k, (W, b) in enumerate(self.layers):
            lower, upper = interval_affine(W, b, lower, upper)
            if k < len(self.layers) - 1:
                lower, upper = act.interval(lower, upper)
        return (lower, upper) if self.clamp is None else self.clamp.interval(lower, upper)


def _block_diag(blocks: list[np.ndarray]) -> np.ndarray:
    rows, cols = sum(b.shape[0] for b in blocks), sum(b.shape[1] for b in blocks)
    out = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        out[r: r + b.shape[0], c: c + b.shape[1]] = b
        r, c = r + b.shape[0], c + b.shape[1]
    return out


def separable_network(W: CompiledNetwork, weights: np.ndarray) -> CompiledNetwork:
    """``V(x) = sum_i c_i W(x_i)`` (``weights`` c, shape (N,)) as one bias-free network ``R^2N -> R``
    (exact): block-diagonal copies of W's layers, the last layer ``[c_1 w_L, ..., c_N w_L]``.  The
    monolithic view of a separable V (``--strategy monolithic``, the cross-check);
    ``verifier.strategies.compositional.milps`` proves it without it."""
    N = len(weights)
    mats = [M for M, _ in W.layers]
    layers = [(_block_diag([M] * N), np.zeros(M.shape[0] * N)) for M in mats[:-1]]
    last = np.concatenate([c * mats[-1][0] for c in weights])[None, :]
    layers.append((last, np.zeros(1)))
    return CompiledNetwork(tuple(layers), W.negative_slope)


@dataclass(frozen=True)
class Problem:
    """A compiled certificate.  ``A`` (n, n), ``B`` (n, m_total); ``inputs``: per controller copy the state
    indices it reads; ``lower``/``upper`` (n,): the region; ``eps1``, ``eps2``: the claim (paper eq. 7);
    ``level``: the sublevel claim's rho in V's units (``Certificate.claim``; None: the box claim);
    ``disturbance``/``safety``: the platoon's declared disturbance and safe set (``verifier.compiled.disturbance``);
    ``ultimate``: the claim's ultimate bound ``(level, rate)``, level in V's units (``UltimateBound``; None: none)."""

    lyapunov: CompiledNetwork
    controller: CompiledNetwork
    A: np.ndarray
    B: np.ndarray
    inputs: tuple[np.ndarray, ...]
    lower: np.ndarray
    upper: np.ndarray
    eps1: float
    eps2: float
    system: str
    level: float | None = None
    disturbance: Disturbance | None = None
    safety: Safety | None = None
    ultimate: tuple[float, float] | None = None

    @classmethod
    def from_certificate(cls, cert: Certificate) -> Problem:
        system = cert.system
        if isinstance(system, PlatoonSystem):
            A, B = platoon_matrices(system.vehicles, system.dt)
            inputs = tuple(np.array([2 * i, 2 * i + 1]) for i in range(system.vehicles))
            label = f"platoon N={system.vehicles}"
        else:
            A = np.asarray(system.A, dtype=np.float64)
            B = np.asarray(system.B, dtype=np.float64)
            inputs = (np.arange(A.shape[0]),)
            label = system.kind
        lower, upper = cert.region.arrays()
        lyap = cert.lyapunov
        V = (separable_network(CompiledNetwork.from_model(lyap.network), np.asarray(lyap.weights, dtype=np.float64))
             if isinstance(lyap, SeparableLyapunov) else CompiledNetwork.from_model(lyap))
        level = None if cert.claim is None else float(cert.claim.rho)
        inner = None if cert.claim is None else cert.claim.ultimate
        ultimate = None if inner is None else (float(inner.level), float(inner.rate))
        return cls(V, CompiledNetwork.from_model(cert.controller),
                   A, B, inputs, lower, upper, float(cert.eps1), float(cert.eps2), label, level,
                   *from_certificate(cert), ultimate=ultimate)

    @property
    def state_dim(self) -> int:
        return self.A.shape[0]

    @property
    def copies(self) -> int:
        """Controller copies in the loop (N for an N-vehicle platoon)."""
        return len(self.inputs)

    def hidden_neurons(self) -> tuple[int, int]:
        """Hidden neurons of V and of the controller, the latter once per copy in the loop."""
        return self.lyapunov.hidden_neurons, self.controller.hidden_neurons * self.copies

    def input_weight(self) -> np.ndarray:
        """Per state coordinate, the l1 norm of the first-layer weights that read it (V's and every
        controller copy's): shape ``(n,)``."""
        reads = np.abs(self.lyapunov.layers[0][0]).sum(axis=0)
        W_c = np.abs(self.controller.layers[0][0]).sum(axis=0)
        for idx in self.inputs:
            reads[idx] += W_c
        return reads

    def V(self, X: np.ndarray) -> np.ndarray:
        """``V(X)``: shape ``(batch,)``."""
        return self.lyapunov(X)[:, 0]

    def u(self, X: np.ndarray) -> np.ndarray:
        """The stacked inputs ``u(X)`` of every controller copy: shape ``(batch, m_total)``."""
        X = _batch(X)
        return np.concatenate([self.controller(X[:, idx]) for idx in self.inputs], axis=1)

    def f(self, X: np.ndarray) -> np.ndarray:
        """``f(X) = A X + B u(X)``: shape ``(batch, n)``."""
        X = _batch(X)
        return X @ self.A.T + self.u(X) @ self.B.T

    def f_disturbed(self, X: np.ndarray, D: np.ndarray) -> np.ndarray:
        """``f(X, D) = A X + B u(X) + E D`` (``verifier.compiled.disturbance``; ``D`` shape ``(batch, p)``):
        ``(batch, n)``."""
        F = self.f(X)
        return F if self.disturbance is None else F + self.disturbance.offset(D)

    def positivity_violation(self, X: np.ndarray) -> np.ndarray:
        """``eps1 * ||x||_1 - V(x)`` (paper eq. 7a): shape ``(batch,)``; > 0 means violated."""
        X = _batch(X)
        return self.eps1 * L1Norm.forward(X)[:, 0] - self.V(X)

    def decrease_violation(self, X: np.ndarray) -> np.ndarray:
        """``V(f(x)) - (1 - eps2) V(x)`` (paper eq. 7b): shape ``(batch,)``; > 0 means violated."""
        X = _batch(X)
        return self.V(self.f(X)) - (1.0 - self.eps2) * self.V(X)

    def violation_bound(self, condition: Condition, lower: np.ndarray, upper: np.ndarray) -> float:
        """A sound upper bound on the max violation of ``condition`` over the box, by interval arithmetic
        (cheap and loose: what is known about a sub-problem before its MILP has run)."""
        V_lo = self.lyapunov.interval(lower, upper)[0][0]
        if condition == "positivity":
            return float(self.eps1 * L1Norm.interval(lower, upper)[1][0] - V_lo)
        u = [self.controller.interval(lower[idx], upper[idx]) for idx in self.inputs]
        AB = np.hstack([self.A, self.B])
        n_lo, n_hi = interval_affine(AB, np.zeros(self.state_dim), np.concatenate([lower, *[lo for lo, _ in u]]),
                                     np.concatenate([upper, *[hi for _, hi in u]]))
        return float(self.lyapunov.interval(n_lo, n_hi)[1][0] - (1.0 - self.eps2) * V_lo)

    def violation(self, condition: Condition, X: np.ndarray) -> np.ndarray:
        """The violation of ``condition`` at every row of ``X``: shape ``(batch,)``."""
        return claim_violation(self, condition, X)


def claim_violation(evaluator: Problem | Any, condition: Condition, X: np.ndarray) -> np.ndarray:
    """``evaluator.positivity_violation(X)`` or ``decrease_violation(X)`` by condition (a ``Problem`` or a
    ``verifier.compiled.separable_problem.SeparableProblem``): shape ``(batch,)``."""
    if condition == "positivity":
        return evaluator.positivity_violation(X)
    if condition == "decrease":
        return evaluator.decrease_violation(X)
    raise ValueError(f"unknown condition {condition!r}")
