"""Issue 35's tuning sweep: each black-box tuner's settings chosen per walk budget on rows 10-19 of
the ±10 % set (the judged study uses rows 0-9 only), level ground, under the inert human and the
person model, read from the sweeps of experiments/tuning/<tuner>_<budget>.toml. Writes
docs/results/tuner_tuning.{json,md}; the judged study's configs (experiments/tuners_humans_*.toml)
must ship the settings chosen (tests/test_tuner_tuning.py holds them equal).

The rule: the setting whose kept impedance held the band most often, pooled over both humans;
ties to fewer unsafe walks per trial, then to the smaller step (the more cautious on a person).

    python -m hpcjax.report.tuner_tuning [--runs runs] [--out docs/results] [--docs .]
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hpcjax.run import metrics

TUNERS = ("cmaes", "oneplusone", "random", "coord", "bo")
BUDGETS = (50, 300)
HUMANS = ("none", "person")
CONFIGS = Path(__file__).resolve().parents[2] / "experiments" / "tuning"
# a static setting a sweep sets by variant, not by grid (a program per value)
VARIANT_KEYS = {"cmaes": ("learn.cmaes_population",)}


def sweep_file(tuner: str, budget: int) -> Path:
    return CONFIGS / f"{tuner}_{budget}.toml"


def _setting(spec, group, point: dict) -> dict:
    """The tuner's settings of one (group, grid point): dotted key -> value."""
    out = {k: float(np.asarray(v)) for k, v in point.items()}
    cfg = spec.cfg_for(group)
    for key in VARIANT_KEYS.get(group.algo, ()):
        out[key] = int(getattr(cfg.learn, key.split(".")[1]))
    return dict(sorted(out.items()))


def candidates(runs: Path, tuner: str, budget: int) -> list[dict]:
    """Every setting of one tuning sweep with its kept-impedance success per human and pooled,
    and its unsafe walks per trial."""
    from hpcjax.run import spec as specs, store

    spec = specs.for_sweep(sweep_file(tuner, budget))
    folder = Path(runs) / "tuning" / f"{tuner}_{budget}"
    points = spec.points()
    table: dict = {}
    for g in spec.groups:
        human = spec.cfg_for(g).human
        if human not in HUMANS:
            raise ValueError(f"{sweep_file(tuner, budget)}: variant {g.variant} has human {human!r}, not one of {HUMANS}")
        rec = store.load_records(folder / "records" / f"{g.id}.npz")
        if rec["train_active"].shape[1] != budget:
            raise ValueError(f"{folder}: expected {budget} walks per trial, got {rec['train_active'].shape[1]}")
        kept = metrics.per_trial(rec, "kept")["kept_success"]
        unsafe = metrics.per_trial(rec, "train")["unsafe_walks"]
        for i, hp in enumerate(points):
            s = _setting(spec, g, hp)
            m = rec["point"] == i
            e = table.setdefault(tuple(s.items()), {"setting": s, "kept": {}, "unsafe": []})
            e["kept"][human] = metrics.proportion_counts(kept[m])
            e["unsafe"].append(unsafe[m])
    out = []
    for e in table.values():
        if set(e["kept"]) != set(HUMANS):
            raise ValueError(f"{folder}: setting {e['setting']} lacks a human of {HUMANS}")
        k = sum(e["kept"][h]["k"] for h in HUMANS)
        n = sum(e["kept"][h]["n"] for h in HUMANS)
        out.append({"setting": e["setting"], "kept_success": e["kept"],
                    "pooled": metrics.proportion_counts(np.r_[np.ones(k), np.zeros(n - k)]),
                    "unsafe_walks": float(np.mean(np.concatenate(e["unsafe"])))})
    return out


def choose(cands: list[dict]) -> dict:
    """The rule of the module docstring."""
    return min(cands, key=lambda c: (-c["pooled"]["rate"], c["unsafe_walks"], tuple(c["setting"].values())))["setting"]


def edges(cands: list[dict], chosen: dict) -> list[str]:
    """The keys whose chosen value is the smallest or largest the sweep tried: the best setting
    may lie beyond the grid there."""
    out = []
    for k, v in chosen.items():
        axis = sorted({c["setting"][k] for c in cands})
        if len(axis) > 2 and v in (axis[0], axis[-1]):
            out.append(k)
    return out


def collect(runs: Path) -> dict:
    data = {"rows": "10:20", "set": "pm10", "task": "level", "humans": list(HUMANS), "tuners": {}}
    for t in TUNERS:
        data["tuners"][t] = {}
        for b in BUDGETS:
            c = candidates(runs, t, b)
            pick = choose(c)
            data["tuners"][t][str(b)] = {"sweep": f"experiments/tuning/{t}_{b}.toml", "candidates": c,
                                         "chosen": pick, "at_edge": edges(c, pick)}
    return data


def _show(setting: dict) -> str:
    return ", ".join(f"`{k}` = {v:g}" for k, v in setting.items())


def render(data: dict) -> dict:
    lines = ["Each tuner's settings per budget, chosen on rows 10–19 of the ±10 % set (4 seeds × 10 rows = 40 "
             "trials per human and setting; the judged tables use rows 0–9), level ground, under the inert human "
             "(`none`) and the person model (`person`). Chosen (**bold**): the highest kept-impedance success pooled "
             "over both humans, ties to fewer unsafe walks. Sweeps: `hpcjax sweep --config "
             "experiments/tuning/<tuner>_<budget>.toml --out runs/tuning/<tuner>_<budget>`; table: `python -m "
             "hpcjax.report.tuner_tuning`.", "",
             "| tuner | walks | setting | kept success, none | kept success, person | pooled [95 %] | "
             "unsafe walks per trial |", "|---|---|---|---|---|---|---|"]
    for t, budgets in data["tuners"].items():
        for b, d in budgets.items():
            for c in sorted(d["candidates"], key=lambda c: tuple(c["setting"].values())):
                chosen = c["setting"] == d["chosen"]
                s = _show(c["setting"])
                p = c["pooled"]
                lines.append(f"| {t} | {b} | {f'**{s}**' if chosen else s} | "
                             + " | ".join(f"{c['kept_success'][h]['k']}/{c['kept_success'][h]['n']}" for h in HUMANS)
                             + f" | {p['rate']:.2f} [{p['ci95'][0]:.2f}, {p['ci95'][1]:.2f}] | {c['unsafe_walks']:.2f} |")
    at_edge = [f"{t} at {b} walks (`{'`, `'.join(d['at_edge'])}`)" for t, budgets in data["tuners"].items()
               for b, d in budgets.items() if d["at_edge"]]
    lines += ["", "Chosen at the edge of its grid (the best may lie beyond it): " + ("; ".join(at_edge) + "." if at_edge
                                                                                    else "none.")]
    return {"table": "\n".join(lines) + "\n"}


def main(argv=None) -> int:
    from hpcjax.report import readme

    return readme.study_main(argv, "python -m hpcjax.report.tuner_tuning", __doc__, "tuner_tuning", collect, render,
                             "folder holding runs/tuning/<tuner>_<budget> sweeps")


if __name__ == "__main__":
    raise SystemExit(main())
