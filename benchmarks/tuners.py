"""Walks per second of every learner and tuner on the same trials, in one process, one after
another (issue 23: is a CMA-ES study as fast to sweep as a dHDP one?).

    python3 benchmarks/tuners.py [--json PATH] [--trials 160] [--walks 50] [--algos cmarl,cmaes,...]

Each method trains the same trials (16 seeds x rows 0-9 of the ±10 % set by default, level
ground, protocol `authors`, the authors' physical human) for --walks walks with
stop_on_convergence off, so every method makes exactly trials x walks walks, through the
engine (hpcjax.run.engine.train: one shard_map'd vmap over all local devices, chunks of up to 25).
Per method: compile_s (the chunk's compile, cold unless the persistent cache holds it),
run_s (the chunks' execution), walks_per_s = walks / run_s and, counting compile,
walks_per_s_with_compile = walks / (compile_s + run_s). The 1-minute load average is recorded
before and after. The tuner speed table of docs/tuners.md is generated from this file's JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ALGOS = ("cmarl", "single", "coma", "maddpg", "cmaes", "random", "coord", "oneplusone", "bo")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, help="write the results here (atomically)")
    p.add_argument("--trials", type=int, default=160, help="16 seeds x 10 rows when 160")
    p.add_argument("--walks", type=int, default=50)
    p.add_argument("--algos", default=",".join(ALGOS))
    a = p.parse_args(argv)
    import hpcjax

    hpcjax.use_host_devices()
    hpcjax.configure()
    import numpy as np

    from hpcjax import io, provenance
    from hpcjax.data import PM10
    from hpcjax.learn import registry
    from hpcjax.run import checks, engine, trials as trials_mod
    from hpcjax.scale import devices
    from hpcjax.train import protocol

    rows = 10 if a.trials >= 10 else a.trials
    seeds = max(1, a.trials // rows)
    inits = io.read_impedance_csv(PM10)[:rows]
    trials = trials_mod.batch(list(range(seeds)), inits)
    cfg = protocol.config("authors").replace(steps=a.walks, human="authors", stop_on_convergence=False)
    mesh = devices.mesh()
    out = {"trials": len(trials), "walks_per_trial": a.walks, "task": "level", "devices": mesh.size,
           "load_avg_1min_start": os.getloadavg()[0], "methods": {}}
    for name in a.algos.split(","):
        r = engine.train(cfg, registry.get(name), trials, chunk=checks.default_chunk(a.walks), mesh=mesh)
        t = r.timing
        walks = int(np.asarray(r.records.active).sum())
        out["methods"][name] = {"walks": walks, "compile_s": t["compile_s"], "run_s": t["run_s"],
                                "walks_per_s": walks / t["run_s"],
                                "walks_per_s_with_compile": walks / (t["run_s"] + t["compile_s"])}
        print(f"{name}: {walks} walks, compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s, "
              f"{walks / t['run_s']:.0f} walks/s", flush=True)
    out["load_avg_1min_end"] = os.getloadavg()[0]
    out["provenance"] = provenance.record()
    if a.json:
        io.atomic_write_json(Path(a.json), out)
    else:
        json.dump(out, sys.stdout, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
