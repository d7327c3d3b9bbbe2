"""Issue 33: a task brings its own reference step, its own starting set (the authors'
GenerateInitialImpedance.m rule) and a check that a study on it can be learned."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hpcjax import data, io
from hpcjax.env import starts
from hpcjax.run import spec as specs
from hpcjax.sim import tasks
from hpcjax.train import trial
from hpcjax.train.config import TrialConfig, task_learn

ROOT = data.DATA.parent
TASKS = ("level", "fast", "ramp", "ramp_learnable")


# ----------------------------------------------------------------------------- the rule


def test_screening_rule_keeps_what_the_authors_keep():
    """l.52-53: valid; every |dP| <= 3*3.14/180 rad (kept at equality); every |dD| <= 0.06; mean
    |dP| > 0.02 rad (strictly)."""
    lim = np.degrees(starts.PEAK_MAX_RAD)
    mean_ok = np.degrees(0.021)
    rows = {
        "kept": (True, [lim, mean_ok, mean_ok, mean_ok], [0.06, 0, 0, 0]),
        "peak past 3 deg": (True, [lim * 1.0001, mean_ok, mean_ok, mean_ok], [0, 0, 0, 0]),
        "duration past 0.06": (True, [lim, mean_ok, mean_ok, mean_ok], [0.0601, 0, 0, 0]),
        "too close": (True, [np.degrees(0.02)] * 4, [0, 0, 0, 0]),
        "invalid": (False, [lim, mean_ok, mean_ok, mean_ok], [0, 0, 0, 0]),
        "negative errors count by magnitude": (True, [-lim, -mean_ok, mean_ok, -mean_ok], [-0.06, 0, 0, 0]),
    }
    got = starts.passes([r[0] for r in rows.values()], [r[1] for r in rows.values()], [r[2] for r in rows.values()])
    assert dict(zip(rows, got.tolist())) == {"kept": True, "peak past 3 deg": False, "duration past 0.06": False,
                                             "too close": False, "invalid": False,
                                             "negative errors count by magnitude": True}
    assert starts.PEAK_MAX_RAD == 3 * 3.14 / 180  # the authors' 3.14, not pi


def test_candidates_are_the_authors_perturbation_and_reproducible():
    c = np.asarray(tasks.get("level").intact)
    a = starts.draw(c, np.random.Generator(np.random.MT19937(10)), 500)
    b = starts.draw(c, np.random.Generator(np.random.MT19937(10)), 500)
    np.testing.assert_array_equal(a, b)
    rel = a / c - 1.0
    assert np.all(np.abs(rel) <= 0.1) and np.abs(rel).max() > 0.099  # +-10 % per entry, theta_e included
    assert not np.array_equal(a, starts.draw(c, np.random.Generator(np.random.MT19937(11)), 500))


def test_distance_is_in_action_bounds():
    bounds = np.asarray(TrialConfig().learn.action_bounds)
    centre = np.asarray(tasks.get("level").intact)
    start = centre.copy()
    start[2] += 3 * bounds[0, 2]  # STF theta_e three bounds away
    assert starts.distance(start[None], centre, bounds)[0] == pytest.approx(3.0)


# ----------------------------------------------------------------------------- lambda_o


def test_level_keeps_its_reference_step_bit_for_bit():
    level = TrialConfig().replace(task=tasks.get("level"))
    assert tasks.get("level").ref_offset == 0.0
    assert task_learn(level).lam_ref == 0.75 and task_learn(level.replace(reference_step="level")).lam_ref == 0.75


def test_each_task_brings_its_reference_step_and_the_switch_restores_level_s():
    refs = json.loads(tasks.REFERENCES_PATH.read_text())["tasks"]
    for name in ("fast", "ramp", "ramp_learnable"):
        cfg = TrialConfig().replace(task=tasks.get(name))
        assert task_learn(cfg).lam_ref == pytest.approx(refs[name]["lam_ref_m"], abs=1e-12)
        assert task_learn(cfg.replace(reference_step="level")) is cfg.learn  # the old runs' config, untouched
    # the ramp's person walk is 13 cm short of level's lambda_o: in the band only under its own
    ramp = TrialConfig().replace(task=tasks.get("ramp"))
    lam_i = refs["ramp"]["person_step_m"]
    status = np.ones(4, np.int32)
    assert np.all(np.asarray(trial.band_status(ramp, status, lam_i)) == 1)
    assert np.all(np.asarray(trial.band_status(ramp.replace(reference_step="level"), status, lam_i)) == 0)


def test_reference_file_damage_is_named(tmp_path):
    bad = tmp_path / "task_references.json"
    sym = '"symmetric": {"rule": "the intact impedance"}'
    for text, words in (("{", "cannot read"), ('{"tasks": {"ramp": {"ref_offset_m": 0.1}}}', "cannot read"),
                        ('{"tasks": {"ramp": {"ref_offset_m": NaN, "symmetric_impedance": %s, %s}}}' % ([1.0] * 12, sym),
                         "ref_offset_m"),
                        ('{"tasks": {"ramp": {"ref_offset_m": 0.1, "symmetric_impedance": [1, 2], %s}}}' % sym, "12 finite")):
        bad.write_text(text)
        with pytest.raises(ValueError, match=words):
            tasks._references(bad)
    with pytest.raises(ValueError, match="missing"):
        tasks._references(tmp_path / "none.json")


# ----------------------------------------------------------------------------- sets and studies


def test_reliability_protocols_give_each_study_its_set():
    paper = specs.for_protocol(ROOT / "experiments" / "reliability_paper.toml")
    names = {g.task: paper.impedances[g.starts].name for g in paper.groups}
    assert names == {"level": "../data/starts/level_pm10.csv", "fast": "data/starts/fast_pm10.csv",
                     "ramp": "data/starts/ramp_pm10.csv", "ramp_learnable": "data/starts/ramp_learnable_pm10.csv"}
    for g in paper.groups:
        t = paper.trials(g)
        own = io.read_impedance_csv(paper.impedances[g.starts].file)[:10]
        np.testing.assert_array_equal(t.inits, np.tile(own, (16, 1)))
    transfer = specs.for_protocol(ROOT / "experiments" / "reliability_transfer.toml")
    old = specs.for_protocol(ROOT / "experiments" / "reliability.toml")  # no starts key: as before issue 33
    for s in (transfer, old):
        assert {g.starts for g in s.groups} == {0} and s.impedances[0].file == data.PM10


def test_unknown_starts_is_refused(tmp_path):
    text = (ROOT / "experiments" / "reliability_paper.toml").read_text().replace('starts = "task"', 'starts = "own"')
    text = text.replace("../data/starts", str(data.STARTS))
    bad = tmp_path / "p.toml"
    bad.write_text(text)
    with pytest.raises(ValueError, match=r"\[reliability\]\.starts 'own'"):
        specs.for_protocol(bad)


def test_a_task_without_its_set_is_named(tmp_path):
    text = (ROOT / "experiments" / "reliability_paper.toml").read_text().replace(
        'tasks = ["fast", "ramp", "ramp_learnable"]', 'tasks = ["fast", "ramp_world_hips"]')
    text = text.replace("../data/starts", str(data.STARTS))
    bad = tmp_path / "p.toml"
    bad.write_text(text)
    with pytest.raises(ValueError, match=r"ramp_world_hips.*missing \(make it: hpcjax task-setup --tasks ramp_world_hips\)"):
        specs.for_protocol(bad)


def test_starting_sets_are_the_rule_s_from_their_seed():
    """The first starts of a regenerated set are the shipped set's (draw order, not batch size,
    decides), and every shipped set passes its screening rule on its task."""
    for name in ("level", "ramp"):
        task = tasks.get(name)
        shipped = io.read_impedance_csv(data.starts_file(name))
        meta = json.loads(data.starts_file(name).with_suffix(".json").read_text())
        assert meta["seed"] == starts.SEED and len(shipped) == meta["samples"] == 30
        table, _ = starts.generate(task, tasks.symmetric_impedance(name), samples=3, seed=meta["seed"], batch=16)
        np.testing.assert_array_equal(table, shipped[:3])
        assert starts.screen(task, shipped)["passes"].all()


@pytest.mark.slow
def test_learnability_table_is_generated():
    """docs/results/task_learnability.json is what the check gives now, and the four tasks pass."""
    from hpcjax.report import learnability

    shipped = json.loads((learnability.RESULTS / "task_learnability.json").read_text())
    now = learnability.collect()
    assert [(r["study"], r["task"], r["starts"], r["learnable"], r["reasons"]) for r in now] == \
           [(r["study"], r["task"], r["starts"], r["learnable"], r["reasons"]) for r in shipped]
    for a, b in zip(now, shipped):
        for k in ("lam_ref_m", "symmetric_step_m", "distance_max", "max_peak_err_deg"):
            assert a[k] == pytest.approx(b[k], abs=1e-9), (a["task"], k)
    paper = {r["task"]: r["learnable"] for r in now if r["study"] == "paper's study"}
    assert paper == {t: True for t in TASKS}
    assert (learnability.RESULTS / "task_learnability.md").read_text() == learnability.render(shipped)


@pytest.mark.slow
def test_reference_steps_and_symmetric_impedances_hold():
    """models/task_references.json: each task's person step recomputed, and its symmetric
    impedance walks with every phase inside the margin."""
    refs = json.loads(tasks.REFERENCES_PATH.read_text())["tasks"]
    steps = starts.person_steps([tasks.get(n) for n in TASKS])
    for n, s in zip(TASKS, steps):
        assert s == pytest.approx(refs[n]["person_step_m"], abs=1e-9)
        assert refs[n]["ref_offset_m"] == pytest.approx(s - steps[0], abs=1e-9)
        g = starts.walk(tasks.get(n), tasks.symmetric_impedance(n)[None])
        assert starts.in_band(g, starts.BAND_MARGIN)[0], n


@pytest.mark.slow
def test_learnability_command_exit_codes():
    ok = subprocess.run([sys.executable, "-m", "hpcjax", "learnability", "--task", "ramp", "--rows", "0:2"],
                        capture_output=True, text=True, cwd=ROOT)
    assert ok.returncode == 0 and ok.stdout.strip().endswith("passes"), ok.stdout + ok.stderr
    bad = subprocess.run([sys.executable, "-m", "hpcjax", "learnability", "--task", "ramp", "--rows", "0:2",
                          "--starts", str(data.PM10)], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 1 and "past the failure bounds" in bad.stdout, bad.stdout + bad.stderr


BEFORE = ROOT / "tests" / "data" / "records_before_issue33_ramp_learnable.npz"
# made by the code before issue 33 (commit 6e2ebee) with the command below, records.npz kept
BEFORE_COMMAND = ["train", "--algo", "cmarl", "--task", "ramp_learnable", "--seeds", "2", "--impedances",
                  "data/reference/initial_impedances_pm10.csv", "--rows", "0:2", "--steps", "6", "--chunk", "3",
                  "--eval-steps", "0", "--quiet", "--backend", "analytic"]  # the simulator it ran on


@pytest.mark.slow
def test_an_old_run_reruns_under_the_switch(tmp_path):
    """A run made before issue 33 on a task other than level, rerun with reference_step =
    "level" on the simulator it ran on (the closed form), gives every decision of it again
    (statuses, flags, counts bit for bit) and every value to rounding (1e-12 of its size: since
    issue 36 `hpcjax train` takes the task as an argument of its programs, as reproductions do,
    where the old run had it compiled in); under the default (the task's own lambda_o) its
    decisions change."""
    old = np.load(BEFORE)
    for ref, same in (("level", True), ("task", False)):
        out = tmp_path / ref
        r = subprocess.run([sys.executable, "-m", "hpcjax", *BEFORE_COMMAND, "--out", str(out),
                            "--set", f"reference_step={ref}"], capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 0, r.stderr[-2000:]
        new = np.load(out / "records.npz")
        assert set(new.files) == set(old.files)
        exact = [k for k in old.files if old[k].dtype.kind not in "fc"]
        decisions = all(np.array_equal(old[k], new[k]) for k in exact)
        assert decisions == same, (ref, [k for k in exact if not np.array_equal(old[k], new[k])])
        if same:
            for k in old.files:
                if k not in exact:
                    a, b = old[k], new[k]
                    assert np.array_equal(np.isfinite(a), np.isfinite(b)), k
                    fin = np.isfinite(a)
                    scale = np.abs(a[fin]).max() if fin.any() else 0.0
                    assert np.all(np.abs(a[fin] - b[fin]) <= 1e-12 * scale), k


def test_reliability_study_pages_are_its_json_rendered():
    """docs/results/reliability_{table,findings}.md are what the study's JSON renders to (the JSON
    written by python -m hpcjax.report.reliability_study from the run folders)."""
    from hpcjax.report import reliability_study

    results = ROOT / "docs" / "results"
    d = json.loads((results / "reliability_study.json").read_text())
    for name, md in reliability_study.blocks(d).items():
        assert (results / f"reliability_{name}.md").read_text() == md, name
    paper = d["studies"]["none"]["paper"]
    assert set(paper) == set(TASKS) and all(paper[t]["success_eval"]["n"] == 160 for t in TASKS)
    assert all(paper[t]["learnable"] for t in TASKS[1:])
