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


def _ticker():  # noqa: ANN202 - the matplotlib.ticker module
    import matplotlib.ticker

    return matplotlib.ticker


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


def _value_axis(ax, means: np.ndarray, uppers: np.ndarray) -> None:  # noqa: ANN001 - a matplotlib Axes
    """Scale an axis to the plotted ``means`` and the CI ``uppers``: log with plain decade labels when the
    means span more than 20x (a band whose lower end is at or below 0 runs off the bottom), else linear
    from 0."""
    tk = _ticker()
    finite = means[np.isfinite(means) & (means > 0)]
    top = np.nanmax(np.concatenate([means, uppers])) if means.size else 1.0
    if finite.size and finite.max() > 20.0 * finite.min():
        ax.set_yscale("log")
        ax.set_ylim(finite.min() / 3.0, 3.0 * top)
        ax.yaxis.set_major_locator(tk.LogLocator(base=10.0, numticks=10))
        ax.yaxis.set_major_formatter(tk.FuncFormatter(lambda y, _pos: f"{y:g}"))
        ax.yaxis.set_minor_formatter(tk.NullFormatter())
    else:
        ax.set_ylim(0.0, 1.08 * top if np.isfinite(top) and top > 0 else 1.0)
    ax.grid(alpha=0.3, which="major")


def plot_rmse(results: Mapping[str, Metrics], path: str | Path, title: str = "") -> Path:
    """Per-vehicle spacing RMSE, velocity RMSE and RMS jerk of each controller; saves ``path``.

    One panel per measure (log scale), the 95% CI over trials as a band, vehicles that collided in at
    least one trial marked with a cross; integer vehicle ticks; one legend under the panels that gives
    each controller's collision count.
    """
    plt, tk = _pyplot(), _ticker()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    handles = []
    for name, m in results.items():
        i = np.arange(1, m.rmse_spacing.size + 1)
        hit = m.collisions_per_vehicle > 0
        color = None
        for ax, mean, half in ((axes[0], m.rmse_spacing, m.rmse_spacing_ci95),
                               (axes[1], m.rmse_velocity, m.rmse_velocity_ci95),
                               (axes[2], m.rms_jerk, m.rms_jerk_ci95)):
            (line,) = ax.plot(i, mean, marker="." if i.size <= 20 else None, color=color, lw=1.4)
            color = line.get_color()
            if np.all(np.isfinite(half)):
                ax.fill_between(i, np.maximum(mean - half, 1e-12), mean + half, color=color, alpha=0.2, lw=0)
            if hit.any():
                ax.plot(i[hit], mean[hit], ls="none", marker="x", ms=6 if i.size <= 20 else 3.5, mew=1.5,
                        color=color)
        label = f"{name} ({m.collisions} collisions)" if m.collisions else f"{name} (no collision)"
        handles.append(plt.Line2D([], [], color=color, lw=1.4, label=label))
    if any(m.collisions for m in results.values()):
        handles.append(plt.Line2D([], [], color="0.3", ls="none", marker="x",
                                  label="vehicle collided in >= 1 trial"))
    axes[0].set_ylabel("spacing RMSE [m]")
    axes[1].set_ylabel("velocity RMSE [m/s]")
    axes[2].set_ylabel("RMS jerk [m/s$^3$]")
    for ax, key in zip(axes, ("rmse_spacing", "rmse_velocity", "rms_jerk"), strict=True):
        ax.set_xlabel("vehicle i")
        means = np.concatenate([getattr(m, key) for m in results.values()])
        uppers = np.concatenate([getattr(m, key) + np.nan_to_num(getattr(m, f"{key}_ci95")) for m in results.values()])
        _value_axis(ax, means, uppers)
        ax.xaxis.set_major_locator(tk.MaxNLocator(integer=True, nbins=8, steps=[1, 2, 5, 10], min_n_ticks=1))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=9, frameon=False)
    if title:
        fig.suptitle(title)
    rows = -(-len(handles) // 4)
    fig.tight_layout(rect=(0.0, 0.04 + 0.05 * rows, 1.0, 1.0))
    path = Path(path)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path
