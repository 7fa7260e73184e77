"""The figure of ``bench/robust_product_sim.py`` (issue 30): spacing-error envelopes and the simulated limit.

matplotlib is imported only when a figure is drawn.
"""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np

from bench.robust_product_set import Loop, load


def curves(paths: list[str], reports: dict, a_values: list[float],
           limit: Callable[[Loop, float], float]) -> list[dict]:
    """The simulated limit against a_max per distinct loop (controller, N, dt, region) among the certificates
    ``paths``: ``[{label, rows: [(a_max, s)], certified: [(path, a_max, s*)]}]``; ``limit(loop, a)`` is
    ``robust_product_sim.simulated_limit``."""
    groups: dict[str, dict] = {}
    for path in paths:
        loaded = load(path)
        doc = loaded.doc
        key = json.dumps([doc["controller"], doc["system"]["vehicles"], doc["system"]["dt"], doc["region"]],
                         sort_keys=True)
        if key not in groups:
            groups[key] = {"label": f"N = {loaded.loop.vehicles}, controller of {path}", "loop": loaded.loop,
                           "certified": []}
        rep = reports[path]
        groups[key]["certified"].append((path, rep["a_max"], rep["start_scale"]))
    out = []
    for g in groups.values():
        rows = [(float(a), float(limit(g["loop"], a))) for a in a_values]
        out.append({"label": g["label"], "rows": rows, "certified": g["certified"]})
    return out


def figure(path: str, first: tuple, curve: list[dict] | None, reports: dict) -> None:
    """A PNG at ``path``: for the first certificate, vehicles 1, 2 and N's spacing-error envelopes (min, max over
    the starts) under vehicle i's worst-case leaders (both signs) and the leader with the largest ratio for that
    vehicle, over the grey envelope of every leader, with P_i's spacing bounds and the box's;
    with ``curve`` a second panel (module doc of ``robust_product_sim``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cert, loaded, report, out, names, tracked = first
    loop = loaded.loop
    panels = len(tracked) + (curve is not None)
    fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 3.6), squeeze=False)
    t = np.arange(out.envelopes.shape[1]) * loop.dt
    for ax, (k, i) in zip(axes[0], enumerate(tracked), strict=False):
        row = report["per_vehicle"][i]
        every = out.envelopes[:, :, k]
        ax.fill_between(t, every[..., 0].min(axis=0), every[..., 1].max(axis=0), color="0.85",
                        label=f"all {len(names)} leaders")
        shown = [f"worst-case v{i + 1} (-)", f"worst-case v{i + 1} (+)", row["at"]["leader"]]
        for n, name in enumerate(dict.fromkeys(v for v in shown if v in names)):
            env = out.envelopes[names.index(name), :, k]
            ax.plot(t, env[:, 0], color=f"C{n}", lw=1.0, label=name)
            ax.plot(t, env[:, 1], color=f"C{n}", lw=1.0)
        lo, hi = row["P_spacing_bounds_m"]
        ax.axhline(lo, color="C3", lw=1.2, label="P_i's spacing bounds")
        ax.axhline(hi, color="C3", lw=1.2)
        ax.axhline(loop.lower[i, 0], color="k", ls=":", lw=1.0, label="region box")
        ax.axhline(loop.upper[i, 0], color="k", ls=":", lw=1.0)
        ax.set_title(f"vehicle {i + 1}: max (c.x - b)/b = {row['max_ratio']:.3g}", fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("spacing error e_p [m] (min, max over starts)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    if curve is not None:
        ax = axes[0][-1]
        for n, c in enumerate(curve):
            ax.plot([r[0] for r in c["rows"]], [r[1] for r in c["rows"]], "s--", color=f"C{n}",
                    label=f"simulated limit, {c['label']}")
            for m, (cpath, a, s) in enumerate(c["certified"]):
                ax.plot([a], [s], "o^sv"[m % 4], color=f"C{n}", ms=7,
                        label=f"{cpath.split('/')[-1]}: s* {s:.3g} at {a:g} m/s^2")
        ax.set_xlabel("leader bound a_max [m/s^2]")
        ax.set_ylabel("start scale s")
        ax.set_title("simulated limit (lines) and robust_set s* (markers)", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle(f"{cert}: a_max = {loop.a_max:g} m/s^2, s* = {report['start_scale']:.3g}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
