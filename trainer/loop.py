"""Algorithm 1 of the paper: guided learning of a controller and a Lyapunov network, with the verifier
as the oracle of counterexamples and a box curriculum.

Per episode (the outer loop):

1. the initial state is the verifier's latest worst-case counterexample (positivity and decrease take
   turns) or, when there is none, a random point of the current box;
2. inner loop: simulate the closed loop from it with pi; at each step take one optimiser step on
   ``L_V + L_pi`` (L_V on the current state, a minibatch of D and random box points) and add the state
   to D if it violates a condition at the trained margins;
3. export the certificate of the current box; a sampled float64 check first (a real violation found
   there saves the MILP call), then the verifier (mode ``worst``) on both conditions;
4. verified: save the certificate and grow the box (stop at the target); otherwise put the
   counterexamples and their neighbourhoods in D and train on D plus random box points for some epochs.

``train(...)`` drives it; state is saved after every episode (``state``), rows go to ``history``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from trainer.config import TrainConfig
from trainer.curriculum import BoxCurriculum
from trainer.dataset import ViolationSet
from trainer.history import EpisodeRecord, append_row, plot, truncate
from trainer.oracle import Oracle, VerifierAnswer
from trainer.sampling import on_faces, sampled_check, uniform
from trainer.state import load_state, save_state
from verifier.certificate import Certificate, certificate_to_json

log = logging.getLogger(__name__)

ProgressFn = Callable[[EpisodeRecord], None]


@dataclass(frozen=True)
class TrainResult:
    """``certified_scale``: the largest certified box scale (0: none); ``checkpoint``: DIR/checkpoint.json."""

    certified: bool
    certified_scale: float
    episodes: int
    episode_certified: int | None
    wall_s: float
    checkpoint: Path | None


def _condition_fields(answer: VerifierAnswer, name: str) -> tuple[str, float | None, float | None, Any]:
    assert answer.report is not None
    res = answer.report.conditions.get(name)
    if res is None:
        return "unknown", None, None, None
    return res.status.value, res.max_violation, res.upper_bound, res.counterexample


class Trainer:
    """One training run in ``out_dir`` (see the module doc); ``oracle=None`` trains without verifying."""

    def __init__(
        self,
        config: TrainConfig,
        oracle: Oracle | None,
        out_dir: Path,
        command: str = "",
        progress: ProgressFn | None = None,
    ):
        import torch

        from trainer.dynamics import PlatoonDynamics
        from trainer.models import ControllerNet, L1LyapunovNet, LyapunovNet, MirroredControllerNet

        self.cfg = config
        self.oracle = oracle
        self.out_dir = Path(out_dir)
        self.command = command
        self.progress = progress
        nets = config.nets
        torch.manual_seed(config.seed)
        self.rng = np.random.default_rng(config.seed)
        if nets.lyapunov_form == "l1":
            self.V = L1LyapunovNet(config.state_dim, nets.lyapunov_hidden, nets.negative_slope)
        else:
            self.V = LyapunovNet(config.state_dim, nets.lyapunov_hidden, nets.negative_slope)
        if nets.mirrored_controller:
            self.pi = MirroredControllerNet(nets.hidden, nets.negative_slope, nets.u_max)
        else:
            self.pi = ControllerNet(nets.hidden, nets.negative_slope, nets.controller_bias, nets.u_max)
        if nets.init == "linear":
            self._linear_init()
        self.dyn = PlatoonDynamics(config.vehicles, config.dt)
        params = list(self.V.parameters()) + list(self.pi.parameters())
        self.opt = torch.optim.Adam(params, lr=config.lr, weight_decay=config.losses.weight_decay)
        self.D = ViolationSet(config.state_dim, config.dataset_max)
        self.curriculum = BoxCurriculum(config.initial_scale, config.growth)
        self.episode = 0
        self.pending: list[np.ndarray] = []
        self.elapsed_s = 0.0
        self.episode_certified: int | None = None
        self.best_cert_json: str | None = None
        self.anchor: dict[str, Any] | None = None  # the latest verified networks (rollback target)
        self.failures = 0  # consecutive episodes without a certificate since the last one

    # -- set-up -------------------------------------------------------------------------------------
    def _linear_init(self) -> None:
        import torch

        from trainer.linear_init import controller_layers, l1_lyapunov, lyapunov_layers

        nets, cfg = self.cfg.nets, self.cfg
        lin = l1_lyapunov(cfg.vehicles, cfg.dt, nets.gains, target=nets.contraction_target, eps1=cfg.eps1)
        log.info(
            "linear init: k = %s, ||T M T^-1||_1 = %.4f, V >= %.4f ||x||_1",
            nets.gains,
            lin.contraction,
            lin.positivity,
        )
        self.V.set_weights(lyapunov_layers(lin.T, nets.lyapunov_hidden, nets.negative_slope))
        self.pi.set_weights(controller_layers(nets.gains, nets.hidden, nets.negative_slope))
        if nets.init_noise > 0:
            with torch.no_grad():
                for p in list(self.V.parameters()) + list(self.pi.parameters()):
                    p.add_(nets.init_noise * p.abs().max() * torch.randn_like(p))

    # -- resume -------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        import torch

        return {
            "config": self.cfg.as_dict(),
            "V": self.V.state_dict(),
            "pi": self.pi.state_dict(),
            "opt": self.opt.state_dict(),
            "D": self.D.state(),
            "curriculum": (self.curriculum.scale, self.curriculum.certified_scale),
            "episode": self.episode,
            "pending": [p.tolist() for p in self.pending],
            "elapsed_s": self.elapsed_s,
            "episode_certified": self.episode_certified,
            "best_cert_json": self.best_cert_json,
            "anchor": self.anchor,
            "failures": self.failures,
            "np_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        import torch

        self.V.load_state_dict(state["V"])
        self.pi.load_state_dict(state["pi"])
        self.opt.load_state_dict(state["opt"])
        self.D.load(state["D"])
        self.curriculum.scale, self.curriculum.certified_scale = state["curriculum"]
        self.episode = state["episode"]
        self.pending = [np.asarray(p) for p in state["pending"]]
        self.elapsed_s = state["elapsed_s"]
        self.episode_certified = state["episode_certified"]
        self.best_cert_json = state["best_cert_json"]
        self.anchor = state.get("anchor")
        self.failures = state.get("failures", 0)
        self.rng.bit_generator.state = state["np_rng"]
        torch.set_rng_state(state["torch_rng"])

    @classmethod
    def resume(
        cls,
        out_dir: Path,
        oracle: Oracle | None,
        command: str = "",
        progress: ProgressFn | None = None,
        episodes: int | None = None,
    ) -> Trainer:
        """Rebuild a run from ``out_dir/state.pt`` (its own config, ``episodes`` replaced if given; history
        rows past the saved episode are dropped)."""
        state = load_state(Path(out_dir))
        config = TrainConfig.from_dict(state["config"])
        if episodes is not None:
            config = replace(config, episodes=episodes)
        trainer = cls(config, oracle, out_dir, command, progress)
        trainer.load_state_dict(state)
        truncate(trainer.out_dir / "history.csv", trainer.episode)
        log.info("resumed %s at episode %d, box scale %.3f", out_dir, trainer.episode, trainer.curriculum.scale)
        return trainer

    # -- pieces of an episode -----------------------------------------------------------------------
    def _tensor(self, X: np.ndarray):
        import torch

        from trainer.models import DTYPE

        return torch.as_tensor(np.atleast_2d(X), dtype=DTYPE)

    def _random_box_points(self, lo: np.ndarray, hi: np.ndarray, count: int) -> np.ndarray:
        half = count // 2
        return np.concatenate([uniform(self.rng, lo, hi, half), on_faces(self.rng, lo, hi, count - half)])

    def _loss(self, X_state: np.ndarray, X_guide: np.ndarray, lo: np.ndarray, hi: np.ndarray):
        from trainer.losses import LossTerms, clamp_headroom_loss, guide_loss, lyapunov_loss

        cfg, lc = self.cfg, self.cfg.losses
        x = self._tensor(X_state)
        lv = lyapunov_loss(self.V, self.pi, self.dyn, x, cfg.eps1, cfg.eps2, lc)
        lpi = lc.guide_weight * guide_loss(self.pi, self.dyn, self._tensor(X_guide), lc)
        if lc.clamp_weight > 0:
            verts = self._tensor(self._vehicle_boundary(16))
            lclamp = lc.clamp_weight * clamp_headroom_loss(self.pi, verts, lc)
        else:
            lclamp = x.new_zeros(())
        return LossTerms(lv, lpi, lclamp)

    def _vehicle_boundary(self, count: int) -> np.ndarray:
        """Each vehicle's own error box of the *target* box: its 4 vertices and ``count`` boundary points,
        stacked (N * (4 + count), 2).  The clamp headroom is enforced there from the first episode on, so
        every curriculum stage (and every rollback target) keeps the clamp inactive on the final box."""
        lo, hi = self.cfg.box(1.0)
        pts = []
        for i in range(self.cfg.vehicles):
            vlo, vhi = lo[2 * i : 2 * i + 2], hi[2 * i : 2 * i + 2]
            corners = np.array([[vlo[0], vlo[1]], [vlo[0], vhi[1]], [vhi[0], vlo[1]], [vhi[0], vhi[1]]])
            pts += [corners, on_faces(self.rng, vlo, vhi, count)]
        return np.concatenate(pts)

    def _violates(self, x: np.ndarray) -> bool:
        import torch

        from trainer.losses import decrease_violation, positivity_violation

        cfg, lc = self.cfg, self.cfg.losses
        with torch.no_grad():
            t = self._tensor(x)
            pos = positivity_violation(self.V, t, cfg.eps1 * lc.pos_margin)
            dec = decrease_violation(self.V, self.pi, self.dyn, t, cfg.eps2 + lc.dec_margin)
        return bool(pos.item() > 0 or dec.item() > 0)

    def _start_state(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, str]:
        while self.pending:
            x = np.clip(self.pending.pop(0), lo, hi)
            if np.abs(x).sum() > self.cfg.stop_norm:
                return x, "counterexample"
        return self._random_box_points(lo, hi, 2)[self.rng.integers(0, 2)], "random"

    def _inner_loop(self, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[int, float, float]:
        """Simulate from x0, one optimiser step per step; returns (steps, mean L_V, mean L_pi)."""
        import torch

        cfg = self.cfg
        x = x0.copy()
        lv_sum = lpi_sum = 0.0
        steps = 0
        stop = cfg.stop_norm * float(np.abs(hi).max())
        for _ in range(cfg.inner_steps):
            if np.abs(x).sum() < stop:
                break
            if self._violates(x):
                self.D.add(x)
            k = cfg.batch // 2
            X = np.concatenate([x[None, :], self.D.sample(self.rng, k), self._random_box_points(lo, hi, k)])
            G = np.concatenate([x[None, :], uniform(self.rng, lo, hi, 15)])
            terms = self._loss(X, G, lo, hi)
            self.opt.zero_grad()
            terms.total.backward()
            self.opt.step()
            lv_sum += terms.lyapunov.item()
            lpi_sum += terms.guide.item()
            steps += 1
            with torch.no_grad():
                x = self.dyn.closed_loop(self.pi, self._tensor(x)).numpy()[0]
        return steps, lv_sum / max(steps, 1), lpi_sum / max(steps, 1)

    def _train_on_D(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """``train(D)``: epochs over D plus as many random box points, minibatches of ``batch``, on L_V and
        L_clamp only (the guide loss acts in the inner loop)."""
        cfg = self.cfg
        for _ in range(cfg.train_epochs):
            pool = np.concatenate([self.D.points, self._random_box_points(lo, hi, max(len(self.D), cfg.batch))])
            order = self.rng.permutation(pool.shape[0])
            for start in range(0, pool.shape[0], cfg.batch):
                X = pool[order[start : start + cfg.batch]]
                terms = self._loss(X, uniform(self.rng, lo, hi, 16), lo, hi)
                self.opt.zero_grad()
                (terms.lyapunov + terms.clamp).backward()  # train(D) repairs the conditions: no guide loss
                self.opt.step()

    def certificate(self, lo: np.ndarray, hi: np.ndarray, metadata: dict[str, Any] | None = None) -> Certificate:
        from trainer.export import to_certificate

        cfg = self.cfg
        return to_certificate(self.V, self.pi, cfg.vehicles, cfg.dt, lo, hi, cfg.eps1, cfg.eps2, metadata)

    def _metadata(self, answer: VerifierAnswer | None, scale: float) -> dict[str, Any]:
        meta: dict[str, Any] = {
            "trainer": {
                "command": self.command,
                "episode": self.episode,
                "episodes_run": self.episode,
                "box_scale": scale,
                "wall_s": round(self.elapsed_s, 2),
                "config": self.cfg.as_dict(),
                "oracle": None if self.oracle is None else self.oracle.name,
                "oracle_mode": getattr(self.oracle, "mode", None),
            },
            "verified": bool(answer is not None and answer.verified),
        }
        if answer is not None and answer.report is not None:
            meta["verifier"] = {
                name: {
                    "status": r.status.value,
                    "max_violation": r.max_violation,
                    "upper_bound": r.upper_bound,
                    "solve_time_s": r.solve_time_s,
                    "mode": r.mode,
                }
                for name, r in answer.report.conditions.items()
            }
        return meta

    def _write_json(self, name: str, text: str) -> Path:
        path = self.out_dir / name
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(text + "\n", encoding="utf-8")
        tmp.replace(path)
        return path

    # -- the outer loop -----------------------------------------------------------------------------
    def run_episode(self) -> EpisodeRecord:
        cfg = self.cfg
        t0 = time.monotonic()
        self.episode += 1
        scale = self.curriculum.scale
        lo, hi = cfg.box(scale)
        x0, source = self._start_state(lo, hi)
        steps, lv, lpi = self._inner_loop(x0, lo, hi)

        cert = self.certificate(lo, hi)
        check = sampled_check(cert, cfg.sampled_checks, seed=cfg.seed * 100003 + self.episode)
        answer: VerifierAnswer | None = None
        verifier_s = 0.0
        note = ""
        pos_cex = dec_cex = None
        if cfg.precheck and check.violated:
            pos_status = "sampled" if check.positivity > 0 else "unchecked"
            dec_status = "sampled" if check.decrease > 0 else "unchecked"
            pos_v, dec_v = check.positivity, check.decrease
            pos_b = dec_b = None
            pos_cex = check.positivity_point if check.positivity > 0 else None
            dec_cex = check.decrease_point if check.decrease > 0 else None
            verified = False
        elif self.oracle is None:
            pos_status = dec_status = "skipped"
            pos_v, dec_v, pos_b, dec_b = check.positivity, check.decrease, None, None
            verified = False
            note = "no verifier: sampled check passed"
        else:
            answer = self.oracle.verify(cert)
            verifier_s = answer.elapsed_s
            if answer.report is None:
                pos_status = dec_status = "unavailable"
                pos_v = dec_v = pos_b = dec_b = None
                note = answer.error[:200]
                log.warning(
                    "episode %d: verifier gave no answer (%s); not verified, training goes on",
                    self.episode,
                    answer.error,
                )
            else:
                pos_status, pos_v, pos_b, pc = _condition_fields(answer, "positivity")
                dec_status, dec_v, dec_b, dc = _condition_fields(answer, "decrease")
                pos_cex = np.asarray(pc) if pc is not None and (pos_v or 0) > 0 else None
                dec_cex = np.asarray(dc) if dc is not None and (dec_v or 0) > 0 else None
                if "unknown" in (pos_status, dec_status):
                    note = "time-limited answer (unknown): not verified"
            verified = answer.verified

        converged = False
        if verified:
            self.episode_certified = self.episode
            self.elapsed_s += time.monotonic() - t0
            text = certificate_to_json(self.certificate(lo, hi, self._metadata(answer, scale)))
            self.best_cert_json = text
            self.anchor = self._snapshot()
            self.failures = 0
            self._write_json("checkpoint.json", text)
            converged = self.curriculum.certified()
            log.info("episode %d: certified on box scale %.3f", self.episode, scale)
            t0 = time.monotonic()
            if not converged and cfg.jump_to_target:
                jumped, jump_s = self._jump_to_target()
                verifier_s += jump_s
                if jumped:
                    converged = True
                    note = (note + " the same networks verified on the target box").strip()
        elif self.oracle is None and not check.violated:
            self.curriculum.advance()  # --no-verify: the sampled check drives the curriculum, nothing is claimed
        t_train = time.monotonic()
        if not verified:
            self.failures += 1
            if self.cfg.rollback_after and self.anchor is not None and self.failures >= self.cfg.rollback_after:
                self._rollback()
                note = (note + f" rolled back to the networks of episode {self.episode_certified}").strip()
                pos_cex = dec_cex = None
            for cex in (pos_cex, dec_cex):
                if cex is not None:
                    self.D.add_neighbourhood(self.rng, cex, lo, hi, cfg.neighbourhood, cfg.neighbourhood_radius)
                    self.pending.append(cex)
            if pos_cex is not None or dec_cex is not None:
                self._train_on_D(lo, hi)
        train_s = time.monotonic() - t_train
        self.elapsed_s += time.monotonic() - t0
        record = EpisodeRecord(
            episode=self.episode,
            box_scale=scale,
            start=source,
            steps=steps,
            loss_v=lv,
            loss_pi=lpi,
            dataset=len(self.D),
            pos_status=pos_status,
            pos_violation=pos_v,
            pos_bound=pos_b,
            dec_status=dec_status,
            dec_violation=dec_v,
            dec_bound=dec_b,
            verified=verified,
            verifier_s=round(verifier_s, 3),
            train_s=round(train_s, 3),
            wall_s=round(self.elapsed_s, 3),
            note=note + (" converged" if converged else ""),
        )
        return record

    def _jump_to_target(self) -> tuple[bool, float]:
        """Verify the networks just certified on a smaller box on the target box too (one more call).

        For a bias-free V and controller with the clamp inactive, the conditions are positively homogeneous,
        so a certificate on ``s * box`` often carries over; the verifier decides.  Returns (verified, s)."""
        assert self.oracle is not None
        lo, hi = self.cfg.box(1.0)
        answer = self.oracle.verify(self.certificate(lo, hi))
        if not answer.verified:
            log.info("episode %d: the networks did not verify on the target box too", self.episode)
            return False, answer.elapsed_s
        text = certificate_to_json(self.certificate(lo, hi, self._metadata(answer, 1.0)))
        self.best_cert_json = text
        self._write_json("checkpoint.json", text)
        self.curriculum.scale = 1.0
        self.curriculum.certified()
        log.info("episode %d: the same networks verified on the target box", self.episode)
        return True, answer.elapsed_s

    def _snapshot(self) -> dict[str, Any]:
        import copy

        return {"V": copy.deepcopy(self.V.state_dict()), "pi": copy.deepcopy(self.pi.state_dict())}

    def _rollback(self) -> None:
        """Back to the latest verified networks (fresh optimiser moments, learning rate times
        ``rollback_lr_factor``, no pending counterexamples)."""
        assert self.anchor is not None
        self.V.load_state_dict(self.anchor["V"])
        self.pi.load_state_dict(self.anchor["pi"])
        self.opt.state.clear()
        for group in self.opt.param_groups:  # a smaller trust region for the next tries
            group["lr"] = max(group["lr"] * self.cfg.rollback_lr_factor, self.cfg.lr / 64.0)
        self.pending.clear()
        self.failures = 0
        log.info("episode %d: rolled back to the networks verified in episode %s", self.episode, self.episode_certified)

    def _write_final(self) -> Path:
        """checkpoint.json: the latest certified networks if any, else the final ones marked unverified."""
        if self.best_cert_json is not None:
            return self._write_json("checkpoint.json", self.best_cert_json)
        lo, hi = self.cfg.box(self.curriculum.scale)
        meta = self._metadata(None, self.curriculum.scale)
        return self._write_json("checkpoint.json", certificate_to_json(self.certificate(lo, hi, meta)))

    def run(self) -> TrainResult:
        """Episodes until the target box is certified or ``episodes`` have run."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        history = self.out_dir / "history.csv"
        if self.episode == 0 and history.exists():  # a fresh run in a used directory starts a new history
            history.unlink()
        converged = self.curriculum.certified_scale >= 1.0
        while not converged and self.episode < self.cfg.episodes:
            record = self.run_episode()
            converged = record.verified and self.curriculum.certified_scale >= 1.0
            append_row(history, record)
            save_state(self.out_dir, self.state_dict())
            if self.progress is not None:
                self.progress(record)
        self._write_final()
        try:
            plot(history, self.out_dir / "verification.png")
        except Exception:  # the figure is a convenience; never lose a run over it
            log.exception("could not draw verification.png")
        return TrainResult(
            certified=self.best_cert_json is not None and self.oracle is not None,
            certified_scale=self.curriculum.certified_scale if self.oracle is not None else 0.0,
            episodes=self.episode,
            episode_certified=self.episode_certified,
            wall_s=self.elapsed_s,
            checkpoint=self.out_dir / "checkpoint.json",
        )
