"""Is reinforcement learning needed? (issues 23 and 35) The paper's two learners (cmarl, single)
and five black-box tuners (cmaes, random, coord, oneplusone, bo), each tuner at the settings
chosen for its budget (hpcjax.report.tuner_tuning), walk for walk on the same trials, budgets of
50 and 300 walks, under each human: the inert one (`none`), the person model (`person`) and the
authors' human (`authors`, the stress test: it alternates the intact step every walk). Read
from the sweeps of experiments/tuners_humans_*.toml (one variant per human), their speed from
benchmarks/tuners.py. Writes docs/results/tuner_study.json, the docs' blocks
(docs/results/tuner_{table,speed,recommendation}.md) and docs/figure_tuners.png.

Two ways of judging a trial, named apart: the evaluation pass (the learned policy restarted
from the initial impedance, protocol rule 8; for a tuner its recommendation walked from there)
and the kept-impedance check (what a clinic keeps: the final impedance walked 10 times with
sensor noise, every phase in the band in >= 7). Training convergence (every phase in the band
in >= 7 of the last 10 walks while tuning) gives the walks to convergence.

    python -m hpcjax.report.tuner_study [--runs runs] [--out docs/results] [--docs .]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from hpcjax.run import metrics
from hpcjax.report import curves, paper, readme

ALGOS = ("cmarl", "single", "cmaes", "random", "coord", "oneplusone", "bo")
TUNERS = ("cmaes", "random", "coord", "oneplusone", "bo")
REFERENCE = "cmarl"
BUDGETS = (50, 300)
HUMANS = ("none", "person", "authors")
HUMAN_NAMES = {"none": "the inert human (`none`)", "person": "the person model (`person`)",
               "authors": "the authors' human (`authors`, the stress test)"}
# study key -> (impedance set, task, human, the sweep folder of each budget, the budgets run); the
# human is the sweep's variant, its groups <human>-<algo>-<task>. The ±20 % set ran at 50 walks
# only (its 300-walk sweep did not fit the session of issue 35)
STUDIES = {**{f"pm10/level/{h}": ("pm10", "level", h, "tuners_humans_{b}", BUDGETS) for h in HUMANS},
           **{f"pm20/level/{h}": ("pm20", "level", h, "tuners_humans_pm20_{b}", (50,)) for h in HUMANS}}
SET_NAMES = {"pm10": "±10 %", "pm20": "±20 %"}
# each tuner's own settings (LearnConfig fields), as its sweep's config.json records them
SETTINGS = {"cmaes": ("cmaes_sigma", "cmaes_population"), "random": ("random_radius",),
            "coord": ("coord_step", "coord_shrink"), "oneplusone": ("es_sigma",),
            "bo": ("bo_radius", "bo_lengthscale", "bo_kappa", "bo_noise", "bo_window")}
BLOCKS = ("table", "speed", "recommendation")


_prop = metrics.proportion_counts


def _censored_median(walks, budget: int):
    """Median walks to an event over all trials, those without it counted as beyond the budget:
    None when fewer than half reached it."""
    a = np.where(np.isfinite(walks), walks, np.inf)
    m = float(np.median(a)) if a.size else np.inf
    return m if np.isfinite(m) else None


def _load(runs: Path, folder: str, human: str, algo: str, task: str) -> dict:
    from hpcjax.run import store

    return store.load_records(runs / folder / "records" / f"{human}-{algo}-{task}.npz")


def row(rec: dict, budget: int) -> dict:
    """One method on one study: the two judgments, training convergence and the walk counts."""
    tr, ev, kp = (metrics.per_trial(rec, s) for s in ("train", "eval", "kept"))
    return {
        "trials": int(len(tr["converged"])),
        "eval_success": _prop(ev["success"]),
        "kept_success": _prop(kp["kept_success"]),
        "converged": _prop(tr["converged"]),
        "walks_to_convergence_median": _censored_median(tr["convergence_steps"], budget),
        "walks_to_band_median": _censored_median(tr["walks_to_band"], budget),
        "unsafe_walks": metrics.bootstrap_mean_ci(tr["unsafe_walks"]),
        "walks": metrics.bootstrap_mean_ci(rec["train_active"].sum(axis=1)),  # walks made (stops at convergence)
        # the kept impedance's stage cost over its 10 walks (x^T R_x x: nothing is applied there)
        "kept_cost": metrics.bootstrap_mean_ci(kp["stage_cost"]),
    }


def paired(ref: dict, other: dict, budget: int) -> dict:
    """The method against cmarl on the same (seed, row) trials: paired mean difference (other -
    cmarl) with its bootstrap CI beside McNemar's exact test (successes) or Wilcoxon's
    signed-rank test (counts and costs)."""
    ia, ib = paper.pair_index(ref, other)
    out = {"pairs": int(ia.size)}
    for split in ("eval", "kept"):
        a, b = paper.outcome(ref, split)[ia], paper.outcome(other, split)[ib]
        t = paper.mcnemar_exact(b, a)
        out[f"{split}_success"] = {"diff": t["mean_diff"], "p": t["p"], "discordant": t["discordant"]}
    ta, tb = metrics.per_trial(ref, "train"), metrics.per_trial(other, "train")
    t = paper.wilcoxon(tb["unsafe_walks"][ib], ta["unsafe_walks"][ia])
    out["unsafe_walks"] = {"diff": t["mean_diff"], "p": t["p"]}
    ka, kb = metrics.per_trial(ref, "kept")["stage_cost"][ia], metrics.per_trial(other, "kept")["stage_cost"][ib]
    t = paper.wilcoxon(kb, ka)
    out["kept_cost"] = {"diff": t["mean_diff"], "p": t["p"]}
    censor = lambda c: np.where(np.isfinite(c), c, budget + 1.0)
    for m, key in (("convergence_steps", "walks_to_convergence"), ("walks_to_band", "walks_to_band")):
        t = paper.wilcoxon(censor(tb[m][ib]), censor(ta[m][ia]))
        out[key] = {"diff": t["mean_diff"], "p": t["p"], "censored_at": budget + 1}
    return out


def curve(rec: dict) -> list:
    """Fraction of trials converged by walk w (w = 1 .. budget): training convergence."""
    conv = metrics.per_trial(rec, "train")["convergence_steps"]
    steps = rec["train_active"].shape[1]
    w = np.arange(1, steps + 1)
    return np.mean(np.where(np.isfinite(conv)[:, None], conv[:, None] <= w[None, :], False), axis=0).tolist()


SPEED_FILE = "docs/results/tuner_benchmark.json"  # written by benchmarks/tuners.py --json


def speed(path: Path) -> dict:
    """benchmarks/tuners.py's measurement: every method on the same trials and walks, one after
    another in one process (the sweeps' own timings ran beside other jobs, so they are not used)."""
    d = json.loads(Path(path).read_text())
    if not set(ALGOS) <= set(d.get("methods", {})):
        raise ValueError(f"{path}: not a benchmarks/tuners.py result for {', '.join(ALGOS)}")
    return d


def settings(folder: Path, human: str) -> dict:
    """The tuners' settings a sweep ran with under a human (its variant), from its sweep.json."""
    spec = json.loads((folder / "sweep.json").read_text())["spec"]
    learn = spec["variants"][human]["learn"] if spec.get("variants") else spec["config"]["learn"]
    return {t: {k: learn[k] for k in keys} for t, keys in SETTINGS.items()}


def collect(runs: Path, speed_file: Path = Path(SPEED_FILE)) -> dict:
    data = {"reference": REFERENCE, "budgets": list(BUDGETS), "studies": {}}
    for key, (iset, task, human, pattern, budgets) in STUDIES.items():
        study = {"set": iset, "task": task, "human": human, "budgets": {}}
        for b in budgets:
            folder = pattern.format(b=b)
            recs = {a: _load(runs, folder, human, a, task) for a in ALGOS}
            steps = {a: r["train_active"].shape[1] for a, r in recs.items()}
            if set(steps.values()) != {b}:
                raise ValueError(f"{runs / folder}: expected {b} walks per trial, got {steps}")
            study["budgets"][str(b)] = {
                "folder": folder, "settings": settings(runs / folder, human),
                "rows": {a: row(r, b) for a, r in recs.items()},
                "paired": {a: paired(recs[REFERENCE], r, b) for a, r in recs.items() if a != REFERENCE},
                **({"curves": {a: curve(r) for a, r in recs.items()}} if b == max(budgets) else {}),
            }
        data["studies"][key] = study
    data["speed"] = speed(speed_file)
    data["recommendation"] = recommend(data)
    return data


# ----------------------------------------------------------------------------- the verdict


def _pool(studies: dict, b: str, algos) -> dict:
    pooled = {}
    for a in algos:
        k = sum(s["budgets"][b]["rows"][a]["kept_success"]["k"] for s in studies.values())
        n = sum(s["budgets"][b]["rows"][a]["kept_success"]["n"] for s in studies.values())
        unsafe = float(np.mean([s["budgets"][b]["rows"][a]["unsafe_walks"]["mean"] for s in studies.values()]))
        pooled[a] = {**_prop(np.r_[np.ones(k), np.zeros(n - k)]), "unsafe_walks": unsafe}
    return pooled


def recommend(data: dict) -> dict:
    """Per human and budget, pooled over that human's studies: the methods whose kept-impedance
    success is not clearly below the best's (their Clopper-Pearson upper bound reaches the best
    rate), and of those the one with the fewest unsafe walks per trial: on a person an unsafe walk
    is a stumble, so between methods that keep a working impedance as often, the safer one. Beside
    it the best tuner (the most successful of TUNERS, ties to fewer unsafe walks) against cmarl,
    paired per study."""
    out = {}
    humans = list(dict.fromkeys(s.get("human", "authors") for s in data["studies"].values()))
    for h in humans:
        mine = {k: s for k, s in data["studies"].items() if s.get("human", "authors") == h}
        out[h] = {}
        for b in map(str, BUDGETS):
            ran = {k: s for k, s in mine.items() if b in s["budgets"]}
            # a study where no method kept a working impedance says nothing about the choice
            used = {k: s for k, s in ran.items() if any(r["kept_success"]["k"] for r in s["budgets"][b]["rows"].values())}
            algos = [a for a in ALGOS if all(a in s["budgets"][b]["rows"] for s in ran.values())]
            pooled = _pool(used, b, algos)
            by_success = sorted(algos, key=lambda a: (-pooled[a]["rate"], pooled[a]["unsafe_walks"]))
            top = pooled[by_success[0]]["rate"]
            tied = [a for a in by_success if pooled[a]["ci95"][1] >= top]
            pick = min(tied, key=lambda a: pooled[a]["unsafe_walks"])
            tuner = next(a for a in by_success if a in TUNERS)
            versus = {k: {m: s["budgets"][b]["paired"][tuner][m] for m in ("kept_success", "walks_to_band", "unsafe_walks")}
                      for k, s in used.items() if tuner in s["budgets"][b].get("paired", {})}
            out[h][b] = {"pooled": pooled, "order": by_success, "most_successful": by_success[0],
                         "not_clearly_worse": tied, "best": pick, "best_tuner": tuner, "best_tuner_vs_cmarl": versus,
                         "studies": list(used), "left_out": [k for k in ran if k not in used]}
    return out


# ----------------------------------------------------------------------------- markdown


def _rate(p: dict) -> str:
    lo, hi = p["ci95"]
    return f"{p['k']}/{p['n']} [{lo:.2f}, {hi:.2f}]"


def _mean_ci(d: dict, fmt: str = ".2f") -> str:
    if d["mean"] is None:
        return "–"
    lo, hi = d["ci95"]
    return f"{d['mean']:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def _walks(m, budget: int) -> str:
    return f"> {budget}" if m is None else f"{m:.0f}"


def _diff(d: dict, fmt: str = "+.2f") -> str:
    m = d["diff"]
    if m["mean"] is None:
        return "–"
    lo, hi = m["ci95"]
    return f"{m['mean']:{fmt}} [{lo:{fmt}}, {hi:{fmt}}], p {d['p']:.2g}"


def render_table(data: dict) -> str:
    lines = []
    for key, s in data["studies"].items():
        for b in s["budgets"]:
            e = s["budgets"][b]
            lines += [f"**{s['task']}, {SET_NAMES[s['set']]} set, {b} walks, human = {s.get('human', 'authors')}** "
                      f"(`runs/{e['folder']}`, variant {s.get('human', 'authors')}; "
                      f"{e['rows'][REFERENCE]['trials']} trials per method: 16 seeds × rows 0–9)", "",
                      "| method | evaluation-pass success | kept-impedance success | converged in training | "
                      "median walks to convergence | median walks to the band | unsafe walks per trial | "
                      "kept impedance's stage cost | Δ kept success vs cmarl | Δ walks to the band vs cmarl | "
                      "Δ unsafe walks vs cmarl |",
                      "|---|---|---|---|---|---|---|---|---|---|---|"]
            for a in ALGOS:
                r = e["rows"][a]
                p = e["paired"].get(a)
                lines.append(
                    f"| {paper.algo_label(a)} | {_rate(r['eval_success'])} | {_rate(r['kept_success'])} | "
                    f"{_rate(r['converged'])} | {_walks(r['walks_to_convergence_median'], int(b))} | "
                    f"{_walks(r['walks_to_band_median'], int(b))} | {_mean_ci(r['unsafe_walks'])} | "
                    f"{_mean_ci(r['kept_cost'], '.3f')} | {_diff(p['kept_success']) if p else 'reference'} | "
                    f"{_diff(p['walks_to_band'], '+.1f') if p else 'reference'} | "
                    f"{_diff(p['unsafe_walks']) if p else 'reference'} |")
            if "settings" in e:
                lines += ["", "Settings: " + "; ".join(
                    f"{t} " + ", ".join(f"`{k}` = {v:g}" for k, v in e["settings"][t].items()) for t in TUNERS) + "."]
            lines.append("")
    lines += ["Success: k/n [Clopper–Pearson 95 %]. Other intervals: percentile bootstrap 95 % of the mean "
              "(10,000 resamples). Δ: the method minus cmarl over the same (seed, row) pairs, paired mean "
              "difference [bootstrap 95 %] and the p-value of McNemar's exact test (successes) or Wilcoxon's "
              "signed-rank test (walks, a trial that never reached the band counted at the budget + 1). The tuners' "
              "settings are those chosen for the budget on rows 10–19 ([the tuning sweep](#the-tuning-sweep)). A median of walks is over all trials, those that never got there "
              "counted beyond the budget (\"> budget\": fewer than half did). Stage cost: x^T R_x x / 25 per "
              "phase over the kept impedance's 10 walks. Unsafe walk: a phase beyond its failure bound or no "
              "usable gait, while tuning.", ""]
    return "\n".join(lines)


def render_speed(data: dict) -> str:
    sp = data["speed"]
    lines = [f"Walks per second, every method on the same {sp['trials']} trials (level ground, the authors' human) for "
             f"{sp['walks_per_trial']} walks each with stop-on-convergence off, so each makes the same walks; one "
             f"process on {sp['devices']} host devices, one method after another (`python3 benchmarks/tuners.py "
             f"--json {SPEED_FILE}`; 1-minute load {sp['load_avg_1min_start']:.2f} at the start, "
             f"{sp['load_avg_1min_end']:.2f} at the end). The compile is of the learning chunk, with an empty "
             "persistent cache unless it held the program.", "",
             "| method | walks | compile (s) | run (s) | walks per second | walks per second, compile counted |",
             "|---|---|---|---|---|---|"]
    for a in [*ALGOS, *sorted(set(sp["methods"]) - set(ALGOS))]:  # the study's methods, then any newer tuner
        m = sp["methods"][a]
        lines.append(f"| {paper.algo_label(a)} | {m['walks']} | {m['compile_s']:.1f} | {m['run_s']:.1f} | "
                     f"{m['walks_per_s']:.0f} | {m['walks_per_s_with_compile']:.0f} |")
    ref, c = sp["methods"][REFERENCE], sp["methods"]["cmaes"]
    lines += ["", f"cmaes against cmarl in the same run: {c['walks_per_s'] / ref['walks_per_s']:.2f}× the walks per "
                  f"second ({c['walks_per_s_with_compile'] / ref['walks_per_s_with_compile']:.2f}× with compile counted)."]
    return "\n".join(lines) + "\n"


def render_recommendation(data: dict) -> str:
    lines = []
    for h, budgets in data["recommendation"].items():
        lines.append(f"Under {HUMAN_NAMES.get(h, h)}:")
        for b, r in budgets.items():
            p = r["pooled"]
            best, top = r["best"], r["most_successful"]
            ranking = ", ".join(f"{a} {p[a]['k']}/{p[a]['n']}" for a in r["order"])
            f = lambda a: f"{p[a]['rate']:.2f} [{p[a]['ci95'][0]:.2f}, {p[a]['ci95'][1]:.2f}]"
            others = [a for a in r["not_clearly_worse"] if a not in (best, top)]
            line = (f"- **{b} walks, human = {h}: use {best}.** Its kept impedance held the band in {p[best]['k']} of "
                    f"{p[best]['n']} trials pooled over {', '.join(r['studies'])} ({f(best)}), with "
                    f"{p[best]['unsafe_walks']:.1f} unsafe walks per trial (mean over those studies).")
            if best != top:
                line += (f" The most successful, {top} ({f(top)}), is not clearly better (its rate is inside "
                         f"{best}'s interval) and made {p[top]['unsafe_walks']:.1f} unsafe walks per trial.")
            if others:
                line += (" Also not clearly below " + ("it" if best == top else top) + ": ") + ", ".join(
                    f"{a} ({f(a)}, {p[a]['unsafe_walks']:.1f} unsafe)" for a in others) + "."
            lines.append(line)
            lines.append(f"  All, by kept-impedance success: {ranking}." + (
                f" Left out, as no method kept a working impedance there: {', '.join(r['left_out'])}." if r["left_out"] else ""))
            t = r.get("best_tuner")
            for k, v in (r.get("best_tuner_vs_cmarl") or {}).items():
                if t == REFERENCE:
                    continue
                lines.append(f"  Best tuner, {t}, minus cmarl on {k} (paired, [bootstrap 95 %], p): kept success "
                             f"{_diff(v['kept_success'])}; walks to the band {_diff(v['walks_to_band'], '+.1f')}; "
                             f"unsafe walks per trial {_diff(v['unsafe_walks'])}.")
        lines.append("")
    return "\n".join(lines)


def render(data: dict) -> dict:
    return {"table": render_table(data), "speed": render_speed(data), "recommendation": render_recommendation(data)}


# ----------------------------------------------------------------------------- figure


def figure(data: dict, path: Path) -> Path:
    """Training convergence against walks for every method (one panel per study, 300-walk
    sweeps), with each budget's kept-impedance success and its Clopper-Pearson interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from matplotlib.lines import Line2D

    studies = list(data["studies"].items())
    ncol = 3 if len(studies) > 3 else 2
    nrow = -(-(len(studies) + 1) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.9 * nrow), squeeze=False)
    axes = axes.ravel()
    xmax = max(map(int, data["budgets"]))
    for ax, (key, s) in zip(axes, studies):
        top = max(s["budgets"], key=int)  # the curves are of the study's longest budget
        for i, a in enumerate(ALGOS):
            colour = curves.palette_colour(a, i)
            c = np.asarray(s["budgets"][top]["curves"][a])
            ax.step(np.arange(1, c.size + 1), c, where="post", color=colour, lw=1.8,
                    ls="--" if a in TUNERS else "-")
            for b in s["budgets"]:
                k = s["budgets"][b]["rows"][a]["kept_success"]
                x = int(b) * (1.0 + 0.035 * (i - (len(ALGOS) - 1) / 2))  # side by side around the budget
                ax.errorbar([x], [k["rate"]], yerr=[[k["rate"] - k["ci95"][0]], [k["ci95"][1] - k["rate"]]],
                            fmt="o", color=colour, ms=4.5, capsize=2, lw=1)
        ax.set_xscale("log")
        ax.set_xlim(8, xmax * 1.25)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("walks (one gait cycle each; log scale)")
        ax.set_ylabel("fraction of the 160 trials")
        ax.set_title(f"{s['task']}, {SET_NAMES[s['set']]} starts, human = {s.get('human', 'authors')}"
                     f"{'' if top == str(xmax) else f' ({top} walks only)'}", fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes[len(studies):]:
        ax.axis("off")
    handles = [Line2D([], [], color=curves.palette_colour(a, i), lw=1.8, ls="--" if a in TUNERS else "-", label=paper.algo_label(a))
               for i, a in enumerate(ALGOS)]
    handles += [Line2D([], [], color="0.3", lw=1.8, label="converged in training by walk w (the longest sweep)"),
                Line2D([], [], color="0.3", marker="o", ls="none",
                       label="kept-impedance success after 50 and 300 walks,\nClopper–Pearson 95 % (its own sweep)")]
    axes[len(studies)].legend(handles=handles, loc="center", fontsize=9, frameon=False)
    fig.suptitle("Learners (solid) and black-box tuners (dashed, each at its budget's chosen settings), walk for walk, "
                 "under each human.\nConverged: every phase in the band in ≥ 7 of the last 10 walks while tuning. "
                 "Kept impedance: the final impedance walked 10× with sensor noise,\nevery phase in the band in ≥ 7 of "
                 "them", fontsize=10)
    from hpcjax.io import save_figure

    save_figure(fig, path, dpi=110, rect=(0, 0, 1, 0.92))
    return path


def main(argv=None) -> int:
    import sys

    import hpcjax

    hpcjax.configure()
    p = argparse.ArgumentParser(prog="python -m hpcjax.report.tuner_study", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", default="runs", help="folder holding the tuners_* sweeps")
    p.add_argument("--out", default="docs/results")
    p.add_argument("--docs", default=".", help=readme.DOCS_HELP)
    p.add_argument("--figure", default="docs/figure_tuners.png")
    p.add_argument("--speed", default=SPEED_FILE, help="benchmarks/tuners.py --json's output")
    a = p.parse_args(argv)
    try:
        data = json.loads(json.dumps(collect(Path(a.runs), Path(a.speed))))
    except (ValueError, OSError) as e:
        print(f"tuner_study: error: {e}", file=sys.stderr)
        return 2
    readme.write_study(Path(a.out), "tuner", data, render(data), a.docs)
    print(f"wrote {figure(data, Path(a.figure))}")
    print(render_recommendation(data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
