"""OpenSim 4.6 reference run of the authors' two-leg walker under FS-IC, for hpcjax's tests.

Not a test dependency: run it by hand in its own environment (`pip install opensim numpy`),
keep its json output under tests/data/, and let the tests read that file.

    python tools/opensim/osim_reference.py --slope 11.5 --start slope --out tests/data/ramp_slope_start_target.json
    python tools/opensim/osim_reference.py --slope 11.5 --start level --out /tmp/ramp_level_start.json   # = ramp_target.json's set-up

The set-up follows ../shared/reference (README "The walker", "FS-IC" and the opensim/*.json
`meta`): the model WalkerModel_RK_Torque_dual.osim; a 1 ms control tick, the knee commands
c = K (q - theta_e) + B qd computed at the tick's start and held over it (the TorqueActuators'
actuation overridden with 10 c; bodyB, the shank, receives -10 c); a fresh Manager per tick
(RungeKuttaMerson, accuracy 1e-5); the phase machines read the tick's state (knee angle and
rate, the running rate average, the feet's vertical Hunt-Crossley forces). The ramp inclines the
platform's contact half-space by the slope about its point (0, 0.025) with gravity vertical.

Initial state: `--start level` is the walker's own (pelvis ty 0.905 m, vx 1.77, vy -0.5 m/s,
knees -0.205/-3.32 left and -0.12/-3.58 right). `--start slope` is hpcjax's ramp start
(hpcjax.sim.dynamics.initial_state), computed here again from the OpenSim model's own
geometry: the pelvis velocity rotated by the slope, the pelvis lifted so that the deeper foot
sphere sinks into the inclined half-space as deep as it does into level ground at the level
start.

Features are by the authors' two-leg getFeature rules (a NumPy port written for this script,
independent of hpcjax.gait.features): see ../shared/reference/README.md, "Features, state and cost".
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
MODEL = HERE.parents[2].parent / "shared" / "reference" / "walker" / "WalkerModel_RK_Torque_dual.osim"
TARGET = [2.2, 0.11, -0.295, 0.18, 0.1008, -0.0925, 0.04, 0.0052, -1.04, 0.0553, 0.0058, -0.2398]
COLUMNS = [f"{p}_{n}" for p in ("STF", "STE", "SWF", "SWE") for n in ("K", "B", "theta_e")]
PHASES = ("STF", "STE", "SWF", "SWE")
STF, STE, SWF, SWE = range(4)
T_END, TICK, RATE, ACCURACY = 2.2, 1e-3, 300, 1e-5
INIT = {"ty": 0.905, "vx": 1.77, "vy": -0.5, "ql": -0.205, "ul": -3.32, "qr": -0.12, "ur": -3.58}


# ---------------------------------------------------------------- the authors' feature rules
def _smooth(y, span=10):
    width = span - 1 + span % 2
    half = (width - 1) // 2
    n = len(y)
    out = np.empty(n)
    for i in range(n):
        h = min(half, i, n - 1 - i)
        out[i] = np.mean(y[i - h : i + h + 1])
    return out


def _findpeaks(y):
    """MATLAB findpeaks locations (0-based): flat peaks at their first sample, ends excluded."""
    locs, i, n = [], 1, len(y)
    while i < n - 1:
        if y[i] > y[i - 1]:
            j = i
            while j + 1 < n and y[j + 1] == y[i]:
                j += 1
            if j + 1 < n and y[j + 1] < y[i]:
                locs.append(i)
            i = j + 1
        else:
            i += 1
    return np.array(locs, dtype=int)


def _knee(profile, trans, role):
    """Peaks, 1-based sample indices as the durations use them, durations, for one knee."""
    n = len(profile)
    ts = np.linspace(0.0, T_END, n)
    tp = np.floor(n * np.asarray(trans) / T_END).astype(int)
    cut = np.ceil((tp[:-1] + tp[1:]) / 2).astype(int)
    c = lambda k: cut[k - 1]
    seg = lambda lo, hi: profile[lo - 1 : hi]  # MATLAB profile(lo:hi)
    e = 5 if role == "prosthetic" else 3
    w = seg(c(e), c(e + 1))
    stf, stfi = w.min(), int(np.argmin(w)) + 1 + c(e)  # the authors' index, no -1
    w = seg(stfi, c(e + 2))
    ste, stei = w.max(), int(np.argmax(w)) + stfi
    w = seg(stei, c(e + 3))
    swf, swfi = w.min(), int(np.argmin(w)) + stei
    w = profile[swfi - 1 :] if (role == "prosthetic" and len(cut) == 8) else seg(swfi, c(e + 4))
    swe, swei = w.max(), int(np.argmax(w)) + swfi
    idx = [stfi, stei, swfi, swei]
    t = ts[np.array(idx) - 1]
    d = np.diff(np.concatenate([[trans[e - 1]], t])) / (trans[e + 3] - trans[e - 1])
    return [stf, ste, swf, swe], t, d


def features(traces, trans_r, trans_l):
    out = {"n_transitions": {"prosthetic_R": len(trans_r), "intact_L": len(trans_l)}}
    if not (9 <= len(trans_r) <= 10 and 9 <= len(trans_l) <= 10):
        out["valid"] = False
        return out
    for role, trans, key in (("prosthetic", trans_r, "RKnee_rz"), ("intact", trans_l, "LKnee_rz")):
        pk, t, d = _knee(np.asarray(traces[key]), trans, role)
        e = 5 if role == "prosthetic" else 3
        out[role] = {ph: {"peak_rad": pk[k], "peak_deg": math.degrees(pk[k]), "peak_time_s": t[k], "duration_frac": d[k]}
                     for k, ph in enumerate(PHASES)}
        out[role]["cycle_s"] = trans[e + 3] - trans[e - 1]
    foot = lambda s: 0.5 * (np.sin(traces[f"{s}Hip_rz"]) + np.sin(np.asarray(traces[f"{s}Hip_rz"]) + traces[f"{s}Knee_rz"]))
    d = _smooth(foot("L") - foot("R"))
    lp, rp = _findpeaks(d), _findpeaks(-d)
    lpos, rpos = d[lp][d[lp] > 0], -d[rp][-d[rp] > 0]
    out["step_length_m"] = {"L": float(lpos[1]), "R": float(rpos[2] if rp[0] + 1 < 100 else rpos[1])}
    out["stance_time_s"] = {"L": trans_l[4] - trans_l[2], "R": trans_r[6] - trans_r[4]}
    out["valid"] = True
    return out


# ---------------------------------------------------------------- the simulation
def build(slope_deg):
    import opensim as osim

    model = osim.Model(str(MODEL))
    hs = osim.ContactHalfSpace.safeDownCast(model.updContactGeometrySet().get("PlatformContact"))
    o = hs.get_orientation()
    hs.set_orientation(osim.Vec3(o.get(0), o.get(1), o.get(2) + math.radians(slope_deg)))
    state = model.initSystem()
    return osim, model, state


def _coord(model, name):
    return model.getCoordinateSet().get(name)


def foot_depths(osim, model, state, slope_deg):
    """Penetration (m, along the half-space normal) of both foot spheres at this state."""
    model.realizePosition(state)
    a = math.radians(slope_deg)
    n = np.array([-math.sin(a), math.cos(a)])
    out = []
    for s in "LR":
        g = osim.ContactSphere.safeDownCast(model.getContactGeometrySet().get(f"{s}FootContact"))
        p = g.getFrame().findStationLocationInGround(state, g.get_location())
        out.append(g.getRadius() - float(n @ (np.array([p.get(0), p.get(1)]) - np.array([0.0, 0.025]))))
    return np.array(out)


def set_initial(osim, model, state, slope_deg, start):
    ty, vx, vy = INIT["ty"], INIT["vx"], INIT["vy"]
    for name, v in (("Pelvis_tx", 0.0), ("LKnee_rz", INIT["ql"]), ("RKnee_rz", INIT["qr"])):
        _coord(model, name).setValue(state, v, False)
    _coord(model, "Pelvis_ty").setValue(state, ty, False)
    info = {}
    if start == "slope" and slope_deg != 0.0:
        level = foot_depths(osim, model, state, 0.0)
        ramp = foot_depths(osim, model, state, slope_deg)
        a = math.radians(slope_deg)
        lift = (ramp.max() - level.max()) / math.cos(a)
        ty += lift
        vx, vy = math.cos(a) * vx - math.sin(a) * vy, math.sin(a) * vx + math.cos(a) * vy
        _coord(model, "Pelvis_ty").setValue(state, ty, False)
        info = {"level_depth_m": level.tolist(), "unlifted_depth_m": ramp.tolist(), "lift_m": lift}
    elif start not in ("level", "slope"):
        raise ValueError(f"unknown start {start!r}; choose 'level' or 'slope'")
    for name, v in (("Pelvis_tx", vx), ("Pelvis_ty", vy), ("LKnee_rz", INIT["ul"]), ("RKnee_rz", INIT["ur"])):
        _coord(model, name).setSpeedValue(state, v)
    model.realizeVelocity(state)
    info.update({"Pelvis_ty": ty, "Pelvis_tx_u": vx, "Pelvis_ty_u": vy,
                 "depth_m": foot_depths(osim, model, state, slope_deg).tolist()})
    return info


def foot_loads(osim, model, state):
    """Vertical contact force on each foot [L, R] (force on the shank, world y, N)."""
    model.realizeDynamics(state)
    out = []
    for s in "LR":
        f = osim.HuntCrossleyForce.safeDownCast(model.getForceSet().get(f"{s}FootForce"))
        out.append(f.getRecordValues(state).get(1))
    return np.array(out)


def run(impedance, slope_deg, start):
    osim, model, state = build(slope_deg)
    init = set_initial(osim, model, state, slope_deg, start)
    acts = [osim.ScalarActuator.safeDownCast(model.getForceSet().get(n)) for n in ("torqueAct_LK", "torqueAct_RK")]
    for a in acts:
        a.overrideActuation(state, True)
    imp = np.asarray(impedance, float).reshape(4, 3)
    tgt = np.asarray(TARGET, float).reshape(4, 3)
    phase = [SWF, STF]  # [left, right]
    avg = [0.0, 0.0]
    names = ["LHip_rz", "RHip_rz", "LKnee_rz", "RKnee_rz", "Pelvis_tx", "Pelvis_ty"]
    trans = {0: [(0.0, phase[0])], 1: [(0.0, phase[1])]}
    rows, loads0 = [], None
    ticks = int(round(T_END / TICK))
    for n in range(ticks + 1):
        t = n * TICK
        model.realizeVelocity(state)
        q = [_coord(model, c).getValue(state) for c in names]
        u = [_coord(model, c).getSpeedValue(state) for c in names]
        rows.append([t] + q + u)
        if n == ticks:
            break
        load = foot_loads(osim, model, state)
        if loads0 is None:
            loads0 = load.tolist()
        for i in range(2):
            k, kd = q[2 + i], u[2 + i]
            settled = kd >= -0.08 and avg[i] >= -0.08
            other, own = load[1 - i], load[i]
            go = [k < math.radians(-5) and settled and other == 0.0, other > 0.5,
                  k < math.radians(-10) and settled, own > 0.5][phase[i]]
            avg[i] = 0.5 * (avg[i] + kd)
            if go:
                phase[i] = (phase[i] + 1) % 4
                trans[i].append((t, phase[i]))
        for i, a in enumerate(acts):
            kbt = (tgt if i == 0 else imp)[phase[i]]
            c = kbt[0] * (q[2 + i] - kbt[2]) + kbt[1] * u[2 + i]
            a.setOverrideActuation(state, 10.0 * c)
        mgr = osim.Manager(model)
        # named explicitly: with the default method this build's Manager fails to initialise
        mgr.setIntegratorMethod(osim.Manager.IntegratorMethod_RungeKuttaMerson)
        mgr.setIntegratorAccuracy(ACCURACY)
        state.setTime(t)
        mgr.initialize(state)
        state = osim.State(mgr.integrate(t + TICK))  # a copy: the Manager owns what it returns
    a = np.array(rows)
    ts = np.linspace(0.0, T_END, int(round(T_END * RATE)) + 1)
    traces = {"t": ts.round(7).tolist()}
    for j, c in enumerate(names):
        traces[c] = np.interp(ts, a[:, 0], a[:, 1 + j]).tolist()
        traces[c + "_u"] = np.interp(ts, a[:, 0], a[:, 1 + len(names) + j]).tolist()
    trans_r = [x[0] for x in trans[1]]
    trans_l = [x[0] for x in trans[0]]
    out = {
        "impedance_vector": list(map(float, impedance)),
        "tick_s": TICK, "t_end_s": T_END, "integrator_accuracy": ACCURACY,
        "initial_state": init, "initial_foot_load_N": {"L": loads0[0], "R": loads0[1]},
        "transitions": {
            "prosthetic_R": [{"t": round(tt, 6), "phase": PHASES[p]} for tt, p in trans[1]],
            "intact_L": [{"t": round(tt, 6), "phase": PHASES[p]} for tt, p in trans[0]],
        },
        "walk": {"pelvis_ty_min": float(a[:, 6].min()), "pelvis_ty_max": float(a[:, 6].max()),
                 "pelvis_tx_end": float(a[-1, 5])},
    }
    out.update(features(traces, [round(x, 6) for x in trans_r], [round(x, 6) for x in trans_l]))
    out["traces_300Hz"] = traces
    out["_raw_1ms"] = a
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--slope", type=float, default=0.0, help="platform incline, degrees (uphill)")
    p.add_argument("--start", choices=("level", "slope"), default="slope")
    p.add_argument("--impedance", type=float, nargs=12, default=TARGET, metavar="X", help="12 values, " + " ".join(COLUMNS))
    p.add_argument("--out", required=True)
    p.add_argument("--raw", help="also save the per-tick states (t, q[6], u[6]) as a .npy file")
    args = p.parse_args(argv)
    import opensim as osim

    t0 = time.perf_counter()
    res = run(args.impedance, args.slope, args.start)
    res["wall_s"] = time.perf_counter() - t0
    raw = res.pop("_raw_1ms")
    if args.raw:
        np.save(args.raw, raw)
    meta = {
        "env": {"opensim": osim.__version__, "numpy": np.__version__, "python": platform.python_version(),
                "machine": platform.machine(), "cpu_count": os.cpu_count()},
        "model": "shared/reference/walker/WalkerModel_RK_Torque_dual.osim",
        "integrator": "RungeKuttaMerson (set explicitly), fresh Manager per tick",
        "accuracy": ACCURACY,
        "command": "tools/opensim/osim_reference.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "task": {"slope_deg": args.slope, "start": args.start},
    }
    Path(args.out).write_text(json.dumps({"meta": meta, "result": res}))
    print(json.dumps({k: res[k] for k in ("initial_state", "initial_foot_load_N", "n_transitions", "valid", "wall_s")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
