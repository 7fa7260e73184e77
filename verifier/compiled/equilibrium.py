"""Is the origin an equilibrium of the closed loop?  The check made before any MILP (issue 33).

A certificate claims that the closed loop ``f(x) = A x + B u(x)`` is exponentially stable at the origin;
that needs ``f(0) = 0``.  For the systems of ``lyapcert/v1`` ``f(0) = B u(0)``, ``u(0)`` the stacked clamped
controller outputs at 0 (every copy of a platoon sees 0), so ``f(0) != 0`` exactly when the controller's
offset ``pi(0)`` reaches the state: a network with biases (a torch model's raw biases) whose last bias was
not shifted by ``pi(0)``.  Such a document is **bad input, not a verdict**: the two conditions may even hold
on the box (a V with a bias can decrease along trajectories that leave it), but they would not prove what
the certificate claims, so no verdict is given.  The entry points (``parse_certificate``, hence
``python -m verifier verify`` and ``check`` with exit 2, and the service with 422) refuse it in one line;
``verify_certificate`` called directly on a ``Certificate`` is left as it is (the verifier's tests use
random controllers with offsets on purpose).

The tolerance is relative to the certificate's own scale: ``f(0)`` counts as 0 while
``||f(0)||_inf <= EQUILIBRIUM_RTOL * radius + rounding``, ``radius`` the largest ``|bound|`` of the region
(state units) and ``rounding`` the float64 rounding bound of computing ``f(0)``
(``verifier.compiled.roundoff``: ``SAFETY * gamma_D * |B| |u|(0)``).  Passing this check claims nothing: the verifier
still judges every point in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.compiled.linear import platoon_matrices
from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.roundoff import SAFETY, UNIT_ROUNDOFF, abs_forward
from verifier.model.certificate import Certificate, PlatoonSystem

EQUILIBRIUM_RTOL = 1e-12
"""``f(0)`` is 0 up to this fraction of the region's radius (plus its float64 rounding bound)."""


@dataclass(frozen=True)
class OriginOffset:
    """The closed loop at the origin: ``u0`` (m,) the clamped controller output ``pi(0)`` of one copy,
    ``f0`` (n,) ``f(0) = B u(0)``, and ``tol`` the bound on ``||f0||_inf`` below which it counts as 0."""

    u0: np.ndarray
    f0: np.ndarray
    tol: float

    @property
    def is_equilibrium(self) -> bool:
        return bool(np.max(np.abs(self.f0)) <= self.tol)


def _matrix_B(cert: Certificate) -> np.ndarray:
    if isinstance(cert.system, PlatoonSystem):
        return platoon_matrices(cert.system.vehicles, cert.system.dt)[1]
    return np.asarray(cert.system.B, dtype=np.float64)


def origin_offset(cert: Certificate) -> OriginOffset:
    """``pi(0)``, ``f(0)`` and the tolerance of ``cert`` (float64, as ``verifier.compiled.problem`` evaluates)."""
    ctrl = CompiledNetwork.from_model(cert.controller)
    zero = np.zeros((1, ctrl.in_features))
    u0 = ctrl(zero)[0]
    B = _matrix_B(cert)
    copies = B.shape[1] // u0.shape[0]  # N for a platoon (one output per vehicle), 1 for a linear system
    u = np.tile(u0, copies)
    f0 = B @ u
    depth = sum(W.shape[1] + 1 for W, _ in ctrl.layers) + B.shape[1] + 1
    nu = depth * UNIT_ROUNDOFF
    rounding = SAFETY * nu / (1.0 - nu) * float(np.max(np.abs(B) @ np.tile(abs_forward(ctrl, zero)[0], copies)))
    lower, upper = cert.region.arrays()
    radius = float(np.max(np.maximum(np.abs(lower), np.abs(upper))))
    return OriginOffset(u0, f0, EQUILIBRIUM_RTOL * radius + rounding)


def _vector(v: np.ndarray) -> str:
    text = [f"{a:.4g}" for a in v]
    text = ["0" if t == "-0" else t for t in text]
    return text[0] if len(text) == 1 else "(" + ", ".join(text) + ")"


def _state(v: np.ndarray, limit: int = 6) -> str:
    """``f(0)`` for the message: the whole vector when short, else its non-zero entries by index."""
    if len(v) <= limit:
        return "(" + ", ".join(_vector(np.array([a])) for a in v) + ")"
    nz = np.flatnonzero(v)
    shown = ", ".join(f"x[{i}] = {_vector(v[i:i + 1])}" for i in nz[:limit])
    return shown + (f", ... ({len(nz)} non-zero)" if len(nz) > limit else "") + ", the rest 0"


def equilibrium_error(cert: Certificate) -> str | None:
    """One line when the origin is not an equilibrium of ``cert``'s closed loop (None when it is)."""
    off = origin_offset(cert)
    if off.is_equilibrium:
        return None
    shown = np.where(np.abs(off.f0) <= off.tol, 0.0, off.f0)  # rounding-sized entries as 0
    return (f"the origin is not an equilibrium of the closed loop: pi(0) = {_vector(off.u0)} "
            f"(f(0) = {_state(shown)}); a Lyapunov certificate needs f(0) = 0: subtract pi(0) from the "
            "controller's last bias (verifier.from_torch does with fold_offset=True); not a verdict")
