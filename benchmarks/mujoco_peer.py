"""The peer a user would otherwise write: C MuJoCo steps models/walker.xml, the FS-IC runs in
NumPy / plain Python, one process per core.

Same MJCF, same 0.5 ms physics step (2 `mj_step` per 1 ms control tick), same 2.2 s, same
FS-IC rules and impedance layout as `hpcjax.env.rollout`. MuJoCo's soft contact, joint range
and hip position servos stand in for our Hunt-Crossley contact, CoordinateLimitForce and
exactly prescribed hips, so the gait is not the same; this module exists to measure
throughput, not fidelity.

Choices that favour the peer (so the ratio against it is conservative):
  * the hip trajectory (a fixed function of time) is evaluated once per worker, vectorised;
  * no gait features are computed, only the phase and knee-angle traces are kept;
  * the foot loads for a tick are read from the contacts of the last `mj_step` (the state
    0.5 ms earlier) instead of an extra `mj_forward` per tick.

Worker processes import only NumPy and MuJoCo: everything taken from hpcjax (spline
coefficients, initial state, target impedance, rule thresholds) is turned into plain NumPy
by `setup()` in the parent and shipped to the workers.
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from pathlib import Path

import mujoco
import numpy as np

MODEL_PATH = Path(__file__).resolve().parents[1] / "models" / "walker.xml"
TIMESTEP = 0.0005  # s, our physics step
TICK = 1e-3  # s, control tick
DURATION = 2.2  # s
STF, STE, SWF, SWE = range(4)


# ----------------------------------------------------------------------------- setup (parent)


def setup(duration: float = DURATION, tick: float = TICK, timestep: float = TIMESTEP) -> dict:
    """Everything a worker needs, as plain NumPy / floats (hpcjax is only imported here)."""
    from hpcjax.control import fsic
    from hpcjax.sim import model

    w = model.load()
    rules = fsic.Rules()
    sp = lambda s: {k: np.asarray(getattr(s, k), dtype=np.float64) for k in ("x", "y", "b", "c", "d")}
    return {
        "xml": str(MODEL_PATH),
        "duration": float(duration),
        "tick": float(tick),
        "timestep": float(timestep),
        "hip_l": sp(w.hip_l),
        "hip_r": sp(w.hip_r),
        "q0": np.asarray(w.q0, dtype=np.float64),  # [px, py, knee_l, knee_r]
        "v0": np.asarray(w.v0, dtype=np.float64),
        "target": np.asarray(fsic.TARGET, dtype=np.float64),
        "rules": {
            "stf_angle": float(rules.stf_angle),
            "swf_angle": float(rules.swf_angle),
            "rate": float(rules.rate),
            "load": float(rules.load),
        },
    }


# ----------------------------------------------------------------------------- NumPy pieces


def spline_eval(s: dict, t):
    """SimmSpline value and first derivative at t (NumPy, vectorised; clamped to the knots),
    the same cubic as `hpcjax.sim.spline.evaluate`."""
    x = s["x"]
    t = np.clip(np.asarray(t, dtype=np.float64), x[0], x[-1])
    i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, x.shape[0] - 2)
    dx = t - x[i]
    b, c, d = s["b"][i], s["c"][i], s["d"][i]
    y = s["y"][i] + dx * (b + dx * (c + dx * d))
    yd = b + dx * (2.0 * c + 3.0 * d * dx)
    return y, yd


class Peer:
    """One worker's MuJoCo model and data, reused across evaluations."""

    def __init__(self, cfg: dict):
        self.cfg = cfg
        self.m = mujoco.MjModel.from_xml_path(cfg["xml"])
        self.m.opt.timestep = cfg["timestep"]
        self.d = mujoco.MjData(self.m)
        self.substeps = int(round(cfg["tick"] / cfg["timestep"]))
        self.ticks = int(round(cfg["duration"] / cfg["tick"]))
        name = lambda kind, n: mujoco.mj_name2id(self.m, kind, n)
        G, A, J = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_JOINT
        self.platform = name(G, "platform")
        self.feet = (name(G, "foot_l_contact"), name(G, "foot_r_contact"))
        self.act = [name(A, n) for n in ("knee_l_motor", "knee_r_motor", "hip_l_servo", "hip_r_servo")]
        self.qadr = [int(self.m.jnt_qposadr[name(J, n)]) for n in ("pelvis_tx", "pelvis_ty", "hip_l", "knee_l", "hip_r", "knee_r")]
        self.vadr = [int(self.m.jnt_dofadr[name(J, n)]) for n in ("pelvis_tx", "pelvis_ty", "hip_l", "knee_l", "hip_r", "knee_r")]
        # hip servo targets at the end of every physics step, and the hips' initial state
        h = cfg["timestep"]
        ts = (np.arange(self.ticks * self.substeps) + 1) * h
        self.hip_target = np.stack([spline_eval(cfg["hip_l"], ts)[0], spline_eval(cfg["hip_r"], ts)[0]], axis=1)
        (hl, hld), (hr, hrd) = spline_eval(cfg["hip_l"], 0.0), spline_eval(cfg["hip_r"], 0.0)
        self.hip0 = (float(hl), float(hld), float(hr), float(hrd))
        self._f6 = np.zeros(6)

    def foot_loads(self):
        """World-vertical contact force on each foot from the platform [left, right]."""
        d, m = self.d, self.m
        load = [0.0, 0.0]
        n = d.ncon
        if n == 0:
            return load
        geom = d.contact.geom[:n]
        frame = d.contact.frame[:n]
        for i in range(n):
            g1, g2 = int(geom[i, 0]), int(geom[i, 1])
            for leg in (0, 1):
                foot = self.feet[leg]
                if (g1 == self.platform and g2 == foot) or (g2 == self.platform and g1 == foot):
                    mujoco.mj_contactForce(m, d, i, self._f6)
                    f = self._f6
                    fz = f[0] * frame[i, 2] + f[1] * frame[i, 5] + f[2] * frame[i, 8]
                    # the contact force acts on geom2 along the normal (geom1 -> geom2)
                    load[leg] += fz if g2 == foot else -fz
        return load

    def evaluate(self, impedance, record: bool = False) -> dict:
        """2.2 s from the fixed initial state; `impedance` (12,) drives the right (prosthetic)
        knee, the left keeps the target. Returns a summary (and traces with record=True)."""
        cfg, m, d = self.cfg, self.m, self.d
        r = cfg["rules"]
        stf_angle, swf_angle, rate, thr = r["stf_angle"], r["swf_angle"], r["rate"], r["load"]
        imp = (
            np.asarray(cfg["target"], dtype=np.float64).reshape(4, 3).tolist(),
            np.asarray(impedance, dtype=np.float64).reshape(4, 3).tolist(),
        )
        mujoco.mj_resetData(m, d)
        q0, v0 = cfg["q0"], cfg["v0"]
        hl, hld, hr, hrd = self.hip0
        qa, va = self.qadr, self.vadr
        for adr, val in zip(qa, (q0[0], q0[1], hl, q0[2], hr, q0[3])):
            d.qpos[adr] = val
        for adr, val in zip(va, (v0[0], v0[1], hld, v0[2], hrd, v0[3])):
            d.qvel[adr] = val
        k_l, k_r, h_l, h_r = self.act
        qk = (qa[3], qa[5])
        vk = (va[3], va[5])
        phase = [SWF, STF]  # [left, right]
        avg = [0.0, 0.0]

        def knee_ctrl():
            for leg, act in ((0, k_l), (1, k_r)):
                K, B, th = imp[leg][phase[leg]]
                q, qd = d.qpos[qk[leg]], d.qvel[vk[leg]]
                d.ctrl[act] = -(K * (q - th) + B * qd)

        d.ctrl[h_l], d.ctrl[h_r] = hl, hr
        knee_ctrl()
        mujoco.mj_forward(m, d)  # contacts (and their forces) at the initial state

        n_ticks, sub = self.ticks, self.substeps
        targets = self.hip_target.tolist()
        phases = np.zeros((n_ticks, 2), np.int8)
        knees = np.zeros((n_ticks, 2)) if record else None
        heel_strikes = [0, 0]
        min_height = float(d.qpos[qa[1]])
        step = mujoco.mj_step
        j = 0
        for n in range(n_ticks):
            load = self.foot_loads()
            for leg in (0, 1):
                q, qd = d.qpos[qk[leg]], d.qvel[vk[leg]]
                u = avg[leg]
                settled = qd >= rate and u >= rate
                p = phase[leg]
                if p == STF:
                    go = q < stf_angle and settled and load[1 - leg] == 0.0
                elif p == STE:
                    go = load[1 - leg] > thr
                elif p == SWF:
                    go = q < swf_angle and settled
                else:
                    go = load[leg] > thr
                if go:
                    phase[leg] = (p + 1) % 4
                    if p == SWE:
                        heel_strikes[leg] += 1
                avg[leg] = 0.5 * (u + qd)
            phases[n] = phase
            if record:
                knees[n] = (d.qpos[qk[0]], d.qpos[qk[1]])
            knee_ctrl()
            for _ in range(sub):
                d.ctrl[h_l], d.ctrl[h_r] = targets[j]
                j += 1
                step(m, d)
            y = d.qpos[qa[1]]
            if y < min_height:
                min_height = y
        finite = bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))
        out = {
            "finite": finite,
            "min_pelvis_y": float(min_height),
            "fell": bool(min_height < 0.6) or not finite,
            "distance": float(d.qpos[qa[0]]),
            "heel_strikes": heel_strikes,  # SWE -> STF transitions [left, right]
            "phases_visited": [sorted(set(phases[:, i].tolist())) for i in range(2)],
            "phase_changes": [int(np.count_nonzero(np.diff(phases[:, i]))) for i in range(2)],
        }
        if record:
            out["phase"] = phases
            out["knee"] = knees
        return out


# ----------------------------------------------------------------------------- process pool

_PEER: Peer | None = None


def _init_worker(cfg):
    global _PEER
    _PEER = Peer(cfg)


def _ready(_):
    return os.getpid()


def _run_chunk(imps):
    return [_PEER.evaluate(x) for x in imps]


def run_pool(cfg: dict, impedances, workers: int | None = None, rounds: int = 1) -> dict:
    """Evaluate `impedances` (N, 12) over `workers` processes (default os.cpu_count()), one
    share each, `rounds` times on the same pool; `evals_per_s` is the best round's (as the
    JAX side keeps its best repeat). The timed region is the evaluations only: the pool is
    started and every worker has loaded the model before the clock starts."""
    impedances = np.asarray(impedances, dtype=np.float64).reshape(-1, 12)
    workers = max(1, int(workers or os.cpu_count() or 1))
    workers = min(workers, len(impedances))
    ctx = mp.get_context("spawn")  # the parent may hold JAX threads: never fork it
    walls = []
    with ctx.Pool(workers, initializer=_init_worker, initargs=(cfg,)) as pool:
        pool.map(_ready, range(4 * workers), chunksize=1)  # workers up and initialised
        shares = [s for s in np.array_split(impedances, workers) if len(s)]
        for _ in range(max(1, int(rounds))):
            t0 = time.perf_counter()
            results = pool.map(_run_chunk, shares, chunksize=1)
            walls.append(time.perf_counter() - t0)
    flat = [r for share in results for r in share]
    return {
        "evals": len(flat),
        "workers": workers,
        "rounds": len(walls),
        "wall_s": min(walls),
        "wall_s_rounds": walls,
        "evals_per_s": len(flat) / min(walls),
        "evals_per_s_mean": len(flat) * len(walls) / sum(walls),
        "results": flat,
    }


def benchmark(n_evals: int = 32, workers: int | None = None, seed: int = 0, spread: float = 0.05, rounds: int = 1) -> dict:
    """Peer throughput on `n_evals` impedances: the target perturbed by +-spread (fixed seed)."""
    cfg = setup()
    rng = np.random.default_rng(seed)
    imps = cfg["target"] * (1.0 + rng.uniform(-spread, spread, size=(n_evals, 12)))
    out = run_pool(cfg, imps, workers, rounds)
    res = out.pop("results")
    out["finite_frac"] = float(np.mean([r["finite"] for r in res]))
    out["fell_frac"] = float(np.mean([r["fell"] for r in res]))
    out["mean_heel_strikes"] = float(np.mean([sum(r["heel_strikes"]) for r in res]))
    return out


def main(argv=None):
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--evals", type=int, default=0, help="also time N evaluations over a process pool")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    cfg = setup()
    peer = Peer(cfg)
    t0 = time.perf_counter()
    r = peer.evaluate(cfg["target"], record=True)
    dt = time.perf_counter() - t0
    r.pop("phase"), r.pop("knee")
    r["seconds_one_eval"] = dt
    if a.evals:
        r["pool"] = benchmark(a.evals, a.workers)
    print(json.dumps(r, indent=2))


if __name__ == "__main__":
    main()
