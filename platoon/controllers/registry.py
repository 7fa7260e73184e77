"""Controller specs on the command line: ``linear``, ``dmpc``, ``neural:PATH`` (a lyapcert/v1 file)."""

from __future__ import annotations

from pathlib import Path

from platoon.controllers.base import Controller
from platoon.controllers.dmpc import DMPC
from platoon.controllers.dmpc_qp import DMPCWeights
from platoon.controllers.linear import LinearFeedback
from platoon.controllers.neural import NeuralController

KINDS = ("linear", "dmpc", "neural:PATH")


class ControllerSpecError(ValueError):
    """A controller spec that cannot be built; ``str()`` is a one-line message."""


def parse_specs(text: str) -> list[str]:
    """Split a comma-separated list of specs; raises ``ControllerSpecError`` when empty or repeated."""
    specs = [s.strip() for s in text.split(",") if s.strip()]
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
