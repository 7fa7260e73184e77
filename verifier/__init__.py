"""lyapcert's verifier: proves or refutes the Lyapunov conditions of a ``lyapcert/v1`` certificate.

Entry points: ``verifier.verify.verify_certificate`` (library), ``python -m verifier`` (CLI);
``from verifier import from_torch`` (``verifier.model.torch_import``: a certificate from torch networks) and
``from verifier import from_onnx`` (``verifier.model.onnx_import``), both loaded on first use (torch and onnx are
optional and imported lazily).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {"from_torch": "verifier.model.torch_import", "from_onnx": "verifier.model.onnx_import"}


def __getattr__(name: str) -> Any:
    """``from_torch`` and ``from_onnx`` on first use (nothing is imported with the package)."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'verifier' has no attribute {name!r}")
