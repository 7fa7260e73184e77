"""The learned controller of a ``lyapcert/v1`` certificate, run on every vehicle with its clamp.

One batched ``CompiledNetwork`` call per time step covers all vehicles of all trials.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from platoon.controllers.base import FeedbackController, Setup
from verifier.certificate import (
    Activation,
    CertificateError,
    ControllerNetwork,
    Layer,
    OutputBounds,
    PlatoonSystem,
    load_certificate,
)
from verifier.problem import CompiledNetwork

log = logging.getLogger(__name__)


class NeuralController(FeedbackController):
    """``u_i = clamp(pi(x_i))`` [m/s^2] for a network with 2 inputs (x_i, eq. 2) and 1 output."""

    def __init__(self, net: ControllerNetwork, name: str = "neural", certified_dt: float | None = None):
        super().__init__()
        self.certified_dt = certified_dt
        if net.in_features != 2 or net.out_features != 1:
            raise CertificateError([(
                "controller",
                f"a platoon controller maps x_i (2 inputs) to u_i (1 output); this one has "
                f"{net.in_features} inputs and {net.out_features} outputs",
            )])
        self.net = net
        self._compiled = CompiledNetwork.from_model(net)
        self.name = name

    @classmethod
    def from_certificate(cls, path: str | Path, name: str = "neural") -> NeuralController:
        """Load the certificate at ``path``; raises ``CertificateError`` with a one-line message."""
        cert = load_certificate(path)
        if not isinstance(cert.system, PlatoonSystem):
            raise CertificateError([("system.kind", f"{path} certifies a {cert.system.kind!r} system, "
                                                    "not a platoon")])
        return cls(cert.controller, name=name, certified_dt=cert.system.dt)

    def reset(self, setup: Setup) -> None:
        super().reset(setup)
        if self.certified_dt is not None and abs(self.certified_dt - setup.scenario.dt) > 1e-12:
            log.warning("%s: certificate is for dt = %g s, the scenario steps dt = %g s",
                        self.name, self.certified_dt, setup.scenario.dt)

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
