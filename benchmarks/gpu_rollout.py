"""Rollout throughput of both simulator backends on one NVIDIA GPU (jax[cuda]), in one short run.

    python3 benchmarks/gpu_rollout.py [--batches 4096,16384,65536] [--backends analytic,mjx]
                                      [--repeats 2] [--budget-s 270]

Per backend and batch size: compile time and steady-state evals/s of jit(vmap(rollout.evaluate))
(2.2 s walks, the default trapezoid step, float64), best of --repeats calls after a first one.
Prints the card (nvidia-smi and jax.devices()) on stderr and one JSON object on stdout:
{"gpu": ..., "jax_devices": [...], "<backend>": {"evals_per_s": {B: ...}, "compile_s": {...},
"valid_frac": {...}}, "mjx_vs_analytic_by_batch": {...}, "skipped": [...]}. A batch size is
skipped (listed in "skipped") once the run's wall time would pass --budget-s (default 270 s,
so the whole run stays under 5 minutes), or if it runs out of GPU memory.

On a machine without an NVIDIA GPU visible to JAX it prints one line saying so and exits 3,
before compiling anything. Not run by the tests (there is no GPU there).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

NO_GPU = 3


def nvidia_smi() -> str | None:
    exe = shutil.which("nvidia-smi")
    if not exe:
        return None
    try:
        p = subprocess.run([exe, "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                           capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if p.returncode != 0:
        return None
    return p.stdout.strip() or None


def gpu_devices():
    """JAX's GPU devices, or [] (no CUDA plugin, no card, or a driver problem)."""
    import jax

    try:
        return jax.devices("gpu")
    except RuntimeError:
        return []


def main(argv=None) -> int:
    from benchmarks.rollout import impedances, parse_backends, parse_batches

    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--batches", type=parse_batches, default=[4096, 16384, 65536])
    ap.add_argument("--backends", type=parse_backends, default=["analytic", "mjx"])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--budget-s", type=float, default=270.0, help="skip what would run past this wall time")
    a = ap.parse_args(argv)
    t_start = time.perf_counter()

    smi = nvidia_smi()
    devs = gpu_devices()
    if not devs:
        why = "nvidia-smi finds no card" if smi is None else f"nvidia-smi sees {smi!r} but JAX has no CUDA backend (pip install 'jax[cuda12]')"
        print(f"gpu_rollout: no NVIDIA GPU visible to JAX ({why}); nothing measured", file=sys.stderr)
        return NO_GPU

    import jax
    import numpy as np

    import hpcjax

    hpcjax.configure()
    from hpcjax.env import rollout
    from hpcjax.sim import model, tasks

    print(f"GPU: {smi or devs[0].device_kind}; JAX devices: {devs}", file=sys.stderr)
    w = model.load()
    task = tasks.get("level")
    imps = impedances(max(a.batches))
    out = {"gpu": smi or devs[0].device_kind, "jax_devices": [str(d) for d in devs], "jax_version": jax.__version__,
           "batches": a.batches, "repeats": a.repeats, "skipped": []}
    per_eval = {}  # backend -> seconds per evaluation seen so far, to forecast the next batch size
    for name in a.backends:
        cfg = rollout.SimConfig(backend=name)
        res = out[name] = {"evals_per_s": {}, "compile_s": {}, "valid_frac": {}}
        for b in a.batches:
            elapsed = time.perf_counter() - t_start
            forecast = per_eval.get(name, 0.0) * b * (a.repeats + 1)
            if elapsed + forecast > a.budget_s:
                out["skipped"].append({"backend": name, "batch": b, "why": f"over the {a.budget_s:g} s budget"})
                continue
            x = jax.device_put(np.array(imps[:b]), devs[0])
            fn = jax.jit(jax.vmap(lambda imp: rollout.evaluate(w, cfg, task, imp)))
            try:
                t0 = time.perf_counter()
                compiled = fn.lower(x).compile()
                t1 = time.perf_counter()
                g = jax.block_until_ready(compiled(x))
                best = math.inf
                for _ in range(max(1, a.repeats)):
                    s = time.perf_counter()
                    jax.block_until_ready(compiled(x))
                    best = min(best, time.perf_counter() - s)
            except Exception as e:  # out of memory on a smaller card: report and go on
                if "RESOURCE_EXHAUSTED" not in str(e) and "out of memory" not in str(e).lower():
                    raise
                out["skipped"].append({"backend": name, "batch": b, "why": "out of GPU memory"})
                continue
            k = str(b)
            res["compile_s"][k] = t1 - t0
            res["evals_per_s"][k] = b / best
            res["valid_frac"][k] = float(np.mean(np.asarray(g.valid)))
            per_eval[name] = best / b
            print(f"{name:9s} batch {b:6d}: compile {t1 - t0:6.1f} s, {b / best:10.0f} evals/s", file=sys.stderr, flush=True)
    if "analytic" in out and "mjx" in out:
        ea, em = out["analytic"]["evals_per_s"], out["mjx"]["evals_per_s"]
        out["mjx_vs_analytic_by_batch"] = {k: em[k] / ea[k] for k in em if k in ea}
    out["wall_s"] = time.perf_counter() - t_start
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
