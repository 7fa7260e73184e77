"""A separable certificate for a *trained* controller (issue 31): any N, the paper's box, compositionally.

``trainer.separable`` builds W and h for a linear law ``u = k^T z``; this module takes the controller of a
``lyapcert/v1`` file instead (e.g. ``checkpoints/perf_n1.json``'s guide-trained, bias-free, piecewise-linear
network), keeps the modal W and h of a linear law ``k`` near it (``trainer.separable.modal_start``), lets the
pair MILPs certify the decays on a 3-vehicle probe (``trainer.separable.decays``: the pair groups do not
depend on N), and writes the N-vehicle document with ``c_{i+1} = (1 - margin) Q_i c_i`` and eps1 at half
the proven positivity limit.  Nothing is trained; ``python -m verifier verify FILE`` is the proof.

A controller with biases (a dead zone, like ``learned_n1``'s) has a homogeneous hole of about 0.002 x box, and
the pair tolerances the claim can absorb fall below HiGHS's resolution there (measured: ``bench/learned_beyond_n1.py``);
bias-free controllers (positively homogeneous) have no such hole.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from trainer.separable import (
    box_from_flags,
    decays,
    modal_start,
    positivity_eps1,
    separable_doc,
    weights_from_decays,
)
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json
from verifier.model.known_cases import l1_lyapunov_layers, modal_transform

log = logging.getLogger(__name__)


def _read(path: Path) -> dict | list | str | float | None:
    """The JSON document at ``path`` (raises ``ValueError`` with one line where it cannot be read)."""
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None


def controller_of(path: Path) -> dict:
    """The ``controller`` network of a lyapcert/v1 file (raises ``ValueError`` with one line if it has none)."""
    doc = _read(path)
    if not isinstance(doc, dict) or "controller" not in doc:
        raise ValueError(f"{path} has no controller")
    if doc.get("system", {}).get("dt", 0.1) != 0.1:
        raise ValueError(f"{path}: only dt = 0.1 s is supported")
    return doc["controller"]


def lyapunov_of(path: Path) -> dict:
    """The network V of a lyapcert/v1 file for N = 1 (``--w-from``): 2 inputs, bias-free (a positively homogeneous
    W, as the pair proofs' rates need); raises ``ValueError`` with one line otherwise."""
    doc = _read(path)
    try:
        V = doc["lyapunov"]
        layers, slope = V["layers"], float(V["activation"]["negative_slope"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: no network V to use as W ({exc})") from None
    if V.get("kind", "network") != "network" or len(layers[0]["weight"][0]) != 2:
        raise ValueError(f"{path}: W must be a network V of one vehicle (2 inputs)")
    if any(layer.get("bias") is not None and any(layer["bias"]) for layer in layers):
        raise ValueError(f"{path}: W must be bias-free (positively homogeneous)")
    return {"layers": layers, "slope": slope}


def build(vehicles: int, controller: dict, k: tuple[float, float], w_modes: tuple[float, float],
          h_modes: tuple[float, float], box: tuple[list[float], list[float]], eps2: float,
          margin: float = 0.02, w_from: dict | None = None) -> tuple[dict, dict[tuple[int, ...], float]]:
    """The module doc's document for ``vehicles`` and the probe's certified decays per pair group; ``w_from``
    (``lyapunov_of``): W is that network instead of the modal one, h stays modal (the same activation)."""
    w_layers, h_layers = modal_start(k, w_modes, h_modes)
    slope = 0.0
    if w_from is not None:
        slope, w_layers = w_from["slope"], w_from["layers"]
        h_layers = l1_lyapunov_layers(np.diag(h_modes) @ modal_transform(0.1, k), slope)
    probe = separable_doc(3, w_layers, h_layers, np.ones(3), controller, box, 1e-3, eps2, slope)
    groups3 = decays(probe)
    by_vehicle = {i: q for members, q in groups3.items() for i in members}
    if min(by_vehicle[1], by_vehicle[2]) <= 0.0 or (vehicles > 2 and by_vehicle[3] <= 0.0):
        raise ValueError(f"the pair MILPs certify no positive decay for these W, h: {groups3}")
    groups = {(i,): by_vehicle[min(i, 3)] for i in range(1, vehicles + 1)}
    c = weights_from_decays(vehicles, groups, margin)
    if not np.all(c > 0.0):
        raise ValueError(f"the weights c_(i+1) = (1 - margin) Q c_i underflow before vehicle {vehicles} (decays "
                         f"{groups3}): too small for this N")
    doc = separable_doc(vehicles, w_layers, h_layers, c, controller, box, 1e-3, eps2, slope)
    doc["eps1"] = positivity_eps1(doc)
    return doc, groups3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trainer.perf_separable", description=__doc__.splitlines()[0])
    p.add_argument("--controller", type=Path, required=True, help="the lyapcert/v1 file whose controller to certify")
    p.add_argument("--vehicles", type=int, default=100)
    p.add_argument("--gains", type=float, nargs=2, default=(1.23, 8.867), metavar=("KP", "KV"),
                   help="the linear law whose modal coordinates W and h use (near the controller's slopes)")
    p.add_argument("--w-modes", type=float, nargs=2, default=(1.0, 2.0), metavar=("SLOW", "FAST"))
    p.add_argument("--w-from", type=Path, metavar="FILE",
                   help="W: this N = 1 certificate's network V (bias-free) instead of the modal one")
    p.add_argument("--h-modes", type=float, nargs=2, default=(0.1, 5.0), metavar=("SLOW", "FAST"))
    p.add_argument("--box", default="paper", help="'paper' or a half-width for every vehicle")
    p.add_argument("--eps2", type=float, default=0.001)
    p.add_argument("--margin", type=float, default=0.02, help="c_{i+1} = (1 - margin) Q c_i")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.vehicles < 2:
        p.error("--vehicles must be >= 2 (N = 1 is the monolithic trainers' job)")
    started = time.perf_counter()
    try:
        controller = controller_of(args.controller)
        w_from = None if args.w_from is None else lyapunov_of(args.w_from)
        doc, groups = build(args.vehicles, controller, tuple(args.gains), tuple(args.w_modes), tuple(args.h_modes),
                            box_from_flags(args.box, None), args.eps2, args.margin, w_from)
    except ValueError as exc:
        log.error("error: %s", exc)
        return 2
    doc["metadata"] = {"verified": False, "perf_separable": {
        "command": "python -m trainer.perf_separable " + " ".join(sys.argv[1:] if argv is None else argv),
        "controller_from": str(args.controller),
        "certified_decays": {",".join(map(str, v)): q for v, q in groups.items()},
        "gains": list(args.gains), "w_modes": list(args.w_modes), "h_modes": list(args.h_modes),
        "w_from": None if args.w_from is None else str(args.w_from),
        "margin": args.margin, "wall_time_s": time.perf_counter() - started}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(certificate_to_json(Certificate.model_validate(doc)) + "\n")
    log.info("decays %s; c_N = %.3g; eps1 = %.3g; wrote %s (%.1f s); verify it: python -m verifier verify %s",
             json.dumps({",".join(map(str, v)): round(q, 5) for v, q in groups.items()}),
             doc["lyapunov"]["weights"][-1], doc["eps1"], args.out, time.perf_counter() - started, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
