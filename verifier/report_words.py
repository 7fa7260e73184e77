"""The report in the system's own words (issues 32 and 33): state names and units, the start set, the time bound.

The strategies compute the certified set and its start box ``s* * region`` (``verifier.claims.start_set``,
``verifier.strategies.compositional.region``) without knowing what the coordinates mean; once the certificate is known,
``in_own_words`` writes them as a user reads them:

* a platoon's state ``x = (x_1, ..., x_N)``, ``x_i = (spacing error [m], velocity error [m/s])`` of vehicle i
  relative to its predecessor (the leader drives at constant speed and is not in the state), vehicles with the
  same intervals grouped ("vehicles 2-3");
* a linear system's state ``x_1 .. x_n``, without units (the certificate has none);
* the time bound of the proven rate: ``V(x_k) <= (1 - eps2)^k V(x_0)`` on the certified set (forward invariant),
  so V is below ``CONVERGENCE_FRACTION`` of its start after ``k = ceil(ln(fraction) / ln(1 - eps2))`` steps,
  ``k dt`` seconds for a platoon (its ``dt``); a linear system has no sampling time, so only steps.

A linear system's JSON report leaves out the platoon-only fields of the region (``verifier.results.PLATOON_ONLY``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verifier.model.certificate import Certificate, PlatoonSystem
from verifier.results import Convergence, RegionOfAttraction, VerificationReport

CONVERGENCE_FRACTION = 0.05
"""The time bound says when V is below this fraction of its start value."""



@dataclass(frozen=True)
class StateWords:
    """What the coordinates of a system's state are called.  ``vehicles``: N for a platoon (coordinate
    ``2i`` is vehicle ``i + 1``'s spacing error [m], ``2i + 1`` its velocity error [m/s]), None for a linear
    system (coordinates ``x_1 .. x_n``, no units); ``dt_s``: the sampling time [s], None where the model has
    none; ``model``: the update the steps count."""

    dim: int
    vehicles: int | None
    dt_s: float | None
    model: str

    @classmethod
    def of(cls, cert: Certificate) -> StateWords:
        system = cert.system
        if isinstance(system, PlatoonSystem):
            return cls(cert.state_dim, system.vehicles, float(system.dt), "x(k+1) = f(x(k)), paper eq. 5")
        return cls(cert.state_dim, None, None, "x(k+1) = A x(k) + B pi(x(k))")


def _num(a: float) -> str:
    text = f"{a:.4g}"
    return "0" if text == "-0" else text


def within(lo: float, hi: float, unit: str = "") -> str:
    """``within +-a unit`` for a symmetric interval, else ``within [lo, hi] unit``."""
    suffix = f" {unit}" if unit else ""
    if math.isclose(-lo, hi, rel_tol=1e-9, abs_tol=0.0):
        return f"within +-{_num(hi)}{suffix}"
    return f"within [{_num(lo)}, {_num(hi)}]{suffix}"


def _vehicle_groups(lower: np.ndarray, upper: np.ndarray) -> list[tuple[int, int, str]]:
    """Consecutive vehicles whose intervals read the same: ``(first, last, words)``, 1-based."""
    groups: list[tuple[int, int, str]] = []
    for i in range(lower.shape[0] // 2):
        words = (f"spacing error {within(lower[2 * i], upper[2 * i], 'm')}, "
                 f"velocity error {within(lower[2 * i + 1], upper[2 * i + 1], 'm/s')}")
        if groups and groups[-1][2] == words:
            groups[-1] = (groups[-1][0], i + 1, words)
        else:
            groups.append((i + 1, i + 1, words))
    return groups


def box_words(lower: np.ndarray, upper: np.ndarray, words: StateWords) -> str:
    """A box of states named as the system names them, e.g. ``vehicle 1 spacing error within +-0.16 m,
    velocity error within +-0.39 m/s; vehicles 2-3 ...`` or ``x_1 within +-0.5, x_2 within [-1, 2]``."""
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    if words.vehicles is None:
        return ", ".join(f"x_{j + 1} {within(lo, hi)}" for j, (lo, hi) in enumerate(zip(lower, upper, strict=True)))
    parts = []
    for first, last, text in _vehicle_groups(lower, upper):
        who = f"vehicle {first}" if first == last else f"vehicles {first}-{last}"
        parts.append(f"{who} {text}")
    return "; ".join(parts)


def start_claim(scale: float, lower: np.ndarray, upper: np.ndarray, words: StateWords) -> str:
    """The start set, the box ``[lower, upper]`` = ``scale * region`` (the certificate's units), in the
    system's words (what the CLI prints after ``start set:``); every coordinate at once."""
    box = box_words(lower, upper, words)
    return (f"all at once, s* = {_num(scale)} of the box: {box}; every such start converges to 0 and stays in "
            "the box")


def steps_below(fraction: float, eps: float) -> int:
    """The least k with ``(1 - eps)^k <= fraction`` (eps in (0, 1), fraction in (0, 1)), checked in float64."""
    k = max(1, math.ceil(math.log(fraction) / math.log1p(-eps)))
    while (1.0 - eps) ** k > fraction:
        k += 1
    return k


def convergence(eps: float | None, words: StateWords, fraction: float = CONVERGENCE_FRACTION) -> Convergence | None:
    """The time bound of the proven rate ``eps`` (None when no rate is proven)."""
    if eps is None or not 0.0 < eps < 1.0:
        return None
    k = steps_below(fraction, eps)
    pct = f"{100 * fraction:g}%"
    rate = (f", by the proven rate eps2 = {eps:.4g} per step: V(x_k) <= (1 - eps2)^k V(x_0) for a start in the "
            "certified set")
    if words.dt_s is None:
        time_s = None
        statement = (f"V below {pct} of its start within {k} steps{rate}; the model {words.model} states no "
                     f"sampling time: the bound is {k} of yours")
    else:
        time_s = k * words.dt_s
        statement = (f"V below {pct} of its start within {_num(time_s)} s ({k} steps of dt = {_num(words.dt_s)} s)"
                     f"{rate}; assumes the controller acts every dt, as the model does ({words.model})")
    return Convergence(fraction=fraction, rate=eps, steps=k, dt_s=words.dt_s, time_s=time_s, statement=statement)


def _region(region: RegionOfAttraction, report: VerificationReport, words: StateWords) -> RegionOfAttraction:
    update: dict[str, object] = {}
    box = region.start_box
    if box is not None and region.start_scale is not None and region.start_scale > 0.0:
        update["start_claim"] = start_claim(region.start_scale, np.asarray(box.lower), np.asarray(box.upper), words)
    decrease = report.conditions.get("decrease")
    if decrease is not None and decrease.proven is not None:
        update["convergence"] = convergence(decrease.proven.eps, words)
    return region.model_copy(update=update)


def in_own_words(report: VerificationReport, cert: Certificate) -> VerificationReport:
    """``report`` with its start set and time bound in ``cert``'s system's words; a linear system's report
    marked so that its JSON leaves out the platoon-only fields."""
    words = StateWords.of(cert)
    update: dict[str, object] = {"system": "platoon" if words.vehicles is not None else "linear"}
    if report.region_of_attraction is not None:
        update["region_of_attraction"] = _region(report.region_of_attraction, report, words)
    return report.model_copy(update=update)
