"""Rollout throughput: batched 2.2 s walker evaluations in JAX against the peer a user would
otherwise write (C MuJoCo + NumPy FS-IC, one process per core; benchmarks/mujoco_peer.py).

    python3 benchmarks/rollout.py [--json] [--batches 1,16,64,256,1024] [--repeats N] [--peer-evals N]
                                  [--backends analytic,mjx] [--mjx-batches 1,16,64] [--png PATH]

Measured, in this order and never concurrently:
  1. JAX on the default device, per batch size B: `compile_s` (trace + lower + XLA compile,
     timed around `.lower(x).compile()`), `first_call_s` (that plus the first execution: what
     a first call of the jitted function costs), and steady-state `evals_per_s` = B / best
     wall time of `repeats` executions (block_until_ready). The persistent compilation cache
     is off (HPCJAX_NO_CACHE=1) unless --cache, so compile times are cold.
  2. The same with the batch split over 2 host (CPU) devices, `evals_per_s_2dev`: a child
     process of this script (`--devices 2`) sets XLA_FLAGS=--xla_force_host_platform_device_count=2
     before JAX is imported and shards the batch with NamedSharding over a ('batch',) mesh.
     Batch sizes not divisible by 2 are left out there.
  3. The MuJoCo peer: `peer_evals_per_s` over os.cpu_count() worker processes, best of
     --peer-rounds (3) timed rounds of --peer-evals evaluations each (by default about 4 s
     worth per round, at least 32).
Impedances: fsic.TARGET perturbed uniformly by +-5 % (fixed seed), the same rows for all.
Compile options: the engine's (`hpcjax.run.engine.compiler_options()`: one vector code path per
lane, what every trial runs with), or XLA's defaults with `--xla-options default`; the JSON's
`compiler_options` says which.
`ratio_vs_peer` = best JAX evals/s (any batch size, 1 or 2 devices) / peer evals/s.
`peak_rss_mb` is the peak resident memory of the main (single-device JAX) process.

Backends (`--backends`, default both): steps 1 and 2 run for each simulator backend, the
closed form ("analytic", at --batches) and MuJoCo MJX ("mjx", at --mjx-batches, default
--batches), in that order, same integrator and substeps. The top-level keys above are the
analytic backend's (the first one listed if analytic is left out); every backend also has its
own object, e.g. "mjx": {"evals_per_s", "compile_s", "first_call_s", "best_call_s",
"valid_frac", "evals_per_s_2dev", "compile_s_2dev"} (keys: batch sizes as strings).
`mjx_vs_analytic` = best MJX evals/s (1 device) / analytic evals/s at that same batch size;
`mjx_vs_analytic_by_batch` the same ratio at every batch size both were measured at.

Figure (`--png PATH`; without --json it defaults to benchmarks/rollout_scaling.png, with
--json none is written unless asked for): evals/s against batch size (log-log), one line per
backend x device count (1 device, 2 host devices), the peer's evals/s as a horizontal line,
the CPU and date in the title; drawn only from this run's JSON object (`plot(res, path)`).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python3 benchmarks/rollout.py` puts benchmarks/ first, not the root
    sys.path.insert(0, str(ROOT))

DEFAULT_BATCHES = (1, 16, 64, 256, 1024)
SEED = 0
SPREAD = 0.05
PEER_TARGET_S = 4.0  # per round
PEER_MIN_EVALS = 32
PEER_ROUNDS = 3
OPTIONS_ENV = "HPCJAX_BENCH_XLA_OPTIONS"  # "default": XLA's own compile options (the 2-device child inherits it)


def impedances(n: int, seed: int = SEED, spread: float = SPREAD):
    import numpy as np

    from hpcjax.control import fsic

    rng = np.random.default_rng(seed)
    return np.asarray(fsic.TARGET) * (1.0 + rng.uniform(-spread, spread, size=(n, 12)))


def peak_rss_mb(hwm: bool = False) -> float:
    """Peak resident memory of this process, MB: ru_maxrss, or with hwm=True the VmHWM of
    /proc/self/status where there is one. A child started by posix_spawn/vfork inherits the
    parent's peak into its ru_maxrss across exec; VmHWM belongs to its own address space."""
    if hwm:
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
        except OSError:
            pass
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return kb / (1024.0 * 1024.0) if sys.platform == "darwin" else kb / 1024.0


def emit(res: dict, text: str, as_json: bool) -> int:
    """A benchmark's output: with --json the table on stderr and one JSON object on stdout (so
    stdout parses), else the table on stdout."""
    if as_json:
        print(text, file=sys.stderr)
        print(json.dumps(res))
    else:
        print(text)
    return 0


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _describe(dev) -> str:
    return f"{dev.platform}:{dev.device_kind}"


# ----------------------------------------------------------------------------- JAX


def jax_bench(batches, repeats: int, devices: int = 1, backend: str = "analytic") -> dict:
    """Compile time, first-call time and steady-state evals/s per batch size."""
    import jax
    import numpy as np

    import hpcjax

    hpcjax.configure()  # float64, cache settings
    from hpcjax.env import rollout
    from hpcjax.sim import model, tasks

    from hpcjax.run import engine

    # the options every trial's programs compile with (engine.CPU_COMPILER_OPTIONS: one vector
    # code path per lane), or XLA's defaults with --xla-options default (its A/B)
    opts = {} if os.environ.get(OPTIONS_ENV) == "default" else engine.compiler_options()
    w = model.load()
    cfg = rollout.SimConfig(backend=backend)
    task = tasks.get("level")
    imps = impedances(max(batches))

    if devices > 1:
        devs = jax.devices("cpu")
        if len(devs) < devices:
            raise RuntimeError(f"asked for {devices} host devices, JAX sees {len(devs)} (XLA_FLAGS={os.environ.get('XLA_FLAGS')!r})")
        mesh = jax.make_mesh((devices,), ("batch",), axis_types=(jax.sharding.AxisType.Auto,), devices=devs[:devices])
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
        device = f"{devices} x {_describe(devs[0])}"
    else:
        sharding = None
        device = _describe(jax.devices()[0])

    out = {"evals_per_s": {}, "compile_s": {}, "first_call_s": {}, "best_call_s": {}, "valid_frac": {}}
    # the native kernel also with its lanes split over every core inside one call (1 device)
    thread_counts = (1, os.cpu_count() or 1) if backend == "native" and devices == 1 and (os.cpu_count() or 1) > 1 else (1,)
    if len(thread_counts) > 1:
        out["evals_per_s_threads"], out["threads"] = {}, thread_counts[-1]
    for b in batches:
        if devices > 1 and b % devices:
            continue
        x = np.array(imps[:b])
        x = jax.device_put(x, sharding) if sharding is not None else jax.device_put(x)
        for nt in thread_counts:
            os.environ["HPCJAX_NATIVE_THREADS"] = str(nt)  # read when the kernel call is traced
            one = jax.vmap(lambda imp: rollout.evaluate(w, cfg, task, imp))
            if backend == "native" and sharding is not None:
                # a custom call is not partitioned by XLA: each device runs its own rows
                one = jax.shard_map(one, mesh=sharding.mesh, in_specs=sharding.spec, out_specs=sharding.spec)
            # a fresh function per batch size: nothing traced or compiled before is reused
            fn = jax.jit(one)
            t0 = time.perf_counter()
            compiled = fn.lower(x).compile(opts)
            t1 = time.perf_counter()
            g = jax.block_until_ready(compiled(x))
            t2 = time.perf_counter()
            best = math.inf
            for _ in range(max(1, repeats)):
                s = time.perf_counter()
                jax.block_until_ready(compiled(x))
                best = min(best, time.perf_counter() - s)
            k = str(b)
            if nt > 1:
                out["evals_per_s_threads"][k] = b / best
                continue
            out["compile_s"][k] = t1 - t0
            out["first_call_s"][k] = t2 - t0
            out["best_call_s"][k] = best
            out["evals_per_s"][k] = b / best
            out["valid_frac"][k] = float(np.mean(np.asarray(g.valid)))
    os.environ.pop("HPCJAX_NATIVE_THREADS", None)
    out["device"] = device
    out["compiler_options"] = opts
    out["peak_rss_mb"] = peak_rss_mb(hwm=devices > 1)
    out["jax_version"] = jax.__version__
    out["backend"] = backend
    out["substeps"] = cfg.substeps
    out["integrator"] = cfg.integrator
    out["tick_s"] = cfg.tick
    out["duration_s"] = cfg.duration
    return out


def jax_bench_2dev(plan: dict, repeats: int, cache: bool, timeout: float = 1800.0) -> dict:
    """Run `jax_bench(devices=2)` for each backend of `plan` ({backend: batches}) in one child
    process that sees 2 host devices: {backend: result}."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["JAX_PLATFORMS"] = "cpu"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--devices", "2", "--json", "--repeats", str(repeats),
           "--backends", ",".join(plan), "--batches", ",".join(map(str, plan.get("analytic", [1]))),
           "--mjx-batches", ",".join(map(str, plan.get("mjx", [1]))),
           "--native-batches", ",".join(map(str, plan.get("native", [1])))]
    if cache:
        cmd.append("--cache")
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"2-device run failed (rc {p.returncode}):\n{p.stderr[-4000:]}")
    return json.loads(p.stdout)


# ----------------------------------------------------------------------------- peer


def peer_bench(n_evals: int | None, workers: int | None, rounds: int = PEER_ROUNDS) -> dict:
    import numpy as np

    from benchmarks import mujoco_peer

    cfg = mujoco_peer.setup()
    workers = int(workers or os.cpu_count() or 1)
    if not n_evals:  # calibrate on one evaluation here, then aim for ~PEER_TARGET_S of pool time
        peer = mujoco_peer.Peer(cfg)
        peer.evaluate(cfg["target"])
        t = time.perf_counter()
        peer.evaluate(cfg["target"])
        one = time.perf_counter() - t
        n_evals = max(PEER_MIN_EVALS, int(math.ceil(PEER_TARGET_S * workers / one)))
    imps = impedances(n_evals)
    r = mujoco_peer.run_pool(cfg, imps, workers, rounds)
    res = r.pop("results")
    r["finite_frac"] = float(np.mean([x["finite"] for x in res]))
    r["fell_frac"] = float(np.mean([x["fell"] for x in res]))
    r["heel_strikes_mean"] = [float(np.mean([x["heel_strikes"][i] for x in res])) for i in range(2)]
    r["all_phases_frac"] = float(np.mean([x["phases_visited"] == [[0, 1, 2, 3]] * 2 for x in res]))
    r["mujoco_version"] = mujoco_peer.mujoco.__version__
    r["timestep_s"] = cfg["timestep"]
    return r


# ----------------------------------------------------------------------------- report


def table(res: dict) -> str:
    lines = [
        f"2.2 s walker evaluations, {res['substeps']} x {res['tick_s'] * 1e3 / res['substeps']:g} ms {res['integrator']} physics steps "
        f"per {res['tick_s'] * 1e3:g} ms tick",
        f"JAX device: {res['device']}    CPU: {res['cpu']} ({res['cpu_count']} cores)",
        "",
        f"{'batch':>6} {'compile s':>10} {'1st call s':>11} {'evals/s':>10} {'evals/s 2dev':>13} {'compile s 2dev':>15}",
    ]
    two, c2 = res.get("evals_per_s_2dev", {}), res.get("compile_s_2dev", {})
    for k in res["evals_per_s"]:
        e2 = f"{two[k]:13.1f}" if k in two else f"{'-':>13}"
        cc = f"{c2[k]:15.2f}" if k in c2 else f"{'-':>15}"
        lines.append(f"{k:>6} {res['compile_s'][k]:10.2f} {res['first_call_s'][k]:11.2f} {res['evals_per_s'][k]:10.1f} {e2} {cc}")
    for name in res["backends"]:
        if name == res["backend"]:
            continue
        b = res[name]
        lines += ["", f"backend {name}:", f"{'batch':>6} {'compile s':>10} {'evals/s':>10} {'evals/s 2dev':>13} {'vs analytic':>12}"]
        for k in b["evals_per_s"]:
            e2 = f"{b['evals_per_s_2dev'][k]:13.1f}" if k in b.get("evals_per_s_2dev", {}) else f"{'-':>13}"
            r = res.get(f"{name}_vs_analytic_by_batch", {}).get(k)
            lines.append(f"{k:>6} {b['compile_s'][k]:10.2f} {b['evals_per_s'][k]:10.1f} {e2} {r if r is None else f'{r:12.3f}'}")
    if res.get("mjx_vs_analytic") is not None:
        lines.append(f"best MJX / analytic at the same batch size: {res['mjx_vs_analytic']:.3f}")
    if res.get("native_vs_analytic") is not None:
        nat = res["native"]
        if nat.get("evals_per_s_threads"):
            lines.append(f"native, 1 device, {nat['threads']} threads: " + ", ".join(
                f"batch {k}: {v:.1f}" for k, v in nat["evals_per_s_threads"].items()) + " evals/s")
        lines.append(f"best native: {res['native_best_evals_per_s']:.1f} evals/s = {res['native_vs_analytic']:.2f}x the best "
                     f"closed form, {res['native_vs_peer']:.1f}x the peer")
    p = res["peer"]
    lines += [
        "",
        f"MuJoCo peer ({p['workers']} processes, best of {p['rounds']} rounds of {p['evals']} evals, {p['wall_s']:.2f} s): "
        f"{res['peer_evals_per_s']:.1f} evals/s   "
        f"[finite {p['finite_frac']:.0%}, fell {p['fell_frac']:.0%}, heel strikes/leg {p['heel_strikes_mean'][0]:.1f}/{p['heel_strikes_mean'][1]:.1f}]",
        f"best JAX: {res['best_jax_evals_per_s']:.1f} evals/s ({res['best_jax']})   ratio vs peer: {res['ratio_vs_peer']:.1f}x",
        f"peak RSS: {res['peak_rss_mb']:.0f} MB (1 device), {res.get('peak_rss_mb_2dev', float('nan')):.0f} MB (2-device child)",
    ]
    return "\n".join(lines)


def plot(res: dict, path) -> Path:
    """The scaling figure from one run's JSON object `res` (see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    colours = {"analytic": "tab:blue", "native": "tab:green", "mjx": "tab:orange"}
    for name in res["backends"]:
        b = res[name]
        for key, style, label in (("evals_per_s", "-o", "1 device"), ("evals_per_s_2dev", "--s", "2 host devices")):
            pts = sorted((int(k), v) for k, v in b.get(key, {}).items())
            if pts:
                ax.plot([x for x, _ in pts], [y for _, y in pts], style, color=colours.get(name), label=f"{name}, {label}")
    ax.axhline(res["peer_evals_per_s"], color="k", lw=1, ls=":",
               label=f"MuJoCo peer, {res['peer']['workers']} processes ({res['peer_evals_per_s']:.0f}/s)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.set_xlabel("batch size (evaluations per call)")
    ax.set_ylabel("evaluations / s (2.2 s walks)")
    ax.set_title(f"Rollout throughput, {res['integrator']} x{res['substeps']}: {res['cpu']} ({res['cpu_count']} cores), {res['date']}",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def parse_backends(s: str):
    out = [x.strip() for x in s.split(",") if x.strip()]
    bad = [x for x in out if x not in ("analytic", "native", "mjx")]
    if not out or bad or len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"backends: a comma-separated subset of analytic,native,mjx, got {s!r}")
    return out


def parse_batches(s: str):
    out = [int(x) for x in s.split(",") if x.strip()]
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"batches must be positive integers, got {s!r}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description="JAX rollout throughput vs a C MuJoCo + NumPy peer")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout (the table goes to stderr)")
    ap.add_argument("--batches", type=parse_batches, default=list(DEFAULT_BATCHES))
    ap.add_argument("--repeats", type=int, default=5, help="steady-state executions per batch size (best is kept)")
    ap.add_argument("--peer-evals", type=int, default=0, help=f"peer evaluations per round (default: ~{PEER_TARGET_S:g} s worth, >= {PEER_MIN_EVALS})")
    ap.add_argument("--peer-rounds", type=int, default=PEER_ROUNDS, help="timed peer rounds (best is kept)")
    ap.add_argument("--workers", type=int, default=None, help="peer processes (default os.cpu_count())")
    ap.add_argument("--cache", action="store_true", help="allow the persistent JAX compilation cache")
    ap.add_argument("--backends", type=parse_backends, default=["analytic", "native", "mjx"],
                    help="simulator backends to measure, in order (native: the closed form as one C++ kernel)")
    ap.add_argument("--mjx-batches", type=parse_batches, default=None, help="batch sizes for the mjx backend (default: --batches)")
    ap.add_argument("--native-batches", type=parse_batches, default=None,
                    help="batch sizes for the native backend (default: --batches)")
    ap.add_argument("--png", default=None, help="write the scaling figure here (default without --json: benchmarks/rollout_scaling.png)")
    ap.add_argument("--xla-options", choices=("engine", "default"), default="engine",
                    help="compile options: the engine's (what trials run with, default) or XLA's defaults")
    ap.add_argument("--devices", type=int, default=1, help=argparse.SUPPRESS)  # internal: the 2-device child
    a = ap.parse_args(argv)
    if a.xla_options == "default":
        os.environ[OPTIONS_ENV] = "default"
    plan = {b: {"mjx": a.mjx_batches, "native": a.native_batches}.get(b) or a.batches for b in a.backends}

    if not a.cache:
        os.environ["HPCJAX_NO_CACHE"] = "1"  # before hpcjax is imported
    if a.devices > 1:  # internal child mode: only the JAX measurement, JSON on stdout
        flag = f"--xla_force_host_platform_device_count={a.devices}"
        if flag not in os.environ.get("XLA_FLAGS", ""):
            os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
        print(json.dumps({b: jax_bench(batches, a.repeats, a.devices, b) for b, batches in plan.items()}))
        return 0

    ones = {b: jax_bench(batches, a.repeats, 1, b) for b, batches in plan.items()}
    twos = jax_bench_2dev(plan, a.repeats, a.cache)
    peer = peer_bench(a.peer_evals, a.workers, a.peer_rounds)

    main_b = "analytic" if "analytic" in plan else a.backends[0]
    one, two = ones[main_b], twos[main_b]
    best_k1 = max(one["evals_per_s"], key=one["evals_per_s"].get)
    best = (one["evals_per_s"][best_k1], f"batch {best_k1}, 1 device")
    if two["evals_per_s"]:
        best_k2 = max(two["evals_per_s"], key=two["evals_per_s"].get)
        if two["evals_per_s"][best_k2] > best[0]:
            best = (two["evals_per_s"][best_k2], f"batch {best_k2}, 2 host devices")
    res = {
        "backend": main_b,
        "backends": list(plan),
        "evals_per_s": one["evals_per_s"],
        "compile_s": one["compile_s"],
        "first_call_s": one["first_call_s"],
        "best_call_s": one["best_call_s"],
        "valid_frac": one["valid_frac"],
        "evals_per_s_2dev": two["evals_per_s"],
        "compile_s_2dev": two["compile_s"],
        "device_2dev": two["device"],
        "peak_rss_mb_2dev": two["peak_rss_mb"],
        "peer_evals_per_s": peer["evals_per_s"],
        "ratio_vs_peer": best[0] / peer["evals_per_s"],
        "best_jax_evals_per_s": best[0],
        "best_jax": best[1],
        "peak_rss_mb": peak_rss_mb(),
        "substeps": one["substeps"],
        "integrator": one["integrator"],
        "tick_s": one["tick_s"],
        "duration_s": one["duration_s"],
        "device": one["device"],
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d"),
        "repeats": a.repeats,
        "compile_cache": bool(a.cache),
        "jax_version": one["jax_version"],
        "peer": peer,
    }
    for b in plan:
        res[b] = {k: ones[b][k] for k in ("evals_per_s", "compile_s", "first_call_s", "best_call_s", "valid_frac")}
        res[b]["evals_per_s_2dev"] = twos[b]["evals_per_s"]
        res[b]["compile_s_2dev"] = twos[b]["compile_s"]
        if "evals_per_s_threads" in ones[b]:
            res[b]["evals_per_s_threads"] = ones[b]["evals_per_s_threads"]
            res[b]["threads"] = ones[b]["threads"]
    if "native" in plan and "analytic" in plan:
        # the native kernel's best (1 or 2 devices, 1 or all threads) against the closed form's
        # best and the peer, all from this run
        nat = res["native"]
        best_nat = max(v for key in ("evals_per_s", "evals_per_s_2dev", "evals_per_s_threads") for v in nat.get(key, {}).values())
        best_ana = max(v for key in ("evals_per_s", "evals_per_s_2dev") for v in res["analytic"].get(key, {}).values())
        res["native_best_evals_per_s"] = best_nat
        res["native_vs_analytic"] = best_nat / best_ana
        res["native_vs_peer"] = best_nat / peer["evals_per_s"]
        ea, en = res["analytic"]["evals_per_s"], nat["evals_per_s"]
        res["native_vs_analytic_by_batch"] = {k: en[k] / ea[k] for k in en if k in ea}
    if "mjx" in plan and "analytic" in plan:
        ea, em = res["analytic"]["evals_per_s"], res["mjx"]["evals_per_s"]
        common = [k for k in em if k in ea]
        res["mjx_vs_analytic_by_batch"] = {k: em[k] / ea[k] for k in common}
        res["mjx_vs_analytic"] = (em[max(common, key=em.get)] / ea[max(common, key=em.get)]) if common else None
    png = a.png or (None if a.json else str(ROOT / "benchmarks" / "rollout_scaling.png"))
    if png:
        res["png"] = str(plot(res, png))
    return emit(res, table(res), a.json)


if __name__ == "__main__":
    sys.exit(main())
