"""The box curriculum: train on ``scale * target box``, grow the scale after each certified episode."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class BoxCurriculum:
    """``scale`` in (0, 1]; ``certified_scale``: the largest scale certified so far (0 if none)."""

    scale: float
    growth: float
    certified_scale: float = 0.0

    @property
    def at_target(self) -> bool:
        return self.scale >= 1.0

    def advance(self) -> None:
        """Grow without recording a certificate (--no-verify: a passed sampled check)."""
        self.scale = min(1.0, self.scale * self.growth)

    def certified(self) -> bool:
        """Record a certificate at the current scale and grow; True when the target box is certified."""
        self.certified_scale = max(self.certified_scale, self.scale)
        if self.at_target:
            return True
        self.scale = min(1.0, self.scale * self.growth)
        return False
