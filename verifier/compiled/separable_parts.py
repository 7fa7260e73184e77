"""The parts of a compositional proof: which small MILPs the theorem of ``verifier.strategies.compositional.milps``
needs.

Vehicles are grouped by their pair of boxes ``(B_{i-1}, B_i)``: one pair MILP per group, proven with the
group's largest ``q_i = c_{i+1} / c_i`` (a larger Q is the stronger claim, since ``h >= 0``); one supply
MILP per distinct box, covering every vehicle of that box whose supply enters the theorem with weight
``c_i Q_i > 0`` (vehicle N too where its pair group proves it with ``Q_N > 0``: its pair bound then holds for
``g_N - h(y) + Q_N h(z)``, and ``-Q_N h(z) <= Q_N b'`` must be paid for; issue 29), and one
positivity MILP per distinct box, with the group's smallest c_i (the strongest).  So the paper's box
needs three pair MILPs (vehicle 1, vehicle 2, vehicles 3..N), one supply and two positivity MILPs,
whatever N is.  ``verifier.compiled.separable_problem`` plans them once, with each part's units.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.separable_units import PartUnits, function_scale, units_of
from verifier.results import PartKind

Box = tuple[np.ndarray, np.ndarray]


def box_key(box: Box | None) -> bytes:
    """A hashable key of a vehicle box (``None``: the leader, whose error is 0)."""
    return b"leader" if box is None else np.concatenate(box).tobytes()


@dataclass(frozen=True)
class Part:
    """One small MILP to solve: its kind, the vehicles (1-based) it covers and its boxes.

    ``pred``: the predecessor's box (None: vehicle 1, predecessor the leader); ``box``: the vehicle's;
    ``q``: the decay of a pair condition; ``scale``: ``eps1 / c`` of a positivity condition; ``units``:
    the units it is solved in (``verifier.compiled.separable_units``; None: not planned yet, ``planned`` sets them).
    """

    kind: PartKind
    vehicles: tuple[int, ...]
    pred: Box | None
    box: Box
    q: float = 0.0
    scale: float = 0.0
    units: PartUnits | None = None

    @property
    def name(self) -> str:
        v = self.vehicles
        span = f"vehicle {v[0]}" if len(v) == 1 else f"vehicles {ranges(v)}"
        return f"{self.kind} {span}"

    @property
    def boxes(self) -> list[Box]:
        """The boxes its variables range over: ``[B_i]`` or ``[B_{i-1}, B_i]``."""
        return [self.box] if self.pred is None else [self.pred, self.box]

    @property
    def uses_h(self) -> bool:
        """Whether h enters the part: a supply, or a pair with a predecessor or ``q > 0``."""
        return self.kind == "supply" or (self.kind == "pair" and (self.pred is not None or self.q > 0.0))


def ranges(v: tuple[int, ...]) -> str:
    """``1-3,5`` for (1, 2, 3, 5)."""
    out, start = [], v[0]
    for a, b in zip(v, v[1:] + (None,), strict=True):
        if b != a + 1:
            out.append(str(start) if start == a else f"{start}-{a}")
            start = b
    return ",".join(out)


def part_scale(W: CompiledNetwork, h: CompiledNetwork, part: Part) -> float:
    """The part's value scale on its boxes (``verifier.compiled.separable_units.function_scale``): W's (not for a
    supply), h's only where h enters the part, and the positivity term."""
    return function_scale(W, h, part.boxes, part.scale, with_w=part.kind != "supply", with_h=part.uses_h)


def planned(part: Part, W: CompiledNetwork, h: CompiledNetwork, x_scale: float) -> Part:
    """``part`` with the units it is solved in: the region's ``x_scale`` and its value scale on its boxes."""
    return replace(part, units=units_of(x_scale, part_scale(W, h, part)))


def plan_parts(boxes: list[Box], weights: np.ndarray, eps1: float, W: CompiledNetwork, h: CompiledNetwork,
               x_scale: float) -> tuple[Part, ...]:
    """The distinct MILPs of the theorem (module doc) for vehicle boxes ``boxes`` (N of them) and weights
    ``weights`` (N,), each with the units it is solved in (``x_scale``: the region's)."""
    q = np.append(weights[1:] / weights[:-1], 0.0)
    pairs: dict[bytes, list[int]] = {}
    own: dict[bytes, list[int]] = {}
    for i, box in enumerate(boxes):
        pred = None if i == 0 else boxes[i - 1]
        pairs.setdefault(box_key(pred) + b"|" + box_key(box), []).append(i)
        own.setdefault(box_key(box), []).append(i)
    parts = []
    Q = np.zeros(len(boxes))  # the decay each vehicle's pair is proven with (its group's largest q)
    for idx in pairs.values():
        i = idx[0]
        Q[idx] = float(q[idx].max())
        parts.append(Part("pair", tuple(j + 1 for j in idx), None if i == 0 else boxes[i - 1], boxes[i],
                          q=float(Q[i])))
    for idx in own.values():
        sup = [j for j in idx if j < len(boxes) - 1 or Q[j] > 0.0]
        if sup:
            parts.append(Part("supply", tuple(j + 1 for j in sup), None, boxes[sup[0]]))
    for idx in own.values():
        parts.append(Part("positivity", tuple(j + 1 for j in idx), None, boxes[idx[0]],
                          scale=eps1 / float(weights[idx].min())))
    return tuple(planned(p, W, h, x_scale) for p in parts)


def group_decays(parts: list[Part] | tuple[Part, ...], N: int) -> np.ndarray:
    """``Q_i``, the decay vehicle i's pair MILP is proven with: shape (N,)."""
    Q = np.zeros(N)
    for p in parts:
        if p.kind == "pair":
            Q[np.asarray(p.vehicles) - 1] = p.q
    return Q
