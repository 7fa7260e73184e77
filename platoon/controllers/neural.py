"""The learned controller of a ``lyapcert/v1`` certificate, run on every vehicle with its clamp.

One batched ``CompiledNetwork`` call per time step covers all vehicles of all trials.  The
certificate's claim (N, dt, the box) travels with the controller as a ``CertifiedClaim`` so that an
evaluation can say how much of a run the claim covers (``platoon.metrics.claim_coverage``).
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from platoon.controllers.base import ControllerSource, FeedbackController, Setup
from verifier.compiled.affinity import Affinity, measure
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import Activation, ControllerNetwork, Layer, OutputBounds, PlatoonSystem
from verifier.model.certificate_io import CertificateError, load_certificate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CertifiedClaim:
    """What a platoon certificate claims: stability of ``vehicles`` (N_c) vehicles stepped with ``dt`` [s]
    on the box ``lower <= x <= upper``, here split per vehicle: ``lower``, ``upper`` (N_c, 2) [m, m/s]
    (vehicle i's spacing and velocity error, eq. 2).  ``verified``: the certificate's
    ``metadata.verified`` (``None`` when it does not say).
    """

    vehicles: int
    dt: float
    lower: np.ndarray
    upper: np.ndarray
    verified: bool | None = None

    def vehicle_box(self, vehicles: int) -> tuple[np.ndarray, np.ndarray]:
        """The box of each of ``vehicles`` vehicles: two (vehicles, 2) arrays [m, m/s].

        Vehicles beyond N_c, which the claim does not cover, are given vehicle N_c's box as a stand-in.
        """
        idx = np.minimum(np.arange(vehicles), self.vehicles - 1)
        return self.lower[idx], self.upper[idx]


class NeuralController(FeedbackController):
    """``u_i = clamp(pi(x_i))`` [m/s^2] for a network with 2 inputs (x_i, eq. 2) and 1 output.

    ``claim``: the certificate's claim, if the network came from one; ``source``: where it came from.
    """

    def __init__(self, net: ControllerNetwork, name: str = "neural", claim: CertifiedClaim | None = None,
                 source: ControllerSource | None = None):
        super().__init__()
        self.claim = claim
        self._source = source or ControllerSource(spec="neural", description="a leaky-ReLU controller network")
        if net.in_features != 2 or net.out_features != 1:
            raise CertificateError([(
                "controller",
                f"a platoon controller maps x_i (2 inputs) to u_i (1 output); this one has "
                f"{net.in_features} inputs and {net.out_features} outputs",
            )])
        self.net = net
        self._affinity: Affinity | None = None
        self._compiled = CompiledNetwork.from_model(net)
        self.name = name

    @classmethod
    def from_certificate(cls, path: str | Path, name: str = "neural") -> NeuralController:
        """Load the certificate at ``path``; raises ``CertificateError`` with a one-line message."""
        cert = load_certificate(path)
        if not isinstance(cert.system, PlatoonSystem):
            raise CertificateError([("system.kind", f"{path} certifies a {cert.system.kind!r} system, "
                                                    "not a platoon")])
        lower, upper = cert.region.arrays()
        verified = (cert.metadata or {}).get("verified")
        claim = CertifiedClaim(vehicles=cert.system.vehicles, dt=cert.system.dt, lower=lower.reshape(-1, 2),
                               upper=upper.reshape(-1, 2), verified=verified if isinstance(verified, bool) else None)
        net = cert.controller
        widths = "-".join(str(len(layer.weight)) for layer in net.layers[:-1])
        clamp = "" if net.output_bounds is None else (
            f", clamp [{net.output_bounds.lower[0]:g}, {net.output_bounds.upper[0]:g}] m/s^2")
        source = ControllerSource(
            spec=f"neural:{path}", path=str(path), sha256=hashlib.sha256(Path(path).read_bytes()).hexdigest(),
            description=f"certificate for N = {claim.vehicles}, dt = {claim.dt:g} s, hidden {widths or 'none'}"
            f"{clamp}; metadata.verified = {claim.verified}")
        return cls(net, name=name, claim=claim, source=source)

    @property
    def source(self) -> ControllerSource:
        return self._source

    @property
    def affinity(self) -> Affinity | None:
        """How far the controller is from an affine law on its certificate's box (the hull of the vehicles'
        boxes; ``verifier.compiled.affinity``), None without a certificate.  Measured once, on first use."""
        if self.claim is None:
            return None
        if self._affinity is None:
            self._affinity = measure(self._compiled, self.claim.lower.min(axis=0), self.claim.upper.max(axis=0))
        return self._affinity

    @property
    def form(self) -> str | None:
        """The table's form cell: ``affine``, ``affine, clamped`` or ``nonlinear, D m/s^2`` (D: the largest
        deviation from the best affine fit on the box); None without a certificate."""
        a = self.affinity
        if a is None:
            return None
        return a.kind if a.kind != "nonlinear" else f"nonlinear, {a.max_deviation:.2g} m/s^2"

    def reset(self, setup: Setup) -> None:
        super().reset(setup)
        if self.claim is not None and abs(self.claim.dt - setup.scenario.dt) > 1e-12:
            log.warning("%s: certificate is for dt = %g s, the scenario steps dt = %g s",
                        self.name, self.claim.dt, setup.scenario.dt)

    def accel(self, x: np.ndarray) -> np.ndarray:
        return self._compiled(x.reshape(-1, 2)).reshape(x.shape[:-1])


def linear_feedback_network(
    gains: tuple[float, float], negative_slope: float = 0.1, bound: float | None = None
) -> ControllerNetwork:
    """A leaky-ReLU network equal to ``u = k^T x`` (clamped to ``[-bound, bound]`` m/s^2 if given).

    With ``sigma(z) = max(a z, z)``, ``sigma(z) - sigma(-z) = (1 + a) z`` for every z, so the hidden layer
    ``(k^T x, -k^T x)`` followed by the output weights ``(1, -1) / (1 + a)`` reproduces k^T x exactly.
    """
    k = [float(g) for g in gains]
    c = 1.0 / (1.0 + negative_slope)
    return ControllerNetwork(
        activation=Activation(kind="leaky_relu", negative_slope=negative_slope),
        layers=[Layer(weight=[k, [-g for g in k]]), Layer(weight=[[c, -c]])],
        output_bounds=None if bound is None else OutputBounds(lower=[-bound], upper=[bound]),
    )
