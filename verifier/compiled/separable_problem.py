"""A separable certificate compiled once: W, h and pi as arrays, the boxes, weights, parts and units.

``V(x) = sum_i c_i W(x_i)`` for an N-vehicle platoon (``verifier.model.certificate.SeparableLyapunov``).  Every
compositional MILP, the attack on the whole platoon and every float64 re-check read this object, never
the pydantic model (``from_certificate`` is the one place that does).  Its float64 evaluations
(``verifier.compiled.separable_eval``) cost O(N) per state: nothing expands V into one dense network except
``monolithic`` (the slice MILPs of a counterexample search) and ``expand`` (``--strategy monolithic``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from verifier.compiled.linear import platoon_matrices
from verifier.compiled.problem import CompiledNetwork, Problem, separable_network
from verifier.compiled.separable_eval import SeparableEvaluations
from verifier.compiled.separable_parts import Part, box_key, plan_parts, planned
from verifier.compiled.separable_units import (
    PartUnits,
    function_scale,
    normalised_networks,
    units_of,
    v_scale_of,
    x_scale_of,
)
from verifier.model.certificate import Certificate, Layer, Network, PlatoonSystem, SeparableLyapunov

log = logging.getLogger(__name__)

Box = tuple[np.ndarray, np.ndarray]
BoxUnits = tuple[PartUnits, "SeparableProblem"]
"""Units and the problem in them (``SeparableProblem.in_units``)."""


@dataclass(frozen=True)
class SeparableProblem(SeparableEvaluations):
    """A separable certificate as arrays.

    ``W``, ``h``: bias-free scalar networks R^2 -> R; ``controller``: pi with its clamp; ``weights``: c_i,
    shape (N,); ``lower``/``upper``: the region, shape (2N,); ``dt`` [s]; ``eps1``, ``eps2``: the claim.
    ``lyapunov`` is W (what ``verifier.claims.proven`` asks of V: ``has_bias``) and ``inputs`` the coordinates
    each controller copy reads (what ``verifier.encoding.splitting.homogeneous_scale`` asks of a problem).

    Planned once by ``from_certificate`` (``verifier.compiled.separable_units``, ``verifier.compiled.separable_parts``):
    ``x_scale`` the region's unit, ``v_scale`` V's (the claim's tolerance is relative to it), ``parts``
    the MILPs of the theorem with their units, ``box_problems`` per distinct box (``box_key``) the units
    where its W, resp. its h, is about 1 and the problem in them (the face and s* MILPs).  A problem in
    other units (``normalised``) has no plan.  ``leader_accel_max`` [m/s^2]: the leader's bound a_max of the
    robust claim (``verifier.strategies.compositional.robust``; 0: the leader at constant speed, today's claim).
    """

    W: CompiledNetwork
    h: CompiledNetwork
    controller: CompiledNetwork
    weights: np.ndarray
    dt: float
    lower: np.ndarray
    upper: np.ndarray
    eps1: float
    eps2: float
    x_scale: float = 1.0
    v_scale: float = 1.0
    parts: tuple[Part, ...] = ()
    box_problems: dict[bytes, tuple[BoxUnits, BoxUnits]] = field(default_factory=dict)
    leader_accel_max: float = 0.0

    @classmethod
    def from_certificate(cls, cert: Certificate) -> SeparableProblem:
        """Compile ``cert`` (a separable V on a platoon; else ``ValueError``) and plan its proof."""
        lyap = cert.lyapunov
        if not isinstance(lyap, SeparableLyapunov) or not isinstance(cert.system, PlatoonSystem):
            raise ValueError("the compositional strategy needs a separable V (lyapunov.kind: separable)")
        if cert.system.velocity_disturbance_max:
            raise ValueError("the compositional proof takes the leader's acceleration only (velocity_disturbance_max "
                             f"= {cert.system.velocity_disturbance_max:g} m/s is declared): use --strategy monolithic")
        lower, upper = cert.region.arrays()
        return cls(CompiledNetwork.from_model(lyap.network), CompiledNetwork.from_model(lyap.supply),
                   CompiledNetwork.from_model(cert.controller), np.asarray(lyap.weights, dtype=np.float64),
                   float(cert.system.dt), lower, upper, float(cert.eps1), float(cert.eps2),
                   leader_accel_max=float(cert.system.leader_accel_max or 0.0)).with_plan()

    def with_plan(self) -> SeparableProblem:
        """This problem with its units and parts (class doc)."""
        x_scale = x_scale_of(self.lower, self.upper)
        groups = self.distinct_boxes()
        box_problems = {box_key(b): (
            self.in_units(units_of(x_scale, function_scale(self.W, self.h, [b], with_h=False)), "a box MILP of W"),
            self.in_units(units_of(x_scale, function_scale(self.W, self.h, [b], with_w=False)), "a box MILP of h"))
            for b, _ in groups}
        return replace(self, x_scale=x_scale, v_scale=v_scale_of(self.W, self.weights, self.eps1, groups),
                       parts=plan_parts(self.boxes, self.weights, self.eps1, self.W, self.h, x_scale),
                       box_problems=box_problems)

    def plan(self, part: Part) -> Part:
        """``part`` (say a pair with another decay q, whose units depend on q) with its units planned."""
        return planned(part, self.W, self.h, self.x_scale)

    def normalised(self, units: PartUnits) -> SeparableProblem:
        """This problem in ``units`` (``verifier.compiled.separable_units.normalised_networks``; weights, eps2 and dt
        unchanged), without a plan; itself where ``units`` is the identity.  Raises ``ValueError`` where a
        number does not map back exactly."""
        if units.x_scale == 1.0 and units.w_scale == 1.0:
            return self
        W, h, pi, lower, upper, eps1 = normalised_networks(self.W, self.h, self.controller, self.lower, self.upper,
                                                           self.eps1, units)
        return replace(self, W=W, h=h, controller=pi, lower=lower, upper=upper, eps1=eps1, x_scale=1.0,
                       v_scale=1.0, parts=(), box_problems={})

    def in_units(self, units: PartUnits, what: str) -> tuple[PartUnits, SeparableProblem]:
        """``(units, normalised(units))``, or this problem in its own units (identity) where ``units`` does not
        map back exactly (logged, naming ``what``)."""
        try:
            return units, self.normalised(units)
        except ValueError as exc:
            log.warning("%s: %s solved in the certificate's own units", exc, what)
            return PartUnits(), self

    # ---- the monolithic views (a counterexample's slice MILPs) -------------------------------------

    def monolithic(self) -> Problem:
        """The same claim with V as one network ``R^2N -> R`` (``verifier.compiled.problem.separable_network``)."""
        A, B = platoon_matrices(self.vehicles, self.dt)
        V = separable_network(self.W, self.weights)
        return Problem(V, self.controller, A, B, self.inputs, self.lower, self.upper, self.eps1, self.eps2,
                       f"platoon N={self.vehicles}")

    def vehicle_alone(self, i: int) -> Problem:
        """Vehicle i (0-based) alone: the N = 1 problem with ``V = c_i W`` on its box.  A positivity
        counterexample there, with the others at rest, is one of the platoon's (W(0) = 0)."""
        layers = list(self.W.layers)
        Wm, b = layers[-1]
        layers[-1] = (self.weights[i] * Wm, self.weights[i] * b)
        A, B = platoon_matrices(1, self.dt)
        lo, hi = self.box(i)
        return Problem(replace(self.W, layers=tuple(layers)), self.controller, A, B, (np.array([0, 1]),), lo.copy(),
                       hi.copy(), self.eps1, self.eps2, "platoon N=1")

    # ---- structure ---------------------------------------------------------------------------------

    @property
    def lyapunov(self) -> CompiledNetwork:
        return self.W

    @property
    def inputs(self) -> tuple[np.ndarray, ...]:
        return tuple(np.array([2 * i, 2 * i + 1]) for i in range(self.vehicles))

    @property
    def state_dim(self) -> int:
        return 2 * self.vehicles

    def box(self, i: int) -> Box:
        """Vehicle i's box (0-based i): shapes (2,), (2,)."""
        return self.lower[2 * i: 2 * i + 2], self.upper[2 * i: 2 * i + 2]

    @property
    def boxes(self) -> list[Box]:
        return [self.box(i) for i in range(self.vehicles)]

    def distinct_boxes(self) -> list[tuple[Box, list[int]]]:
        """Each distinct vehicle box with the vehicles (0-based) that have it."""
        groups: dict[bytes, tuple[Box, list[int]]] = {}
        for i, b in enumerate(self.boxes):
            groups.setdefault(box_key(b), (b, []))[1].append(i)
        return list(groups.values())

    @property
    def decay_ratios(self) -> np.ndarray:
        """``q_i = c_{i+1} / c_i`` for i = 1..N, with ``q_N = 0``: shape (N,)."""
        c = self.weights
        return np.append(c[1:] / c[:-1], 0.0)

    @property
    def A2(self) -> np.ndarray:
        return np.array([[1.0, self.dt], [0.0, 1.0]])

    @property
    def B2(self) -> np.ndarray:
        return np.array([0.0, self.dt])


def expand(cert: Certificate) -> Certificate:
    """The same claim with V as one network ``R^2N -> R`` (``verifier.compiled.problem.separable_network``: exact,
    ``V(x) = sum_i c_i W(x_i)``) as a certificate document, h dropped: what ``--strategy monolithic`` proves."""
    lyap = cert.lyapunov
    if not isinstance(lyap, SeparableLyapunov):
        raise ValueError("expand needs a separable V (lyapunov.kind: separable)")
    W = CompiledNetwork.from_model(lyap.network)
    layers = [Layer(weight=Wm.tolist()) for Wm, _ in separable_network(W, np.asarray(lyap.weights)).layers]
    return cert.model_copy(update={"lyapunov": Network(activation=lyap.activation, layers=layers)})
