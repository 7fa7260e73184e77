"""The linear feedback baseline ``u_i = k^T x_i``: the paper's gains k = (1, 2), or tuned gains with a clamp."""

from __future__ import annotations

import numpy as np

from platoon.controllers.base import ControllerSource, FeedbackController
from verifier.compiled.linear import PAPER_GAINS

__all__ = ["PAPER_GAINS", "LinearFeedback"]


class LinearFeedback(FeedbackController):
    """``u_i = k_p (p_{i-1} - p_i - d) + k_v (v_{i-1} - v_i)`` [m/s^2], optionally clipped to ``bounds``."""

    def __init__(self, gains: tuple[float, float] = PAPER_GAINS, bounds: tuple[float, float] | None = None,
                 name: str = "linear", spec: str = "linear"):
        super().__init__()
        self.gains = np.asarray(gains, dtype=np.float64)
        if self.gains.shape != (2,):
            raise ValueError(f"gains must be (k_p, k_v), got {gains!r}")
        self.bounds = bounds
        self.name = name
        self.spec = spec

    def accel(self, x: np.ndarray) -> np.ndarray:
        u = x @ self.gains
        return u if self.bounds is None else np.clip(u, *self.bounds)

    @property
    def source(self) -> ControllerSource:
        kp, kv = (float(g) for g in self.gains)
        clip = "" if self.bounds is None else f", clipped to [{self.bounds[0]:g}, {self.bounds[1]:g}] m/s^2"
        return ControllerSource(spec=self.spec,
                                description=f"linear feedback u = k^T x, k = ({kp:g}, {kv:g}){clip}")

    @property
    def form(self) -> str:
        """``affine`` or ``affine, clamped`` (the table's form column; ``verifier.compiled.affinity``'s names)."""
        return "affine" if self.bounds is None else "affine, clamped"
