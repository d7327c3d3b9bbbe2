"""Sub-commands for learning: `hpcjax train` and `hpcjax report`."""
from __future__ import annotations

import json
import math
from pathlib import Path

DEFAULT_EVAL_STEPS = 50


def _chunk_for(steps: int, want: int = 25) -> int:
    return max(d for d in range(1, min(want, steps) + 1) if steps % d == 0)


def study_meta(algo, task_name: str, batch, impedances, rows, cfg, chunk: int, eval_steps: int) -> dict:
    """What `config.json` records of one study (algorithm x task x trials); a resume must match it."""
    from hpcjax.train import runner

    return {
        "algo": algo.name,
        "task": task_name,
        "seeds": [int(s) for s in sorted(set(batch.seeds.tolist()))],
        "impedances": str(impedances),
        "rows": [int(r) for r in rows],
        "steps": cfg.steps,
        "chunk_steps": chunk,
        "eval_steps": eval_steps,
        "config": runner.config_dict(cfg),
    }


def run_study(out, cfg, algo, batch, meta: dict, *, chunk: int, checkpoint_every: int = 1, resume: bool = False,
              progress=True, eval_steps: int = 0, label: str = "") -> dict:
    """Train one study into `out` (config.json, checkpoints/, records.npz, summary.json, the
    layout `hpcjax train` and `hpcjax report` share) and return its summary."""
    from hpcjax import io, provenance
    from hpcjax.report import metrics
    from hpcjax.train import runner

    out = Path(out)
    cfg_path = out / "config.json"
    want = json.loads(json.dumps(meta))
    if resume and cfg_path.exists():
        have = json.loads(cfg_path.read_text())
        have.pop("provenance", None)  # what produced the run is recorded, not compared
        diff = io.differing_keys(have, want)
        if diff:
            raise ValueError(f"{cfg_path}: --resume with different settings ({', '.join(diff)}); use the original command")
    else:
        io.atomic_write_json(cfg_path, {**meta, "provenance": provenance.record()})
    res = runner.run_trials(
        cfg, algo, batch, chunk=chunk, checkpoint_dir=out / "checkpoints", checkpoint_every=checkpoint_every,
        resume=resume, progress=progress, eval_steps=eval_steps, label=label,
    )
    runner.save_records(out / "records.npz", batch, res["records"], res["eval"])
    rec = runner.load_records(out / "records.npz")
    summ = {algo.name: {"train": metrics.summary(rec, "train")}}
    if eval_steps:
        summ[algo.name]["eval"] = metrics.summary(rec, "eval")
    summ[algo.name]["task"] = meta["task"]
    summ[algo.name]["timing"] = res["timing"]
    summ[algo.name]["provenance"] = provenance.record()
    runner.write_json(out / "summary.json", summ)
    t = summ[algo.name]["train"]
    print(f"{algo.name} on {meta['task']}: {t['trials']} trials, success {t['success_rate']['mean']:.2f}, "
          f"wall {res['timing']['wall_s']:.1f} s ({res['timing']['learning_steps_per_s'] or 0:.0f} learning steps/s); wrote {out}",
          flush=True)
    return summ


def _train(args) -> int:
    from hpcjax import io
    from hpcjax.learn import registry
    from hpcjax.sim import tasks
    from hpcjax.train import config as train_config
    from hpcjax.train import protocol, trial

    # everything is checked before anything is compiled
    algo = registry.get(args.algo)
    task = tasks.get(args.task)
    if args.seeds < 1:
        raise ValueError("--seeds must be >= 1")
    if args.steps < 1:
        raise ValueError("--steps must be >= 1")
    table = io.read_impedance_csv(args.impedances)
    rows = io.parse_rows(args.rows, len(table))
    cfg = train_config.load(args.config, base=protocol.config(args.protocol)).replace(task=task, steps=args.steps)
    trial.check_rules(cfg)
    out = Path(args.out)
    summary_path = out / "summary.json"
    if summary_path.exists():
        if args.resume:
            print(f"{out}: run already finished; results left as they are")
            return 0
        raise ValueError(f"{out} holds a finished run (summary.json); choose another --out")

    from hpcjax.train import runner

    batch = runner.Batch.grid(range(args.seed0, args.seed0 + args.seeds), table[rows], rows)
    chunk = _chunk_for(cfg.steps, args.chunk)
    meta = study_meta(algo, args.task, batch, args.impedances, rows, cfg, chunk, args.eval_steps)
    run_study(out, cfg, algo, batch, meta, chunk=chunk, checkpoint_every=args.checkpoint_every, resume=args.resume,
              progress=not args.quiet, eval_steps=args.eval_steps)
    return 0


def _fmt(d):
    if not d or d.get("mean") is None:
        return "—"
    m, s = d["mean"], d["std"]
    mag = max(abs(m), abs(s))
    digits = 3 if mag == 0 else (max(0, 3 - int(math.floor(math.log10(mag)))) if mag < 100 else 1)
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def report_table(runs: dict, prefix: str = "train") -> str:
    from hpcjax.report import metrics

    head = "| run | algo | task | trials (seeds) | " + " | ".join(metrics.CRITERIA) + " | safety resets |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for label, (summ, _) in runs.items():
        for algo, s in summ.items():
            part = s.get(prefix)
            if part is None:
                continue
            cells = [_fmt(part[c]) for c in metrics.CRITERIA]
            lines.append(f"| {label} | {algo} | {s.get('task', '')} | {part['trials']} ({part['seeds']}) | " + " | ".join(cells)
                         + f" | {_fmt(part['safety_resets'])} |")
    return "\n".join(lines)


def _report(args) -> int:
    from hpcjax import io
    from hpcjax.report import curves
    from hpcjax.train import runner

    runs = {}
    for d in args.runs:
        d = Path(d)
        if (d / "sweep.json").is_file():  # a sweep folder: one run per group and hyper-parameter point
            from hpcjax.scale import sweep

            runs.update(sweep.report_runs(d))
            continue
        runs[d.name] = (io.read_summary(d), runner.load_records(d / "records.npz"))
    print("Training (final 10 active steps; mean ± std over trials)\n")
    print(report_table(runs, "train"))
    if any("eval" in s for summ, _ in runs.values() for s in summ.values()):
        print("\nEvaluation pass (learned policy, no learning, no noise)\n")
        print(report_table(runs, "eval"))
    out = Path(args.out) if args.out else Path(args.runs[0])
    recs = {k: r for k, (_, r) in runs.items()}
    curves.plot_curves(out / "learning_curves.png", recs, "train", "training")
    written = [out / "learning_curves.png"]
    if any("eval_valid" in r for r in recs.values()):
        curves.plot_curves(out / "evaluation_curves.png", recs, "eval", "evaluation")
        written.append(out / "evaluation_curves.png")
    print("\nwrote " + ", ".join(map(str, written)))
    return 0


def add_commands(sub) -> None:
    t = sub.add_parser("train", help="train trials of seeds x initial impedances")
    t.add_argument("--algo", default="cmarl")
    t.add_argument("--task", default="level")
    t.add_argument("--seeds", type=int, default=4, help="number of seeds")
    t.add_argument("--seed0", type=int, default=0, help="first seed")
    t.add_argument("--impedances", required=True, help="CSV of initial impedances")
    t.add_argument("--rows", default=None, help="rows A:B (half-open), A or A,B,C")
    t.add_argument("--steps", type=int, default=300)
    t.add_argument("--out", required=True)
    t.add_argument("--resume", action="store_true")
    t.add_argument("--protocol", default="authors", choices=["authors", "engine-v1"],
                   help="learning protocol: the rule switches (hpcjax/train/protocol.py) the config starts from")
    t.add_argument("--config", default=None, help="JSON/TOML overrides of the training config (over the protocol)")
    t.add_argument("--chunk", type=int, default=25, help="learning steps per jitted chunk")
    t.add_argument("--checkpoint-every", type=int, default=1, help="chunks between checkpoints")
    t.add_argument("--eval-steps", type=int, default=DEFAULT_EVAL_STEPS)
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(run=_train)

    r = sub.add_parser("report", help="metrics table and learning curves of finished runs")
    r.add_argument("runs", nargs="+")
    r.add_argument("--out", default=None, help="folder for the PNGs (default: the first run)")
    r.set_defaults(run=_report)
