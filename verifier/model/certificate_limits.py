"""The limits on a certificate's numbers: how large they may be for the verifier to decide the claim soundly.

The MILP's big-M bounds are interval bounds of the networks' pre-activations over the region; HiGHS treats
1e20 as infinite and its tolerances stop meaning anything well before, so a certificate whose numbers or
interval bounds pass these limits is rejected when it is read (``verifier.model.certificate``'s validators), with
the field named, rather than solved unsoundly.
"""

from __future__ import annotations

from typing import Any

import numpy as np

MAX_METADATA_DEPTH = 32
"""The deepest nesting of a certificate's free-form ``metadata`` (JSON levels)."""

MAX_MAGNITUDE = 1e12
"""The largest absolute value a certificate's numbers may take (weights, biases, A, B, the region, the
controller's output bounds, eps1)."""

MAX_INTERVAL_BOUND = 1e15
"""The largest interval bound a network's pre-activations may reach over the region.  The MILP's big-M
bounds are these interval bounds; HiGHS treats 1e20 as infinite and its tolerances stop meaning anything
well before, so a claim past this could not be decided soundly.  Together with ``MAX_MAGNITUDE`` this
leaves room for V in any units from 1e-8 to 1e8 (the claims are homogeneous in V and eps1)."""


def _too_large(value: Any, path: str) -> tuple[str, float] | None:
    """The path and value of the largest number in ``value`` (a number or rectangular nested lists) when
    it exceeds ``MAX_MAGNITUDE`` in absolute value, else None."""
    array = np.asarray(value, dtype=np.float64)
    if array.size == 0:
        return None
    index = np.unravel_index(int(np.argmax(np.abs(array))), array.shape)
    if not abs(float(array[index])) > MAX_MAGNITUDE:
        return None
    return path + "".join(f"[{int(i)}]" for i in index), float(array[index])


def json_depth(value: Any, level: int = 0) -> int:
    """Nesting depth of a JSON value (stops counting past ``MAX_METADATA_DEPTH``)."""
    if level > MAX_METADATA_DEPTH:
        return level
    if isinstance(value, dict):
        return max((json_depth(v, level + 1) for v in value.values()), default=level + 1)
    if isinstance(value, list):
        return max((json_depth(v, level + 1) for v in value), default=level + 1)
    return level


def magnitude_error(numbers: list[tuple[Any, str]]) -> str | None:
    """The first of ``numbers`` (``(value, field path)``; a value is None, a number or rectangular nested
    lists) with an entry past ``MAX_MAGNITUDE``, as a message naming the entry; None when all are within."""
    for value, path in numbers:
        found = None if value is None else _too_large(value, path)
        if found is not None:
            return (f"{found[0]}: |{found[1]:g}| exceeds {MAX_MAGNITUDE:g}, the largest magnitude "
                    "the verifier can solve soundly (rescale the state or the networks)")
    return None


def interval_error(nets: list[tuple[str, list[tuple[np.ndarray, np.ndarray]]]], radius: float) -> str | None:
    """The first layer of ``nets`` (``(name, [(W, b), ...])``, float64 layers) whose outputs pass
    ``MAX_INTERVAL_BOUND`` in interval arithmetic over the box ``|x_j| <= radius``, as a message naming the
    layer; None when every layer stays within."""
    for name, layers in nets:
        bound = np.full(layers[0][0].shape[1], radius)
        for k, (W, b) in enumerate(layers):
            bound = np.abs(W) @ bound + np.abs(b)  # |leaky_relu(z)| <= |z|, so this bounds every layer
            if not float(np.max(bound)) <= MAX_INTERVAL_BOUND:
                return (f"{name}.layers[{k}].weight: its outputs reach {float(np.max(bound)):.3g} in interval "
                        f"arithmetic over the region, above {MAX_INTERVAL_BOUND:g}, the largest the verifier "
                        "can solve soundly (rescale the state or the networks)")
    return None
