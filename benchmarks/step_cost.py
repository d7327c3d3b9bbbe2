"""Where a physics step's time goes: each piece of one 1 ms control tick, with XLA's static cost
(HLO cost analysis of the piece for one trial: flops, transcendentals, bytes accessed) and the
number of XLA CPU kernels it compiles to inside a batched scan, next to its measured time.

    python3 benchmarks/step_cost.py [--json] [--batch 64] [--steps 2200] [--repeats 5]

Time per trial-step: each piece runs alone inside a `lax.scan` of `--steps` iterations over a
vmapped batch of `--batch` walker states taken from a real walk (so feet are in and out of
contact), fed back through a 1e-9 perturbation so XLA cannot hoist it out of the loop; the best
of `--repeats` runs, divided by steps x batch. "scan overhead" is that loop around nothing.
The whole tick (`rollout.simulate` / ticks) and the gait features (per evaluation, over the
ticks) are measured on the real programs. Pieces overlap (linearise contains mass, rigid and
contact + Jacobian), so rows do not add up to the tick.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _kernels(compiled) -> int:
    """XLA CPU kernels (fusions and unfused ops that run as their own thunk) in the program's
    largest loop body, or in the entry computation when there is no loop."""
    txt = compiled.as_text()
    comps, cur = {}, None
    for line in txt.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            cur = "ENTRY" if line.startswith("ENTRY") else line.split()[0]
            comps[cur] = []
        elif cur is not None:
            comps[cur].append(line)
    bodies = re.findall(r"body=%?([\w.\-]+)", txt)
    name = max(bodies, key=lambda b: len(comps.get("%" + b, comps.get(b, [])))) if bodies else "ENTRY"
    body = comps.get("%" + name, comps.get(name, []))
    skip = ("parameter", "constant", "bitcast", "get-tuple-element", "tuple")
    return sum(1 for line in body if (m := re.search(r"= \S+ ([\w\-]+)\(", line)) and m.group(1) not in skip)


def _static_cost(fn, *args) -> dict:
    import jax

    c = jax.jit(fn).lower(*args).compile()
    ca = c.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {"flops": float(ca.get("flops", 0.0)), "transcendentals": float(ca.get("transcendentals", 0.0)),
            "bytes": float(ca.get("bytes accessed", 0.0))}


def measure(batch: int = 64, steps: int = 2200, repeats: int = 5) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import hpcjax

    hpcjax.configure()
    from hpcjax.control import fsic
    from hpcjax.env import rollout
    from hpcjax.sim import dynamics, model, tasks

    w = model.load()
    cfg = rollout.SimConfig()
    task = tasks.get("level")
    tr = jax.jit(lambda imp: rollout.simulate(w, cfg, task, imp))(jnp.asarray(fsic.TARGET))
    qs = np.asarray(tr.q)
    idx = np.linspace(0, qs.shape[0] - 2, batch).astype(int)
    Q = jnp.asarray(qs[idx])
    V = jnp.asarray((qs[idx + 1] - qs[idx]) / cfg.tick)
    paths = dynamics.hip_path(w, task, jnp.arange(steps) * cfg.tick)
    amp = jnp.ones(2)
    imp = jnp.stack([jnp.asarray(fsic.TARGET)] * 2)
    knees = fsic.KneeState(phase=jnp.array([fsic.SWF, fsic.STF], jnp.int32), rate_avg=jnp.zeros(2))

    def hip(p):
        return dynamics.scale_hips(w, task, p, amp)

    def lin(q, v, p):
        return dynamics.linearise(w, task, q, v, hip(p))

    def fsic_tick(q, v, p):
        load = dynamics.contact_forces(w, task, q, v, hip(p))[1]
        k = jax.vmap(lambda s, qq, qd, own, other: fsic.next_phase(cfg.rules, s, qq, qd, own, other))(
            knees, q[2:], v[2:], load, load[::-1])
        c = jax.vmap(fsic.command)(imp, k.phase, q[2:], v[2:])
        return jnp.concatenate([jnp.zeros(2), c])

    m0, f0, j0, _ = jax.jit(lambda q, v: lin(q, v, paths[0]))(Q[0], V[0])
    pieces = {
        "scan overhead": lambda q, v, p: v,
        "hip scaling": lambda q, v, p: jnp.concatenate(hip(p)[0:2]),
        "mass matrix": lambda q, v, p: dynamics.mass_matrix(w, q, hip(p)).sum(1),
        "rigid forces": lambda q, v, p: dynamics.rigid_forces(w, q, v, hip(p)),
        "contact forces": lambda q, v, p: dynamics.contact_forces(w, task, q, v, hip(p))[0],
        "contact forces + Jacobian": lambda q, v, p: dynamics.contact_forces(w, task, q, v, hip(p), jacobian=True)[2].sum(1),
        "linearise (all of the above)": lambda q, v, p: (lambda r: r[1] + r[2].sum(1) + r[0].sum(1))(lin(q, v, p)),
        "4x4 solve": lambda q, v, p: dynamics.solve(m0 - 5e-4 * j0 + 1e-3 * jnp.diag(v), f0),
        "FS-IC (incl. its contact forces)": fsic_tick,
        "linearise + advance": lambda q, v, p: (lambda r: dynamics.advance(q, v, *r[:3], jnp.zeros(2), cfg.tick, 0.5)[1])(lin(q, v, p)),
    }

    def timed(compiled, *args):
        jax.block_until_ready(compiled(*args))
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            best = min(best, time.perf_counter() - t0)
        return best

    rows = {}
    for name, body in pieces.items():
        def loop(q0, v0, body=body):
            def step(c, p):
                q, v = c
                out = jax.vmap(lambda qq, vv: body(qq, vv, p))(q, v)
                return (q, v + 1e-9 * out), None
            return jax.lax.scan(step, (q0, v0), paths)[0]

        compiled = jax.jit(loop).lower(Q, V).compile()
        rows[name] = {"ns_per_trial_step": timed(compiled, Q, V) / (steps * batch) * 1e9,
                      "kernels": _kernels(compiled),
                      **_static_cost(lambda q, v, body=body: body(q, v, paths[0]), Q[0], V[0])}

    # the real programs: a whole tick of rollout.simulate, and the gait features
    x = jnp.asarray(np.asarray(fsic.TARGET) * (1.0 + 0.05 * np.random.default_rng(0).uniform(-1, 1, (batch, 12))))
    sim = jax.jit(jax.vmap(lambda i: rollout.simulate(w, cfg, task, i))).lower(x).compile()
    traces = sim(x)
    feat = jax.jit(jax.vmap(lambda t: rollout.gait_features(cfg, t))).lower(traces).compile()
    rows["whole tick (rollout.simulate)"] = {"ns_per_trial_step": timed(sim, x) / (cfg.ticks * batch) * 1e9,
                                             "kernels": _kernels(sim)}
    rows["gait features (per evaluation / ticks)"] = {"ns_per_trial_step": timed(feat, traces) / (cfg.ticks * batch) * 1e9}
    return {"batch": batch, "steps": steps, "repeats": repeats, "integrator": cfg.integrator,
            "substeps": cfg.substeps, "device": str(jax.devices()[0].device_kind), "rows": rows}


def table(res: dict) -> str:
    lines = [f"batch {res['batch']}, {res['integrator']} x {res['substeps']} per 1 ms tick; per trial and step",
             "| piece | time ns | XLA kernels in the loop | flops | transcendentals | bytes accessed |",
             "|---|---|---|---|---|---|"]
    for name, r in res["rows"].items():
        cell = lambda k, fmt: (fmt.format(r[k]) if k in r else "—")
        lines.append(f"| {name} | {r['ns_per_trial_step']:.0f} | {cell('kernels', '{:d}')} | {cell('flops', '{:.0f}')} | "
                     f"{cell('transcendentals', '{:.0f}')} | {cell('bytes', '{:.0f}')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object (the table goes to stderr)")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=2200)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    if a.batch < 1 or a.steps < 1 or a.repeats < 1:
        ap.error("--batch, --steps and --repeats must be positive")
    from benchmarks.rollout import emit

    res = measure(a.batch, a.steps, a.repeats)
    return emit(res, table(res), a.json)


if __name__ == "__main__":
    sys.exit(main())
