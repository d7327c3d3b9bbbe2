"""Sub-commands for learning: `hpcjax train` and `hpcjax report`."""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

# shorthand flags of the learning commands: `--backend X` is `--set sim.backend=X`, and so on;
# the values are checked where every config value is (hpcjax.run.spec.RANGES)
SIM_FLAGS = {
    "--backend": ("sim.backend", "{analytic,mjx}", "simulator rigid-body terms: closed form or MuJoCo MJX"),
    "--integrator": ("sim.integrator", "{trapezoid,euler}", "physics step: linearly implicit trapezoid or Euler"),
}


# the commands of this module, {name: help}: `hpcjax --help` lists them without importing JAX
COMMANDS = {
    "train": "train trials of seeds x initial impedances",
    "pretrain-human": "pre-train the physical human of --set human=authors (writes the weights)",
    "identify-ramp": "identify the ramp's intact knee impedance and hips with CMA-ES "
                     "(writes models/ramp_intact.json, which the task 'ramp' reads)",
    "report": "metrics table and learning curves of finished runs",
}


def add_sim_args(p) -> None:
    """--backend and --integrator: overrides of the config file's sim.backend, sim.integrator."""
    for flag, (key, metavar, text) in SIM_FLAGS.items():
        p.add_argument(flag, default=None, metavar=metavar, help=f"{text}; short for --set {key}=VALUE (unset: the config's value)")


def add_config_args(p, config_help: str) -> None:
    """--config FILE, --set KEY=VALUE and the --set shorthands (`add_sim_args`): the config
    words every learning command shares."""
    p.add_argument("--config", default=None, help=config_help)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value over the config, e.g. --set learn.lr_robot=0.001 (repeatable)")
    add_sim_args(p)


def config_overrides(args) -> dict:
    """{dotted key: value} of --set and its shorthands (--backend X adds the item sim.backend=X;
    the same key twice is refused by spec.parse_set)."""
    from hpcjax.run import spec as specs

    items = list(getattr(args, "set", None) or [])
    for flag, (key, _, _) in SIM_FLAGS.items():
        value = getattr(args, flag.lstrip("-").replace("-", "_"), None)
        if value is not None:
            items.append(f"{key}={value}")
    return specs.parse_set(items)


def _train(args) -> int:
    from hpcjax import run
    from hpcjax.run import spec as specs

    # everything is checked before anything is written or compiled
    spec = specs.for_train(algo=args.algo, task=args.task, impedances=args.impedances, rows=args.rows,
                           seeds=args.seeds, seed0=args.seed0, steps=args.steps, chunk=args.chunk,
                           checkpoint_every=args.checkpoint_every, eval_steps=args.eval_steps,
                           keep_walks=args.keep_walks,
                           protocol=args.protocol, config=args.config, overrides=config_overrides(args))
    outcome = run.execute(spec, args.out, resume=args.resume, progress=not args.quiet)
    if outcome["skipped"]:
        print(f"{args.out}: run already finished; results left as they are")
    return 0


def _pretrain_human(args) -> int:
    from hpcjax import io
    from hpcjax.train import human_pretrain

    out = io.check_writable(Path(args.out), "--out")
    _, quality = human_pretrain.write(out)
    a, still = quality["acting"], quality["still"]
    print(f"{out}: human pre-trained (hpcjax.train.human_pretrain.Pretrain defaults); prosthesis at the target, "
          f"|lambda_i - lambda_o| {a['step_error_first_m'] * 100:.2f} cm -> {a['step_error_last5_m'] * 100:.2f} cm "
          f"over {quality['settings']['steps']} walks (a human that keeps its impedance: "
          f"{still['step_error_last5_m'] * 100:.2f} cm); mean |a_h| {a['mean_abs_action']:.2f}")
    return 0


def _identify_ramp(args) -> int:
    from hpcjax import io
    from hpcjax.train import identify_ramp

    out = io.check_writable(Path(args.out), "--out")
    res = identify_ramp.identify(generations=args.generations, population=args.population,
                                 within_bounds=args.within_bounds)
    identify_ramp.write(out, res)
    unmet = {k: round(v, 3) for k, v in res["requirements"].items() if v > 0}
    print(f"{out}: ramp intact impedance identified (CMA-ES, {args.generations} generations x {args.population}); "
          f"cost {res['cost']:.3f}, invalid walks {res['invalid_walks']}, requirements not met: {unmet or 'none'}")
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


def _unique_names(folders) -> list[str]:
    """Each folder's label: the shortest end of its path, at least `least` parts, that no other
    folder shares (A/run and B/run; a reproduction's study: repro/level_cmarl)."""
    parts = [Path(os.path.abspath(d)).parts for d, _ in folders]
    names = []
    for p, (_, least) in zip(parts, folders):
        k = min(least, len(p))
        while k < len(p) and sum(q[-k:] == p[-k:] for q in parts) > 1:
            k += 1
        names.append("/".join(p[-k:]))
    return names


def _report(args) -> int:
    from hpcjax import io
    from hpcjax.report import curves
    from hpcjax.run import results

    io.check_writable(args.out or args.runs[0], "--out" if args.out else "the run folder", folder=True)
    from hpcjax.report import tables

    runs, written = {}, []
    folders = []
    seen = {}
    for d in map(Path, args.runs):
        if d.resolve() in seen:
            raise ValueError(f"{d}: named twice (as {seen[d.resolve()]} too)")
        seen[d.resolve()] = d
    for d in map(Path, args.runs):  # a reproduction gives one run per study
        kind = tables.kind_of(d)
        folders += [(s, 2) for s in tables.study_folders(d)] if kind == "reproduce" else [(d, 1)]
        if kind == "reproduce" and not tables.study_folders(d):
            print(f"{d}: reproduction with no study started yet")
    names = _unique_names(folders)
    folders = [(d, names[i]) for i, (d, _) in enumerate(folders)]
    for d, label in folders:  # a sweep folder gives one run per group and hyper-parameter point
        if not (d / "summary.json").exists() and (d / "metrics.csv").is_file():  # still running (or killed)
            from hpcjax.report import progress

            clash = sum(f.name == d.name for f, _ in folders) > 1  # two unfinished runs named alike: both kept
            png = (Path(args.out) if args.out else d) / f"progress_{label.replace('/', '_') if clash else d.name}.png"
            last = max(r["step"] for r in progress.read(d / "metrics.csv"))
            written.append(progress.plot(d / "metrics.csv", png,
                                         f"{d.name}, unfinished: metrics of each finished chunk up to step {last}"))
            print(f"{d}: unfinished run, metrics of its chunks up to learning step {last} (metrics.csv)")
            continue
        if not (d / "summary.json").exists() and not (d / "sweep.json").exists():
            print(f"{d}: no finished chunk yet (neither metrics.csv nor summary.json); nothing to draw")
            continue
        found = results.report_runs(d, name=label)
        runs.update(found)
    if not runs:
        if not written:
            raise ValueError(f"nothing to report yet in {', '.join(args.runs)}: no run has finished a chunk")
        print("\nwrote " + ", ".join(map(str, written)))
        return 0
    print("Training (final 10 active steps; mean ± std over trials)\n")
    print(report_table(runs, "train"))
    if any("eval" in s for summ, _ in runs.values() for s in summ.values()):
        print("\nEvaluation pass (learned policy, no learning, no noise)\n")
        print(report_table(runs, "eval"))
    out = Path(args.out) if args.out else Path(args.runs[0])
    recs = {k: r for k, (_, r) in runs.items()}
    curves.plot_curves(out / "learning_curves.png", recs, "train")
    written.append(out / "learning_curves.png")
    if any("eval_valid" in r for r in recs.values()):
        curves.plot_curves(out / "evaluation_curves.png", recs, "eval")
        written.append(out / "evaluation_curves.png")
    print("\nwrote " + ", ".join(map(str, written)))
    return 0


def add_commands(sub) -> None:
    from hpcjax.run import spec as specs

    from hpcjax.learn import registry
    from hpcjax.sim import tasks
    from hpcjax.train import protocol

    t = sub.add_parser("train", help=COMMANDS["train"],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    t.add_argument("--algo", default="cmarl", help=f"learner: {', '.join(sorted(registry.ALGORITHMS))}")
    t.add_argument("--task", default="level", help=f"walking task: {', '.join(tasks.TASKS)}")
    t.add_argument("--seeds", type=int, default=4, help="number of seeds")
    t.add_argument("--seed0", type=int, default=0, help="first seed")
    t.add_argument("--impedances", required=True, help="CSV of initial impedances (12 named columns)")
    t.add_argument("--rows", default=None, help="rows of the CSV: A:B (half-open), A or A,B,C; default all")
    t.add_argument("--steps", type=int, default=300, help="learning steps (gait cycles) per trial")
    t.add_argument("--out", required=True, help="the run's folder")
    t.add_argument("--resume", action="store_true", help="continue a killed run from its checkpoints")
    t.add_argument("--protocol", default="authors", choices=list(protocol.PROTOCOLS),
                   help="learning protocol: the rule switches (hpcjax/train/protocol.py) the config starts from")
    add_config_args(t, "TOML (or JSON) overrides of the training config, over the protocol")
    t.add_argument("--chunk", type=int, default=None,
                   help=f"learning steps per jitted chunk; must divide --steps (default: the largest divisor of "
                        f"--steps up to {specs.DEFAULT_CHUNK})")
    t.add_argument("--checkpoint-every", type=int, default=1, help="chunks between checkpoints")
    t.add_argument("--eval-steps", type=int, default=specs.DEFAULT_EVAL_STEPS,
                   help="evaluation-pass steps after training (learned policy, no learning or noise); 0: none")
    t.add_argument("--keep-walks", type=int, default=0,
                   help="kept-impedance check after training: walks at the impedance the trial keeps, with sensor "
                        "noise (success: every phase in the band in >= 70 %% of them); 0: none")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(run=_train)

    h = sub.add_parser("pretrain-human", help=COMMANDS["pretrain-human"],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    h.add_argument("--out", default="models/human_authors.npz",
                   help="weights file to write (an assessment JSON is written beside it)")
    h.set_defaults(run=_pretrain_human)

    i = sub.add_parser("identify-ramp", help=COMMANDS["identify-ramp"],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    i.add_argument("--out", default="models/ramp_intact.json", help="file to write")
    i.add_argument("--generations", type=int, default=150, help="CMA-ES generations")
    i.add_argument("--population", type=int, default=24, help="candidates per generation")
    i.add_argument("--within-bounds", action="store_true",
                   help="also keep the reliability study's starts (level target, +-10 %% rows 0-5) inside the failure "
                   "bounds (the task ramp_learnable: --out models/ramp_intact_learnable.json)")
    i.set_defaults(run=_identify_ramp)

    r = sub.add_parser("report", help=COMMANDS["report"],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    r.add_argument("runs", nargs="+", help="run or sweep folders")
    r.add_argument("--out", default=None, help="folder for the PNGs (default: the first run)")
    r.set_defaults(run=_report)
