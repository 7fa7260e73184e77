"""Certificates from plain float arrays: what ``verifier.from_torch``, ``verifier.model.onnx_import`` and the
trainer's export (``trainer.model.export``) share, so that each of them only walks its own network format.

A network arrives as ``PlainNetwork``: its affine layers ``(W (out, in), b (out,) or None)`` in PyTorch's
layout, one leaky-ReLU slope after every layer but the last (0: ReLU), and, for a controller, an optional
output clamp ``(lower (m,), upper (m,))``.  ``assemble`` turns two of them, the system, the box and the
margins into a ``verifier.model.certificate.Certificate`` (the one source of truth; its validators run), folding
the controller's offset where asked (``fold_offset``).

**Folding** ``pi(0) = 0``: the controller's last bias ``b_L`` becomes ``b_L - net(0)`` (``net`` before the
clamp), repeated until the float64 forward pass of ``verifier.compiled.problem`` gives ``net(0) == 0`` exactly.  The
certified controller is then ``clamp(net(x) - net(0))``: a different controller from the one given
whenever ``net(0) != 0``, and the one to deploy.  Without folding a closed loop whose origin is not an
equilibrium (``verifier.compiled.equilibrium``) is refused with ``OffsetError``, one line.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from verifier.compiled.equilibrium import equilibrium_error
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import (
    Activation,
    Certificate,
    ControllerNetwork,
    Layer,
    LinearSystem,
    Network,
    OutputBounds,
    PlatoonSystem,
    Region,
)

ArrayPair = tuple[np.ndarray, np.ndarray | None]


class ConversionError(ValueError):
    """A network or system that cannot become a certificate; the message is one line naming why."""


class OffsetError(ConversionError):
    """The controller's offset ``pi(0)`` makes ``f(0) != 0`` and folding was not asked for."""


@dataclass(frozen=True)
class PlainNetwork:
    """A network as arrays: ``layers`` ``[(W (out, in), b (out,) or None), ...]``, the leaky-ReLU
    ``negative_slope`` after every layer but the last, ``clamp`` ``(lower (m,), upper (m,))`` or None."""

    layers: tuple[ArrayPair, ...]
    negative_slope: float = 0.0
    clamp: tuple[np.ndarray, np.ndarray] | None = None


def to_layers(arrays: Sequence[ArrayPair]) -> list[Layer]:
    """``Layer`` models of float64 arrays (a None bias stays null)."""
    return [Layer(weight=np.asarray(W, dtype=np.float64).tolist(),
                  bias=None if b is None else np.asarray(b, dtype=np.float64).tolist()) for W, b in arrays]


def activation(negative_slope: float) -> Activation:
    """ReLU for slope 0, else a leaky ReLU of that slope."""
    if negative_slope == 0.0:
        return Activation(kind="relu")
    return Activation(kind="leaky_relu", negative_slope=float(negative_slope))


def fold_offset(net: Network) -> Network:
    """Subtract ``net(0)`` (before any clamp) from the last bias until ``net(0) == 0`` in float64 (at most
    a few passes; module doc)."""
    for _ in range(4):
        offset = CompiledNetwork(tuple(net.arrays()), net.activation.slope).raw(np.zeros(net.in_features))[0]
        if not np.any(offset):
            break
        layers = list(net.layers)
        last = layers[-1]
        bias = np.zeros(last.out_features) if last.bias is None else np.asarray(last.bias)
        layers[-1] = Layer(weight=last.weight, bias=(bias - offset).tolist())
        net = net.model_copy(update={"layers": layers})
    return net


def lyapunov_network(plain: PlainNetwork) -> Network:
    """V as a ``Network`` (a clamp on V is refused: the format has none)."""
    if plain.clamp is not None:
        raise ConversionError("the Lyapunov network has an output clamp; lyapcert/v1 has none for V")
    return Network(activation=activation(plain.negative_slope), layers=to_layers(plain.layers))


def controller_network(plain: PlainNetwork, fold: bool) -> ControllerNetwork:
    """pi as a ``ControllerNetwork`` with its clamp; ``fold``: the offset folded into the last bias."""
    net = Network(activation=activation(plain.negative_slope), layers=to_layers(plain.layers))
    if fold:
        net = fold_offset(net)
    bounds = None
    if plain.clamp is not None:
        lo, hi = (np.asarray(v, dtype=np.float64).reshape(-1) for v in plain.clamp)
        bounds = OutputBounds(lower=lo.tolist(), upper=hi.tolist())
    return ControllerNetwork(activation=net.activation, layers=net.layers, output_bounds=bounds)


def system_model(system: Any) -> LinearSystem | PlatoonSystem:
    """The certificate's system from a model, a ``{"kind": ...}`` dict, or an ``(A, B)`` pair of arrays."""
    if isinstance(system, LinearSystem | PlatoonSystem):
        return system
    if isinstance(system, dict):
        kind = system.get("kind")
        return PlatoonSystem.model_validate(system) if kind == "platoon" else LinearSystem.model_validate(system)
    if isinstance(system, tuple | list) and len(system) == 2:
        A, B = (np.asarray(M, dtype=np.float64) for M in system)
        if B.ndim == 1:
            B = B[:, None]
        return LinearSystem(kind="linear", A=A.tolist(), B=B.tolist())
    raise ConversionError(f"system: expected (A, B), a LinearSystem or PlatoonSystem, or a dict, got "
                        f"{type(system).__name__}")


def region_model(box: Any) -> Region:
    """The region from a ``Region`` or a ``(lower, upper)`` pair of arrays."""
    if isinstance(box, Region):
        return box
    lower, upper = box
    return Region(lower=np.asarray(lower, dtype=np.float64).reshape(-1).tolist(),
                  upper=np.asarray(upper, dtype=np.float64).reshape(-1).tolist())


def assemble(
    lyapunov: PlainNetwork,
    controller: PlainNetwork,
    system: Any,
    box: Any,
    eps1: float,
    eps2: float,
    *,
    fold: bool = False,
    metadata: dict[str, Any] | None = None,
    output_bounds: tuple[Any, Any] | None = None,
) -> Certificate:
    """The certificate of V and pi on ``box`` (module doc); ``output_bounds`` ``(lower, upper)``: the clamp
    when the controller has none of its own (two clamps are refused).  Raises ``pydantic.ValidationError``
    for shapes or numbers the format refuses, ``ConversionError``/``OffsetError`` (one line) otherwise."""
    if output_bounds is not None:
        if controller.clamp is not None:
            raise ConversionError("the controller has an output clamp of its own and output bounds were given too")
        lo, hi = (np.broadcast_to(np.asarray(v, dtype=np.float64),
                                  (controller.layers[-1][0].shape[0],)) for v in output_bounds)
        controller = PlainNetwork(controller.layers, controller.negative_slope, (lo, hi))
    cert = Certificate(
        system=system_model(system),
        lyapunov=lyapunov_network(lyapunov),
        controller=controller_network(controller, fold),
        region=region_model(box),
        eps1=eps1,
        eps2=eps2,
        metadata=metadata,
    )
    offset = equilibrium_error(cert)
    if offset is not None:
        if fold:  # a clamp that excludes 0 (lower > 0 or upper < 0): folding cannot make pi(0) = 0
            raise OffsetError(offset.split(";")[0] + " even after folding pi(0) into the last bias: the "
                              "output clamp excludes 0")
        raise OffsetError(offset.split(";")[0] + "; fold_offset=True (from-onnx: --fold-offset) subtracts pi(0) "
                          "from the last bias (the certified controller is then pi(x) - pi(0))")
    return cert
