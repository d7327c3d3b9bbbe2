"""Finished groups as tables: a run folder's summary.json, a sweep's merge (shards ->
records/<group>.npz, the tidy results.csv, summary.json) and the readers `hpcjax report` uses."""
from __future__ import annotations

import csv
import dataclasses
import io as _io
import json
import shutil
from pathlib import Path

import numpy as np

from hpcjax import io, provenance
from hpcjax.run import store

# results.csv's metrics (a split has those of them it defines: converged in train, success in eval,
# kept_success in kept; hpcjax.run.metrics.OUTCOME)
METRICS = ("stage_cost", "peak_error", "symmetry", "convergence_steps", "converged", "success", "kept_success",
           "safety_resets", "diverged", "unsafe_walks", "walks_to_band")
# the names summary.json used before each split's outcome had its own (read on, renamed)
OLD_OUTCOME = "success_rate"


def run_summary(group, rec: dict, timing: dict, eval_steps: int) -> dict:
    """summary.json of a run folder: {algo: {train, eval, task, timing, provenance}}."""
    from hpcjax.run import metrics

    s = {"train": metrics.summary(rec, "train")}
    if eval_steps:
        s["eval"] = metrics.summary(rec, "eval")
        if "kept_valid" in rec:
            s["kept"] = metrics.summary(rec, "kept")
    s.update(task=group.task, timing=timing, provenance=provenance.record())
    return {group.algo: s}


def _fmt_value(v) -> str:
    a = np.asarray(v)
    return repr(a.item()) if a.ndim == 0 else json.dumps(a.tolist())


def point_label(hp: dict) -> str:
    return ",".join(f"{k}={_fmt_value(v)}" for k, v in hp.items())


def merge(out, spec, layout: dict, compute_s: float | None = None) -> dict:
    """Shards -> records/<group>.npz, results.csv and summary.json (last); then the work folders
    go. Idempotent: a merge killed half-way is redone by the next --resume."""
    from hpcjax.run import metrics
    from hpcjax.train import trial

    out = Path(out)
    nproc = int(layout["processes"])
    trials = spec.trials()
    points = spec.points()
    keys = list(spec.grid)
    fields = [f.name for f in dataclasses.fields(trial.Record)]
    table_rows = []
    summary = {"name": spec.name, "layout": layout, "trials_per_group": len(trials), "groups": {}}
    for g in spec.groups:
        gdir = out / "groups" / g.id
        shards = [store.load_records(gdir / f"shard-{p}.npz") for p in range(nproc)]
        rec = {k: np.concatenate([s[k] for s in shards]) for k in shards[0]}
        order = np.argsort(rec["trial"], kind="stable")
        rec = {k: v[order] for k, v in rec.items()}
        if not np.array_equal(rec["trial"], np.arange(len(trials))):
            raise ValueError(f"{gdir}: shards do not cover trials 0..{len(trials) - 1} exactly once")
        has_eval, has_kept = "eval_valid" in rec, "kept_valid" in rec
        mk = lambda prefix: trial.Record(**{f: rec[f"{prefix}_{f}"] for f in fields})
        store.save_records(out / "records" / f"{g.id}.npz", trials, mk("train"), mk("eval") if has_eval else None,
                           extra=trials.extra(), kept_records=mk("kept") if has_kept else None)
        timing = {}
        for p in range(nproc):
            tp = gdir / f"timing-{p}.json"
            if tp.is_file():
                timing[str(p)] = json.loads(tp.read_text())
        splits = ["train"] + (["eval"] if has_eval else []) + (["kept"] if has_kept else [])
        per = {s: metrics.per_trial(rec, s) for s in splits}
        for t in range(len(trials)):
            base = [g.id] + ([g.variant] if spec.variants else []) + \
                [g.algo, g.task, t, int(trials.seeds[t]), trials.files[trials.impedance_set[t]], int(trials.rows[t])]
            base += [_fmt_value(trials.hparams[k][t]) for k in keys]
            for s in splits:
                for m in METRICS:
                    if m in per[s]:
                        table_rows.append(base + [s, m, repr(float(per[s][m][t]))])
        pts = []
        for i, hp in enumerate(points):
            mask = rec["point"] == i
            sub = {k: v[mask] for k, v in rec.items()}
            entry = {"label": point_label(hp), "hparams": {k: np.asarray(v).tolist() for k, v in hp.items()},
                     "trials": [int(x) for x in np.flatnonzero(mask)]}
            for s in splits:
                entry[s] = metrics.summary(sub, s)
            pts.append(entry)
        summary["groups"][g.id] = {"algo": g.algo, "task": g.task, "points": pts, "timing": timing,
                                   **({"variant": g.variant} if spec.variants else {})}
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["group"] + (["variant"] if spec.variants else []) +
               ["algo", "task", "trial", "seed", "impedance_file", "row", *keys, "split", "metric", "value"])
    w.writerows(table_rows)
    io.atomic_write_text(out / "results.csv", buf.getvalue())
    if compute_s is not None:
        summary["compute_s"] = compute_s
    summary["provenance"] = provenance.record()
    store.write_json(out / "summary.json", summary)
    shutil.rmtree(out / "groups", ignore_errors=True)  # checkpoints and shards: all merged now
    return summary


def read_results(path) -> list[dict]:
    """results.csv as a list of row dicts (value as float)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["value"] = float(r["value"])
    return rows


def _check_part(path, where: str, part, split: str) -> None:
    """One split of a summary (train or eval) as `hpcjax report` reads it; a summary written
    before the outcomes had their own names (success_rate in every split) is read on, its
    success_rate renamed to the split's outcome (converged, success, kept_success)."""
    from hpcjax.run import metrics

    if not isinstance(part, dict):
        raise ValueError(f"{path}: {where} is not a table of metrics")
    outcome = metrics.OUTCOME[split]
    if outcome not in part and isinstance(part.get(OLD_OUTCOME), dict):
        old = part.pop(OLD_OUTCOME)
        if isinstance(old.get("mean"), (int, float)) and isinstance(old.get("n"), int):
            old.setdefault("k", int(round(old["mean"] * old["n"])))
        part[outcome] = old
    for k in (*metrics.CRITERIA, "safety_resets"):
        if not isinstance(part.get(k), dict) or not {"mean", "std"} <= set(part[k]):
            raise ValueError(f"{path}: {where} lacks the metric {k!r} (a table with mean and std)")
    if not isinstance(part.get(outcome), dict) or not {"k", "n", "mean"} <= set(part[outcome]):
        raise ValueError(f"{path}: {where} lacks the outcome {outcome!r} (a table with k, n and mean)")
    for k in ("trials", "seeds"):
        if isinstance(part.get(k), bool) or not isinstance(part.get(k), int):
            raise ValueError(f"{path}: {where} lacks {k!r} (an integer)")


def _check_run_summary(path, summ) -> dict:
    if not isinstance(summ, dict) or not summ:
        raise ValueError(f"{path}: not a run summary (a table of algorithm -> metrics), got a {type(summ).__name__}")
    for algo, s in summ.items():
        if not isinstance(s, dict) or "train" not in s:
            raise ValueError(f"{path}: {algo} has no 'train' metrics")
        for split in ("train", "eval"):
            if split in s:
                _check_part(path, f"{algo}.{split}", s[split], split)
    return summ


def report_runs(d, name: str | None = None) -> dict:
    """A finished run or sweep folder as `hpcjax report` reads it: {label: (summary in the run
    format, records)}; a sweep gives one entry per group and hyper-parameter point. Labels
    begin with `name` (default: the folder's name). A summary that is not what a run or sweep
    writes is refused by path and key."""
    d = Path(d)
    name = name or d.name
    path = d / "summary.json"
    if not d.is_dir():
        raise ValueError(f"{d}: no such run folder")
    if not (d / "sweep.json").is_file():
        return {name: (_check_run_summary(path, io.read_summary(d)), store.load_records(d / "records.npz"))}
    summ = io.read_summary(d, "sweep")
    if not isinstance(summ, dict) or not isinstance(summ.get("groups"), dict):
        raise ValueError(f"{path}: not a sweep summary (no 'groups')")
    runs = {}
    for gid, g in summ["groups"].items():
        if not isinstance(g, dict) or not isinstance(g.get("points"), list) or not {"algo", "task"} <= set(g):
            raise ValueError(f"{path}: groups.{gid} lacks algo, task or points")
        rec = store.load_records(d / "records" / f"{gid}.npz")
        for i, p in enumerate(g["points"]):
            if not isinstance(p, dict) or "train" not in p:
                raise ValueError(f"{path}: groups.{gid}.points[{i}] has no 'train' metrics")
            for split in ("train", "eval"):
                if split in p:
                    _check_part(path, f"groups.{gid}.points[{i}].{split}", p[split], split)
            mask = rec["point"] == i
            label = f"{name}:{gid}" + (f" {p['label']}" if p.get("label") else "")
            part = {k: p[k] for k in ("train", "eval") if k in p}
            runs[label] = ({g["algo"]: {**part, "task": g["task"]}}, {k: v[mask] for k, v in rec.items()})
    return runs
