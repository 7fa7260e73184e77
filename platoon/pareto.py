"""The fair baseline: the linear family's front of spacing RMSE against RMS jerk, and the Pareto figure.

A static linear law ``u = k_p e_p + k_v e_v`` (clamped to +-``FRONT_CLAMP`` m/s^2) trades jerk for spacing
error: stiffer gains track closer and pass more sensing noise into the acceleration.  ``FRONT_GAINS`` is
that trade-off measured on ``paper-100`` (10 trials, seed 1: the best collision-free spacing RMSE of a
(k_p, k_v) grid at each jerk budget, ``bench/linear_front.py``), plus the paper's-issue reference points
(0.6, 6), (0.9, 8), (1.2, 8), (1.6, 10).  ``evaluate`` simulates the family on its own scenario, fleet and
noise and draws every controller it evaluated against it (``plot_pareto``): a controller is worth its
cost where it sits below the line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from platoon.controllers.linear import LinearFeedback
from platoon.metrics import Metrics, evaluate_rollout
from platoon.plots import _pyplot
from platoon.scenarios import Scenario
from platoon.simulator import simulate

FRONT_CLAMP = 5.0
"""The family's clamp [m/s^2] (the certified controllers' clamp)."""

FRONT_GAINS: tuple[tuple[float, float], ...] = (
    (0.3, 6.0), (0.6, 6.0), (0.8, 6.75), (0.9, 8.0), (1.0, 7.5), (1.2, 8.0), (1.3, 8.25), (1.5, 9.0), (1.6, 10.0),
)
"""The linear family (k_p [1/s^2], k_v [1/s]), softest first (module doc)."""


@dataclass(frozen=True)
class FrontPoint:
    """One member of the linear family on the study's scenario: its gains, clamp [m/s^2] and the means over
    vehicles of the spacing RMSE [m] and RMS jerk [m/s^3], its collisions ((trial, vehicle) pairs)."""

    gains: tuple[float, float]
    u_max: float
    rmse_spacing_mean: float
    rms_jerk_mean: float
    collisions: int

    @property
    def label(self) -> str:
        return f"({self.gains[0]:g}, {self.gains[1]:g})"

    def to_json(self) -> dict[str, object]:
        return {"gains": list(self.gains), "u_max": self.u_max, "rmse_spacing_mean": self.rmse_spacing_mean,
                "rms_jerk_mean": self.rms_jerk_mean, "collisions": self.collisions}


def linear_front(scenario: Scenario, trials: int, seed: int = 0,
                 gains: tuple[tuple[float, float], ...] = FRONT_GAINS, u_max: float = FRONT_CLAMP) -> list[FrontPoint]:
    """Simulate every member of the family on ``scenario`` (the study's fleet and noise for ``seed``)."""
    out = []
    for k in gains:
        m = evaluate_rollout(simulate(scenario, LinearFeedback(k, bounds=(-u_max, u_max)), trials=trials, seed=seed))
        out.append(FrontPoint(gains=(float(k[0]), float(k[1])), u_max=u_max, rmse_spacing_mean=m.rmse_spacing_mean,
                              rms_jerk_mean=m.rms_jerk_mean, collisions=m.collisions))
    return out


def _limits(metrics: dict[str, Metrics], front: list[FrontPoint]) -> tuple[tuple[float, float], tuple[float, float]]:
    """The axes' ranges: the front and every controller within 3x of its jerk range and 2x of its largest RMSE."""
    xs = [p.rms_jerk_mean for p in front]
    ys = [p.rmse_spacing_mean for p in front]
    lo, hi, top = (min(xs), max(xs), max(ys)) if front else (np.inf, 0.0, 0.0)
    for m in metrics.values():
        x, y = m.rms_jerk_mean, m.rmse_spacing_mean
        if np.isfinite(x) and np.isfinite(y) and (not front or (lo / 3 <= x <= 3 * hi and y <= 2 * top)):
            xs.append(x)
            ys.append(y)
    if not xs:
        return (1.0, 100.0), (0.0, 1.0)
    return (min(xs) / 1.25, max(xs) * 1.25), (0.0, 1.1 * max(ys))


def plot_pareto(metrics: dict[str, Metrics], front: list[FrontPoint], path: str | Path, title: str = "") -> Path:
    """Spacing RMSE [m] (mean over vehicles) against RMS jerk [m/s^3] (log axis): the linear family as a
    line labelled with its gains (hollow where it collides), every evaluated controller as a point with its
    95% half-widths over trials (a cross where it collides; on the axes' edge, its values in the legend,
    when far off the front: the paper's unbounded linear law diverges at N = 100); saves ``path``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 6.2))
    if front:
        line = sorted(front, key=lambda p: p.rms_jerk_mean)
        ax.plot([p.rms_jerk_mean for p in line], [p.rmse_spacing_mean for p in line], color="0.55", lw=1.2,
                zorder=1, label=f"linear family, clamp {front[0].u_max:g} m/s$^2$")
        for p in front:
            ax.plot(p.rms_jerk_mean, p.rmse_spacing_mean, "o", color="0.55", ms=5, zorder=2,
                    mfc="none" if p.collisions else "0.55")
            ax.annotate(p.label, (p.rms_jerk_mean, p.rmse_spacing_mean), textcoords="offset points",
                        xytext=(4, 3), fontsize=7, color="0.35")
    xlim, ylim = _limits(metrics, front)
    markers = "sD^v<>ph*"
    for j, (name, m) in enumerate(metrics.items()):
        label = f"{name} ({m.collisions} collisions)" if m.collisions else name
        x, y = m.rms_jerk_mean, m.rmse_spacing_mean
        if not (xlim[0] <= x <= xlim[1] and ylim[0] <= y <= ylim[1]):  # drawn on the edge, its values in the legend
            label += f": off the axes (jerk {x:.3g}, RMSE {y:.3g})"
            x, y = float(np.clip(x, *xlim)), float(np.clip(y, *ylim))
            xerr = yerr = None
        else:
            xerr = m.rms_jerk_mean_ci95 if np.isfinite(m.rms_jerk_mean_ci95) else None
            yerr = m.rmse_spacing_mean_ci95 if np.isfinite(m.rmse_spacing_mean_ci95) else None
        ax.errorbar(x, y, xerr=xerr, yerr=yerr, ls="none", zorder=3, clip_on=False,
                    marker="X" if m.collisions else markers[j % len(markers)], ms=8, capsize=3, label=label)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_xscale("log")
    from matplotlib.ticker import ScalarFormatter

    for axis in (ax.xaxis,):
        axis.set_major_formatter(ScalarFormatter())
        axis.set_minor_formatter(ScalarFormatter())
    ax.set_xlabel("RMS jerk, mean over vehicles [m/s$^3$]")
    ax.set_ylabel("spacing RMSE, mean over vehicles [m]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return path
