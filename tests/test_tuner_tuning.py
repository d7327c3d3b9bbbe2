"""Issue 35's tuning sweep: the shipped table is generated from the shipped JSON, the judged
study's configs ship exactly the settings the sweep chose, and the rule picks what it says."""
import json
from pathlib import Path

import pytest

from hpcjax.report import tuner_study, tuner_tuning

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


def _shipped():
    return json.loads((RESULTS / "tuner_tuning_study.json").read_text())


def test_shipped_table_is_generated_from_the_shipped_json():
    data = _shipped()
    for name, md in tuner_tuning.render(data).items():
        assert (RESULTS / f"tuner_tuning_{name}.md").read_text() == md, name
    assert set(data["tuners"]) == set(tuner_tuning.TUNERS) == set(tuner_study.TUNERS)
    for t, budgets in data["tuners"].items():
        assert set(budgets) == {"50", "300"}
        for b, d in budgets.items():
            assert len(d["candidates"]) >= 3, (t, b)  # a sweep, not a single setting
            for c in d["candidates"]:
                assert {h: c["kept_success"][h]["n"] for h in tuner_tuning.HUMANS} == {"none": 40, "person": 40}
            assert d["chosen"] == tuner_tuning.choose(d["candidates"])


@pytest.mark.parametrize("name, budget", [("tuners_humans_50", 50), ("tuners_humans_300", 300),
                                          ("tuners_humans_pm20_50", 50)])
def test_the_judged_study_ships_the_chosen_settings(name, budget):
    """experiments/tuners_humans*_<budget>.toml sets every tuner's chosen setting, judges on rows
    0-9 (the sweep tuned on 10-19) under the three humans."""
    from hpcjax import configure
    from hpcjax.run import spec as specs

    configure()
    chosen = _shipped()["tuners"]
    spec = specs.for_sweep(ROOT / "experiments" / f"{name}.toml")
    assert Path(spec.impedances[0].file).name == f"initial_impedances_{'pm20' if 'pm20' in name else 'pm10'}.csv"
    assert spec.steps == budget and set(spec.algos) == set(tuner_study.ALGOS)
    assert {spec.cfg_for(g).human for g in spec.groups} == set(tuner_study.HUMANS)
    assert sorted(set(spec.impedances[0].rows)) == list(range(10)) and len(spec.seeds) == 16
    for g in spec.groups:
        learn = spec.cfg_for(g).learn
        for t in tuner_study.TUNERS:
            for key, value in chosen[t][str(budget)]["chosen"].items():
                assert getattr(learn, key.split(".")[1]) == pytest.approx(value), (g.id, t, key)
    tune = specs.for_sweep(tuner_tuning.sweep_file("oneplusone", budget))
    assert sorted(set(tune.impedances[0].rows)) == list(range(10, 20))


def test_the_rule_takes_the_most_successful_then_the_safer_then_the_smaller_step():
    def cand(step, k, unsafe):
        return {"setting": {"learn.es_sigma": step}, "pooled": {"rate": k / 80}, "unsafe_walks": unsafe}

    assert tuner_tuning.choose([cand(1.0, 60, 1.0), cand(0.5, 70, 3.0), cand(2.0, 65, 0.0)]) == {"learn.es_sigma": 0.5}
    assert tuner_tuning.choose([cand(1.0, 70, 1.0), cand(0.5, 70, 3.0)]) == {"learn.es_sigma": 1.0}
    assert tuner_tuning.choose([cand(1.0, 70, 1.0), cand(0.5, 70, 1.0)]) == {"learn.es_sigma": 0.5}


def test_a_choice_at_the_grid_edge_is_named():
    cands = [{"setting": {"learn.bo_radius": r, "learn.bo_lengthscale": l}} for r in (0.25, 0.5, 1.0) for l in (1.0, 2.0)]
    assert tuner_tuning.edges(cands, {"learn.bo_radius": 0.25, "learn.bo_lengthscale": 1.0}) == ["learn.bo_radius"]
    assert tuner_tuning.edges(cands, {"learn.bo_radius": 0.5, "learn.bo_lengthscale": 2.0}) == []  # two values: no edge
