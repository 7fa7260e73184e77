"""Figures: a trial's trajectories (the paper's 100-vehicle figure) and the per-vehicle RMSE comparison.

matplotlib is imported inside the functions, with the non-interactive Agg backend.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from platoon.metrics import Metrics
from platoon.model import gaps

if TYPE_CHECKING:
    from platoon.simulator import Rollout


def _pyplot():  # noqa: ANN202 - the matplotlib.pyplot module
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trajectories(rollout: Rollout, path: str | Path, trial: int = 0) -> Path:
    """Positions (with faded desired positions), velocities and spacing errors of one trial; saves ``path``.

    The position and velocity axes are limited to the reference's band plus a margin, so a diverging
    platoon does not hide the others; the spacing-error panel turns symmetric-log beyond twice the headway.
    """
    plt = _pyplot()
    scen, ref = rollout.scenario, rollout.reference
    t, N = ref.t, scen.vehicles
    i = np.arange(1, N + 1)
    colors = plt.cm.viridis(np.linspace(0.0, 1.0, N))
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    desired = ref.p[:, None] - i * scen.headway
    for n in range(N):
        axes[0].plot(t, desired[:, n], color=colors[n], alpha=0.25, lw=0.8, ls="--")
        axes[0].plot(t, rollout.p[trial, :, n], color=colors[n], lw=0.8)
        axes[1].plot(t, rollout.v[trial, :, n], color=colors[n], lw=0.8)
    axes[0].plot(t, ref.p, color="k", lw=1.2, label="reference")
    axes[1].plot(t, ref.v, color="k", lw=1.2, ls="--", label="reference")
    margin = 5.0 * scen.headway
    axes[0].set_ylim(desired.min() - margin, ref.p.max() + margin)
    vspan = max(np.ptp(ref.v), 1.0)
    v_lo = max(rollout.v[trial].min(), ref.v.min() - 2.0 * vspan)
    v_hi = min(rollout.v[trial].max(), ref.v.max() + 2.0 * vspan)
    axes[1].set_ylim(v_lo - 0.1 * vspan, v_hi + 0.1 * vspan)
    g = gaps(ref.p, rollout.p[trial]) - scen.headway
    for n in range(N):
        axes[2].plot(t, g[:, n], color=colors[n], lw=0.8)
    axes[2].axhline(-scen.headway, color="r", lw=0.8, ls=":", label="collision")
    if np.abs(g).max() > 2.0 * scen.headway:
        axes[2].set_yscale("symlog", linthresh=scen.headway)
    axes[0].set_ylabel("position p_i [m]")
    axes[1].set_ylabel("velocity v_i [m/s]")
    axes[2].set_ylabel("spacing error x_i,1 [m]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3)
    collided = int((gaps(ref.p, rollout.p[trial]) <= 0).any(axis=0).sum())
    axes[0].set_title(f"{rollout.controller} on {scen.name} (trial {trial}, {N} vehicles, "
                      f"{collided} collided; dashed: desired positions)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_rmse(results: Mapping[str, Metrics], path: str | Path, title: str = "") -> Path:
    """Per-vehicle spacing and velocity RMSE of each controller, 95% CI bands, log scale; saves ``path``."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, m in results.items():
        i = np.arange(1, m.rmse_spacing.size + 1)
        for ax, mean, half in ((axes[0], m.rmse_spacing, m.rmse_spacing_ci95),
                               (axes[1], m.rmse_velocity, m.rmse_velocity_ci95)):
            (line,) = ax.plot(i, mean, marker="." if i.size <= 20 else None, label=name)
            if np.all(np.isfinite(half)):
                ax.fill_between(i, np.maximum(mean - half, 1e-12), mean + half, color=line.get_color(),
                                alpha=0.25)
    axes[0].set_ylabel("spacing RMSE [m]")
    axes[1].set_ylabel("velocity RMSE [m/s]")
    for ax in axes:
        ax.set_xlabel("vehicle i")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
