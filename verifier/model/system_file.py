"""``SYSTEM.json``: an own system, its box and margins, without networks (issue 33).

What ``python -m verifier from-onnx --system`` and ``python -m trainer --system`` read: the certificate's
own fields, so the same models (``verifier.model.certificate``) validate them and the errors name the field as a
certificate's do::

    {"system": {"kind": "linear", "A": [[1, 0.1], [0.981, 1]], "B": [[0], [0.1]]},
     "region": {"lower": [-0.5, -0.5], "upper": [0.5, 0.5]},
     "eps1": 0.01, "eps2": 0.01,
     "output_bounds": {"lower": [-20], "upper": [20]}}

``system``: ``{"kind": "linear", "A" (n x n), "B" (n x m)}`` (``x+ = A x + B u``) or ``{"kind": "platoon",
"vehicles": N, "dt": 0.1}``; ``region``: the box of the claim (state units); ``eps1``, ``eps2``: the
margins of paper eq. 7 (required, as in a certificate: they are the user's claim); ``output_bounds``
(optional): the controller's clamp when the controller network has none (``from-onnx``) or the trainer's
clamp (``python -m trainer --system``: symmetric, the same for every input).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from verifier.model.certificate import Certificate, OutputBounds, PlatoonSystem, Region, System
from verifier.model.certificate_io import CertificateError, errors_from_validation, read_json


class SystemFile(BaseModel):
    """An own system, its box and margins (module doc)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)
    system: System
    region: Region
    eps1: float = Certificate.model_fields["eps1"]
    eps2: float = Certificate.model_fields["eps2"]
    output_bounds: OutputBounds | None = None

    @model_validator(mode="after")
    def _dimensions(self) -> SystemFile:
        n = self.system.state_dim
        if len(self.region.lower) != n:
            raise ValueError(f"region.lower: expected the state dimension {n}, got {len(self.region.lower)}")
        m = 1 if isinstance(self.system, PlatoonSystem) else len(self.system.B[0])
        if self.output_bounds is not None and len(self.output_bounds.lower) != m:
            raise ValueError(f"output_bounds.lower: expected {m} entries (the controller's outputs), "
                             f"got {len(self.output_bounds.lower)}")
        return self

    @property
    def inputs(self) -> int:
        """m: the controller's outputs (1 per vehicle for a platoon, B's columns for a linear system)."""
        return 1 if isinstance(self.system, PlatoonSystem) else len(self.system.B[0])


def parse_system(data: Any) -> SystemFile:
    """Validate a decoded ``SYSTEM.json``; raises ``CertificateError`` naming every bad field."""
    if not isinstance(data, dict):
        raise CertificateError([("", f"the system file must be a JSON object, got {type(data).__name__}")])
    try:
        return SystemFile.model_validate(data, strict=True)
    except ValidationError as exc:
        raise CertificateError(errors_from_validation(exc)) from None


def load_system(path: str | Path) -> SystemFile:
    """Read and validate a ``SYSTEM.json`` file (``CertificateError``, one line per field, on bad input)."""
    return parse_system(read_json(path))
