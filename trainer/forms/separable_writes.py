"""The separable form's certificates: the 4-vehicle probe the oracle is asked about, and the N-vehicle
certificate written to ``DIR/checkpoint.json`` (proven: at certified decays, verified before it is
written; not proven: the last networks, unverified, with what was checked in ``metadata.checks``)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from trainer.config import TrainConfig
from trainer.forms.separable_nets import SeparableV, vehicle_boxes
from trainer.learning.sampling import SAMPLE_SEED
from trainer.model.models import ControllerNet
from trainer.run.checkpoint import write_checkpoint
from trainer.run.oracle import Oracle
from trainer.separable import (
    SampledPart,
    certified_decay,
    positivity_eps1,
    sampled_eps1,
    sampled_parts,
    separable_doc,
    weights_from_decays,
)
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json
from verifier.options import VerifyOptions

log = logging.getLogger(__name__)

PROBE_VEHICLES = 4
"""The oracle's platoon: vehicle 1, vehicle 2 (its predecessor has vehicle 1's box), vehicle 3 (the
followers' pair, at the trained decay) and vehicle 4 (the last, q = 0): every distinct pair MILP."""
FOLLOWER = 3
"""The probe vehicle whose pair MILP stands for vehicles 3..N of the N-vehicle certificate."""


class ProbeDocuments:
    """The current networks ``V`` (W, h) and ``pi`` as separable documents; ``oracle`` verifies the
    N-vehicle certificate before it is written to ``out_dir``; ``command`` goes into the metadata."""

    def __init__(self, cfg: TrainConfig, V: SeparableV, pi: ControllerNet, oracle: Oracle | None, out_dir: Path,
                 command: str, lead_decay: float):
        self.cfg, self.V, self.pi, self.oracle, self.out_dir = cfg, V, pi, oracle, out_dir
        self.command, self.lead_decay = command, lead_decay
        self.B1, self.B = vehicle_boxes(cfg)

    def document(self, vehicles: int, weights: np.ndarray, eps1: float) -> dict:
        """The current networks as a separable document for ``vehicles`` on the config's box."""
        act = self.cfg.nets.negative_slope
        w_layers = [{"weight": W.tolist(), "bias": None} for W, _ in self.V.W.arrays()]
        h_layers = [{"weight": W.tolist(), "bias": None} for W, _ in self.V.h.arrays()]
        ctrl_layers = [{"weight": W.tolist(), "bias": None if b is None else b.tolist()} for W, b in self.pi.arrays()]
        u = self.cfg.nets.u_max
        controller = {"activation": {"kind": "leaky_relu", "negative_slope": act}, "layers": ctrl_layers,
                      "output_bounds": {"lower": [-u], "upper": [u]}}
        box = (list(self.B1[0]) + list(self.B[0]), list(self.B1[1]) + list(self.B[1]))
        return separable_doc(vehicles, w_layers, h_layers, weights, controller, box, eps1, self.cfg.eps2, slope=act)

    def probe_weights(self) -> np.ndarray:
        """``c`` of the probe: ``q_1 = q_2 = lead_decay``, ``q_3 = decay``."""
        ql, q = self.lead_decay, self.cfg.separable.decay
        return np.array([1.0, ql, ql * ql, ql * ql * q])

    def final(self, episode: int, wall_s: float) -> tuple[Path, bool]:
        """Write the N-vehicle certificate at the trained decays (just proven), then certify larger decays
        by bisection from them (8 steps per pair group) and write it again with them; (the file, whether
        the oracle verified the last one)."""
        cfg = self.cfg
        probe = SeparableProblem.from_certificate(
            Certificate.model_validate(self.document(PROBE_VEHICLES, self.probe_weights(), 1e-9)))
        # the groups that stand for vehicles of the N-vehicle certificate (not the probe's last vehicle)
        groups_probe = [p for p in probe.parts if p.kind == "pair" and p.vehicles != (PROBE_VEHICLES,)]
        path, _ = self._write({p.vehicles: p.q for p in groups_probe}, episode, wall_s)
        log.info("wrote %s at the trained decays; certifying larger ones", path)
        options = VerifyOptions.of(workers=cfg.oracle.workers)
        decays = {p.vehicles: certified_decay(probe, p, options, steps=8, lo=p.q) for p in groups_probe}
        path, verified = self._write(decays, episode, wall_s)
        log.info("certified decays %s; wrote %s", decays, path)
        return path, verified

    def _write(self, decays: dict[tuple[int, ...], float], episode: int, wall_s: float) -> tuple[Path, bool]:
        """The N-vehicle certificate with ``c_{i+1} = (1 - weight_margin) Q_i c_i`` (the followers share the
        probe's last group), eps1 at half the proven positivity limit, verified by the oracle before it is
        written (``metadata.verified``)."""
        cfg = self.cfg
        by_vehicle = {i: q for members, q in decays.items() for i in members}
        groups = {(i,): by_vehicle[min(i, FOLLOWER)] for i in range(1, cfg.vehicles + 1)}
        margin = cfg.separable.weight_margin
        c = weights_from_decays(cfg.vehicles, groups, margin)
        doc = self.document(cfg.vehicles, c, 1e-9)
        doc["eps1"] = positivity_eps1(doc)
        assert self.oracle is not None  # only a proven probe comes here
        answer = self.oracle.verify(Certificate.model_validate(doc))
        doc["metadata"] = {"trainer": {"command": self.command, "config": cfg.as_dict(), "episode": episode,
                                       "wall_time_s": wall_s},
                           "separable": {"certified_decays": {",".join(map(str, v)): q for v, q in decays.items()},
                                         "margin": margin, "storage": cfg.separable.storage},
                           "verified": answer.verified}
        if not answer.verified:
            log.warning("the %d-vehicle certificate was not verified (%s)", cfg.vehicles, answer.error or "see report")
        text = certificate_to_json(Certificate.model_validate(doc))
        return write_checkpoint(self.out_dir, text, answer.verified), answer.verified

    def unverified(self, episode: int, wall_s: float, last_parts: dict[str, str]) -> Path:
        """The last networks as the N-vehicle certificate, ``metadata.verified = false``: weights from the
        trained decays (``c_{i+1} = q_i c_i``, nothing certified), eps1 at half the sampled positivity limit,
        and ``metadata.checks`` saying what was checked (sampled values of every part of the proof, the
        probe's last MILP answers ``last_parts`` if any) and what was not (no MILP proved anything for this
        file)."""
        cfg = self.cfg
        groups = {(i,): (self.lead_decay if i < FOLLOWER else cfg.separable.decay) for i in range(1, cfg.vehicles + 1)}
        c = weights_from_decays(cfg.vehicles, groups, 0.0)
        doc = self.document(cfg.vehicles, c, 0.0)
        rng = np.random.default_rng(cfg.seed * SAMPLE_SEED)
        doc["eps1"] = sampled_eps1(doc, cfg.sampled_checks, rng)
        parts: list[SampledPart] = sampled_parts(Certificate.model_validate(doc), cfg.sampled_checks, rng)
        if self.oracle is None:
            milp = "none: --no-verify (no MILP was solved; nothing is proven)"
        elif last_parts:
            milp = (f"the {PROBE_VEHICLES}-vehicle probe's parts at episode {episode} (not all proven): "
                    + ", ".join(f"{name} {status}" for name, status in last_parts.items())
                    + f"; this {cfg.vehicles}-vehicle certificate was not given to the verifier")
        else:
            milp = "none: the last probe got no answer from the verifier (nothing is proven)"
        doc["metadata"] = {
            "trainer": {"command": self.command, "config": cfg.as_dict(), "episode": episode, "wall_time_s": wall_s},
            "separable": {"trained_decays": {"lead_decay": self.lead_decay, "decay": cfg.separable.decay},
                          "margin": 0.0},
            "checks": {
                "milp": milp,
                "sampled": {"points_per_part": cfg.sampled_checks,
                            "worst_values": {p.name: p.value for p in parts},
                            "violated": [p.name for p in parts if p.violated]},
                "eps1": "half the smallest sampled c_i W(z) / ||z||_1 (sampled, not proven)",
                "not_checked": "the claim itself: sampled values <= 0 prove nothing; verify this file with "
                               "python -m verifier verify",
            },
            "verified": False,
        }
        path = write_checkpoint(self.out_dir, certificate_to_json(Certificate.model_validate(doc)), verified=False)
        log.info("wrote %s (unverified: %s)", path, "sampled checks only" if self.oracle is None else "no proof")
        return path
