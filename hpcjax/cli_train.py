"""Sub-commands for learning: `hpcjax train` and `hpcjax report`."""
from __future__ import annotations

import math
from pathlib import Path

def _train(args) -> int:
    from hpcjax import run
    from hpcjax.run import spec as specs

    # everything is checked before anything is written or compiled
    spec = specs.for_train(algo=args.algo, task=args.task, impedances=args.impedances, rows=args.rows,
                           seeds=args.seeds, seed0=args.seed0, steps=args.steps, chunk=args.chunk,
                           checkpoint_every=args.checkpoint_every, eval_steps=args.eval_steps,
                           protocol=args.protocol, config=args.config)
    outcome = run.execute(spec, args.out, resume=args.resume, progress=not args.quiet)
    if outcome["skipped"]:
        print(f"{args.out}: run already finished; results left as they are")
    return 0


def _fmt(d):
    if not d or d.get("mean") is None:
        return "—"
    m, s = d["mean"], d["std"]
    mag = max(abs(m), abs(s))
    digits = 3 if mag == 0 else (max(0, 3 - int(math.floor(math.log10(mag)))) if mag < 100 else 1)
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def _diverged(part) -> str:
    """Trials whose cost or weights became non-finite ("—": records made before it was counted)."""
    n = part.get("diverged")
    return "—" if n is None else f"{n} of {part['trials']}"


def report_table(runs: dict, prefix: str = "train") -> str:
    from hpcjax.report import metrics

    head = "| run | algo | task | trials (seeds) | " + " | ".join(metrics.CRITERIA) + " | safety resets | diverged |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for label, (summ, _) in runs.items():
        for algo, s in summ.items():
            part = s.get(prefix)
            if part is None:
                continue
            cells = [_fmt(part[c]) for c in metrics.CRITERIA]
            lines.append(f"| {label} | {algo} | {s.get('task', '')} | {part['trials']} ({part['seeds']}) | " + " | ".join(cells)
                         + f" | {_fmt(part['safety_resets'])} | {_diverged(part)} |")
    return "\n".join(lines)


def _report(args) -> int:
    from hpcjax import io
    from hpcjax.report import curves
    from hpcjax.run import results

    io.check_writable(args.out or args.runs[0], "--out" if args.out else "the run folder", folder=True)
    runs = {}
    for d in args.runs:  # a sweep folder gives one run per group and hyper-parameter point
        runs.update(results.report_runs(d))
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
    from hpcjax.run import spec as specs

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
    t.add_argument("--chunk", type=int, default=None,
                   help=f"learning steps per jitted chunk; must divide --steps (default: the largest divisor of "
                        f"--steps up to {specs.DEFAULT_CHUNK})")
    t.add_argument("--checkpoint-every", type=int, default=1, help="chunks between checkpoints")
    t.add_argument("--eval-steps", type=int, default=specs.DEFAULT_EVAL_STEPS)
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(run=_train)

    r = sub.add_parser("report", help="metrics table and learning curves of finished runs")
    r.add_argument("runs", nargs="+")
    r.add_argument("--out", default=None, help="folder for the PNGs (default: the first run)")
    r.set_defaults(run=_report)
