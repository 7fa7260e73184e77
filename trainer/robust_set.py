"""A polyhedral V for the robust claim (issue 30): the maximal robust invariant set of the linear loop.

``python -m trainer.robust_set --vehicles N --a-max A --gains K_P K_V --out FILE`` builds, for the platoon
(paper eq. 5, the paper's box, ``verifier.compiled.disturbance``: the leader's ``|a_0| <= a_max`` enters vehicle 1's
speed error as ``dt a_0``) under the linear law ``u_i = k . x_i`` clamped to ``+-u_max``, the symmetric polytope

    P = {x : |c_j . x| <= 1 for every row c_j of C}

as the largest set (the limit of ``P_{t+1} = P_t intersect Pre(P_t)``, from ``P_0`` = the box shrunk by
``margin`` and the linear region ``|k . x_i| <= (1 - margin) u_max``, so the clamp is off on P) with, for
every x in P, every row c and ``e = dt e_{x_12}``:

* robust:  ``|c M x| + |c e| a_max <= 1 - margin``   (``M x + e a_0`` in ``(1 - margin) P`` for ``|a_0| <= a_max``)
* nominal: ``|c M x| <= lam``                        (``V(M x) <= lam V(x)``: the decrease with eps2 <= 1 - lam)

i.e. a new row ``c M / min(lam, 1 - margin - |c e| a_max)`` per row; a row that an LP (HiGHS via scipy) shows
redundant (``max c' x`` over the current P at most ``1 + 1e-9``) is dropped; it stops when no row is new.  Its
gauge ``V(x) = max_j |c_j . x|`` (``verifier.model.polyhedral``: an exact bias-free ReLU network) with the sublevel
claim at rho = 1 then claims exactly what P satisfies (``--spacing-max`` narrows every spacing error's
bound, e.g. to keep a gap above a minimum gap; ``--headway``/``--min-gap`` go into the system); the margins
make every MILP bound strict, so the verifier (not this construction) decides.  ``eps1 = 0.5 / sum(b)``:
P's box rows give ``V(x) >= max_i |x_i| / b_i >= ||x||_1 / sum(b)``.  ``s* = 1 / max_box V`` (V's largest
value on the box, at a corner).
The certificate's metadata holds the command.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linprog

from trainer.start_set import polyhedral_certificate
from trainer.start_set_config import paper_half_widths
from verifier.compiled.linear import closed_loop_matrix
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RobustSetConfig:
    """The construction's settings (defaults written once; the flags are derived from these fields)."""

    vehicles: int = 1
    a_max: float = 1.0
    gains: tuple[float, float] = (1.0, 2.0)
    u_max: float = 5.0
    dt: float = 0.1
    lam: float = 0.995
    margin: float = 1e-3
    eps2: float = 0.004
    max_rounds: int = 500
    spacing_max: float = 0.0  # > 0: every vehicle's spacing-error bound in the region [m] (0: the paper's 2 m)
    headway: float = 0.0  # > 0: the system's headway d [m] (0: none declared)
    min_gap: float = 0.0  # > 0: the system's minimum gap g [m] (needs headway)


def half_widths(config: RobustSetConfig) -> np.ndarray:
    """The region's half-widths: the paper's box, every spacing error bounded by ``spacing_max`` where set."""
    b = paper_half_widths(config.vehicles)
    if config.spacing_max > 0.0:
        b[0::2] = config.spacing_max
    return b


def _redundant(C: np.ndarray, row: np.ndarray) -> bool:
    """Whether ``|row . x| <= 1`` holds on ``{|C x| <= 1}`` (an LP; a bounded P: the box rows are in C)."""
    res = linprog(-row, A_ub=np.vstack([C, -C]), b_ub=np.ones(2 * len(C)), bounds=[(None, None)] * len(row),
                  method="highs")
    if res.status != 0:
        raise RuntimeError(f"the redundancy LP failed: {res.message}")
    return -float(res.fun) <= 1.0 + 1e-9


def robust_forms(config: RobustSetConfig) -> np.ndarray:
    """The rows C (J, 2N) of the module doc's P; raises ``ValueError`` where no such set exists (a row's
    scale ``1 - margin - |c e| a_max`` is not positive: a_max too large for these gains)."""
    N = config.vehicles
    M = closed_loop_matrix(N, config.dt, config.gains)
    e = np.zeros(2 * N)
    e[1] = config.dt
    b = half_widths(config)
    k = np.asarray(config.gains, dtype=np.float64)
    rows = [np.eye(2 * N)[i] / (b[i] * (1.0 - config.margin)) for i in range(2 * N)]
    for i in range(N):
        r = np.zeros(2 * N)
        r[2 * i: 2 * i + 2] = k / (config.u_max * (1.0 - config.margin))
        rows.append(r)
    C = np.array(rows)
    frontier = C
    for _ in range(config.max_rounds):
        added: list[np.ndarray] = []
        for c in frontier:
            s = min(config.lam, 1.0 - config.margin - abs(float(c @ e)) * config.a_max)
            if not s > 0.0:
                raise ValueError(f"no robust invariant set for a_max = {config.a_max:g} m/s^2 with gains "
                                 f"{config.gains}: a row's margin {s:.3g} is not positive")
            new = c @ M / s
            if not _redundant(np.vstack([C, *added]), new):
                added.append(new)
        if not added:
            break
        frontier = np.array(added)
        C = np.vstack([C, frontier])
        log.info("round: %d rows (+%d)", len(C), len(added))
    else:
        raise ValueError(f"no fixed point after {config.max_rounds} rounds")
    keep = list(range(len(C)))  # drop the rows the later ones made redundant
    for j in range(len(C) - 1, -1, -1):
        others = [i for i in keep if i != j]
        if _redundant(C[others], C[j]):
            keep = others
    return C[keep]


def start_scale_of(C: np.ndarray, config: RobustSetConfig) -> float:
    """``1 / max_box V`` for ``V = max_j |C[j] x|`` on the region (attained at a corner)."""
    return float(1.0 / np.max(np.abs(C) @ half_widths(config)))


def certificate(C: np.ndarray, config: RobustSetConfig, metadata: dict | None = None) -> Certificate:
    """The robust sublevel certificate of ``V = max_j |C[j] x|`` at rho = 1 (module doc)."""
    b = half_widths(config)
    system = {"kind": "platoon", "vehicles": config.vehicles, "dt": config.dt, "leader_accel_max": config.a_max}
    if config.headway > 0.0:
        system["headway"] = config.headway
    if config.min_gap > 0.0:
        system["min_gap"] = config.min_gap
    return polyhedral_certificate(C, b, system, config.gains, config.u_max, 0.5 / float(b.sum()), config.eps2, 1.0,
                                  metadata)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    parser = argparse.ArgumentParser(prog="python -m trainer.robust_set", description=__doc__.split("\n")[0])
    for name, value in asdict(RobustSetConfig()).items():
        flag = "--" + name.replace("_", "-")
        if isinstance(value, tuple):
            parser.add_argument(flag, type=float, nargs=len(value), default=value)
        else:
            parser.add_argument(flag, type=type(value), default=value)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    config = RobustSetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in vars(args).items()
                                if k != "out"})
    try:
        C = robust_forms(config)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    s = start_scale_of(C, config)
    command = "python -m trainer.robust_set " + shlex.join(sys.argv[1:] if argv is None else argv)
    cert = certificate(C, config, {"trainer": {"command": command, "config": asdict(config), "facets": len(C),
                                               "start_scale_claimed": s}})
    args.out.write_text(certificate_to_json(cert))
    print(f"{len(C)} facets, s* = {s:.4f} (1 / max_box V); wrote {args.out}; verify: python -m verifier verify "
          f"{args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
