"""The tasks a person could walk (issue 21), every number from the engine, the OpenSim runs and
the run folders:

- `walks`: the gait-lab measures (`hpcjax.gait.kinematics`) of level ground, the slope-frame
  ramp (as the person, both knees at its identified impedance, and with the prosthesis at the
  level target), the ramp before issue 21, and the fast tasks;
- `opensim`: hpcjax against the OpenSim 4.6 runs of `tools/opensim/osim_reference.py`
  (tests/data/osim_*.json) on the new task definitions, by the level-ground fidelity bounds;
- `reliability`: `reproduce`'s ramp and fast studies on the new tasks (runs/reliability_v2_human_<m>,
  `hpcjax reproduce --config experiments/reliability.toml --set human=<m>`) beside level ground
  and the old task definitions (runs/reproduce_human_<m>), paired on (seed, impedance row).

    python -m hpcjax.report.task_study [--runs runs] [--out docs/results] [--docs .]
"""
from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import numpy as np

from hpcjax.data import OPENSIM, PM10
from hpcjax.report import human_study, readme

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
MODELS = ("none", "authors")
STEP_BAND = 0.02  # m: TrialConfig.step_band, the authors' in-band rule
BLOCKS = ("walks", "opensim", "reliability")
# (label, task, --impedance flags of `hpcjax simulate`)
WALKS = [
    ("level, target", "level", ["target"]),
    ("ramp, the person (both knees at the ramp's intact impedance)", "ramp", ["intact"]),
    ("ramp, prosthesis at the level target", "ramp", ["target"]),
    ("ramp_learnable, the person", "ramp_learnable", ["intact"]),
    ("ramp_learnable, prosthesis at the level target", "ramp_learnable", ["target"]),
    ("ramp_world_hips (the ramp before issue 21), target", "ramp_world_hips", ["target"]),
    ("fast, target", "fast", ["target"]),
]


def opensim_refs():
    """(task, --impedance flags, OpenSim run) of every task reference the tests hold."""
    refs = [
        ("fast_fixed_window", ["target"], OPENSIM / "fast_target.json"),
        ("ramp_level_start", ["target"], OPENSIM / "ramp_target.json"),
        ("ramp_world_hips", ["target"], DATA / "osim_ramp_slope_start.json"),
        ("fast", ["target"], DATA / "osim_fast_target.json"),
        ("ramp", ["target"], DATA / "osim_ramp_target.json"),
        ("ramp", ["intact"], DATA / "osim_ramp_person.json"),
    ]
    refs += [("ramp_learnable", ["target"], DATA / "osim_ramp_learnable_target.json"),
             ("ramp_learnable", ["intact"], DATA / "osim_ramp_learnable_person.json")]
    refs += [(t, [str(PM10), "--row", str(r)], DATA / f"osim_{t}_row{r}.json")
             for t in ("fast", "ramp", "ramp_learnable") for r in range(3)]
    return refs


@functools.lru_cache(maxsize=None)
def _program(backend: str = "analytic"):
    """One compiled walk for every task (the task is a traced argument): trace, clean features
    and the gait-lab measures, as `hpcjax simulate --json` computes them (on `backend`)."""
    import jax

    from hpcjax.env import rollout
    from hpcjax.report import gait as gait_report
    from hpcjax.sim import model

    w, cfg = model.load(), rollout.SimConfig(backend=backend)

    def run(task, imp):
        tr = rollout.simulate(w, cfg, task, imp, 0.0)
        g = rollout.gait_features(cfg, tr)
        return tr, g, gait_report.walk_measures(w, task, tr, g)

    return jax.jit(run)


def simulate(task: str, impedance: list, backend: str = "analytic") -> tuple[dict, np.ndarray]:
    """What `hpcjax simulate --task T --impedance ... --json --trace-csv` gives (its JSON and the
    trace CSV's columns), through one program compiled for all tasks."""
    import jax

    from hpcjax import io
    from hpcjax.report import gait as gait_report
    from hpcjax.sim import tasks

    t = tasks.get(task)
    if impedance[0] == "intact":
        imp = np.asarray(t.intact)
    else:
        imp = io.parse_impedance(impedance[0], int(impedance[2]) if len(impedance) > 2 else None)
    tr, g, walk = jax.tree.map(np.asarray, _program(backend)(t, np.asarray(imp, np.float64)))
    d = gait_report.gait_dict(g)
    d.update(gait_report.walk_dict(*walk, valid=d["valid"]))
    trace = np.column_stack([tr.t, tr.q[:, 3], tr.q[:, 2]])  # t, prosthetic (R) knee, intact (L) knee
    return d, trace


def _peaks(run: dict, slope: float):
    """The positive peaks of OpenSim's smoothed step-length curve d = L - R (left steps) and of
    -d (right steps), by the authors' rule's own smoothing and findpeaks (hpcjax.gait.features)."""
    from hpcjax.gait import features

    tr = run["traces_300Hz"]
    foot = lambda s: 0.5 * (np.sin(np.asarray(tr[f"{s}Hip_rz"]) - slope)
                            + np.sin(np.asarray(tr[f"{s}Hip_rz"]) - slope + np.asarray(tr[f"{s}Knee_rz"])))
    d = np.asarray(features.matlab_smooth(foot("L") - foot("R")))
    out = {}
    for leg, y in (("L", d), ("R", -d)):
        m = np.asarray(features.findpeaks_mask(y))
        out[leg] = y[m & (y > 0)]
    return out


def _twin(d: dict, run: dict, slope: float) -> float:
    """How far each hpcjax step length is from the nearest positive peak of OpenSim's own curve,
    the worse leg (m). Where the rule's "second positive peak" meets a flat top with a ripple
    of 0.1 mm, one simulator lists twin peaks and the other one: both then report a real peak
    of the same curve, one step apart, and this distance is what agrees."""
    peaks = _peaks(run, slope)
    return max(float(np.min(np.abs(peaks[o] - d["step_length_m"][s]))) for s, o in (("prosthetic", "R"), ("intact", "L")))


def compare(d: dict, trace: np.ndarray, run: dict, slope: float = 0.0) -> dict:
    """hpcjax's walk (simulate JSON + trace CSV) against one OpenSim run: the worst error of
    each feature kind (None where OpenSim's gait is invalid). slope: the angle the step rule
    measures the legs from (the slope on slope-frame tasks, else 0)."""
    from hpcjax.control import fsic

    out = {"hpcjax_valid": bool(d["valid"]), "opensim_valid": bool(run.get("valid", "prosthetic" in run))}
    if not (out["hpcjax_valid"] and out["opensim_valid"]):
        return out
    out["peak_deg"] = max(abs(d[s][ph]["peak_deg"] - run[s][ph]["peak_deg"]) for s in ("prosthetic", "intact") for ph in fsic.PHASES)
    out["duration"] = max(abs(d[s][ph]["duration_frac"] - run[s][ph]["duration_frac"])
                          for s in ("prosthetic", "intact") for ph in fsic.PHASES)
    legs = (("prosthetic", "R", "prosthetic_R", 4), ("intact", "L", "intact_L", 2))
    out["stance_s"] = max(abs(d["stance_time_s"][s] - run["stance_time_s"][o]) for s, o, _, _ in legs)
    out["step_m"] = max(abs(d["step_length_m"][s] - run["step_length_m"][o]) for s, o, _, _ in legs)
    out["step_twin_m"] = _twin(d, run, slope)
    out["heel_strike_s"] = max(float(np.abs(np.subtract(d["heel_strikes_s"][s], [run["transitions"][k][i]["t"],
                                                                                  run["transitions"][k][i + 4]["t"]])).max())
                               for s, _, k, i in legs)
    t = np.array(run["traces_300Hz"]["t"])
    m = t <= trace[-1, 0]
    out["knee_rms_deg"] = max(float(np.degrees(np.sqrt(np.mean((np.interp(t[m], trace[:, 0], trace[:, c])
                                                                 - np.array(run["traces_300Hz"][n])[m]) ** 2))))
                              for c, n in ((1, "RKnee_rz"), (2, "LKnee_rz")))
    walk = run.get("walk", {})
    if "pelvis_speed_along_slope_disp_mps" in walk:
        out["speed_m_s"] = abs(d["walk"]["speed_along_surface_m_s"] - walk["pelvis_speed_along_slope_disp_mps"])
        out["knee_max_deg"] = max(abs(d["walk"]["knee_max_deg"][s] - walk["knee_max_deg"][o]) for s, o, _, _ in legs)
        out["slip_m"] = max(abs(d["walk"]["slip_per_stance_m"][s] - walk["foot_contact_slip_max_m"][o]) for s, o, _, _ in legs)
    return out


# the level-ground fidelity bounds, and on the new tasks' runs speed and knee extension; slip is
# reported, not bounded (OpenSim's stick-slip under 3-5 N differs by up to 1.6 cm on some rows)
BOUNDS = {"peak_deg": 0.5, "duration": 0.01, "stance_s": 0.005, "step_m": 0.01, "heel_strike_s": 0.005,
          "knee_rms_deg": 0.5, "speed_m_s": 0.02, "knee_max_deg": 0.5}
TWIN_BOUND = 0.002  # m: a step length more than BOUNDS["step_m"] off is a twin-peak choice within this
REPORTED = ("slip_m", "step_twin_m")


def step_frame(task: str) -> float:
    from hpcjax.sim import tasks

    t = tasks.get(task)
    return float(t.slope * t.hip_frame)


def opensim() -> list:
    out = []
    for task, imp, path in opensim_refs():
        d, trace = simulate(task, imp)
        row = compare(d, trace, json.loads(path.read_text())["result"], step_frame(task))
        out.append({"task": task, "impedance": " ".join(Path(x).name if x.endswith(".csv") else x for x in imp),
                    "reference": str(path.relative_to(ROOT)), **row})
    return out


def _flexion(pattern: dict) -> dict:
    """A simulate JSON's knee_pattern (knee angles flexion negative) as this study's table has
    it, in a gait lab's sign: flexion positive."""
    from hpcjax.report.gait import KNEE_PATTERN_ANGLES

    return {k: (-v if k in KNEE_PATTERN_ANGLES and v is not None else v) for k, v in pattern.items()}


def walks() -> list:
    out = []
    for label, task, imp in WALKS:
        d, _ = simulate(task, imp)
        out.append({"label": label, "task": task, "valid": d["valid"], "walk": d["walk"],
                    "intact": _flexion(d["knee_pattern"]["intact"]), "prosthetic": _flexion(d["knee_pattern"]["prosthetic"])})
    return out


def _rel_row(rec: dict, level: dict | None) -> dict:
    from hpcjax.run import metrics
    from hpcjax.report import paper

    t = metrics.per_trial(rec)
    valid = rec["train_valid"].astype(bool)
    row = {"success_eval": human_study._prop(paper.outcome(rec, "eval")), "success_train": human_study._prop(t["converged"]),
           "resets_per_trial": float(np.mean(rec["train_reset"].sum(axis=(1, 2)))),
           "invalid_fraction": float(1.0 - valid.mean()), "invalid": metrics.invalid_counts(rec["train_invalid_reason"]),
           "scored_fraction": float(np.mean(np.isfinite(rec["train_stage_cost"]))),
           "peak_err_first_deg": float(np.nanmedian(np.abs(rec["train_peak_err_deg"][:, 0]))),
           "peak_err_last_deg": float(np.nanmedian(np.abs(rec["train_peak_err_deg"][:, -1]))),
           "duration_err_last": float(np.nanmedian(np.abs(rec["train_duration_err"][:, -1]))),
           "ste_failing_fraction": float(np.mean(rec["train_status"][..., 1] == -1))}
    if level is not None:
        row["vs_level"] = human_study._success_diff(rec, level, "eval")
    return row


def reliability(runs: Path) -> dict:
    out = {}
    for m in MODELS:
        new, old = runs / f"reliability_v2_human_{m}", runs / f"reproduce_human_{m}"
        if not (new / "ramp_cmarl" / "records.npz").is_file() or not (old / "level_cmarl").is_dir():
            continue
        level = human_study._load(old / "level_cmarl" / "records.npz")
        row = {"level": _rel_row(level, None)}
        for task, old_name in (("ramp", "ramp_world_hips"), ("fast", "fast_fixed_window")):
            rn = human_study._load(new / f"{task}_cmarl" / "records.npz")
            ro = human_study._load(old / f"{task}_cmarl" / "records.npz")
            row[task] = _rel_row(rn, level)
            row[old_name] = _rel_row(ro, level)
            row[task]["vs_old"] = human_study._success_diff(rn, ro, "eval")
        rl = human_study._load(new / "ramp_learnable_cmarl" / "records.npz")
        row["ramp_learnable"] = _rel_row(rl, level)
        row["ramp_learnable"]["vs_old"] = human_study._success_diff(rl, human_study._load(old / "ramp_cmarl" / "records.npz"), "eval")
        out[m] = row
    return out


def figure5(runs: Path, out: Path) -> list[Path]:
    """Figure 5 on the tasks of issue 21, one per human model: cmarl's training curves and
    outcomes on level ground (the full reproduction), ramp, ramp_learnable and fast."""
    from hpcjax.report import figures

    paths = []
    for m in MODELS:
        new, old = runs / f"reliability_v2_human_{m}", runs / f"reproduce_human_{m}"
        if not (new / "ramp_learnable_cmarl" / "records.npz").is_file() or not (old / "level_cmarl").is_dir():
            continue
        recs = {"level": human_study._load(old / "level_cmarl" / "records.npz")}
        recs.update({t: human_study._load(new / f"{t}_cmarl" / "records.npz") for t in ("ramp", "ramp_learnable", "fast")})
        path = out / f"figure5_tasks_human_{m}.png"
        steps = int(recs["level"]["train_valid"].shape[1])
        figures.figure_reliability(path, recs, steps, f"Figure 5 on the tasks of issue 21: cmarl, human = {m}",
                                 success_split="eval")
        paths.append(path)
    return paths


def collect(runs: Path) -> dict:
    ramp = json.loads((ROOT / "models" / "ramp_intact.json").read_text())
    keys = ("hips", "intact_impedance", "cost", "requirements", "invalid_walks", "level", "search", "constants")
    learn = json.loads((ROOT / "models" / "ramp_intact_learnable.json").read_text())
    return {"walks": walks(), "opensim": opensim(), "reliability": reliability(runs),
            "identification": {k: ramp[k] for k in keys}, "identification_learnable": {k: learn[k] for k in keys}}


# ----------------------------------------------------------------------------- render
def _f(x, fmt=".2f"):
    return "—" if x is None else format(x, fmt)


def render_walks(data: dict) -> str:
    lines = human_study._head("walk", "valid", "speed along the surface (m/s)", "slip per stance P / I (cm)",
                              "knee max P / I (deg)", "intact: flexion at contact", "stance peak (% cycle)",
                              "stance share (%)", "swing peak (% cycle)", "thigh at contact / range (deg)")
    for r in data["walks"]:
        w, i = r["walk"], r["intact"]
        lines.append(f"| {r['label']} | {'yes' if r['valid'] else 'no'} | {_f(w['speed_along_surface_m_s'])} | "
                     f"{100 * w['slip_per_stance_m']['prosthetic']:.2f} / {100 * w['slip_per_stance_m']['intact']:.2f} | "
                     f"{w['knee_max_deg']['prosthetic']:.1f} / {w['knee_max_deg']['intact']:.1f} | {_f(i['ic_deg'], '.1f')} | "
                     f"{_f(i['stance_peak_deg'], '.1f')} ({_f(i['stance_peak_pct'], '.0f')}) | {_f(i['stance_pct'], '.1f')} | "
                     f"{_f(i['swing_peak_deg'], '.1f')} ({_f(i['swing_peak_pct'], '.0f')}) | "
                     f"{_f(i['hip_ic_deg'], '.1f')} / {_f(i['hip_range_deg'], '.1f')} |")
    from hpcjax.control import fsic

    lines.append("")
    for name, key, cmd in (("ramp", "identification", "hpcjax identify-ramp"),
                           ("ramp_learnable", "identification_learnable",
                            "hpcjax identify-ramp --within-bounds --out models/ramp_intact_learnable.json")):
        idn = data[key]
        unmet = {k: round(v, 3) for k, v in idn["requirements"].items() if v > 0}
        ratio = ", ".join(f"{n} ×{v / t:.2f}" if "theta" not in n else f"{n} {v - t:+.3f} rad"
                          for n, v, t in zip(fsic.COLUMNS, idn["intact_impedance"], fsic.TARGET))
        lines.append(f"- `{name}` (`{cmd}`, {idn['search']['optimiser']}, {idn['search']['generations']} generations × "
                     f"{idn['search']['population']}): hips about the slope normal with {idn['hips']['flexion_deg']:+.2f}° "
                     f"extra flexion and swing gain {idn['hips']['gain']:.3f}; intact knee relative to the level target: "
                     f"{ratio}. Cost {idn['cost']:.3f}, invalid walks in its batch {idn['invalid_walks']}, requirements "
                     f"not met (hinge units): {unmet or 'none'}.")
    c = data["identification"]["constants"]
    lines += ["", f"Tolerances of the identification: speed ≥ {c['speed']} m/s, slip ≤ {100 * c['slip_m']:.1f} cm, "
              f"knees ≤ {c['knee_max_deg']}°, flexion at contact and stance peak ≥ level + {c['knee_margin_deg']}°, "
              f"stance share level + {c['stance_shift']} ± {c['stance_tol']} points, swing peak level ± "
              f"{c['swing_tol_deg']}°; `--within-bounds`: starts inside {c['start_margin']} × the failure bounds. "
              "Made by `python -m hpcjax.report.task_study`."]
    return "\n".join(lines) + "\n"


def render_opensim(data: dict) -> str:
    keys = list(BOUNDS) + list(REPORTED)
    heads = [f"{k} (≤ {BOUNDS[k]})" if k in BOUNDS else k for k in keys]
    lines = human_study._head("task", "--impedance", "valid hpcjax / OpenSim", *heads)
    for r in data["opensim"]:
        cells = [("—" if r.get(k) is None else f"**{r[k]:.4f}**" if k in BOUNDS and r[k] > BOUNDS[k] else f"{r[k]:.4f}")
                 for k in keys]
        lines.append(f"| `{r['task']}` | {r['impedance']} | {'yes' if r['hpcjax_valid'] else 'no'} / "
                     f"{'yes' if r['opensim_valid'] else 'no'} | " + " | ".join(cells) + " |")
    lines += ["", f"Bold: past its bound. step_twin_m: the distance from hpcjax's step length to the nearest peak of "
              f"OpenSim's own step curve (≤ {TWIN_BOUND} m where step_m is past its bound: the rule picked a twin peak "
              "of a flat top, one step apart from the other simulator's pick); slip_m: reported, not bounded."]
    return "\n".join(lines) + "\n"


def render_reliability(data: dict) -> str:
    lines = human_study._head("task", "human", "success (evaluation pass)", "Δ vs level", "Δ vs the old task",
                              "converged in training", "phase resets per trial", "invalid training evaluations")
    for task in ("level", "ramp", "ramp_learnable", "ramp_world_hips", "fast", "fast_fixed_window"):
        for i, (m, rows) in enumerate(data["reliability"].items()):
            r = rows[task]
            lines.append(f"| {task if i == 0 else ''} | {m} | {human_study._rate(r['success_eval'])} | "
                         f"{human_study._delta(r['vs_level']) if 'vs_level' in r else '—'} | "
                         f"{human_study._delta(r['vs_old']) if 'vs_old' in r else '—'} | "
                         f"{human_study._rate(r['success_train'])} | {r['resets_per_trial']:.1f} | "
                         f"{r['invalid_fraction']:.3f} |")
    return "\n".join(lines) + "\n"


def render_findings(data: dict) -> str:
    """The reliability study's reading, its numbers from the data."""
    rel = data["reliability"]
    if "none" not in rel:
        return "(no reliability runs)\n"
    n, a = rel["none"], rel.get("authors")
    refs = json.loads((ROOT / "models" / "task_references.json").read_text())["tasks"]
    miss = {t: 0.75 - refs[t]["person_step_m"] for t in ("ramp", "ramp_learnable")}  # level's lambda_o, before issue 33
    f, ff, r, rl = n["fast"], n["fast_fixed_window"], n["ramp"], n["ramp_learnable"]
    d = f["vs_old"]["diff"]
    lines = [
        f"- **fast, human = none: the trend holds.** Read over its own cycles the fast task converges in "
        f"training in {f['success_train']['rate']:.2f} of trials with {f['resets_per_trial']:.1f} phase resets per "
        f"trial (fixed window: {ff['success_train']['rate']:.2f}, {ff['resets_per_trial']:.1f}); its evaluation-pass "
        f"success {f['success_eval']['rate']:.2f} is {-f['vs_level']['diff']['mean']:.2f} below level's, and "
        f"Δ {d['mean']:+.3f} [{d['ci95'][0]:.3f}, {d['ci95'][1]:.3f}] against the fixed window.",
        f"- **ramp: the trend does not hold, by construction.** {r['success_train']['k']} of "
        f"{r['success_train']['n']} trials converge on `ramp` and {rl['success_train']['k']} of "
        f"{rl['success_train']['n']} on `ramp_learnable` under human = none. These runs used level ground's "
        f"λ_o = 0.75 m on every task (`reference_step = \"level\"`), and the ramp's person walk steps "
        f"{1e3 * miss['ramp']:.0f} mm short of it (`ramp_learnable` {1e3 * miss['ramp_learnable']:.0f} mm), past the "
        f"{1e3 * STEP_BAND:.0f} mm band of the authors' in-band rule: no phase can be in the band on any ramp walk, "
        f"so success was impossible before learning started (the learnability table of issue 33). On top of that, from "
        f"the level set the STE phase of `ramp` fails in {r['ste_failing_fraction']:.3f} of all steps: every step "
        f"is reset ({r['resets_per_trial']:.1f} phase resets per trial) and {r['scored_fraction']:.3f} of the steps "
        f"score a stage cost.",
        f"- On `ramp_learnable` the starts are inside the bounds and learning acts: the median phase-peak error "
        f"goes from {rl['peak_err_first_deg']:.2f}° at the first step to {rl['peak_err_last_deg']:.2f}° at the last "
        f"(median duration error {rl['duration_err_last']:.3f}), but under level's λ_o no phase counts as in the band.",
    ]
    if a:
        lines.append(f"- Under the acting human (`authors`) fast converges in {a['fast']['success_train']['rate']:.2f} and "
                     f"succeeds in {a['fast']['success_eval']['rate']:.2f} (fixed window: "
                     f"{a['fast_fixed_window']['success_train']['rate']:.2f}, {a['fast_fixed_window']['success_eval']['rate']:.2f}); "
                     f"the ramps stay at {a['ramp']['success_train']['k']} and {a['ramp_learnable']['success_train']['k']} "
                     "converged trials.")
    return "\n".join(lines) + "\n"


def render(data: dict) -> dict:
    return {"walks": render_walks(data), "opensim": render_opensim(data), "reliability": render_reliability(data),
            "findings": render_findings(data)}


def main(argv=None) -> int:
    import hpcjax

    hpcjax.configure()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", default="runs")
    p.add_argument("--out", default="docs/results")
    p.add_argument("--docs", default=".", help=readme.DOCS_HELP)
    p.add_argument("--figures", default="docs", help="folder of the Figure 5 PNGs")
    a = p.parse_args(argv)
    data = json.loads(json.dumps(collect(Path(a.runs))))
    readme.write_study(Path(a.out), "task", data, render(data), a.docs)
    for path in figure5(Path(a.runs), Path(a.figures)):
        print(f"wrote {path}")
    for md in render(data).values():
        print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
