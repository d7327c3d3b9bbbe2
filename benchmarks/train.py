"""Learning throughput: many dHDP trials as one jitted, vmapped chunk of learning steps, against
the same trials run one at a time with batch 1 (as the paper's authors ran theirs).

    python3 benchmarks/train.py [--json] [--png PATH] [--algo cmarl] [--batches 1,4,16,64,256,1024]
                                [--length 3] [--repeats 3] [--seq-trials 4] [--quick]

What is measured, in this order and never concurrently:
  1. Per batch size B on 1 device: the learning chunk `trial.make_chunk(cfg, algo, walker, length)`
     under `jax.jit(jax.vmap(...))`, as the engine (hpcjax.run.engine) runs it, on B trials
     (seed b // 8, row b % 8 of experiments/quick_impedances.csv for trial b). A fresh function
     per B: `compile_s` is trace + lower + XLA compile (`.lower(state).compile()`), cold unless
     --cache; `first_call_s` is compile plus the first execution; then `repeats` more executions,
     each continuing from the state the last one returned (block_until_ready on state and
     records). `learning_steps_per_s` = B x length / call seconds, from the BEST call
     (`median_call_s` is reported beside it). One learning step is one 2.2 s gait evaluation
     plus one learner update, so `evals_per_s` equals `learning_steps_per_s`.
  2. The same with the trial axis split over 2 host devices, in a child process of this script
     (`--devices 2`) that sets XLA_FLAGS=--xla_force_host_platform_device_count=2 before JAX is
     imported; the batch is padded to a multiple of the device count with `scale.devices.pad`
     (padded lanes are computed but not counted) and placed with `scale.devices.shard`.
  3. One at a time: `seq_trials` of the same trials (trial 0, 1, ...), each started from its own
     batch-1 init and run for `seq_chunks` chunks by the compiled batch-1 program, one after
     another. Per trial, seconds from init to its last chunk's results; `learning_steps_per_s`
     from the BEST trial (same statistic as the batched figures) and `total_learning_steps_per_s`
     over the whole sequential wall time. Their first chunk is compared with the lanes of the
     largest 1-device batch (`max_abs_diff_vs_batched`, impedances): they are the same trials.
`speedup_vs_sequential` = the best batched learning steps/s (any B, any device count) / the
one-at-a-time learning steps/s. `load_avg_1min` is os.getloadavg()[0] at start and end of the
whole run, `load_avg_1min_by_devices` the same around each device count's measurement: on a shared
machine the figures are measured under that load. `--png` draws steps/s and compile time against
batch size, one line per device count, with the one-at-a-time rate as a reference line.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python3 benchmarks/train.py` puts benchmarks/ first, not the root
    sys.path.insert(0, str(ROOT))

from benchmarks.rollout import cpu_model, emit, parse_batches, peak_rss_mb  # noqa: E402  (no JAX import)

DEFAULT_BATCHES = (1, 4, 16, 64, 256, 1024)
QUICK = {"batches": [1, 2], "batches_2dev": [1, 2], "length": 2, "repeats": 1, "seq_trials": 2, "seq_chunks": 1}
IMPEDANCES = ROOT / "experiments" / "quick_impedances.csv"
METRICS = ("compile_s", "first_call_s", "best_call_s", "median_call_s", "learning_steps_per_s", "evals_per_s", "padded_batch")


def trial_layout(n: int):
    """Trial b = (seed b // rows, row b % rows): the same trial b whatever the batch size."""
    import numpy as np

    from hpcjax import io
    from hpcjax.run.trials import batch

    table = io.read_impedance_csv(IMPEDANCES)
    return batch(range(-(-n // len(table))), table).select(np.arange(n))


def _describe(dev) -> str:
    return f"{dev.platform}:{dev.device_kind}"


def _setup(algo_name: str):
    import jax

    import hpcjax

    hpcjax.configure()  # float64, cache settings
    from hpcjax.learn import registry
    from hpcjax.sim import model
    from hpcjax.train import trial

    algo = registry.get(algo_name)
    cfg = trial.TrialConfig()
    walker = model.load()
    init = jax.jit(jax.vmap(lambda k, i: trial.init(cfg, algo, k, i)))
    return cfg, algo, walker, init


def _timed_calls(compiled, state, repeats: int):
    """`repeats` executions continuing the trials; (call seconds, final state)."""
    import jax

    times = []
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        state, rec = compiled(state)
        jax.block_until_ready((state, rec))
        times.append(time.perf_counter() - t)
    return times, state


def batched_bench(algo_name: str, batches, length: int, repeats: int, devices: int = 1, keep_lanes: int = 0) -> dict:
    """Compile time and steady-state learning steps/s per batch size on `devices` devices."""
    import jax
    import numpy as np

    from hpcjax.scale import devices as devs
    from hpcjax.train import trial

    cfg, algo, walker, init = _setup(algo_name)
    layout = trial_layout(max(batches))
    if devices > 1:
        m = devs.mesh(devices, jax.devices("cpu"))
        device = f"{devices} x {_describe(m.devices.flat[0])}"
    else:
        m = None
        device = _describe(jax.devices()[0])

    out = {k: {} for k in METRICS}
    load0 = os.getloadavg()[0]
    first_records = None
    for b in batches:
        k = str(b)
        state = init(layout.keys()[:b], np.asarray(layout.inits[:b]))
        size = b
        if m is not None:
            size = devs.padded_size(b, devices)
            state = devs.shard(devs.pad(state, size), m)
        # a fresh function per batch size: nothing traced or compiled before is reused
        fn = jax.jit(jax.vmap(trial.make_chunk(cfg, algo, walker, length)))
        t0 = time.perf_counter()
        compiled = fn.lower(state).compile()
        t1 = time.perf_counter()
        state, rec = compiled(state)
        jax.block_until_ready((state, rec))
        t2 = time.perf_counter()
        if keep_lanes and b == max(batches):
            first_records = np.asarray(rec.impedance[:keep_lanes])
        times, _ = _timed_calls(compiled, state, repeats)
        best = min(times)
        out["compile_s"][k] = t1 - t0
        out["first_call_s"][k] = t2 - t0
        out["best_call_s"][k] = best
        out["median_call_s"][k] = statistics.median(times)
        out["learning_steps_per_s"][k] = b * length / best  # true trials only, padding not counted
        out["evals_per_s"][k] = out["learning_steps_per_s"][k]  # one gait evaluation per learning step
        out["padded_batch"][k] = size
        if b == 1 and devices == 1:
            out["_compiled_b1"] = (compiled, t1 - t0)
    out["device"] = device
    out["load_avg_1min"] = [load0, os.getloadavg()[0]]
    out["peak_rss_mb"] = peak_rss_mb(hwm=devices > 1)
    out["_first_records"] = first_records
    out["_init"] = init
    out["_layout"] = layout
    return out


def sequential_bench(one: dict, algo_name: str, length: int, n_trials: int, n_chunks: int) -> dict:
    """The first n_trials trials one after another at batch 1 with the compiled batch-1 program."""
    import jax
    import numpy as np

    from hpcjax.train import trial

    init, layout = one["_init"], one["_layout"]
    if "_compiled_b1" in one:
        compiled, compile_s = one["_compiled_b1"]
    else:
        cfg, algo, walker, _ = _setup(algo_name)
        state = init(layout.keys()[:1], np.asarray(layout.inits[:1]))
        t0 = time.perf_counter()
        compiled = jax.jit(jax.vmap(trial.make_chunk(cfg, algo, walker, length))).lower(state).compile()
        compile_s = time.perf_counter() - t0
    if len(layout) < n_trials:
        layout = trial_layout(n_trials)  # trial b is the same trial in any layout
    keys = layout.keys()
    jax.block_until_ready(init(keys[:1], np.asarray(layout.inits[:1])))  # init's own compile, not timed
    per_trial, firsts = [], []
    t_all = time.perf_counter()
    for i in range(n_trials):
        t = time.perf_counter()
        state = init(keys[i : i + 1], np.asarray(layout.inits[i : i + 1]))
        for c in range(n_chunks):
            state, rec = compiled(state)
            jax.block_until_ready((state, rec))
            if c == 0:
                firsts.append(np.asarray(rec.impedance[0]))
        per_trial.append(time.perf_counter() - t)
    wall = time.perf_counter() - t_all
    steps = n_chunks * length
    res = {
        "trials": n_trials,
        "steps_per_trial": steps,
        "compile_s": compile_s,
        "wall_s": wall,
        "trial_s": per_trial,
        "learning_steps_per_s": steps / min(per_trial),
        "total_learning_steps_per_s": n_trials * steps / wall,
    }
    res["evals_per_s"] = res["learning_steps_per_s"]
    ref = one["_first_records"]
    if ref is not None:
        k = min(len(ref), n_trials)
        res["max_abs_diff_vs_batched"] = float(np.max(np.abs(np.stack(firsts[:k]) - ref[:k])))
        res["compared_trials"] = k
    return res


def child_bench(algo_name: str, batches, length: int, repeats: int, devices: int, cache: bool, timeout: float = 3600.0) -> dict:
    """`batched_bench(devices=N)` in a child process that sees N host devices."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip()
    env["JAX_PLATFORMS"] = "cpu"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--devices", str(devices), "--json", "--algo", algo_name,
           "--batches", ",".join(map(str, batches)), "--length", str(length), "--repeats", str(repeats)]
    if cache:
        cmd.append("--cache")
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"{devices}-device run failed (rc {p.returncode}):\n{p.stderr[-4000:]}")
    return json.loads(p.stdout)


def public(run: dict) -> dict:
    return {k: v for k, v in run.items() if not k.startswith("_")}


# ----------------------------------------------------------------------------- report


def table(res: dict) -> str:
    seq = res["sequential"]
    counts = list(res["learning_steps_per_s"])
    lines = [
        f"{res['algo']} learning chunk of {res['length']} steps (one 2.2 s gait evaluation + one update each), "
        f"best of {res['repeats']} calls after compile",
        f"CPU: {res['cpu']} ({res['cpu_count']} cores), load avg {res['load_avg_1min'][0]:.2f} -> {res['load_avg_1min'][1]:.2f}",
        "",
        f"{'batch':>6} " + " ".join(f"{'steps/s ' + d + 'dev':>13} {'compile s ' + d + 'dev':>15}" for d in counts)
        + f" {'x one-at-a-time':>16}",
    ]
    batches = sorted({int(b) for d in counts for b in res["learning_steps_per_s"][d]})
    for b in batches:
        k = str(b)
        cells, best_here = [], 0.0
        for d in counts:
            r = res["learning_steps_per_s"][d].get(k)
            c = res["compile_s"][d].get(k)
            cells.append(f"{r:13.1f} {c:15.2f}" if r is not None else f"{'-':>13} {'-':>15}")
            best_here = max(best_here, r or 0.0)
        lines.append(f"{k:>6} " + " ".join(cells) + f" {best_here / seq['learning_steps_per_s']:16.1f}")
    lines += [
        "",
        f"one at a time: {seq['trials']} trials x {seq['steps_per_trial']} steps at batch 1, "
        f"{seq['learning_steps_per_s']:.1f} learning steps/s (best trial; {seq['total_learning_steps_per_s']:.1f} over "
        f"the whole {seq['wall_s']:.2f} s), compile {seq['compile_s']:.2f} s once",
        f"best batched: {res['best']['learning_steps_per_s']:.1f} learning steps/s = evals/s (batch {res['best']['batch']}, "
        f"{res['best']['devices']} device(s))   speedup vs one at a time: {res['speedup_vs_sequential']:.1f}x",
    ]
    if "max_abs_diff_vs_batched" in seq:
        lines.append(f"same trials: sequential vs batched impedances differ by at most {seq['max_abs_diff_vs_batched']:.2e} "
                     f"({seq['compared_trials']} trials)")
    lines.append("peak RSS: " + ", ".join(f"{v:.0f} MB ({d} dev)" for d, v in res["peak_rss_mb"].items()))
    lines.append("load avg during: " + ", ".join(f"{d} dev {v[0]:.2f} -> {v[1]:.2f}" for d, v in res["load_avg_1min_by_devices"].items()))
    return "\n".join(lines)


def figure(res: dict, path) -> None:
    """Learning steps/s and compile time against batch size, one line per device count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401

    from hpcjax.io import save_figure

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for d in res["learning_steps_per_s"]:
        rates = res["learning_steps_per_s"][d]
        bs = sorted(int(b) for b in rates)
        ax1.plot(bs, [rates[str(b)] for b in bs], "o-", label=f"{d} device{'s' if d != '1' else ''}")
        ax2.plot(bs, [res["compile_s"][d][str(b)] for b in bs], "o-", label=f"{d} device{'s' if d != '1' else ''}")
    seq = res["sequential"]
    ax1.axhline(seq["learning_steps_per_s"], color="k", ls="--", lw=1, label=f"one at a time ({seq['trials']} trials)")
    ax1.set(xscale="log", yscale="log", xlabel="trials per batch", ylabel="learning steps/s (= evals/s)",
            title=f"{res['algo']}: steady-state throughput")
    ax2.set(xscale="log", xlabel="trials per batch", ylabel="compile s (lower + compile)", title="compile time")
    ax2.set_ylim(bottom=0)
    ticks = sorted({int(b) for d in res["learning_steps_per_s"] for b in res["learning_steps_per_s"][d]})
    for ax in (ax1, ax2):
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{res['cpu']} ({res['cpu_count']} cores), load {res['load_avg_1min'][0]:.1f}-{res['load_avg_1min'][1]:.1f}", fontsize=8)
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description="Batched dHDP learning throughput vs the same trials one at a time")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout (the table goes to stderr)")
    ap.add_argument("--png", default=None, help="write the scaling figure to this PNG")
    ap.add_argument("--algo", default="cmarl", help="registered algorithm (default cmarl)")
    ap.add_argument("--batches", type=parse_batches, default=None, help=f"trials per batch (default {','.join(map(str, DEFAULT_BATCHES))})")
    ap.add_argument("--batches-2dev", type=parse_batches, default=None, help="batch sizes for the 2-device child (default: --batches)")
    ap.add_argument("--length", type=int, default=None, help="learning steps per chunk (default 3)")
    ap.add_argument("--repeats", type=int, default=None, help="timed chunk calls per batch size after the first (best is kept; default 3)")
    ap.add_argument("--seq-trials", type=int, default=None, help="trials run one at a time (default 4)")
    ap.add_argument("--seq-chunks", type=int, default=None, help="chunks per one-at-a-time trial (default 2)")
    ap.add_argument("--no-2dev", action="store_true", help="skip the 2-host-device child")
    ap.add_argument("--quick", action="store_true", help="tiny settings for tests: batches 1,2 (2-device: 1 padded to 2, and 2), 2 steps, 1 repeat, 2 sequential trials")
    ap.add_argument("--cache", action="store_true", help="allow the persistent JAX compilation cache")
    ap.add_argument("--devices", type=int, default=1, help=argparse.SUPPRESS)  # internal: the N-device child
    a = ap.parse_args(argv)

    base = QUICK if a.quick else {"batches": list(DEFAULT_BATCHES), "batches_2dev": None, "length": 3, "repeats": 3, "seq_trials": 4, "seq_chunks": 2}
    for name, v in base.items():
        if getattr(a, name) is None:
            setattr(a, name, v)
    if a.batches_2dev is None:
        a.batches_2dev = a.batches
    for name in ("length", "repeats", "seq_trials", "seq_chunks"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.devices < 1:
        ap.error(f"--devices must be >= 1, got {a.devices}")
    if a.png is not None and not a.png.lower().endswith(".png"):
        ap.error(f"--png must name a .png file, got {a.png!r}")
    if not a.cache:
        os.environ["HPCJAX_NO_CACHE"] = "1"  # before hpcjax is imported
    if a.devices > 1:  # internal child mode: only the batched measurement, JSON on stdout
        flag = f"--xla_force_host_platform_device_count={a.devices}"
        if flag not in os.environ.get("XLA_FLAGS", ""):
            os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
    from hpcjax.learn import registry

    try:
        registry.get(a.algo)
    except ValueError as e:
        ap.error(str(e))
    if a.devices > 1:
        print(json.dumps(public(batched_bench(a.algo, a.batches, a.length, a.repeats, a.devices))))
        return 0

    import jax

    load0 = os.getloadavg()[0]
    one = batched_bench(a.algo, a.batches, a.length, a.repeats, 1, keep_lanes=a.seq_trials)
    seq = sequential_bench(one, a.algo, a.length, a.seq_trials, a.seq_chunks)
    runs = {"1": public(one)}
    if not a.no_2dev:
        runs["2"] = child_bench(a.algo, a.batches_2dev, a.length, a.repeats, 2, a.cache)
    best = max(((r, int(b), int(d)) for d, run in runs.items() for b, r in run["learning_steps_per_s"].items()))
    res = {m: {d: run[m] for d, run in runs.items()} for m in METRICS}
    res.update({
        "device": {d: run["device"] for d, run in runs.items()},
        "peak_rss_mb": {d: run["peak_rss_mb"] for d, run in runs.items()},
        "load_avg_1min_by_devices": {d: run["load_avg_1min"] for d, run in runs.items()},
        "sequential": seq,
        "best": {"learning_steps_per_s": best[0], "evals_per_s": best[0], "batch": best[1], "devices": best[2]},
        "speedup_vs_sequential": best[0] / seq["learning_steps_per_s"],
        "statistic": "best",
        "algo": a.algo,
        "length": a.length,
        "repeats": a.repeats,
        "evals_per_learning_step": 1,
        "impedances": str(IMPEDANCES.relative_to(ROOT)),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_avg_1min": [load0, os.getloadavg()[0]],
        "compile_cache": bool(a.cache),
        "jax_version": jax.__version__,
    })
    res["peak_rss_mb"]["1"] = peak_rss_mb()
    if a.png:
        figure(res, a.png)
    return emit(res, table(res), a.json)


if __name__ == "__main__":
    sys.exit(main())
