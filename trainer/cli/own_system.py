"""``python -m trainer --system SYSTEM.json``: an own system's option values (issue 33).

``SYSTEM.json`` (``verifier.model.system_file``, docs/own_system.md) gives the system, the target box, the margins
``eps1``/``eps2`` and optionally the clamp (``output_bounds``, symmetric and the same on every input: the
trainer's clamp is ``+-u_max``).  A linear system becomes ``TrainConfig.plant`` (``trainer.model.linear_plant``:
the controller sees the whole state; the LQR start); a platoon file sets ``--vehicles``, ``--dt`` and the
box.  What the file gives cannot be given again as a flag, and on a linear system the platoon-only options
are refused, all named in one line.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from trainer.model.linear_plant import LinearPlant
from verifier.model.certificate import LinearSystem
from verifier.model.certificate_io import CertificateError
from verifier.model.system_file import SystemFile, load_system

FROM_FILE = ("box", "eps1", "eps2")
"""Options (dests) that SYSTEM.json sets; ``nets.u_max`` too where it has ``output_bounds``."""
PLATOON_ONLY = ("vehicles", "dt", "pole", "nets.gains", "nets.contraction_target", "nets.mirrored_controller",
                "nets.init_controller", "losses.safe_distance", "losses.desired_distance", "losses.w_safe")
"""Options (dests) of the platoon (its vehicles, gains, gaps) that an own linear system refuses."""
PLATOON_SECTIONS = ("long_guide.", "separable.")
"""Whole option groups of the platoon (the long-platoon guide loss, the separable form)."""


def _u_max(spec: SystemFile, path: Path) -> float | None:
    bounds = spec.output_bounds
    if bounds is None:
        return None
    u = bounds.upper[0]
    if any(hi != u for hi in bounds.upper) or any(lo != -u for lo in bounds.lower):
        raise ValueError(f"--system {path}: output_bounds must be +-u_max, the same on every input (the trainer's "
                         f"clamp), got lower {bounds.lower}, upper {bounds.upper}")
    return float(u)


def system_values(values: dict[str, Any], flag: Callable[[str], str]) -> dict[str, Any]:
    """``values`` (``{dest: value}``, with ``system`` the file's path) with the file's system, box and margins
    (and ``nets.u_max`` from its ``output_bounds``); ValueError (one line) for a bad file or refused options,
    each named by ``flag(dest)``."""
    path = Path(values["system"])
    try:
        spec = load_system(path)
    except CertificateError as exc:
        text = str(exc)
        raise ValueError(text if str(path) in text else f"--system {path}: {text}") from None
    linear = isinstance(spec.system, LinearSystem)
    u_max = _u_max(spec, path)
    twice = [d for d in values if d in FROM_FILE or (d == "nets.u_max" and u_max is not None)]
    if twice:
        raise ValueError(f"--system {path} sets {', '.join(flag(d) for d in twice)} (region, eps1, eps2, "
                         "output_bounds); leave the flags out")
    if linear:
        refused = [d for d in values if d in PLATOON_ONLY or d.startswith(PLATOON_SECTIONS)
                   or (d == "nets.lyapunov_form" and values[d] == "separable")]
        if refused:
            named = [flag(d) + (" separable" if d == "nets.lyapunov_form" else "") for d in refused]
            raise ValueError(f"--system {path} is a linear system; platoon only: {', '.join(dict.fromkeys(named))}")
    out = {k: v for k, v in values.items() if k != "system"}
    out.update(box=(list(spec.region.lower), list(spec.region.upper)), eps1=spec.eps1, eps2=spec.eps2)
    if u_max is not None:
        out["nets.u_max"] = u_max
    if linear:
        out.update(vehicles=1, plant=LinearPlant.of(spec.system))
    else:
        out.update(vehicles=spec.system.vehicles, dt=spec.system.dt)
    return out
