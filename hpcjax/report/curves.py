"""Learning curves: the one drawing of stage cost, peak error and symmetry per step, used by
`hpcjax report` (learning_curves.png, evaluation_curves.png) and `hpcjax reproduce`
(Figures 3, 4 and 5). Also the shared pieces of every figure: axis labels with units,
integer step ticks, and the paper's values as marked references that never set the axes.

What a curve shows, per run:
- the thick line: the mean over seeds of each seed's mean over its initial impedances;
- with fewer than BAND_MIN_SEEDS seeds, one thin line per seed (a band from 2-4 seeds says
  nothing: a t interval from 2 seeds is 12.7 standard errors wide);
- with BAND_MIN_SEEDS or more, a band: the 95 % bootstrap percentile interval of that mean
  (seeds resampled with replacement, fixed generator), which lies inside the range of the
  seeds' own values, so it never reaches zero on the log axis and nothing is clipped.
Colours: one per algorithm (`palette_colour`, the registry's order), the same in `hpcjax report`
and `hpcjax reproduce`; runs of one algorithm (a figure across tasks) take C0, C1, ... in order.
The first run is drawn on top; where two runs' mean curves lie within OVERLAP of each other on
most steps (one hides the other), the caption says so. The legend sits below the panels, off
the data.
The stage cost starts at learning step 2: step t's stage cost scores the outcome of step
t - 1's action (hpcjax.train.trial.Record.stage_cost), so step 1 has none.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hpcjax.io import save_figure
from hpcjax.run import metrics, progress

CURVES = ("stage_cost", "peak_error", "symmetry")
TITLES = {"stage_cost": "stage cost", "peak_error": "peak error", "symmetry": "gait asymmetry"}
YLABELS = {
    "stage_cost": "stage cost U / 25 (dimensionless)",
    "peak_error": "peak error: mean (ΔP / failure bound)²\n(dimensionless)",
    "symmetry": "(|SI stance| + |SI step|) / 2\n(dimensionless)",
}
STEP_LABELS = {"train": "walk (one learning step: one gait cycle)", "eval": "evaluation walk"}
BAND_MIN_SEEDS = 5
BOOTSTRAP = 2000
STAGE_COST_NOTE = "stage cost starts at step 2 (it scores the outcome of the previous step's action)"
REFERENCE_STYLE = {"marker": "D", "mfc": "none", "ms": 7, "mew": 1.5}
OVERLAP = 0.05  # relative: mean curves closer than this on HIDDEN_SHARE of the steps hide one another
HIDDEN_SHARE = 0.6


def palette_colour(algo: str | None, index: int) -> str:
    """The one palette: an algorithm's colour by its place in the registry (C0 cmarl, C1 single,
    ...); without a known algorithm, by the run's index."""
    from hpcjax.learn import registry

    names = list(registry.ALGORITHMS)
    return f"C{names.index(algo) % 10}" if algo in names else f"C{index % 10}"


def figure_colours(labels: list, algos: dict) -> dict:
    """{label: colour}: each algorithm's first run its palette colour; a second run of an
    algorithm, or a run of none (a figure across tasks), the first colour no other run of the
    figure has."""
    out, seen = {}, set()
    for i, label in enumerate(labels):
        a = algos.get(label)
        if a is not None and a not in seen:
            seen.add(a)
            out[label] = palette_colour(a, i)
    for label in labels:
        if label not in out:
            out[label] = next(f"C{k}" for k in range(len(labels) + 10) if f"C{k}" not in out.values())
    return out


def _hidden_pairs(means: dict) -> list:
    """[(label a, label b, steps within, steps)] of runs whose mean curves lie within OVERLAP of
    each other on at least HIDDEN_SHARE of the steps both have: drawn on top, a hides b there."""
    labels, out = list(means), []
    for i, a in enumerate(labels):
        for b in labels[i + 1:]:
            x, y = means[a], means[b]
            n = min(len(x), len(y))
            x, y = x[:n], y[:n]
            ok = np.isfinite(x) & np.isfinite(y) & (np.abs(x) + np.abs(y) > 0)
            close = np.abs(x[ok] - y[ok]) <= OVERLAP * np.maximum(np.abs(x[ok]), np.abs(y[ok]))
            if ok.any() and close.mean() >= HIDDEN_SHARE:
                out.append((a, b, int(close.sum()), int(ok.sum())))
    return out


def plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as pyplot

    return pyplot


def per_seed(curve: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """(seeds, steps): each seed's mean over its trials (initial impedances), NaN-aware."""
    return np.stack([metrics._nanmean(curve[seeds == s], 0) for s in np.unique(seeds)])


def bootstrap_band(ps: np.ndarray, level: float = 0.95, n: int = BOOTSTRAP, seed: int = 0):
    """(lo, hi) per step: the percentile bootstrap interval of the mean over seeds (rows of
    ps), resampling seeds with replacement. Each resampled mean is a mean of observed values,
    so the interval stays within [min, max] of the seeds: positive data give a positive band."""
    rng = np.random.default_rng(seed)
    k = ps.shape[0]
    idx = rng.integers(0, k, size=(n, k))
    means = metrics._nanmean(ps[idx], 1)  # (n, steps)
    a = (1 - level) / 2
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, hi = np.nanquantile(means, a, axis=0), np.nanquantile(means, 1 - a, axis=0)
    return lo, hi


def integer_steps(ax, first: int = 1, last: int | None = None) -> None:
    """Integer ticks on a step axis, none beyond the last step (the paper's references may sit
    to the right of it)."""
    from matplotlib.ticker import MaxNLocator

    if last is None:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        return
    ticks = [int(t) for t in MaxNLocator(integer=True, nbins=8).tick_values(first, last) if first <= t <= last]
    gap = ticks[1] - ticks[0] if len(ticks) > 1 else 1
    if not ticks or last - ticks[-1] >= 0.6 * gap:
        ticks.append(last)
    ax.set_xticks(ticks)


def reference(ax, x, y, colour, label=None, axis: str = "y") -> None:
    """The paper's value y at x as an open diamond; when y lies outside the axis limits (set by
    our data, before this is called) a triangle at the edge pointing towards it, with its value
    written beside it, so the axis is never stretched to the paper's numbers."""
    lo, hi = ax.get_ylim()
    log = ax.get_yscale() == "log"
    inside = lo <= y <= hi
    if inside:
        ax.plot([x], [y], linestyle="none", color=colour, label=label, zorder=6, **REFERENCE_STYLE)
        return
    up = y > hi
    edge = hi if up else lo
    if log:
        edge = edge / 1.15 if up else edge * 1.15
    else:
        edge = edge - 0.03 * (hi - lo) if up else edge + 0.03 * (hi - lo)
    ax.plot([x], [edge], linestyle="none", marker="^" if up else "v", color=colour, mfc="none", ms=8, mew=1.5,
            label=label, zorder=6, clip_on=False)
    ax.annotate(f"paper {y:g}", (x, edge), xytext=(6, -3 if up else 3), textcoords="offset points", fontsize=7,
                color=colour, va="top" if up else "bottom", annotation_clip=False)


def _positive_limits(values, pad: float = 1.6):
    v = np.concatenate([np.ravel(a) for a in values]) if values else np.array([])
    v = v[np.isfinite(v) & (v > 0)]
    if not v.size:
        return None
    return v.min() / pad, v.max() * pad


def draw_curves(axes, runs: dict, prefix: str = "train", paper: dict | None = None, algos: dict | None = None,
                legend: str = "below") -> dict:
    """The three criteria per step on `axes` (three log axes), one colour per run (see the
    module docstring; algos: {run label: algorithm} picks the palette's colour). paper: {run
    label: {criterion: (mean, std)}} drawn as references at the last step. legend "below": under
    the panels (the caller leaves room), "none": the caller draws it from info["handles"].
    Returns {"bands": bool (any run drew a band), "seeds": {label: n}, "hidden": [...], "handles"}."""
    drawn = {k: [] for k in CURVES}
    empty = {k: [] for k in CURVES}  # runs with nothing above zero in that panel (named on it)
    info = {"bands": False, "per_seed": False, "seeds": {}, "hidden": []}
    colours, means = {}, {k: {} for k in CURVES}
    palette = figure_colours(list(runs), algos or {})
    last_x = 1
    for c, (label, rec) in enumerate(runs.items()):
        if f"{prefix}_valid" not in rec:
            continue
        colour = palette[label]
        colours[label] = colour
        z = 3 + 0.01 * (len(runs) - c)  # the first run on top
        curves = metrics.step_curves(rec, prefix)
        n_seeds = len(np.unique(rec["seeds"]))
        info["seeds"][label] = n_seeds
        for ax, k in zip(axes, CURVES):
            ps = per_seed(curves[k], rec["seeds"])
            x = np.arange(1, ps.shape[1] + 1)
            last_x = max(last_x, int(x[-1]))
            mean = metrics._nanmean(ps, 0)
            ax.plot(x, np.where(mean > 0, mean, np.nan), lw=2.0, color=colour, label=label, zorder=z)
            drawn[k].append(mean)
            means[k][label] = mean
            if not np.any(np.isfinite(mean) & (mean > 0)):
                empty[k].append(label)
            if n_seeds >= BAND_MIN_SEEDS:
                lo, hi = bootstrap_band(ps)
                ax.fill_between(x, lo, hi, color=colour, alpha=0.2, lw=0, zorder=2)
                drawn[k] += [lo, hi]
                info["bands"] = True
            elif n_seeds > 1:
                for row in ps:
                    ax.plot(x, np.where(row > 0, row, np.nan), lw=0.7, alpha=0.55, color=colour, zorder=2)
                    drawn[k].append(row)
                info["per_seed"] = True
    for ax, k in zip(axes, CURVES):
        info["hidden"] += [(a, b, k, close, n) for a, b, close, n in _hidden_pairs(means[k])]
        ax.set_title(TITLES[k] + (" (from step 2)" if k == "stage_cost" else ""), fontsize=10)
        ax.set_xlabel(STEP_LABELS.get(prefix, "step"))
        ax.set_ylabel(YLABELS[k], fontsize=9)
        lim = _positive_limits(drawn[k])
        if lim:
            ax.set_yscale("log")
            ax.set_ylim(*lim)
        else:  # nothing above zero to draw on a log axis (a study that never converged, say)
            ax.set_ylim(0.0, 1.0)
            ax.text(0.5, 0.5, "no value above 0", transform=ax.transAxes, ha="center", va="center", color="0.4")
        if empty[k] and lim:
            ax.text(0.02, 0.02, "no value above 0: " + ", ".join(empty[k]), transform=ax.transAxes, fontsize=7,
                    color="0.35", va="bottom")
        ax.set_xlim(0.5, last_x + 0.5 + (0.08 * last_x if paper else 0))
        integer_steps(ax, 1, last_x)
        ax.grid(alpha=0.3)
    if paper:
        xref = last_x + 0.06 * last_x
        for label, vals in paper.items():
            if label not in colours or not vals:
                continue
            for ax, k in zip(axes, CURVES):
                v = vals.get(k)
                if v:
                    reference(ax, xref, v[0], colours[label])
        for ax in axes:
            ax.plot([], [], linestyle="none", color="0.3", **REFERENCE_STYLE,
                    label="paper, Table 1 (final value)")
    info["handles"] = axes[0].get_legend_handles_labels()
    if colours and legend == "below":
        axes[0].figure.legend(*info["handles"], fontsize=8, loc="lower center", frameon=False,
                              ncol=min(len(info["handles"][0]), 5), bbox_to_anchor=(0.5, 0.0))
    return info


def caption(info: dict) -> str:
    """What the lines and bands of draw_curves are, in words."""
    parts = ["thick line: mean over seeds of each seed's mean over its initial impedances"]
    if info["per_seed"]:
        parts.append(f"thin lines: each seed (no band from fewer than {BAND_MIN_SEEDS} seeds)")
    if info["bands"]:
        parts.append("band: 95 % bootstrap interval of the mean over seeds")
    pairs = {}
    for a, b, k, close, n in info.get("hidden", []):
        pairs.setdefault((a, b), []).append(f"{TITLES[k]} ({close} of {n} steps)")
    for (a, b), panels in pairs.items():
        parts.append(f"{b} lies under {a} (drawn on top; means within {OVERLAP:.0%}) in {', '.join(panels)}")
    parts.append(STAGE_COST_NOTE)
    return ";\n".join(parts)


def counts_text(runs: dict) -> str:
    """'6 trials per run = 2 seeds × 3 initial impedances' (or one entry per run when they differ)."""
    def c(r):
        return len(r["seeds"]), len(np.unique(r["seeds"])), len(np.unique(r["rows"]))

    cs = {c(r) for r in runs.values()}
    if len(cs) == 1:
        t, s, i = next(iter(cs))
        return f"{t} trials per run = {s} seeds × {i} initial impedances"
    return "trials per run: " + "; ".join(f"{k}: {t} = {s} seeds × {i} impedances" for k, (t, s, i) in
                                          ((k, c(r)) for k, r in runs.items()))


def figure_curves(path, runs: dict, prefix: str, title: str, paper: dict | None = None,
                  algos: dict | None = None) -> None:
    """Stage cost, peak error and symmetry per step of every run, side by side, in one PNG, the
    legend below them."""
    runs = {k: r for k, r in runs.items() if f"{prefix}_valid" in r}
    if not runs:
        raise ValueError(f"no run has {prefix!r} records to draw")
    fig, axes = plt().subplots(1, 3, figsize=(15, 5.2))
    info = draw_curves(axes, runs, prefix, paper, algos)
    rows = -(-len(info["handles"][0]) // 5)
    fig.suptitle(f"{title}\n{counts_text(runs)}\n{caption(info)}", fontsize=9)
    save_figure(fig, path, dpi=110, rect=(0, 0.05 * rows, 1, 1))


def plot_curves(path, runs: dict, prefix: str = "train", title: str = "", algos: dict | None = None) -> None:
    """`hpcjax report`'s learning_curves.png / evaluation_curves.png: figure_curves of the runs."""
    what = {"train": "Training", "eval": "Evaluation pass (learned policy, no learning or noise)"}[prefix]
    figure_curves(path, runs, prefix, f"{what}{': ' + title if title else ''}", algos=algos)


def plot_progress(path_csv, out_png, title: str = "") -> Path:
    """The curves so far: one panel per metric, one line per group, the CI as a band where it
    is defined (over n >= 5 trials; fewer: the line alone)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from hpcjax.io import save_figure

    data = progress.read(path_csv)
    if not data:
        raise ValueError(f"{path_csv}: no chunk finished yet")
    names = list(dict.fromkeys(r["metric"] for r in data))
    groups = list(dict.fromkeys(r["group"] for r in data))
    cols = 3
    fig, axes = plt.subplots(-(-len(names) // cols), cols, figsize=(12, 3.2 * -(-len(names) // cols)), squeeze=False)
    for ax, name in zip(axes.flat, names):
        for g in groups:
            rs = sorted((r for r in data if r["metric"] == name and r["group"] == g), key=lambda r: r["step"])
            x = [r["step"] for r in rs]
            ax.plot(x, [r["mean"] for r in rs], marker="o", ms=3, label=g)
            if rs and min(r["n"] for r in rs) >= 5:
                ax.fill_between(x, [r["ci_low"] for r in rs], [r["ci_high"] for r in rs], alpha=0.2)
        ax.set_xlabel("walk (one learning step; end of chunk)")
        ax.set_ylabel(progress.LABELS.get(name, name))
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(name.replace("_", " "))
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7)
    last = max(r["step"] for r in data)
    fig.suptitle(title or f"Run so far: metrics of each finished chunk (up to step {last}); band: 95 % CI over trials")
    save_figure(fig, out_png)
    return Path(out_png)
