"""The learning-curve drawing shared by `hpcjax report` and `reproduce` (hpcjax.report.curves):
no band from fewer than 5 seeds, bands that stay positive on the log axis, axes from our data
with the paper's values marked; one Clopper-Pearson interval for success rates."""
import numpy as np
import pytest

from hpcjax.run import metrics
from hpcjax.report import curves, figures, paper


def _records(n_seeds, rows=2, steps=12, seed=0):
    """Records of n_seeds x rows trials with positive, noisy, decreasing curves."""
    rng = np.random.default_rng(seed)
    b = n_seeds * rows
    decay = np.exp(-np.arange(steps) / 6.0)
    err = 0.5 + 3.0 * decay[None, :, None] * rng.lognormal(0, 0.8, (b, steps, 4))
    active = np.ones((b, steps), bool)
    active[0, 8:] = False  # trial 0 converged at step 8
    cost = np.abs(rng.normal(1.0, 0.5, (b, steps, 4))) * decay[None, :, None]
    cost[:, 0] = np.nan  # no stage cost at step 1
    return {
        "seeds": np.repeat(np.arange(n_seeds), rows), "rows": np.tile(np.arange(rows), n_seeds),
        "train_valid": np.ones((b, steps), bool), "train_peak_err_deg": err,
        "train_stage_cost": cost * 25, "train_score_cost": cost * 25,
        "train_stance_si": 0.02 * decay * rng.lognormal(0, 0.5, (b, steps)),
        "train_step_si": 0.02 * decay * rng.lognormal(0, 0.5, (b, steps)),
        "train_active": active, "train_reset": np.zeros((b, steps, 4), bool),
    }


def _drawn(fig_axes):
    from matplotlib.collections import PolyCollection

    return [sum(isinstance(c, PolyCollection) for c in ax.collections) for ax in fig_axes]


def test_few_seeds_thin_lines_no_band():
    plt = curves.plt()
    fig, axes = plt.subplots(1, 3)
    info = curves.draw_curves(axes, {"a": _records(2)}, "train")
    assert {k: info[k] for k in ("bands", "per_seed", "seeds", "hidden")} == \
        {"bands": False, "per_seed": True, "seeds": {"a": 2}, "hidden": []}
    assert _drawn(axes) == [0, 0, 0]
    assert [len(ax.lines) for ax in axes] == [3, 3, 3]  # the mean and one line per seed
    for ax in axes:
        assert ax.get_yscale() == "log" and ax.get_ylabel()
        assert all(float(t).is_integer() for t in ax.get_xticks())
    assert "no band from fewer than 5 seeds" in curves.caption(info) and "step 2" in curves.caption(info)
    plt.close(fig)


def test_bands_from_five_seeds_stay_positive_and_inside_the_seeds():
    rec = _records(6)
    c = metrics.step_curves(rec)["stage_cost"]
    ps = curves.per_seed(c, rec["seeds"])
    lo, hi = curves.bootstrap_band(ps)
    mean = metrics._nanmean(ps, 0)
    ok = np.isfinite(mean)
    assert not ok[0] and ok[1:].all()  # the stage cost starts at step 2
    assert np.all(lo[ok] > 0) and np.all(lo[ok] <= mean[ok]) and np.all(mean[ok] <= hi[ok])
    assert np.all(lo[ok] >= ps[:, ok].min(0)) and np.all(hi[ok] <= ps[:, ok].max(0))
    plt = curves.plt()
    fig, axes = plt.subplots(1, 3)
    assert curves.draw_curves(axes, {"six": rec}, "train")["bands"]
    assert _drawn(axes) == [1, 1, 1]
    plt.close(fig)


def test_paper_values_never_set_the_axes():
    plt = curves.plt()
    fig, axes = plt.subplots(1, 3)
    rec = _records(2)
    curves.draw_curves(axes, {"w/human (cmarl)": rec}, "train")
    before = [ax.get_ylim() for ax in axes]
    plt.close(fig)
    fig, axes = plt.subplots(1, 3)
    curves.draw_curves(axes, {"w/human (cmarl)": rec}, "train",
                       paper={"w/human (cmarl)": {"stage_cost": (1e-6, 0), "peak_error": (1e3, 0), "symmetry": (0.01, 0)}})
    assert [ax.get_ylim() for ax in axes] == before
    texts = [t.get_text() for ax in axes for t in ax.texts]
    assert "paper 1e-06" in texts and "paper 1000" in texts  # beyond the axis: marked at its edge
    assert max(axes[0].get_xticks()) == rec["train_valid"].shape[1]  # no tick past the last step
    plt.close(fig)


def test_figure2_axis_from_our_steps_and_paper_in_both_panels(tmp_path):
    plt = curves.plt()
    fig, (a, b) = plt.subplots(1, 2)
    rec = _records(2)
    figures.draw_outcomes(a, b, {"w/human (cmarl)": rec}, 12, paper={"w/human (cmarl)": paper.PAPER_TABLE1["cmarl"]})
    assert a.get_ylim()[1] < 20  # not stretched to the paper's 97 steps
    assert "paper 97" in [t.get_text() for t in a.texts]
    for ax in (a, b):
        assert any("paper" in t.get_text() for t in ax.get_legend().get_texts())
        assert ax.get_ylabel()
    plt.close(fig)


def test_converged_rate_is_clopper_pearson_everywhere():
    rec = _records(2)
    rec["train_active"][:] = True  # 0 of 4 converged
    s = metrics.summary(rec)["converged"]
    assert s["k"] == 0 and s["n"] == 4 and "std" not in s  # a proportion: k of n, no std of 0/1 values
    assert s["mean"] == 0 and s["ci95"][0] == 0 and s["ci95"][1] == pytest.approx(0.6024, abs=1e-4)
    assert paper.describe_criterion(rec, "converged") == s
    assert paper.cell(s, "converged") == "0 of 4: 0.00 [0.00, 0.60]"


def test_a_criterion_with_nothing_above_zero_is_drawn_linear_and_said(tmp_path):
    """A study whose symmetry indices are all 0 (or NaN) has nothing to put on a log axis:
    that panel is linear and says so, and the figure is written (it crashed matplotlib)."""
    import io

    rec = _records(5)
    rec["train_stance_si"] = np.zeros_like(rec["train_stance_si"])
    rec["train_step_si"] = np.zeros_like(rec["train_step_si"])
    plt = curves.plt()
    fig, axes = plt.subplots(1, 3)
    curves.draw_curves(axes, {"flat": rec}, "train")
    scales = [ax.get_yscale() for ax in axes]
    assert scales.count("linear") >= 1 and "log" in scales
    flat = [ax for ax in axes if ax.get_yscale() == "linear"]
    assert all(any("no value above 0" in t.get_text() for t in ax.texts) for ax in flat)
    fig.savefig(io.BytesIO(), format="png")
    plt.close(fig)


def test_a_run_with_nothing_to_draw_in_a_panel_is_named_there():
    rec, blank = _records(5), _records(5, seed=1)
    blank["train_stage_cost"] = np.full_like(blank["train_stage_cost"], np.nan)
    blank["train_score_cost"] = blank["train_stage_cost"]  # the curve reads the score cost where it is recorded
    plt = curves.plt()
    fig, axes = plt.subplots(1, 3)
    curves.draw_curves(axes, {"drawn": rec, "never scored": blank}, "train")
    texts = [t.get_text() for t in axes[0].texts]
    assert any("never scored" in t for t in texts), texts
    assert not any("never scored" in t.get_text() for t in axes[1].texts)
    plt.close(fig)
