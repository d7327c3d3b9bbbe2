"""Fidelity of the walker against the OpenSim 4.6 re-run and the authors' own traces."""
import numpy as np
import pytest

import reference as ref
from hpcjax.control import fsic

RUNS = ref.opensim_runs()


@pytest.fixture(scope="module")
def opensim_batch(simulate_batch):
    imps = np.array([r["impedance_vector"] for _, r in RUNS])
    return simulate_batch(imps)


def _mine(g, i):
    peaks = np.degrees(np.stack([g.prosthetic.peak[i], g.intact.peak[i]]))
    durs = np.stack([g.prosthetic.duration[i], g.intact.duration[i]])
    return peaks, durs


@pytest.mark.parametrize("i", range(len(RUNS)), ids=[lab for lab, _ in RUNS])
def test_features_match_opensim(opensim_batch, i):
    tr, g = opensim_batch
    label, run = RUNS[i]
    assert g.valid[i], label
    peaks, durs = _mine(g, i)
    ref_peaks, ref_durs = ref.features_of(run)
    assert np.abs(peaks - ref_peaks).max() < 0.5, (label, peaks - ref_peaks)
    # durations are multiples of one 300 Hz sample (1/300 of the cycle); 1e-9 absorbs rounding
    assert np.abs(durs - ref_durs).max() <= 0.01 + 1e-9, (label, durs - ref_durs)
    hs = np.array([g.prosthetic.transitions[i][[0, 4]], g.intact.transitions[i][[0, 4]]])
    ref_hs = np.array([run["walk"]["heel_strikes_R"], run["walk"]["heel_strikes_L"]])
    assert np.abs(hs - ref_hs).max() <= 0.005 + 1e-9, (label, hs, ref_hs)
    step = np.array([g.prosthetic.step[i], g.intact.step[i]])
    ref_step = np.array([run["step_length_m"]["R"], run["step_length_m"]["L"]])
    assert np.abs(step - ref_step).max() < 0.01, (label, step, ref_step)
    t = np.array(run["traces_300Hz"]["t"])
    m = t <= tr.t[i][-1]
    knee = np.interp(t[m], tr.t[i], tr.q[i, :, 3])
    rms = np.degrees(np.sqrt(np.mean((knee - np.array(run["traces_300Hz"]["RKnee_rz"])[m]) ** 2)))
    assert rms < 0.5, (label, rms)


def test_matches_authors_traces(simulate_batch):
    tr, _ = simulate_batch(ref.profile_impedances())
    t, traces = ref.profile_traces()
    m = t <= tr.t[0][-1]
    for i in range(traces.shape[1]):
        knee = np.interp(t[m], tr.t[i], tr.q[i, :, 3])
        rms = np.degrees(np.sqrt(np.mean((knee - traces[m, i]) ** 2)))
        assert rms < 1.5, (i, rms)


def _feature_table(g, i):
    out = {}
    for k, ph in enumerate(fsic.PHASES):
        out[f"diff_{ph}_peak_deg"] = g.peak_err_deg[i, k]
        out[f"diff_{ph}_duration"] = g.duration_err[i, k]
        out[f"pros_{ph}_peak_deg"] = np.degrees(g.prosthetic.peak[i, k])
        out[f"pros_{ph}_duration"] = g.prosthetic.duration[i, k]
    return out


def test_sensitivity_signs(simulate_batch):
    """Every OpenSim sensitivity above 1 deg (0.01 for durations) per unit relative change has
    the same sign here. Durations move in whole 300 Hz samples; a sensitivity whose OpenSim
    deltas are both at most one sample is resolution noise and is reported, not asserted."""
    s = ref.sensitivity()
    frac = s["meta"]["frac"]
    base = np.array(s["base"]["impedance_vector"])
    imps = []
    for j in range(12):
        for sgn in (1, -1):
            x = base.copy()
            x[j] *= 1 + sgn * frac
            imps.append(x)
    _, g = simulate_batch(np.array(imps))
    assert g.valid.all()
    checked, wrong, resolution = 0, [], []
    sample = (1.0 / 300.0) / 0.9  # one sample, over a cycle of at least 0.9 s
    for j, p in enumerate(fsic.COLUMNS):
        plus, minus = _feature_table(g, 2 * j), _feature_table(g, 2 * j + 1)
        for name, d in s["sensitivity"][p].items():
            if name.startswith("cost"):
                continue
            thr = 0.01 if "duration" in name else 1.0
            if abs(d["d_per_unit_rel"]) <= thr:
                continue
            mine = (plus[name] - minus[name]) / (2 * frac)
            if np.sign(mine) == np.sign(d["d_per_unit_rel"]):
                checked += 1
            elif "duration" in name and max(abs(d["delta_plus"]), abs(d["delta_minus"])) <= sample:
                resolution.append((p, name))
            else:
                wrong.append((p, name, d["d_per_unit_rel"], mine))
    assert not wrong, wrong
    assert checked >= 120 and len(resolution) <= 2, (checked, resolution)


# ---------------------------------------------------------------- the reliability tasks
from pathlib import Path  # noqa: E402

from hpcjax.report import task_study  # noqa: E402

TASK_REFS = task_study.opensim_refs()


@pytest.mark.parametrize("task,impedance,path", TASK_REFS, ids=[p.stem for _, _, p in TASK_REFS])
def test_task_features_match_opensim(task, impedance, path):
    """`hpcjax simulate --task T --impedance I --json` against OpenSim on the same task:
    peaks 0.5 deg, durations 0.01, stance 5 ms, steps 1 cm, heel strikes 5 ms, knee RMS 0.5 deg;
    on the runs of the new task options also speed 0.02 m/s and knee extension 0.5 deg."""
    check_task_against_opensim(task, impedance, path)


def check_task_against_opensim(task, impedance, path, backend="analytic"):
    import json

    run = json.loads(path.read_text())["result"]
    d, trace = task_study.simulate(task, impedance, backend)
    assert d["valid"] and d["invalid_reason"] == "valid", d["invalid_reason"]
    err = task_study.compare(d, trace, run, task_study.step_frame(task))
    assert err["opensim_valid"], (path.name, "OpenSim's walk is invalid")
    for k, bound in task_study.BOUNDS.items():
        if k == "step_m" and err[k] > bound:  # the rule's twin-peak choice: a real peak of OpenSim's curve
            assert err["step_twin_m"] <= task_study.TWIN_BOUND, (path.name, err)
        elif k in err:
            assert err[k] <= bound + 1e-9, (path.name, k, err[k], bound)
    assert "knee_rms_deg" in err and ("speed_m_s" in err or "osim_" not in path.name or "slope_start" in path.name)
