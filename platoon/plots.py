"""Figures: a trial's trajectories (the paper's 100-vehicle figure) and the per-vehicle RMSE comparison,
with its companion panels (velocity RMSE, RMS jerk).

matplotlib is imported inside the functions, with the non-interactive Agg backend.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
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


def drawn_until_collision(g: np.ndarray) -> np.ndarray:
    """Which samples of a trial to draw: (K+1, N) True up to and including each vehicle's first collision.

    ``g``: (K+1, N) gaps to the predecessor [m].  A vehicle whose gap closed (``g <= 0``) no longer drives
    in a real platoon; the simulation carries it on, the figure stops it there.
    """
    hit = np.cumsum(g <= 0.0, axis=0)
    return (hit == 0) | ((hit == 1) & (g <= 0.0))


def spacing_error_limits(rollouts: Iterable[Rollout], trial: int = 0) -> tuple[float, float]:
    """One spacing-error axis [m] for every controller of a study: the range of the drawn samples of
    trial ``trial`` (see ``drawn_until_collision``), widened to show the collision line at -d."""
    lo, hi = np.inf, -np.inf
    for r in rollouts:
        g = gaps(r.reference.p, r.p[trial])
        e = g[drawn_until_collision(g)] - r.scenario.headway
        lo, hi = min(lo, float(e.min()), -1.1 * r.scenario.headway), max(hi, float(e.max()))
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def plot_trajectories(
    rollout: Rollout, path: str | Path, trial: int = 0, spacing_limits: tuple[float, float] | None = None
) -> Path:
    """Positions (faded dashed: the desired positions p_0 - i d), velocities and spacing errors of one
    trial, coloured by vehicle index (colour bar); saves ``path``.

    Every vehicle is drawn up to its first collision (a red cross), so the axes hold all that is drawn
    and nothing is clipped.  The spacing-error axis is linear, from ``spacing_limits`` [m] when given
    (``spacing_error_limits`` gives one axis for all controllers of a study), with the collision line
    x_i,1 = -d.
    """
    plt, tk = _pyplot(), _ticker()
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import BoundaryNorm, ListedColormap

    scen, ref = rollout.scenario, rollout.reference
    t, N, d = ref.t, scen.vehicles, scen.headway
    colors = plt.get_cmap("viridis")(np.linspace(0.0, 1.0, N))  # vehicle i: colors[i - 1]
    cmap, norm = ListedColormap(colors), BoundaryNorm(np.arange(0.5, N + 1.0), N)
    g = gaps(ref.p, rollout.p[trial])  # (K+1, N)
    drawn = drawn_until_collision(g)
    collided = (g <= 0.0).any(axis=0)
    first = np.argmax(g <= 0.0, axis=0)  # (N,), the first colliding step where ``collided``
    panels = (rollout.p[trial], rollout.v[trial], g - d)
    lw = 1.0 if N <= 10 else 0.6
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8.0), sharex=True, layout="constrained")
    desired = ref.p[:, None] - np.arange(1, N + 1) * d
    for n in range(N):
        axes[0].plot(t, desired[:, n], color=colors[n], alpha=0.3, lw=0.5, ls="--")
        for ax, y in zip(axes, panels, strict=True):
            ax.plot(t[drawn[:, n]], y[drawn[:, n], n], color=colors[n], lw=lw)
    axes[0].plot(t, ref.p, color="k", lw=1.2, label="reference $p_0$")
    axes[1].plot(t, ref.v, color="k", lw=1.2, ls="--", label="reference $v_0$")
    axes[2].axhline(-d, color="r", lw=0.9, ls=":")
    axes[2].axhline(0.0, color="0.5", lw=0.6)
    if collided.any():
        k, i = first[collided], np.nonzero(collided)[0]
        for ax, y in zip(axes, panels, strict=True):
            ax.plot(t[k], y[k, i], ls="none", marker="x", ms=4, mew=1.0, color="r",
                    label="first collision" if ax is axes[0] else None)
    axes[2].set_xlim(t[0], t[-1])
    if spacing_limits is not None:
        axes[2].set_ylim(*spacing_limits)
        own = (g - d)[drawn]
        span = max(float(own.max() - own.min()), 1e-9)
        if span < 0.25 * (spacing_limits[1] - spacing_limits[0]):
            _zoom_inset(axes[2], t, g - d, drawn, colors, lw, (own.min() - 0.1 * span, own.max() + 0.1 * span))
    axes[0].set_ylabel("position $p_i$ [m]")
    axes[1].set_ylabel("velocity $v_i$ [m/s]")
    axes[2].set_ylabel("spacing error $x_{i,1}$ [m]")
    axes[2].set_xlabel("time [s]")
    axes[2].text(0.005, -d, f" collision: $x_{{i,1}} = -d = -{d:g}$ m", transform=axes[2].get_yaxis_transform(),
                 ha="left", va="top", color="r", fontsize=8)
    for ax in axes[:2]:
        ax.legend(loc="best", fontsize=8, framealpha=0.85)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.yaxis.set_major_locator(tk.MaxNLocator(nbins=6))
    cbar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=axes, shrink=0.6, aspect=30, pad=0.02)
    cbar.set_label("vehicle i")
    cbar.locator = tk.MaxNLocator(integer=True, steps=[1, 2, 5, 10])
    cbar.update_ticks()
    cbar.ax.minorticks_off()
    n_hit = int(collided.sum())
    fate = (f"{n_hit} of {N} vehicles collided (x: first collision, drawn up to it)" if n_hit
            else f"no collision among {N} vehicles")
    axes[0].set_title(f"{rollout.controller} on {scen.name}, trial {trial}: {fate}", fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path


def _zoom_inset(ax, t: np.ndarray, y: np.ndarray, drawn: np.ndarray, colors: np.ndarray, lw: float,  # noqa: ANN001
                ylim: tuple[float, float]) -> None:
    """An inset in the upper part of ``ax`` that repeats the lines ``y`` (K+1, N) on the range ``ylim``."""
    tk = _ticker()
    ins = ax.inset_axes((0.36, 0.47, 0.62, 0.49))
    for n in range(y.shape[1]):
        ins.plot(t[drawn[:, n]], y[drawn[:, n], n], color=colors[n], lw=lw)
    ins.axhline(0.0, color="0.5", lw=0.6)
    ins.set_ylim(*ylim)
    ins.set_xlim(t[0], t[-1])
    ins.tick_params(labelsize=7)
    ins.yaxis.set_major_locator(tk.MaxNLocator(nbins=4))
    ins.set_title("zoom", fontsize=7, pad=2)
    ins.grid(alpha=0.3)
    ins.xaxis.set_major_locator(tk.MaxNLocator(nbins=6))


def _value_axis(ax, means: np.ndarray, uppers: np.ndarray) -> None:  # noqa: ANN001 - a matplotlib Axes
    """Scale an axis to the plotted ``means`` and the CI ``uppers``: log with plain decade labels when the
    means span more than 20x (a band whose lower end is at or below 0 runs off the bottom), else linear
    from 0."""
    tk = _ticker()
    finite = means[np.isfinite(means) & (means > 0)]
    values = np.concatenate([means, uppers])
    values = values[np.isfinite(values)]
    top = float(values.max()) if values.size else 1.0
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
