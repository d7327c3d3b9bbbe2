"""The paper's Figures 2-5 and the knee profiles from finished studies (Table 1 and the paired
statistics: hpcjax.report.paper). The learning curves (Figures 3-5, top) are
hpcjax.report.curves, the same code as `hpcjax report`'s learning_curves.png."""
from __future__ import annotations

import numpy as np

from hpcjax.io import save_figure
from hpcjax.run import metrics
from hpcjax.report.paper import PAPER_TABLE1, describe_criterion

CURVES = ("stage_cost", "peak_error", "symmetry")
STATUS_WORDS = {1: "in the band", 0: "outside the band", -1: "beyond the failure bound"}


def _plt():
    from hpcjax.report import curves

    return curves.plt()


def _counts_text(runs: dict) -> str:
    from hpcjax.report import curves

    return curves.counts_text(runs)


def paper_curve_values(labels_to_algos: dict) -> dict:
    """{run label: {criterion: (mean, std)}} of the paper's Table 1 for the curve criteria."""
    return {lab: {c: PAPER_TABLE1[a][c] for c in CURVES if PAPER_TABLE1[a].get(c)}
            for lab, a in labels_to_algos.items() if a in PAPER_TABLE1}


def draw_outcomes(ax_conv, ax_succ, runs: dict, steps: int, paper: dict | None = None,
                  success_split: str = "train") -> None:
    """Convergence steps of the converged trials (one dot each; the mean as a bar, with its 95 %
    t CI only from 5 or more converged trials) and the outcome of `success_split` (protocol rule
    8: "eval", success in the evaluation pass; "train", converged) as a rate (bar,
    Clopper-Pearson 95 % CI, exact at any n) per run; the paper's values as open diamonds, or
    edge triangles with their value when they lie beyond the axis our data set."""
    from hpcjax.report import curves

    names = list(runs)
    outcome = metrics.OUTCOME[success_split]
    verb = {"converged": "converged", "success": "succeeded", "kept_success": "kept the band"}[outcome]
    rng = np.random.default_rng(0)
    conv_top = 1.0
    means, conv_ticks, succ_ticks = [], [], []
    for i, (label, rec) in enumerate(runs.items()):
        conv = metrics.per_trial(rec)["convergence_steps"]
        conv = conv[np.isfinite(conv)]
        if conv.size:
            ax_conv.plot(i + rng.uniform(-0.12, 0.12, conv.size), conv, "o", color="C0", alpha=0.5, ms=4,
                         label="one converged trial" if not means else None)
            conv_top = max(conv_top, float(conv.max()))
        d = describe_criterion(rec, "convergence_steps")
        if d["mean"] is not None:
            ax_conv.hlines(d["mean"], i - 0.3, i + 0.3, color="k", lw=2, label="mean" if not means else None)
            means.append(d["mean"])
            if d["n"] >= curves.BAND_MIN_SEEDS:
                ax_conv.errorbar(i, d["mean"], yerr=[[d["mean"] - d["ci95"][0]], [d["ci95"][1] - d["mean"]]],
                                 fmt="none", color="k", capsize=4)
                conv_top = max(conv_top, d["ci95"][1])
        s = describe_criterion(rec, outcome)
        ax_succ.bar(i, s["mean"], color="C0", alpha=0.6)
        ax_succ.errorbar(i, s["mean"], yerr=[[s["mean"] - s["ci95"][0]], [s["ci95"][1] - s["mean"]]], fmt="none",
                         color="k", capsize=4, label="95 % Clopper–Pearson CI" if i == 0 else None)
        conv_ticks.append(f"{label}\n{conv.size} of {len(rec['seeds'])} converged")
        succ_ticks.append(f"{label}\n{s['k']} of {s['n']} {verb}")
    for ax, ticks in ((ax_conv, conv_ticks), (ax_succ, succ_ticks)):
        ax.set_xticks(range(len(names)), ticks, fontsize=8)
        ax.set_xlim(-0.6, len(names) - 0.4)
        ax.grid(alpha=0.3, axis="y")
    from matplotlib.ticker import MaxNLocator

    ax_conv.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax_conv.set_ylabel("learning steps to convergence\n(converged trials only)")
    ax_conv.set_title("convergence: learning steps until every phase held the band (≥ 7 of 10 steps)", fontsize=9)
    ax_conv.set_ylim(0, max(1.15 * conv_top, 1.0) if means or conv_top > 1 else steps)
    ax_succ.set_ylabel(f"{metrics.OUTCOME_TEXT[outcome]}\n(fraction of trials)")
    ax_succ.set_title(metrics.OUTCOME_TEXT[outcome] + (": the learned policy holds the band"
                                                       if outcome == "success" else ": every phase held the band"),
                      fontsize=9)
    ax_succ.set_ylim(0, 1.1)
    if paper:
        for i, label in enumerate(names):
            p = paper.get(label) or {}
            if p.get("convergence_steps"):
                curves.reference(ax_conv, i + 0.3, p["convergence_steps"][0], "crimson")
            if p.get("success"):
                curves.reference(ax_succ, i + 0.3, p["success"][0], "crimson")
        for ax in (ax_conv, ax_succ):
            ax.plot([], [], linestyle="none", color="crimson", **curves.REFERENCE_STYLE,
                    label="paper, Table 1 (▲ beyond the axis)")
    for ax in (ax_conv, ax_succ):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3, frameon=False)


def figure_outcomes(path, runs: dict, steps: int, title: str, paper: dict | None = None,
                    success_split: str = "train") -> None:
    """Figure 2: convergence steps and the outcome of `success_split` per algorithm."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5.2))
    draw_outcomes(a, b, runs, steps, paper, success_split)
    fig.suptitle(f"{title}\n{_counts_text(runs)}; up to {steps} learning steps\nthe convergence axis is set by "
                 "our trials: a paper value beyond it is a triangle at the edge with its number", fontsize=9)
    save_figure(fig, path, dpi=110)


def figure_reliability(path, runs: dict, steps: int, title: str, success_split: str = "train") -> None:
    """Figure 5: training curves (top) and convergence / success (bottom) per task."""
    from hpcjax.report import curves

    plt = _plt()
    fig = plt.figure(figsize=(15, 8.6))
    gs = fig.add_gridspec(2, 6)
    top = [fig.add_subplot(gs[0, 2 * i: 2 * i + 2]) for i in range(3)]
    info = curves.draw_curves(top, runs, "train", legend="none")
    top[-1].legend(*info["handles"], fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    draw_outcomes(fig.add_subplot(gs[1, :3]), fig.add_subplot(gs[1, 3:]), runs, steps, success_split=success_split)
    fig.suptitle(f"{title}\n{_counts_text(runs)}; up to {steps} learning steps\n{curves.caption(info)}", fontsize=9)
    save_figure(fig, path, dpi=110)


def learned_impedance(rec: dict, trial: int = 0) -> tuple[np.ndarray, float, int]:
    """(impedance, human action m, step index) of `trial` at its last active learning step."""
    k = int(rec["train_active"][trial].sum()) - 1
    return np.asarray(rec["train_impedance"][trial, k]), float(rec["train_v"][trial, k]), k


def knee_traces(sim_cfg, task, impedances, human_actions):
    """Simulate each (impedance, human action) once: numpy (Trace, Gait) batched on axis 0."""
    import jax

    from hpcjax.env import rollout
    from hpcjax.sim import model

    w = model.load()
    run = jax.jit(jax.vmap(lambda i, v: rollout.simulate(w, sim_cfg, task, i, v)))
    tr = run(np.asarray(impedances, np.float64), np.asarray(human_actions, np.float64))
    g = jax.jit(jax.vmap(lambda t: rollout.gait_features(sim_cfg, t)))(tr)
    return jax.tree.map(np.asarray, (tr, g))


def _cycle(t, q, feats):
    """(x, angle deg, complete): over the analysed gait cycle in % when it is complete (heel
    strike to the next; the trace may end before that next heel strike, its x then stops short
    of 100 %), else over time in s."""
    hs0, hs1 = float(feats.transitions[0]), float(feats.transitions[4])
    if bool(feats.complete) and hs1 > hs0:
        m = (t >= hs0) & (t <= hs1)
        return 100.0 * (t[m] - hs0) / (hs1 - hs0), np.degrees(q[m]), True
    return t, np.degrees(q), False


def figure_knee_profiles(path, traces, gaits, labels, title: str) -> None:
    """Prosthetic vs intact knee over each leg's own analysed gait cycle (heel strike to heel
    strike), one panel per impedance (e.g. before and after tuning). Where the recorded walk
    ends before a cycle's closing heel strike, a dotted line marks the end of the recording."""
    import jax

    from hpcjax.control.fsic import PHASES

    plt = _plt()
    n = len(labels)
    fig, axes = plt.subplots(1, n, figsize=(6.5 * n, 4.6), sharey=True, squeeze=False)
    for j, (ax, label) in enumerate(zip(axes[0], labels)):
        tr, g = jax.tree.map(lambda a: np.asarray(a)[j], (traces, gaits))
        complete, ends = True, []
        for col, feats, name, style in ((3, g.prosthetic, "prosthetic (right)", "-"), (2, g.intact, "intact (left)", "--")):
            x, y, ok = _cycle(tr.t, tr.q[:, col], feats)
            complete &= ok
            line, = ax.plot(x, y, style, lw=1.6, label=name)
            if ok and x.size and x[-1] < 99.5:  # the walk ended before this leg's closing heel strike
                ax.axvline(x[-1], color=line.get_color(), ls=":", lw=1.0)
                ends.append(f"{name.split()[0]} at {x[-1]:.0f} %")
        if ends:
            ax.text(0.98, 0.03, "dotted: the 2.2 s walk ends before\nthe closing heel strike\n(" + ", ".join(ends) + ")",
                    transform=ax.transAxes, fontsize=7, ha="right", va="bottom", color="0.3")
        txt = "peak difference, prosthetic − intact:\n" + "\n".join(
            f"{p}: {e:+.2f}°, {STATUS_WORDS.get(int(s), 'no valid gait')}" for p, e, s in zip(PHASES, g.peak_err_deg, g.status))
        ax.text(0.02, 0.03, txt, transform=ax.transAxes, fontsize=8, family="monospace", va="bottom",
                bbox={"fc": "white", "alpha": 0.8, "lw": 0})
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("% of own gait cycle (heel strike to heel strike)" if complete else "time (s): no complete gait cycle")
        if complete:
            ax.set_xlim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="center left")  # the knee curves pass the corners
    axes[0][0].set_ylabel("knee angle (deg, flexion negative)")
    fig.suptitle(title, fontsize=9)
    save_figure(fig, path, dpi=110)


def knee_difference(traces) -> tuple[float, float]:
    """(largest |after − before| of the prosthetic knee angle in degrees, its time in s) of two
    batched traces (before, after): what tells two walks apart that look alike."""
    t = np.asarray(traces.t)[0]
    d = np.degrees(np.abs(np.asarray(traces.q)[1, :, 3] - np.asarray(traces.q)[0, :, 3]))
    i = int(np.argmax(d))
    return float(d[i]), float(t[i])
