"""Networks <-> ``lyapcert/v1`` certificates, through ``verifier.model.certificate``'s models (one source of truth).

The exported controller has pi(0) = 0 exactly: the offset ``net(0)`` is folded into the last bias (and
re-folded until the float64 forward pass of ``verifier.compiled.problem`` gives 0 at the origin;
``verifier.model.certificate_build.fold_offset``, shared with ``verifier.from_torch`` and the ONNX import).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trainer.model.models import ControllerNet, LeakyMLP, LyapunovNet
from verifier.model.certificate import (
    Activation,
    Certificate,
    ControllerNetwork,
    LinearSystem,
    Network,
    OutputBounds,
    PlatoonSystem,
    Region,
)
from verifier.model.certificate_build import fold_offset, to_layers


def to_certificate(
    V: LyapunovNet,
    pi: ControllerNet,
    vehicles: int,
    dt: float,
    lower: np.ndarray,
    upper: np.ndarray,
    eps1: float,
    eps2: float,
    metadata: dict[str, Any] | None = None,
    plant: LinearSystem | None = None,
) -> Certificate:
    """The claim of the current networks on the box ``[lower, upper]`` (2N,) for the platoon of N vehicles, or,
    with ``plant``, for that own linear system (``vehicles`` and ``dt`` unused; the box (n,); the clamp
    ``+-u_max`` on each of its m inputs)."""
    act = Activation(kind="leaky_relu", negative_slope=V.negative_slope)
    lyap = Network(activation=act, layers=to_layers(V.arrays()))
    arrays = pi.arrays()
    ctrl_net = Network(
        activation=Activation(kind="leaky_relu", negative_slope=pi.negative_slope), layers=to_layers(arrays)
    )
    if any(b is not None for _, b in arrays):
        ctrl_net = fold_offset(ctrl_net)
    ctrl = ControllerNetwork(
        activation=ctrl_net.activation,
        layers=ctrl_net.layers,
        output_bounds=OutputBounds(lower=[-pi.u_max] * ctrl_net.out_features, upper=[pi.u_max] * ctrl_net.out_features),
    )
    return Certificate(
        system=PlatoonSystem(kind="platoon", vehicles=vehicles, dt=dt) if plant is None else plant,
        lyapunov=lyap,
        controller=ctrl,
        region=Region(lower=[float(v) for v in lower], upper=[float(v) for v in upper]),
        eps1=eps1,
        eps2=eps2,
        metadata=metadata,
    )


def _load_into(module: LeakyMLP, net: Network) -> None:
    arrays = net.arrays()
    if len(arrays) != len(module.layers):
        raise ValueError(f"the network has {len(arrays)} layers, the model {len(module.layers)}")
    for (W, _), layer in zip(arrays, module.layers, strict=True):
        if tuple(W.shape) != tuple(layer.weight.shape):
            raise ValueError(f"layer shape {W.shape} does not match the model's {tuple(layer.weight.shape)}")
    module.set_weights([W for W, _ in arrays], [b for _, b in arrays])


def load_networks(cert: Certificate, V: LyapunovNet, pi: ControllerNet) -> None:
    """Copy a certificate's weights into models of the same shapes (biases are dropped if the model has none)."""
    if not isinstance(cert.system, PlatoonSystem):
        raise ValueError("the trainer handles platoon certificates only")
    _load_into(V, cert.lyapunov)
    _load_into(pi, cert.controller)
