"""Networks <-> ``lyapcert/v1`` certificates, through ``verifier.certificate``'s models (one source of truth).

The exported controller has pi(0) = 0 exactly: the offset ``net(0)`` is folded into the last bias (and
re-folded until the float64 forward pass of ``verifier.problem`` gives 0 at the origin).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trainer.models import ControllerNet, LeakyMLP, LyapunovNet
from verifier.certificate import (
    Activation,
    Certificate,
    ControllerNetwork,
    Layer,
    Network,
    OutputBounds,
    PlatoonSystem,
    Region,
)
from verifier.problem import CompiledNetwork


def _layers(arrays: list[tuple[np.ndarray, np.ndarray | None]]) -> list[Layer]:
    return [Layer(weight=W.tolist(), bias=None if b is None else b.tolist()) for W, b in arrays]


def _fold_offset(net: Network) -> Network:
    """Subtract ``net(0)`` from the last bias until ``net(0) == 0`` in float64 (at most a few passes)."""
    for _ in range(4):
        offset = CompiledNetwork.from_model(net).raw(np.zeros(net.in_features))[0]
        if not np.any(offset):
            break
        layers = list(net.layers)
        last = layers[-1]
        bias = np.zeros(last.out_features) if last.bias is None else np.asarray(last.bias)
        layers[-1] = Layer(weight=last.weight, bias=(bias - offset).tolist())
        net = net.model_copy(update={"layers": layers})
    return net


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
) -> Certificate:
    """The claim of the current networks on the box ``[lower, upper]`` (2N,) for the platoon of N vehicles."""
    act = Activation(kind="leaky_relu", negative_slope=V.negative_slope)
    lyap = Network(activation=act, layers=_layers(V.arrays()))
    arrays = pi.arrays()
    ctrl_net = Network(
        activation=Activation(kind="leaky_relu", negative_slope=pi.negative_slope), layers=_layers(arrays)
    )
    if any(b is not None for _, b in arrays):
        ctrl_net = _fold_offset(ctrl_net)
    ctrl = ControllerNetwork(
        activation=ctrl_net.activation,
        layers=ctrl_net.layers,
        output_bounds=OutputBounds(lower=[-pi.u_max], upper=[pi.u_max]),
    )
    return Certificate(
        system=PlatoonSystem(kind="platoon", vehicles=vehicles, dt=dt),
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
