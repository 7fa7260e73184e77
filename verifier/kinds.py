"""The small vocabulary every layer of the verifier shares: conditions, modes, bound methods, strategies.

At the bottom of the import graph (no verifier import), so that ``verifier.options``, ``verifier.results``
and ``verifier.progress`` all import these downward (issue 25: no import cycles).
"""

from __future__ import annotations

from typing import Literal

Condition = Literal["positivity", "decrease"]
CONDITIONS: tuple[Condition, ...] = ("positivity", "decrease")
Check = Literal["positivity", "decrease", "invariance"]
"""What a report and its progress name: the conditions, and the sublevel claim's own invariance
(``verifier.claims.sublevel``),
checked whenever the decrease is."""
CHECKS: tuple[Check, ...] = ("positivity", "decrease", "invariance")
Mode = Literal["prove", "worst"]
BoundsMethod = Literal["ibp", "symbolic", "lp"]
SplitKind = Literal["auto", "faces", "none"]
Strategy = Literal["auto", "compositional", "monolithic"]
