"""The results of issue 20 are generated: docs/results/human_*.md are render() of
docs/results/human_study.json (which `python -m hpcjax.report.human_study` writes from the run
folders) and of models/human_authors.json; tests/test_docs.py holds the pages' copies equal to
those files. The statistics on hand cases."""
import json
from pathlib import Path

import numpy as np
import pytest

from hpcjax.run import metrics
from hpcjax.report import human_study

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


@pytest.fixture(scope="module")
def data():
    return json.loads((RESULTS / "human_study.json").read_text())


def test_markdown_files_are_the_json_rendered(data):
    blocks = human_study.blocks(data)
    assert set(blocks) == set(human_study.render(data)) | {"pretrain"}
    for name, md in blocks.items():
        assert (RESULTS / f"human_{name}.md").read_text() == md, name
    pre = json.loads((ROOT / "models" / "human_authors.json").read_text())
    assert blocks["pretrain"] == human_study.render_pretrain(pre)


def test_main_writes_the_study_and_fills_its_blocks_wherever_they_live(tmp_path, monkeypatch, data):
    """The writer follows a block into a docs page, and refuses a checkout that holds none."""
    from hpcjax.report import readme

    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text("# r\n")
    blocks = human_study.blocks(data)
    page = "".join(readme.block(f"{tmp_path.as_posix()}/out/human_{n}.md", "stale\n") + "\n" for n in blocks)
    (tmp_path / "docs" / "study.md").write_text(page)
    monkeypatch.setattr(human_study, "collect", lambda runs: data)
    assert human_study.main(["--out", str(tmp_path / "out"), "--docs", str(tmp_path)]) == 0
    text = (tmp_path / "docs" / "study.md").read_text()
    for n, md in blocks.items():
        assert readme.read_block(text, f"{tmp_path.as_posix()}/out/human_{n}.md") == md, n
        assert (tmp_path / "out" / f"human_{n}.md").read_text() == md
    (tmp_path / "docs" / "study.md").write_text("no blocks\n")
    assert human_study.main(["--out", str(tmp_path / "out"), "--docs", str(tmp_path)]) == 2


def test_the_study_covers_the_three_humans_and_every_arm(data):
    assert data["models"] == ["none", "authors", "adaptive"]
    for m in data["models"]:
        assert set(data["table1"][m]) == set(human_study.BENCH)
        assert all(data["table1"][m][a]["success_eval"]["n"] == 160 for a in human_study.BENCH)
        assert set(data["reliability"][m]) == set(human_study.TASKS)
    assert "authors" in data["ablation"]  # the ablation with power, under the driver's human at least
    for variants in data["ablation"].values():
        assert len(variants) >= 10 and all(v["cmarl"]["n"] >= 80 for v in variants.values())


def test_bootstrap_mean_ci_by_hand():
    d = metrics.bootstrap_mean_ci([1.0, 1.0, 1.0, np.nan])
    assert d == {"mean": 1.0, "n": 3, "ci95": [1.0, 1.0]}
    x = np.random.default_rng(3).normal(0.5, 1.0, 400)
    d = metrics.bootstrap_mean_ci(x)
    se = x.std(ddof=1) / np.sqrt(x.size)
    assert d["ci95"][0] == pytest.approx(x.mean() - 1.96 * se, abs=0.3 * se)
    assert d["ci95"][1] == pytest.approx(x.mean() + 1.96 * se, abs=0.3 * se)
    assert metrics.bootstrap_mean_ci(x) == d  # a fixed seed: the same digits every time
    assert metrics.bootstrap_mean_ci([])["mean"] is None


def _records(v, lam, active=None):
    b, n = lam.shape
    active = np.ones((b, n), bool) if active is None else active
    return {"train_active": active, "train_valid": np.ones((b, n), bool),
            "train_v_est": np.repeat(v[..., None], 4, -1), "train_intact_step": lam,
            "train_stance_si": np.full((b, n), 0.01), "train_step_si": np.full((b, n), -0.02)}


def test_v_statistics_on_a_hand_case():
    rng = np.random.default_rng(0)
    dev = rng.normal(0, 0.01, (6, 20))
    rec = _records(dev / 0.15, 0.75 + dev)  # v is the deviation exactly: 0.15 v = lambda_i - lambda_o
    r = human_study.v_stats(rec)
    assert r["corr"] == pytest.approx(1.0) and r["corr_ci95"][0] == pytest.approx(1.0)
    assert r["steps"] == 6 * 19  # step 0 has no previous v
    assert r["abs_v_median_m"] == pytest.approx(np.median(np.abs(dev[:, 1:])))
    assert r["abs_z_median"] == pytest.approx(0.075)  # 5 x [0.01, 0.02]
    none = human_study.v_stats(_records(np.zeros((6, 20)), 0.75 + dev))
    assert none["corr"] is None and none["abs_v_max_m"] == 0.0
