"""Issue 23's comparison report: its shipped JSON renders to the shipped tables (their copies in
the docs: tests/test_docs.py), and its statistics on records built to a known answer."""
import json
from pathlib import Path

import numpy as np

from hpcjax.report import tuner_study

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


def test_shipped_tables_are_generated_from_the_shipped_json():
    data = json.loads((RESULTS / "tuner_study.json").read_text())
    for name, md in tuner_study.render(data).items():
        assert (RESULTS / f"tuner_{name}.md").read_text() == md, name
    assert set(data["studies"]) == set(tuner_study.STUDIES)
    assert set(data["recommendation"]) == set(tuner_study.HUMANS)  # the answer per human
    assert {s["human"] for s in data["studies"].values()} == set(tuner_study.HUMANS)
    for key, s in data["studies"].items():
        assert set(s["budgets"]) == set(map(str, tuner_study.STUDIES[key][4]))
        for b in s["budgets"]:
            rows = s["budgets"][b]["rows"]
            assert set(rows) == set(tuner_study.ALGOS)
            assert all(r["trials"] == 160 and r["kept_success"]["n"] == 160 for r in rows.values())
    assert (ROOT / "docs" / "figure_tuners.png").stat().st_size > 20_000


def _records(success_eval, success_kept, unsafe, steps=20):
    """Records of len(success_eval) trials (seeds 0.., row 0) with the given outcomes."""
    n = len(success_eval)
    st = np.ones((n, steps, 4), np.int32)
    for i, u in enumerate(unsafe):
        st[i, :u, 0] = -1
    band = lambda ok, t: np.repeat(np.asarray(ok, bool)[:, None, None], t, 1).repeat(4, 2)
    rec = {"seeds": np.arange(n), "rows": np.zeros(n, int)}
    for split, t in (("train", steps), ("eval", 10), ("kept", 10)):
        ok = {"train": np.zeros(n), "eval": success_eval, "kept": success_kept}[split]
        rec.update({f"{split}_status": st[:, :t] if split == "train" else np.ones((n, t, 4), np.int32),
                    f"{split}_valid": np.ones((n, t), bool), f"{split}_active": np.ones((n, t), bool),
                    f"{split}_band": band(ok, t), f"{split}_reset": np.zeros((n, t, 4), bool),
                    f"{split}_score_cost": np.ones((n, t, 4)), f"{split}_peak_err_deg": np.zeros((n, t, 4)),
                    f"{split}_stance_si": np.zeros((n, t)), f"{split}_step_si": np.zeros((n, t))})
    return rec


def test_rows_and_paired_differences_on_a_known_case():
    ref = _records([1, 1, 0, 0, 1, 0, 1, 0], [1, 0, 0, 0, 1, 0, 0, 0], [0] * 8)
    other = _records([1, 1, 1, 1, 1, 1, 1, 0], [1, 1, 1, 1, 1, 1, 1, 1], [2, 0, 0, 0, 0, 0, 0, 2])
    r = tuner_study.row(other, 20)
    assert (r["eval_success"]["k"], r["kept_success"]["k"], r["converged"]["k"]) == (7, 8, 0)
    assert r["kept_success"]["ci95"][1] == 1.0 and r["kept_success"]["ci95"][0] < 1.0  # Clopper-Pearson
    assert r["unsafe_walks"]["mean"] == 0.5 and r["walks_to_convergence_median"] is None
    p = tuner_study.paired(ref, other, 20)
    assert p["pairs"] == 8
    assert p["kept_success"]["diff"]["mean"] == 6 / 8 and p["kept_success"]["discordant"] == [6, 0]
    assert p["eval_success"]["diff"]["mean"] == 3 / 8
    assert p["unsafe_walks"]["diff"]["mean"] == 0.5
    assert p["walks_to_band"]["diff"]["mean"] is not None and p["walks_to_band"]["censored_at"] == 21
    lo, hi = p["kept_success"]["diff"]["ci95"]
    assert lo <= 0.75 <= hi


def test_the_recommendation_is_read_from_the_numbers():
    def study(rates):
        rows = {a: {"kept_success": {"k": k, "n": 10}, "unsafe_walks": {"mean": u}} for a, (k, u) in rates.items()}
        return {"budgets": {"50": {"rows": rows}, "300": {"rows": rows}}}

    nothing = study({a: (0, 10.0) for a in tuner_study.ALGOS})  # no method kept anything: left out

    rates = {a: (1, 0.0) for a in tuner_study.ALGOS}
    rates["cmarl"] = (9, 5.0)  # the most successful, with the most unsafe walks
    rates["cmaes"] = (8, 1.0)  # not clearly worse, safer: the pick
    rates["random"] = (2, 0.0)  # the safest, but clearly less successful
    other = {a: (1, 0.0) for a in tuner_study.ALGOS}
    other["random"] = (10, 0.0)  # under another human another answer
    studies = {"a": study(rates), "b": study(rates), "c": nothing, "d": {**study(other), "human": "none"}}
    for k in "abc":
        studies[k]["human"] = "person"
    recs = tuner_study.recommend({"studies": studies})
    assert set(recs) == {"person", "none"} and recs["none"]["50"]["best"] == "random"
    assert recs["none"]["50"]["studies"] == ["d"] and recs["none"]["50"]["best_tuner"] == "random"
    rec = recs["person"]
    for b in ("50", "300"):
        assert rec[b]["left_out"] == ["c"] and rec[b]["pooled"]["cmaes"]["unsafe_walks"] == 1.0
        assert rec[b]["most_successful"] == "cmarl" and rec[b]["best"] == "cmaes"
        assert set(rec[b]["not_clearly_worse"]) == {"cmarl", "cmaes"} and rec[b]["best_tuner"] == "cmaes"
    md = tuner_study.render_recommendation({"recommendation": recs})
    assert "50 walks, human = person: use cmaes.**" in md and "16 of 20" in md and "cmarl (0.90" in md
    assert "50 walks, human = none: use random.**" in md and "Under the person model" in md
