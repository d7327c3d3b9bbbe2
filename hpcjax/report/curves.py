"""Learning-curve figures: mean over seeds with a 95 % band, one line per run."""
from __future__ import annotations


import numpy as np

from hpcjax.io import save_figure
from hpcjax.report import metrics

LABELS = {"stage_cost": "stage cost (U / 25)", "peak_error": "peak error (dP / bound)^2", "symmetry": "symmetry |SI| (mean)"}


def plot_curves(path, runs: dict, prefix: str = "train", title: str = "") -> None:
    """runs: {label: records dict}. Writes one PNG with the three criteria side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for label, rec in runs.items():
        if f"{prefix}_valid" not in rec:
            continue
        curves = metrics.step_curves(rec, prefix)
        seeds = rec["seeds"]
        for ax, (k, c) in zip(axes, curves.items()):
            with np.errstate(all="ignore"):
                mean, lo, hi = metrics.band(c, seeds)
            x = np.arange(1, len(mean) + 1)
            (line,) = ax.plot(x, mean, lw=1.5, label=f"{label}")
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
    n_seeds = {len(np.unique(r["seeds"])) for r in runs.values()}
    n_trials = {len(r["seeds"]) for r in runs.values()}
    for ax, k in zip(axes, LABELS):
        ax.set_title(LABELS[k])
        ax.set_xlabel("learning step" if prefix == "train" else "evaluation step")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle((title + " — " if title else "") + f"mean and 95 % CI over seeds (seeds {sorted(n_seeds)}, trials {sorted(n_trials)})", fontsize=10)
    save_figure(fig, path, dpi=110)
