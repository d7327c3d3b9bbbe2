"""`hpcjax reproduce`: the paper's studies end to end, from one protocol file to Table 1 and
Figures 2-5.

A protocol (experiments/reproduce.toml, or reproduce_quick.toml with --quick) names the trials
(initial impedance set and rows, seeds, learning steps, evaluation steps and seeds, training
config), the benchmark (algorithms on one task, the reference algorithm of the paired tests)
and the reliability study (one algorithm on further tasks). Relative paths in it are relative
to the protocol file's folder. Each (algorithm, task) study is one `runner.run_trials` call
into DIR/<task>_<algo>/ with the layout of `hpcjax train` (config.json, checkpoints/,
records.npz, summary.json). Re-running with the same --out skips finished studies and resumes
unfinished ones from their checkpoints; DIR/protocol.json refuses a different protocol.
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
FULL, QUICK = "reproduce.toml", "reproduce_quick.toml"
SCHEMA = {
    "trials": {
        "impedances": (str, True), "rows": (str, False), "seeds": (int, True), "seed0": (int, False),
        "steps": (int, True), "chunk": (int, False), "eval_steps": (int, True), "eval_seeds": (int, False),
        "training_config": (str, False), "protocol": (str, False),
    },
    "benchmark": {"task": (str, True), "algorithms": (list, True), "reference": (str, False)},
    "reliability": {"algorithm": (str, True), "tasks": (list, True)},
}
REQUIRED_SECTIONS = ("trials", "benchmark")


def _check_table(data: dict, where: str, path) -> dict:
    """Keys of one section against SCHEMA: unknown, missing and mistyped keys refused by name."""
    schema = SCHEMA[where]
    if not isinstance(data, dict):
        raise ValueError(f"{path}: [{where}] must be a table")
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {', '.join(f'[{where}].{k}' for k in unknown)}; "
                         f"valid: {', '.join(sorted(schema))}")
    for k, (typ, required) in schema.items():
        if k not in data:
            if required:
                raise ValueError(f"{path}: missing [{where}].{k}")
            continue
        v = data[k]
        if typ is int and (isinstance(v, bool) or not isinstance(v, int)):
            raise ValueError(f"{path}: [{where}].{k} must be an integer, got {v!r}")
        if typ is str and not isinstance(v, str):
            raise ValueError(f"{path}: [{where}].{k} must be a string, got {v!r}")
        if typ is list and (not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v)):
            raise ValueError(f"{path}: [{where}].{k} must be a non-empty list of names, got {v!r}")
        if typ is list and len(set(v)) != len(v):
            raise ValueError(f"{path}: [{where}].{k} names an entry twice: {v!r}")
    return data


def load_protocol(path) -> dict:
    """Parse and check a protocol file; everything that can be wrong is found here, before
    any compilation. Returns the resolved protocol (studies, trial grid, training config)."""
    import tomllib

    import numpy as np

    from hpcjax import io
    from hpcjax.learn import registry
    from hpcjax.sim import tasks
    from hpcjax.train import config as train_config

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"protocol file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: malformed TOML ({e})") from None
    unknown = sorted(set(data) - set(SCHEMA))
    if unknown:
        raise ValueError(f"{path}: unknown section(s) {', '.join(unknown)}; valid: {', '.join(SCHEMA)}")
    for s in REQUIRED_SECTIONS:
        if s not in data:
            raise ValueError(f"{path}: missing section [{s}]")
    tr = _check_table(data["trials"], "trials", path)
    bench = _check_table(data["benchmark"], "benchmark", path)
    rel = _check_table(data["reliability"], "reliability", path) if "reliability" in data else None
    for k in ("seeds", "steps", "eval_steps"):
        if tr[k] < 1:
            raise ValueError(f"{path}: [trials].{k} must be >= 1, got {tr[k]}")
    eval_seeds = tr.get("eval_seeds", tr["seeds"])
    if not 1 <= eval_seeds <= tr["seeds"]:
        raise ValueError(f"{path}: [trials].eval_seeds must be within 1..seeds ({tr['seeds']}), got {eval_seeds}")
    if tr.get("chunk", 1) < 1 or tr.get("seed0", 0) < 0:
        raise ValueError(f"{path}: [trials].chunk must be >= 1 and seed0 >= 0")

    algos = [registry.get(a).name for a in bench["algorithms"]]
    reference = bench.get("reference", algos[0])
    if reference not in algos:
        raise ValueError(f"{path}: [benchmark].reference {reference!r} is not among [benchmark].algorithms {algos}")
    tasks.get(bench["task"])
    studies = [{"name": f"{bench['task']}_{a}", "algo": a, "task": bench["task"]} for a in algos]
    if rel is not None:
        registry.get(rel["algorithm"])
        for t in rel["tasks"]:
            tasks.get(t)
            if t == bench["task"] and rel["algorithm"] in algos:
                continue  # the benchmark already has this study
            studies.append({"name": f"{t}_{rel['algorithm']}", "algo": rel["algorithm"], "task": t})

    base = path.parent
    imp_path = (base / tr["impedances"]).resolve()
    if not imp_path.is_file():
        raise ValueError(
            f"impedance file not found: {imp_path} (named by [trials].impedances = {tr['impedances']!r} in {path}, "
            f"relative to that file's folder). The paper's ±10 % set is not part of this project; it is read from "
            f"shared/reference beside it. For a run on the project's own set use `hpcjax reproduce --quick`.")
    table = io.read_impedance_csv(imp_path)
    rows = io.parse_rows(tr.get("rows"), len(table))
    cfg_file = (base / tr["training_config"]).resolve() if "training_config" in tr else None
    from hpcjax.train import protocol as protocols

    cfg = train_config.load(cfg_file, base=protocols.config(tr.get("protocol", "authors")))
    from hpcjax.train import trial as trial_mod

    trial_mod.check_rules(cfg)
    if cfg.score == "authors" and tr["eval_steps"] < 10:
        raise ValueError(f"{path}: the protocol reads success from the evaluation pass (score = 'authors'); "
                         f"[trials].eval_steps must be >= 10, got {tr['eval_steps']}")
    from hpcjax.cli_train import _chunk_for
    from hpcjax.train import runner

    seeds = list(range(tr.get("seed0", 0), tr.get("seed0", 0) + tr["seeds"]))
    chunk = _chunk_for(tr["steps"], tr.get("chunk", 25))
    fingerprint = {
        "trials": {
            "impedances": tr["impedances"],
            "impedances_sha256": hashlib.sha256(np.ascontiguousarray(table[rows]).tobytes()).hexdigest(),
            "rows": rows, "seeds": seeds, "steps": tr["steps"], "chunk_steps": chunk,
            "eval_steps": tr["eval_steps"], "eval_seeds": eval_seeds,
        },
        "training": runner.config_dict(cfg.replace(steps=tr["steps"])),
        "benchmark": {"task": bench["task"], "algorithms": algos, "reference": reference},
        "reliability": None if rel is None else {"algorithm": rel["algorithm"], "tasks": rel["tasks"]},
        "studies": [s["name"] for s in studies],
    }
    return {
        "path": path, "impedances": imp_path, "table": table, "rows": rows, "seeds": seeds,
        "steps": tr["steps"], "chunk": chunk, "eval_steps": tr["eval_steps"], "eval_seeds": eval_seeds,
        "cfg": cfg, "benchmark": fingerprint["benchmark"], "reliability": fingerprint["reliability"],
        "studies": studies, "fingerprint": fingerprint,
        "impedances_name": Path(tr["impedances"]).name, "rows_text": _rows_text(rows),
    }


def _rows_text(rows) -> str:
    if rows == list(range(rows[0], rows[-1] + 1)) and len(rows) > 1:
        return f"{rows[0]}–{rows[-1]}"
    return ", ".join(map(str, rows))


def check_out(out: Path, fingerprint: dict) -> None:
    """Refuse an --out that holds a reproduction of another protocol; record ours otherwise."""
    from hpcjax import io

    p = out / "protocol.json"
    want = json.loads(json.dumps(fingerprint))
    if p.exists():
        try:
            have = json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{p}: malformed ({e}); move it away or choose another --out") from None
        diff = io.differing_keys(io.flatten(have), io.flatten(want))
        if diff:
            raise ValueError(f"{out} holds a reproduction with a different protocol (differing: {', '.join(diff)}); "
                             "choose another --out, or rerun with the original protocol to resume it")
        return
    io.atomic_write_json(p, want)


def run_studies(proto: dict, out: Path, progress: bool = True) -> dict:
    """Train every study (skip finished ones, resume unfinished ones); {name: timing info}."""
    from hpcjax.cli_train import run_study, study_meta
    from hpcjax.learn import registry
    from hpcjax.sim import tasks
    from hpcjax.train import runner

    table, rows = proto["table"], proto["rows"]
    batch = runner.Batch.grid(proto["seeds"], table[rows], rows)
    timing = {}
    n = len(proto["studies"])
    for i, st in enumerate(proto["studies"], 1):
        d = out / st["name"]
        head = f"[{i}/{n}] {st['name']}: {st['algo']} on {st['task']}"
        t0 = time.perf_counter()
        if (d / "summary.json").exists():
            print(f"{head}: finished earlier (summary.json), skipped", flush=True)
            summ = json.loads((d / "summary.json").read_text())
            timing[st["name"]] = {"algo": st["algo"], "task": st["task"], "skipped": True, "wall_s": 0.0,
                                  "run": summ[st["algo"]].get("timing")}
            continue
        print(f"{head}, {len(batch)} trials ({len(proto['seeds'])} seeds × {len(rows)} impedances), "
              f"{proto['steps']} learning steps + {proto['eval_steps']} evaluation steps", flush=True)
        algo = registry.get(st["algo"])
        cfg = proto["cfg"].replace(task=tasks.get(st["task"]), steps=proto["steps"])
        meta = study_meta(algo, st["task"], batch, proto["fingerprint"]["trials"]["impedances"], rows, cfg,
                          proto["chunk"], proto["eval_steps"])
        summ = run_study(d, cfg, algo, batch, meta, chunk=proto["chunk"], resume=True, progress=progress,
                         eval_steps=proto["eval_steps"], label=st["name"])
        timing[st["name"]] = {"algo": st["algo"], "task": st["task"], "skipped": False,
                              "wall_s": time.perf_counter() - t0, "run": summ[algo.name]["timing"]}
    return timing


def write_report(proto: dict, out: Path) -> tuple[str, list[Path]]:
    """Table 1 (md, csv), Figures 2-5 and the knee profiles from the finished studies."""
    import numpy as np

    from hpcjax.report import paper
    from hpcjax.sim import tasks
    from hpcjax.train import runner

    recs = {s["name"]: runner.load_records(out / s["name"] / "records.npz") for s in proto["studies"]}
    by = {(s["algo"], s["task"]): s["name"] for s in proto["studies"]}
    bt, ref = proto["benchmark"]["task"], proto["benchmark"]["reference"]
    bench = {a: (by[(a, bt)], bt, recs[by[(a, bt)]]) for a in proto["benchmark"]["algorithms"]}
    rel = proto["reliability"]
    rel_tasks = {}
    if rel is not None:
        rel_tasks = {t: (by[(rel["algorithm"], t)], rel["algorithm"], recs[by[(rel["algorithm"], t)]])
                     for t in rel["tasks"] if (rel["algorithm"], t) in by and t != bt}
    evals = {s["name"]: (s["algo"], s["task"], paper.first_seeds(recs[s["name"]], proto["eval_seeds"]))
             for s in proto["studies"]}
    split = "eval" if proto["cfg"].score == "authors" else "train"  # protocol rule 8
    table = paper.build_table(bench, ref, rel_tasks, evals, success_split=split)
    md = paper.write_table(out, table, ref, proto)

    steps = proto["steps"]
    files = [out / "table1.md", out / "table1.csv"]
    label = paper.algo_label
    bench_runs = {label(a): r for a, (_, _, r) in bench.items()}
    f2 = out / "figure2_convergence_success.png"
    paper.figure_outcomes(f2, bench_runs, steps, f"Figure 2: convergence and success on {bt} ground",
                          paper={label(a): paper.PAPER_TABLE1[a] for a in bench if a in paper.PAPER_TABLE1},
                          success_split=split)
    f3 = out / "figure3_training_curves.png"
    paper.figure_curves(f3, bench_runs, "train", f"Figure 3: training on {bt} ground")
    f4 = out / "figure4_evaluation_curves.png"
    paper.figure_curves(f4, {label(a): evals[name][2] for a, (name, _, _) in bench.items()}, "eval",
                        f"Figure 4: evaluation pass on {bt} ground (learned policies, no learning or noise; "
                        f"first {proto['eval_seeds']} seeds)")
    files += [f2, f3, f4]
    if rel is not None:
        a = rel["algorithm"]
        runs = {t: recs[by[(a, t)]] for t in dict.fromkeys([bt, *rel["tasks"]]) if (a, t) in by}
        f5 = out / "figure5_reliability.png"
        paper.figure_reliability(f5, runs, steps, f"Figure 5: reliability of {label(a)} across tasks", success_split=split)
        files.append(f5)

    rec = bench[ref][2]
    imp_after, v_after, k = paper.learned_impedance(rec, 0)
    converged = not bool(rec["train_active"][0, -1])
    traces, gaits = paper.knee_traces(proto["cfg"].sim, tasks.get(bt), np.stack([rec["inits"][0], imp_after]),
                                      [float(rec["train_v"][0, 0]), v_after])
    fk = out / "knee_profiles.png"
    trials, _, _ = paper.counts(rec)
    paper.figure_knee_profiles(
        fk, traces, gaits,
        ["before: the initial impedance (learning step 1)",
         f"after: the impedance of learning step {k + 1} ({'converged' if converged else 'not converged; last step'})"
         f", human action {round(v_after * 1000, 1) + 0.0:+.1f} mm"],
        f"Knee profiles, {label(ref)} on {bt} ground: trial 1 of {trials} (seed {int(rec['seeds'][0])}, "
        f"impedance row {int(rec['rows'][0])} of {proto['impedances_name']}), one 2.2 s evaluation each, "
        f"the second gait cycle of each knee")
    files.append(fk)
    return md, files


def _reproduce(args) -> int:
    t_begin = time.perf_counter()
    cfg_path = Path(args.config) if args.config else EXPERIMENTS / (QUICK if args.quick else FULL)
    if not args.config and not cfg_path.is_file():
        raise ValueError(f"{cfg_path} not found beside the package; pass --config PROTOCOL.toml")
    proto = load_protocol(cfg_path)
    out = Path(args.out) if args.out else Path("runs") / ("reproduce_quick" if args.quick else "reproduce")
    check_out(out, proto["fingerprint"])
    print(f"reproduce: protocol {cfg_path}, {len(proto['studies'])} studies, writing {out}", flush=True)

    timing = run_studies(proto, out, progress=not args.quiet)
    t_studies = time.perf_counter() - t_begin
    t0 = time.perf_counter()
    md, files = write_report(proto, out)
    t_report = time.perf_counter() - t0
    total = time.perf_counter() - t_begin
    from hpcjax.train import runner

    from hpcjax import provenance

    runner.write_json(out / "reproduce.json", {
        "protocol": str(cfg_path), "provenance": provenance.record(), "studies": timing, "studies_s": t_studies, "report_s": t_report, "total_s": total,
        "files": [str(f.relative_to(out)) for f in files],
    })
    print("\n" + md)
    print("wrote " + ", ".join(str(f) for f in files + [out / "reproduce.json"]))
    print(f"wall time {total:.1f} s (studies {t_studies:.1f} s, tables and figures {t_report:.1f} s)")
    return 0


def add_commands(sub) -> None:
    r = sub.add_parser("reproduce", help="the paper's studies end to end: Table 1 and Figures 2-5")
    r.add_argument("--quick", action="store_true", help=f"the small protocol (experiments/{QUICK}) instead of {FULL}")
    r.add_argument("--config", default=None, help="a protocol TOML (default: experiments/reproduce[_quick].toml)")
    r.add_argument("--out", default=None, help="output folder (default runs/reproduce or runs/reproduce_quick)")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    r.set_defaults(run=_reproduce)
