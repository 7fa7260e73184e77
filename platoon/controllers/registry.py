"""Controller specs on the command line: ``linear``, ``linear:K1,K2[,UMAX]``, ``dmpc``, ``neural:PATH``.

``linear`` is the paper's law u = x_1 + 2 x_2, unbounded; ``linear:K1,K2[,UMAX]`` is a tuned one,
u = K1 e_p + K2 e_v, clamped to +-UMAX m/s^2 when UMAX is given (the fair baseline of issue 31).  In a
comma-separated list the numbers after ``linear:`` belong to it: ``linear,linear:1.2,8,5,dmpc``.
"""

from __future__ import annotations

from pathlib import Path

from platoon.controllers.base import Controller
from platoon.controllers.dmpc import DMPC
from platoon.controllers.dmpc_qp import DMPCWeights
from platoon.controllers.linear import LinearFeedback
from platoon.controllers.neural import NeuralController

KINDS = ("linear", "linear:K1,K2[,UMAX]", "dmpc", "neural:PATH")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


class ControllerSpecError(ValueError):
    """A controller spec that cannot be built; ``str()`` is a one-line message."""


def parse_specs(text: str) -> list[str]:
    """Split a comma-separated list of specs; raises ``ControllerSpecError`` when empty or repeated."""
    specs: list[str] = []
    for token in (s.strip() for s in text.split(",")):
        if not token:
            continue
        if specs and specs[-1].startswith("linear:") and _is_number(token) and specs[-1].count(",") < 2:
            specs[-1] += f",{token}"  # linear:K1,K2[,UMAX]: the numbers belong to the spec before them
        else:
            specs.append(token)
    if not specs:
        raise ControllerSpecError(f"no controller given; choose from: {', '.join(KINDS)}")
    if len(set(specs)) != len(specs):
        raise ControllerSpecError(f"a controller is listed twice in {text!r}")
    return specs


def build_controllers(specs: list[str], horizon: int | None = None) -> list[Controller]:
    """The controllers of ``specs``, named ``linear``, ``dmpc``, ``neural`` (``neural:STEM`` when several).

    Raises ``ControllerSpecError`` for an unknown kind and ``CertificateError`` for a bad certificate.
    """
    neural = [s for s in specs if s.startswith("neural:")]
    out: list[Controller] = []
    for spec in specs:
        if spec == "linear":
            out.append(LinearFeedback())
        elif spec.startswith("linear:"):
            out.append(tuned_linear(spec))
        elif spec == "dmpc":
            out.append(DMPC(DMPCWeights() if horizon is None else DMPCWeights(horizon=horizon)))
        elif spec.startswith("neural:") and spec != "neural:":
            path = Path(spec.removeprefix("neural:"))
            name = "neural" if len(neural) == 1 else f"neural:{path.stem}"
            out.append(NeuralController.from_certificate(path, name=name))
        else:
            hint = " (neural needs a certificate: neural:PATH)" if spec.startswith("neural") else ""
            raise ControllerSpecError(f"unknown controller {spec!r}{hint}; choose from: {', '.join(KINDS)}")
    names = [c.name for c in out]
    if len(set(names)) != len(names):
        raise ControllerSpecError(f"two controllers share a name in {', '.join(specs)}")
    return out


def tuned_linear(spec: str) -> LinearFeedback:
    """``linear:K1,K2[,UMAX]`` as a ``LinearFeedback`` named after its spec; raises ``ControllerSpecError``."""
    parts = spec.removeprefix("linear:").split(",")
    values = [float(p) for p in parts if _is_number(p)]
    if len(values) != len(parts) or len(values) not in (2, 3) or not all(abs(v) < float("inf") for v in values):
        raise ControllerSpecError(f"bad controller {spec!r}: expected linear:K1,K2[,UMAX] with finite numbers, "
                                  "e.g. linear:1.2,8,5")
    if len(values) == 3 and not values[2] > 0:
        raise ControllerSpecError(f"bad controller {spec!r}: in linear:K1,K2,UMAX the clamp UMAX must be "
                                  f"positive, got {parts[2]}")
    bounds = None if len(values) == 2 else (-values[2], values[2])
    return LinearFeedback((values[0], values[1]), bounds=bounds, name=spec, spec=spec)
