"""The paper's Table 1 and Figures 2-5 from finished studies, with the statistics a reviewer
needs: trial and seed counts on every table and figure, 95 % confidence intervals, and paired
significance tests of w/human against each other algorithm.

Pairing: every study runs the same grid of (seed, initial impedance row), so trial (s, r) of
one algorithm is paired with trial (s, r) of another. Per criterion:
- stage cost, peak error, symmetry: Wilcoxon signed-rank test on the per-trial values (pairs
  where both are finite);
- convergence steps: Wilcoxon signed-rank with a trial that never converged counted as
  steps + 1 (a censored value ranked worse than any converged one). Using only pairs where
  both converged would drop exactly the trials that tell the algorithms apart, and leave no
  pairs at all against an algorithm that never converges;
- success: McNemar's exact test (a two-sided binomial test on the discordant pairs).
All tests are two-sided; p-values are also given Holm-adjusted over all tests of a table.
"""
from __future__ import annotations

import csv
import io as _io

import numpy as np

from hpcjax.io import atomic_write_text, save_figure
from hpcjax.report import metrics

# Paper Table 1 (level ground, "1 m/s"), mean ± std, as transcribed in
# /work/shared/reference/README.md, "Headline results to reproduce (paper Table 1)".
# None: the paper gives no number ("—"; MADDPG never converged). The paper publishes no trial
# counts or CIs for these, and its exact metric definitions (appendix) are not available.
PAPER_TABLE1 = {
    "cmarl": {"stage_cost": (0.002, 0.001), "peak_error": (0.003, 0.001), "symmetry": (0.001, 0.001),
              "convergence_steps": (97.0, 88.3), "success_rate": (0.70, None)},
    "single": {"stage_cost": (0.008, 0.003), "peak_error": (0.007, 0.002), "symmetry": (0.006, 0.003),
               "convergence_steps": (187.5, 105.2), "success_rate": (0.58, None)},
    "coma": {"stage_cost": (0.004, 0.002), "peak_error": (0.003, 0.001), "symmetry": (0.003, 0.002),
             "convergence_steps": (136.0, 121.8), "success_rate": (0.50, None)},
    "maddpg": {"stage_cost": (0.38, 0.306), "peak_error": (0.025, 0.014), "symmetry": (0.022, 0.012),
               "convergence_steps": None, "success_rate": None},
}
PAPER_NAMES = {"cmarl": "w/human", "single": "wout/human", "coma": "COMA", "maddpg": "MADDPG"}
CRITERION_NAMES = {
    "stage_cost": "stage cost",
    "peak_error": "peak error",
    "symmetry": "symmetry",
    "convergence_steps": "convergence steps",
    "success_rate": "success rate",
}
CURVES = ("stage_cost", "peak_error", "symmetry")
CSV_FIELDS = ("table", "study", "algorithm", "task", "pass", "criterion", "trials", "seeds", "initial_impedances",
              "n", "mean", "std", "ci95_low", "ci95_high", "paper_mean", "paper_std", "test", "n_pairs",
              "statistic", "p_value", "p_holm", "median_diff", "mean_diff", "mean_diff_ci95_low", "mean_diff_ci95_high")


STATUS_WORDS = {1: "in the success band", 0: "outside the success band", -1: "beyond the failure bound"}


def algo_label(name: str) -> str:
    return f"{PAPER_NAMES[name]} ({name})" if name in PAPER_NAMES else name


# ----------------------------------------------------------------------------- records


def subset(rec: dict, mask) -> dict:
    """The trials of `mask` (B,) from a records dict (every array has the trial axis first)."""
    mask = np.asarray(mask, bool)
    return {k: v[mask] for k, v in rec.items()}


def first_seeds(rec: dict, n: int) -> dict:
    """The trials of the first n seeds (in ascending order)."""
    keep = np.unique(rec["seeds"])[:n]
    return subset(rec, np.isin(rec["seeds"], keep))


def counts(rec: dict) -> tuple[int, int, int]:
    """(trials, seeds, initial impedances)."""
    return len(rec["seeds"]), len(np.unique(rec["seeds"])), len(np.unique(rec["rows"]))


def _success(rec: dict, split: str) -> np.ndarray:
    """(B,) success per trial, read from `split` ("train": converged; "eval": the learned policy
    held the band at the end of the evaluation pass; protocol rule 8)."""
    if f"{split}_active" not in rec:
        raise ValueError(f"success is read from the {split!r} pass, which these records lack "
                         f"(run an evaluation pass, eval_steps >= 10)")
    return metrics.per_trial(rec, split)["success"]


def describe_criterion(rec: dict, criterion: str, prefix: str = "train", success_split: str | None = None) -> dict:
    """mean, std, n and 95 % CI of one criterion over trials. Convergence steps over the trials
    that converged; success rate (read from success_split, default `prefix`) with the
    Clopper-Pearson exact interval (a proportion)."""
    if criterion == "success_rate":
        return metrics.describe_proportion(_success(rec, success_split or prefix))
    return metrics.describe(metrics.per_trial(rec, prefix)[criterion])


# ----------------------------------------------------------------------------- paired tests


def pair_index(rec_a: dict, rec_b: dict) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) so that trial ia[j] of a and ib[j] of b share (seed, impedance row)."""
    def index(rec, name):
        keys = list(zip(np.asarray(rec["seeds"]).tolist(), np.asarray(rec["rows"]).tolist()))
        d = {k: i for i, k in enumerate(keys)}
        if len(d) != len(keys):
            raise ValueError(f"{name}: a (seed, row) pair occurs twice; trials cannot be paired")
        return d

    ka, kb = index(rec_a, "first study"), index(rec_b, "second study")
    common = [k for k in ka if k in kb]
    return np.array([ka[k] for k in common], dtype=int), np.array([kb[k] for k in common], dtype=int)


def wilcoxon(a, b) -> dict:
    """Two-sided Wilcoxon signed-rank test of paired values a vs b (pairs with both finite;
    zero differences dropped, scipy's 'wilcox' convention)."""
    from scipy import stats

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    n = int(ok.sum())
    out = {"test": "Wilcoxon signed-rank", "n": n, "statistic": None, "p": None,
           "median_diff": float(np.median(d)) if n else None, "mean_diff": metrics.bootstrap_mean_ci(d)}
    if n == 0:
        return out
    if not np.any(d != 0):
        out.update(statistic=0.0, p=1.0)
        return out
    r = stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided")
    out.update(statistic=float(r.statistic), p=float(r.pvalue))
    return out


def mcnemar_exact(a, b) -> dict:
    """McNemar's exact test of paired binary outcomes: two-sided binomial test of the
    discordant pairs (a succeeded, b not) against (b succeeded, a not)."""
    from scipy import stats

    a, b = np.asarray(a).astype(bool), np.asarray(b).astype(bool)
    n10, n01 = int(np.sum(a & ~b)), int(np.sum(~a & b))
    p = 1.0 if n10 + n01 == 0 else float(stats.binomtest(n10, n10 + n01, 0.5).pvalue)
    return {"test": "McNemar exact", "n": int(len(a)), "statistic": float(n10), "p": p,
            "median_diff": float(np.mean(a) - np.mean(b)) if len(a) else None, "discordant": [n10, n01],
            "mean_diff": metrics.bootstrap_mean_ci(a.astype(float) - b.astype(float))}


def paired_tests(rec_ref: dict, rec_other: dict, prefix: str = "train", success_split: str | None = None) -> dict:
    """{criterion: test result} of rec_ref against rec_other over their common (seed, row) trials."""
    ia, ib = pair_index(rec_ref, rec_other)
    ta, tb = metrics.per_trial(rec_ref, prefix), metrics.per_trial(rec_other, prefix)
    out = {c: wilcoxon(ta[c][ia], tb[c][ib]) for c in CURVES}
    steps_a = rec_ref[f"{prefix}_active"].shape[1]
    steps_b = rec_other[f"{prefix}_active"].shape[1]
    if steps_a != steps_b:
        raise ValueError(f"paired studies ran {steps_a} and {steps_b} learning steps; convergence steps are not comparable")
    censor = lambda c: np.where(np.isfinite(c), c, steps_a + 1.0)
    out["convergence_steps"] = wilcoxon(censor(ta["convergence_steps"][ia]), censor(tb["convergence_steps"][ib]))
    out["convergence_steps"]["test"] += f" (never converged = {steps_a + 1})"
    split = success_split or prefix
    out["success_rate"] = mcnemar_exact(_success(rec_ref, split)[ia], _success(rec_other, split)[ib])
    return out


def holm(pvalues) -> list:
    """Holm-Bonferroni adjusted p-values (None stays None)."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    m = len(idx)
    out = [None] * len(pvalues)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda i: pvalues[i])):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        out[i] = running
    return out


# ----------------------------------------------------------------------------- Table 1


def _num(x, digits: int = 3) -> str:
    if x is None or not np.isfinite(x):
        return "—"
    x = float(x)
    if x == 0:
        return "0"
    mag = int(np.floor(np.log10(abs(x))))
    if mag >= digits:
        return f"{x:.0f}"
    return f"{x:.{max(0, digits - 1 - mag)}f}"


def _p(p) -> str:
    if p is None:
        return "—"
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def _cell(d: dict, criterion: str) -> str:
    if d["mean"] is None:
        return "— (no trial converged)" if criterion == "convergence_steps" else "—"
    lo, hi = d["ci95"]
    if criterion == "success_rate":
        return f"{d['mean']:.2f} [{lo:.2f}, {hi:.2f}] (n {d['n']})"
    return f"{_num(d['mean'])} ± {_num(d['std'])} [{_num(lo)}, {_num(hi)}] (n {d['n']})"


def _paper_cell(algo: str, criterion: str) -> str:
    if algo not in PAPER_TABLE1:
        return "not in the paper"
    v = PAPER_TABLE1[algo][criterion]
    if v is None:
        return "— (never converged)" if criterion == "convergence_steps" else "—"
    m, s = v
    if criterion == "success_rate":
        return f"{m:.2f}"
    return f"{m:g}" if s is None else f"{m:g} ± {s:g}"


def build_table(benchmark: dict, reference: str, reliability: dict | None = None, evaluation: dict | None = None,
                success_split: str = "train") -> dict:
    """Rows of Table 1 and its companions.

    benchmark: {algorithm: (study name, task, records)} on one task, `reference` among them;
    reliability: {task: (study name, algorithm, records)}; evaluation: {study name: (algorithm,
    task, records)} already restricted to the evaluation seeds. success_split: the pass the
    success rate is read from (protocol rule 8).
    Returns {'rows': [CSV rows], 'tests': {algorithm: {criterion: test}}}."""
    if reference not in benchmark:
        raise ValueError(f"reference algorithm {reference!r} is not among the benchmark studies {sorted(benchmark)}")
    ref_rec = benchmark[reference][2]
    tests = {a: paired_tests(ref_rec, rec, success_split=success_split) for a, (_, _, rec) in benchmark.items()
             if a != reference}
    flat = [(a, c) for a in tests for c in metrics.CRITERIA]
    for (a, c), ph in zip(flat, holm([tests[a][c]["p"] for a, c in flat])):
        tests[a][c]["p_holm"] = ph
    rows = []

    def add(table, study, algo, task, rec, prefix, criteria, paper=False, test=None):
        trials, seeds, n_imp = counts(rec)
        for c in criteria:
            d = describe_criterion(rec, c, prefix, success_split if prefix == "train" else None)
            pv = PAPER_TABLE1.get(algo, {}).get(c) if paper else None
            t = (test or {}).get(c, {})
            rows.append({
                "table": table, "study": study, "algorithm": algo, "task": task, "pass": prefix, "criterion": c,
                "trials": trials, "seeds": seeds, "initial_impedances": n_imp, "n": d["n"], "mean": d["mean"],
                "std": d["std"], "ci95_low": d["ci95"][0], "ci95_high": d["ci95"][1],
                "paper_mean": pv[0] if pv else None, "paper_std": pv[1] if pv else None,
                "test": t.get("test"), "n_pairs": t.get("n"), "statistic": t.get("statistic"), "p_value": t.get("p"),
                "p_holm": t.get("p_holm"), "median_diff": t.get("median_diff"),
                "mean_diff": (t.get("mean_diff") or {}).get("mean"),
                "mean_diff_ci95_low": (t.get("mean_diff") or {}).get("ci95", [None, None])[0],
                "mean_diff_ci95_high": (t.get("mean_diff") or {}).get("ci95", [None, None])[1],
            })

    for a, (study, task, rec) in benchmark.items():
        add("benchmark", study, a, task, rec, "train", metrics.CRITERIA, paper=True, test=tests.get(a))
    for task, (study, a, rec) in (reliability or {}).items():
        add("reliability", study, a, task, rec, "train", metrics.CRITERIA)
    for study, (a, task, rec) in (evaluation or {}).items():
        add("evaluation", study, a, task, rec, "eval", CURVES)
    return {"rows": rows, "tests": tests}


def table_csv(table: dict) -> str:
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in table["rows"]:
        w.writerow({k: ("" if r[k] is None else r[k]) for k in CSV_FIELDS})
    return buf.getvalue()


def _grid(rows, columns, column_key, title_of, cell_of):
    """Markdown lines of a criterion x column grid."""
    head = "| criterion | | " + " | ".join(title_of(c) for c in columns) + " |"
    lines = [head, "|" + "---|" * (len(columns) + 2)]
    by = {(r[column_key], r["criterion"]): r for r in rows}
    crits = list(dict.fromkeys(r["criterion"] for r in rows))
    for c in crits:
        for i, (what, fn) in enumerate(cell_of):
            cells = [fn(by[(col, c)]) if (col, c) in by else "—" for col in columns]
            lines.append(f"| {CRITERION_NAMES[c] if i == 0 else ''} | {what} | " + " | ".join(cells) + " |")
    return lines


def table_markdown(table: dict, reference: str, protocol: dict) -> str:
    """Table 1 (benchmark with the paper's numbers and paired tests), the reliability table and
    the evaluation-pass table, each headed by its trial counts."""
    rows = table["rows"]
    bench = [r for r in rows if r["table"] == "benchmark"]
    algos = list(dict.fromkeys(r["algorithm"] for r in bench))
    r0 = bench[0]
    steps, window = protocol["steps"], protocol.get("window", 10)
    n_tests = sum(1 for a in table["tests"] for _ in metrics.CRITERIA)
    lines = [
        f"# Table 1: {r0['task']} ground, benchmark and ablation",
        "",
        f"{r0['trials']} trials per algorithm = {r0['seeds']} seeds × {r0['initial_impedances']} initial impedances "
        f"({protocol['impedances_name']}, rows {protocol['rows_text']}), up to {steps} learning steps each. "
        f"Per trial, each criterion is read over its final {window} active learning steps "
        "(definitions: `hpcjax/report/metrics.py`).",
        "",
        "- **ours**: mean ± std over trials [95 % CI of the mean, t distribution; success rate: Clopper–Pearson "
        "exact] (n trials). Convergence steps are over the trials that converged (n of them).",
        "- **paper**: Wu et al., NeurIPS 2022, Table 1 (mean ± std; the paper gives no trial counts or CIs, "
        "and its exact metric definitions are not published, so the scales need not agree).",
        f"- **p vs {algo_label(reference)}**: two-sided paired test, trials paired by (seed, initial impedance row): "
        "Wilcoxon signed-rank for stage cost, peak error, symmetry and convergence steps (a trial that never "
        f"converged counts as {steps + 1} steps); McNemar's exact test for success. n = pairs; "
        f"Holm-adjusted over the {n_tests} tests in brackets. Δ = the paired mean difference ({reference} − other; "
        "for success, the difference of rates) with its percentile bootstrap 95 % CI (10,000 resamples of the "
        "pairs). The signed-rank test asks whether the differences lean to one side, not whether their "
        "mean or median is 0, so read its p beside Δ.",
        "",
    ]

    def ptxt(r):
        if r["algorithm"] == reference:
            return "(reference)"
        if r["p_value"] is None:
            return f"— (n {r['n_pairs']})"
        return (f"{_p(r['p_value'])} [Holm {_p(r['p_holm'])}], Δ {_num(r['mean_diff'])} "
                f"[{_num(r['mean_diff_ci95_low'])}, {_num(r['mean_diff_ci95_high'])}] (n {r['n_pairs']})")

    lines += _grid(bench, algos, "algorithm", algo_label, [
        ("ours", lambda r: _cell({"mean": r["mean"], "std": r["std"], "n": r["n"], "ci95": [r["ci95_low"], r["ci95_high"]]}, r["criterion"])),
        ("paper", lambda r: _paper_cell(r["algorithm"], r["criterion"])),
        (f"p vs {PAPER_NAMES.get(reference, reference)}", ptxt),
    ])
    ours = lambda r: _cell({"mean": r["mean"], "std": r["std"], "n": r["n"], "ci95": [r["ci95_low"], r["ci95_high"]]}, r["criterion"])
    rel = [r for r in rows if r["table"] == "reliability"]
    if rel:
        a = rel[0]["algorithm"]
        tasks_ = list(dict.fromkeys([r0["task"]] * (a in algos) + [r["task"] for r in rel]))
        rel_rows = [dict(r) for r in bench if r["algorithm"] == a] + rel
        x = rel[0]
        lines += ["", f"## Reliability: {algo_label(a)} on {', '.join(tasks_)}", "",
                  f"{x['trials']} trials per task = {x['seeds']} seeds × {x['initial_impedances']} initial impedances, "
                  f"the same protocol and statistics as Table 1 (the paper reports these tasks only as curves).", ""]
        lines += _grid(rel_rows, tasks_, "task", lambda t: t, [("ours", ours)])
    ev = [r for r in rows if r["table"] == "evaluation"]
    if ev:
        studies = list(dict.fromkeys(r["study"] for r in ev))
        x = ev[0]
        lines += ["", "## Evaluation pass (learned policy, no learning, no exploration or sensor noise)", "",
                  f"{x['trials']} trials per study = the first {x['seeds']} seeds × {x['initial_impedances']} initial "
                  f"impedances, {protocol['eval_steps']} evaluation steps from the initial impedance; criteria over the "
                  f"final {min(window, protocol['eval_steps'])} steps; mean ± std [95 % t CI] (n trials).", ""]
        lines += _grid(ev, studies, "study", lambda s: s, [("ours", ours)])
    return "\n".join(lines) + "\n"


def write_table(out_dir, table: dict, reference: str, protocol: dict) -> str:
    from pathlib import Path

    md = table_markdown(table, reference, protocol)
    atomic_write_text(Path(out_dir) / "table1.md", md)
    atomic_write_text(Path(out_dir) / "table1.csv", table_csv(table))
    return md


# ----------------------------------------------------------------------------- figures
# The learning curves (Figures 3-5, top) are hpcjax.report.curves, the same code as
# `hpcjax report`'s learning_curves.png.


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
    t CI only from 5 or more converged trials) and success rate (bar, Clopper-Pearson 95 % CI,
    exact at any n) per run; the paper's values as open diamonds, or edge triangles with their
    value when they lie beyond the axis our data set."""
    from hpcjax.report import curves

    names = list(runs)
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
        s = describe_criterion(rec, "success_rate", success_split=success_split)
        ax_succ.bar(i, s["mean"], color="C0", alpha=0.6)
        ax_succ.errorbar(i, s["mean"], yerr=[[s["mean"] - s["ci95"][0]], [s["ci95"][1] - s["mean"]]], fmt="none",
                         color="k", capsize=4, label="95 % Clopper–Pearson CI" if i == 0 else None)
        conv_ticks.append(f"{label}\n{conv.size} of {len(rec['seeds'])} converged")
        succ_ticks.append(f"{label}\n{int(round(s['mean'] * s['n']))} of {s['n']} succeeded")
    for ax, ticks in ((ax_conv, conv_ticks), (ax_succ, succ_ticks)):
        ax.set_xticks(range(len(names)), ticks, fontsize=8)
        ax.set_xlim(-0.6, len(names) - 0.4)
        ax.grid(alpha=0.3, axis="y")
    from matplotlib.ticker import MaxNLocator

    ax_conv.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax_conv.set_ylabel("learning steps to convergence\n(converged trials only)")
    ax_conv.set_title("convergence: learning steps until every phase held the success band", fontsize=9)
    ax_conv.set_ylim(0, max(1.15 * conv_top, 1.0) if means or conv_top > 1 else steps)
    ax_succ.set_ylabel("success rate (fraction of trials)")
    ax_succ.set_title("success rate: " + ("the learned policy holds the band in the evaluation pass"
                                          if success_split == "eval" else "the trial converged in training"), fontsize=9)
    ax_succ.set_ylim(0, 1.1)
    if paper:
        for i, label in enumerate(names):
            p = paper.get(label) or {}
            if p.get("convergence_steps"):
                curves.reference(ax_conv, i + 0.3, p["convergence_steps"][0], "crimson")
            if p.get("success_rate"):
                curves.reference(ax_succ, i + 0.3, p["success_rate"][0], "crimson")
        for ax in (ax_conv, ax_succ):
            ax.plot([], [], linestyle="none", color="crimson", **curves.REFERENCE_STYLE,
                    label="paper, Table 1 (▲ beyond the axis)")
    for ax in (ax_conv, ax_succ):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3, frameon=False)


def figure_outcomes(path, runs: dict, steps: int, title: str, paper: dict | None = None,
                    success_split: str = "train") -> None:
    """Figure 2: convergence steps and success rate per algorithm."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5.2))
    draw_outcomes(a, b, runs, steps, paper, success_split)
    fig.suptitle(f"{title}\n{_counts_text(runs)}; up to {steps} learning steps\nthe convergence axis is set by "
                 "our trials: a paper value beyond it is a triangle at the edge with its number", fontsize=9)
    save_figure(fig, path, dpi=110)


def figure_curves(path, runs: dict, prefix: str, title: str, paper: dict | None = None) -> None:
    """Figures 3 and 4: hpcjax.report.curves.figure_curves (the code of `hpcjax report`)."""
    from hpcjax.report import curves

    curves.figure_curves(path, runs, prefix, title, paper)


def figure_reliability(path, runs: dict, steps: int, title: str, success_split: str = "train") -> None:
    """Figure 5: training curves (top) and convergence / success (bottom) per task."""
    from hpcjax.report import curves

    plt = _plt()
    fig = plt.figure(figsize=(15, 8.6))
    gs = fig.add_gridspec(2, 6)
    top = [fig.add_subplot(gs[0, 2 * i: 2 * i + 2]) for i in range(3)]
    info = curves.draw_curves(top, runs, "train")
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
    """(x, angle deg, x label): over the analysed gait cycle in % when it is complete."""
    hs0, hs1 = float(feats.transitions[0]), float(feats.transitions[4])
    if bool(feats.complete) and hs1 > hs0:
        m = (t >= hs0) & (t <= hs1)
        return 100.0 * (t[m] - hs0) / (hs1 - hs0), np.degrees(q[m]), True
    return t, np.degrees(q), False


def figure_knee_profiles(path, traces, gaits, labels, title: str) -> None:
    """Prosthetic vs intact knee over each leg's own analysed gait cycle (heel strike to heel
    strike), one panel per impedance (e.g. before and after tuning)."""
    import jax

    from hpcjax.control.fsic import PHASES

    plt = _plt()
    n = len(labels)
    fig, axes = plt.subplots(1, n, figsize=(6.5 * n, 4.4), sharey=True, squeeze=False)
    for j, (ax, label) in enumerate(zip(axes[0], labels)):
        tr, g = jax.tree.map(lambda a: np.asarray(a)[j], (traces, gaits))
        complete = True
        for col, feats, name, style in ((3, g.prosthetic, "prosthetic (right)", "-"), (2, g.intact, "intact (left)", "--")):
            x, y, ok = _cycle(tr.t, tr.q[:, col], feats)
            complete &= ok
            ax.plot(x, y, style, lw=1.6, label=name)
        txt = "peak difference, prosthetic − intact:\n" + "\n".join(
            f"{p}: {e:+.2f}°, {STATUS_WORDS.get(int(s), 'no valid gait')}" for p, e, s in zip(PHASES, g.peak_err_deg, g.status))
        ax.text(0.02, 0.03, txt, transform=ax.transAxes, fontsize=8, family="monospace", va="bottom",
                bbox={"fc": "white", "alpha": 0.8, "lw": 0})
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("% of own gait cycle (heel strike to heel strike)" if complete else "time (s): no complete gait cycle")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[0][0].set_ylabel("knee angle (deg, flexion negative)")
    fig.suptitle(title, fontsize=9)
    save_figure(fig, path, dpi=110)
