"""A certificate from the user's own torch networks: ``from verifier import from_torch`` (issue 33).

The networks are ``torch.nn.Sequential`` of ``Linear`` layers with ``ReLU`` or ``LeakyReLU`` between them
(one slope for the whole network: the format has one activation per network), and, for the controller, an
optional output clamp as its last module (``Hardtanh(min_val, max_val)``) or as explicit ``output_bounds``.
Anything else (``Tanh``, ``Dropout``, two activations in a row, an activation after the last layer, a
nested module) is refused in one line that names the module.  torch is imported lazily (only the modules'
types are read through it), so ``import verifier`` never loads it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from verifier.model.certificate import Certificate
from verifier.model.certificate_build import ConversionError, OffsetError, PlainNetwork, assemble

__all__ = ["ConversionError", "OffsetError", "from_torch", "plain_network"]


def _fail(name: str, index: int, module: Any, why: str) -> ConversionError:
    return ConversionError(f"{name}[{index}] ({type(module).__name__}): {why}")


def plain_network(seq: Any, name: str = "network", clamp_ok: bool = True) -> PlainNetwork:
    """``seq`` (``nn.Sequential``) as arrays: Linear / (Leaky)ReLU alternating, a ``Hardtanh`` last where
    ``clamp_ok``.  Raises ``ConversionError`` naming the first module that does not fit."""
    from torch import nn

    if not isinstance(seq, nn.Sequential):
        raise ConversionError(f"{name}: expected a torch.nn.Sequential, got {type(seq).__name__}")
    modules = list(seq)
    layers: list[tuple[np.ndarray, np.ndarray | None]] = []
    slopes: set[float] = set()
    clamp = None
    expect_linear = True
    for k, m in enumerate(modules):
        if isinstance(m, nn.Linear):
            if not expect_linear:
                raise _fail(name, k, m, "two Linear layers in a row (put an activation between them, or merge them)")
            W = m.weight.detach().cpu().double().numpy()
            b = None if m.bias is None else m.bias.detach().cpu().double().numpy()
            layers.append((W, b))
            expect_linear = False
        elif isinstance(m, nn.ReLU | nn.LeakyReLU):
            if expect_linear:
                raise _fail(name, k, m, "an activation must follow a Linear layer")
            slopes.add(float(m.negative_slope) if isinstance(m, nn.LeakyReLU) else 0.0)
            if len(slopes) > 1:
                raise _fail(name, k, m, f"slopes {sorted(slopes)} in one network; lyapcert/v1 has one "
                                        "activation per network")
            expect_linear = True
        elif isinstance(m, nn.Hardtanh) and clamp_ok and k == len(modules) - 1 and not expect_linear:
            width = layers[-1][0].shape[0]
            clamp = (np.full(width, float(m.min_val)), np.full(width, float(m.max_val)))
        elif isinstance(m, nn.Hardtanh):
            raise _fail(name, k, m, "a clamp is supported only as the controller's last module, right after a "
                        "Linear layer" if clamp_ok else "V has no output clamp in lyapcert/v1 (a Hardtanh belongs "
                        "to the controller)")
        else:
            raise _fail(name, k, m, "unsupported module; supported: Linear, ReLU, LeakyReLU"
                        + (", and Hardtanh as the last module" if clamp_ok else ""))
    if not layers:
        raise ConversionError(f"{name}: has no Linear layer")
    if expect_linear:
        raise _fail(name, len(modules) - 1, modules[-1], "ends with an activation; the last module must be "
                    "Linear" + (" (or a Hardtanh clamp after it)" if clamp_ok else ""))
    slope = slopes.pop() if slopes else 0.0
    if not 0.0 <= slope < 1.0:
        raise ConversionError(f"{name}: LeakyReLU negative_slope {slope} is outside [0, 1), which lyapcert/v1 "
                              "needs")
    return PlainNetwork(tuple(layers), slope, clamp)


def from_torch(
    lyapunov: Any,
    controller: Any,
    system: Any,
    box: Any,
    eps1: float,
    eps2: float,
    *,
    output_bounds: tuple[Any, Any] | None = None,
    fold_offset: bool = False,
    metadata: dict[str, Any] | None = None,
) -> Certificate:
    """The ``lyapcert/v1`` certificate of torch networks V and pi (the pydantic model; write it with
    ``verifier.model.certificate_io.certificate_to_json``).

    ``lyapunov``: ``nn.Sequential`` ``R^n -> R`` (Linear / ReLU / LeakyReLU); ``controller``: the same,
    ``R^n -> R^m`` (a platoon: ``R^2 -> R``, one copy per vehicle), optionally ending in ``nn.Hardtanh``
    (the clamp) or with ``output_bounds = (lower, upper)`` (scalars or (m,) arrays, in u's units);
    ``system``: ``(A (n, n), B (n, m))``, a ``verifier.model.certificate.LinearSystem`` / ``PlatoonSystem``, or
    its dict (``{"kind": "platoon", "vehicles": N, "dt": 0.1}``); ``box``: ``(lower (n,), upper (n,))`` or
    a ``Region``; ``eps1``, ``eps2``: the margins of paper eq. 7.  The weights are read in float64.

    ``fold_offset``: if the controller's offset ``pi(0)`` makes ``f(0) = B pi(0) != 0`` (the origin is
    then no equilibrium of the closed loop and the certificate could not hold), True subtracts ``net(0)``
    from the last bias so that ``pi(0) = 0`` exactly in float64: the certified controller becomes
    ``clamp(net(x) - net(0))``, a different one from the torch model whenever ``net(0) != 0``, and the one
    to deploy (write it back with its weights).  False (the default) refuses with ``OffsetError``, one line
    saying so.  Raises ``ConversionError`` (one line) naming any unsupported module, and
    ``pydantic.ValidationError`` for shapes that do not fit the system (``controller.layers[-1].weight:
    expected rows = 1 (system.B has 1 column, ...)``).
    """
    V = plain_network(lyapunov, "lyapunov", clamp_ok=False)
    pi = plain_network(controller, "controller", clamp_ok=True)
    return assemble(V, pi, system, box, eps1, eps2, fold=fold_offset, metadata=metadata, output_bounds=output_bounds)
