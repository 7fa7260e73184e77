"""Algorithm 1 for the robust claim (issue 30): ``python -m trainer --leader-accel-max A``.

With a leader bound ``A`` > 0 [m/s^2] the network form writes, instead of the box claim (which cannot hold
near 0 under a disturbance), the sublevel claim on the curriculum box ``[lo, hi]`` at the level

    rho = robust_level_fraction * min of V over 4096 seeded points of the box's faces   (float64)

with ``system.leader_accel_max: A``: the verifier then proves positivity on the box, the decrease on
``S = {x in box : V(x) <= rho}`` while the leader cruises (a_0 = 0), and the robust claim (``robust_invariance``,
``robust_level``: S invariant for every leader with ``|a_0(k)| <= A``).  ``RobustTerm`` adds to the loss
assembly (the inner loop and ``train(D)``), with ``f(x, a_0) = f(x) + dt a_0 e_{x_12}`` (the leader's
acceleration enters vehicle 1's speed error, ``verifier.compiled.disturbance``) and rho as above but on the term's own
face points (differentiable: rho moves with V), for ``a_0`` in {-A, +A}, one uniform a_0 per point and, for a
verifier counterexample, its own a_0:

* ``relu(V(f(x, a_0)) / rho - 1 + margin)`` on S (the level);
* ``relu(|f(x, a_0)_j| / b_j - 1 + margin)`` on S (the box; trains pi);
* ``relu(1 + margin - V(x) / rho)`` where ``f(x, a_0)`` leaves the box (such an x must leave S; trains V).

Points: 256 uniform points of the target box, 256 of its faces and up to 128 of the verifier's robust
counterexamples (``add``: the pair (x, d) with its neighbourhood, kept in a ``trainer.learning.dataset.ViolationSet``
with its disturbances).  A = 0 (the default) changes nothing: no term, the box claim.
"""

from __future__ import annotations

import json

import numpy as np
import torch

from trainer.config import TrainConfig
from trainer.learning.dataset import ViolationSet
from trainer.learning.sampling import on_faces, uniform
from trainer.model.dynamics import dynamics
from trainer.model.models import Networks
from verifier.claims.robust import ROBUST_CONDITIONS
from verifier.compiled.problem import Problem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json, parse_certificate
from verifier.results import Status, VerificationReport

FACE_POINTS = 4096
"""Points of the box's faces whose smallest V sets the written level (seeded: the same box, the same rho)."""
FACE_SEED = 20261224


def robust_certificate(cert: Certificate, a_max: float, fraction: float) -> Certificate:
    """``cert`` (the box claim on its region) as the robust sublevel claim: ``system.leader_accel_max: a_max``
    and ``claim: {sublevel, rho}``, rho = ``fraction`` times the smallest V on ``FACE_POINTS`` seeded points
    of the region's faces (module doc)."""
    lo, hi = cert.region.arrays()
    faces = on_faces(np.random.default_rng(FACE_SEED), lo, hi, FACE_POINTS)
    rho = fraction * float(Problem.from_certificate(cert).V(faces).min())
    doc = json.loads(certificate_to_json(cert))
    doc["system"]["leader_accel_max"] = a_max
    doc["claim"] = {"kind": "sublevel", "rho": rho}
    return parse_certificate(doc)


def robust_counterexamples(report: VerificationReport) -> list[tuple[np.ndarray, np.ndarray]]:
    """The report's robust counterexamples: ``(x (n,), d (N + 1,))``, d = (a_0 [m/s^2], w_1..w_N [m/s])."""
    out = []
    for name in ROBUST_CONDITIONS:
        res = report.conditions.get(name)
        if res is not None and res.status is Status.VIOLATED and res.counterexample is not None \
                and res.disturbance is not None:
            out.append((np.asarray(res.counterexample, dtype=np.float64), np.asarray(res.disturbance)))
    return out


def robust_note(report: VerificationReport | None) -> str:
    """``robust_invariance STATUS, robust_level STATUS`` of a report ("" without them)."""
    if report is None:
        return ""
    return ", ".join(f"{n} {report.conditions[n].status.value}" for n in ROBUST_CONDITIONS if n in report.conditions)


class RobustTerm:
    """The robust-invariance loss of the module doc (``trainer.learning.learner.ExtraTerm``; part of ``train(D)``
    too)."""

    name = "robust"
    in_repair = True

    def __init__(self, cfg: TrainConfig, rng: np.random.Generator):
        self.lo, self.hi = np.asarray(cfg.box_lower, dtype=np.float64), np.asarray(cfg.box_upper, dtype=np.float64)
        self.a_max, self.fraction = cfg.leader_accel_max, cfg.robust_level_fraction
        self.weight, self.margin, self.dt = cfg.losses.robust_weight, cfg.losses.robust_margin, cfg.dt
        self.rng, self.dyn = rng, dynamics(cfg)
        self.pairs = ViolationSet(len(self.lo), max_size=cfg.dataset_max, disturbance_dim=cfg.vehicles + 1)
        self.neighbourhood, self.radius = cfg.neighbourhood, cfg.neighbourhood_radius

    def add(self, x: np.ndarray, d: np.ndarray) -> None:
        """A robust counterexample (x (n,), d (N + 1,)) and its neighbourhood, all with d."""
        self.pairs.add_neighbourhood(self.rng, x, self.lo, self.hi, self.neighbourhood, self.radius, d)

    def __call__(self, networks: Networks) -> torch.Tensor:
        V, pi, m, n = networks.V, networks.pi, self.margin, len(self.lo)
        P, Dp = self.pairs.sample_pairs(self.rng, min(128, len(self.pairs)))
        X = np.vstack([uniform(self.rng, self.lo, self.hi, 256), on_faces(self.rng, self.lo, self.hi, 256), P])
        own = np.concatenate([self.rng.uniform(-self.a_max, self.a_max, size=len(X) - len(P)),
                              np.nan_to_num(Dp[:, 0], nan=0.0)])  # a counterexample's own a_0
        x = torch.tensor(X, dtype=torch.float64)
        b = torch.tensor(np.maximum(-self.lo, self.hi), dtype=torch.float64)
        rho = self.fraction * V(torch.tensor(on_faces(self.rng, self.lo, self.hi, 512), dtype=torch.float64)).min()
        rho = rho.clamp_min(1e-9)
        v = V(x) / rho
        inside = (v <= 1.0).to(torch.float64)
        F = self.dyn.closed_loop(pi, x)
        total = x.new_zeros(())
        for a0 in (np.full(len(X), -self.a_max), np.full(len(X), self.a_max), own):
            shift = torch.zeros((len(X), n), dtype=torch.float64)
            shift[:, 1] = self.dt * torch.tensor(a0, dtype=torch.float64)
            Fa = F + shift
            box = (Fa.abs() / b - 1 + m).max(dim=1).values
            total = total + (torch.relu(V(Fa) / rho - 1 + m) * inside).mean() + (torch.relu(box) * inside).mean() \
                + (torch.relu(1 + m - v) * (box > 0.0).to(torch.float64)).mean()
        return self.weight * total
