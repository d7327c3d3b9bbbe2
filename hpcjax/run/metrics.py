"""Metrics of trials, each defined once here, computed from the per-step records.

Per trial, over its final window (the last `window` learning steps it was active: up to
convergence, or the end of training):
- stage_cost: mean over phases of the recorded score cost / 25 (protocol rule 8: under
  `authors` the paper's Table 1 cost x^T R_x x + u^T R_u u, without the human terms; under
  `engine-v1` the learner's own U), without the authors' overall factor 25;
- peak_error: mean over phases of (dP / failure bound)^2;
- symmetry: (|SI_stance| + |SI_step|) / 2 with SI = (L - R)/(L + R);
- convergence_steps: learning steps until every phase was in the success band >= 7 of 10
  (NaN for trials that never converged);
- converged (training only): 1 if the trial converged (every phase in the success band in >= 7 of
  10 learning steps, TrialConfig.conv_min of conv_window); its rate is the converged rate;
- success (evaluation pass only): 1 if every phase was in the band in >= 7 of the pass's last 10
  steps (the learned policy holds the gait);
- kept_success (kept-impedance check only): 1 if every phase was in the band in >= 7 of its 10
  walks at the impedance the trial kept (trial.make_keep_check);
- safety_resets: learning steps with any safety reset;
- unsafe_walks: walks while active with a phase outside the failure bounds (status -1) or no
  usable gait (a fall): on a person, a stumble;
- walks_to_band: walks until every phase was first in the band at once (NaN: never);
- diverged: 1 if the learner's cost or weights became non-finite on any step (the trial's
  networks were then re-initialised); the summary counts such trials (None: records made
  before this was recorded).
summary() also counts the evaluations without a usable gait by reason (invalid_evaluations).
Aggregates: mean, std (ddof 1), n and a 95 % t confidence interval of the mean, clipped to the
quantity's range (VALUE_RANGES: a cost is >= 0) and none from fewer than MIN_CI_N values; the 0/1
outcomes (OUTCOME) as k of n with the Clopper-Pearson exact interval (describe_proportion).
"""
from __future__ import annotations

import numpy as np

from hpcjax.gait.safety import Bounds

FAIL_PEAK_DEG = np.asarray(Bounds().fail_peak_deg)  # the failure bounds normalise the peak error
COST_SCALE = 25.0
CONV_MIN = 7  # of the last 10 steps in the band (TrialConfig.conv_min)
CRITERIA = ("stage_cost", "peak_error", "symmetry", "convergence_steps")  # read from every split
# the 0/1 outcome of each split, one name per meaning: training convergence, the evaluation
# pass, the kept-impedance check
OUTCOME = {"train": "converged", "eval": "success", "kept": "kept_success"}
OUTCOME_TEXT = {"converged": "converged (training)", "success": "success (evaluation pass)",
                "kept_success": "kept success (kept-impedance check)"}
# the values a quantity can take (a confidence interval is clipped to them)
VALUE_RANGES = {"stage_cost": (0.0, np.inf), "peak_error": (0.0, np.inf), "symmetry": (0.0, 1.0),
          "convergence_steps": (1.0, np.inf), "safety_resets": (0.0, np.inf), "unsafe_walks": (0.0, np.inf),
          "walks_to_band": (1.0, np.inf)}
MIN_CI_N = 3  # no t interval from fewer values (cells say "no interval")


def criteria(split: str) -> tuple:
    """The criteria a split is read by: CRITERIA (convergence steps only in training: the
    evaluation pass and the kept-impedance check never stop early) and the split's outcome."""
    return (CRITERIA if split == "train" else CRITERIA[:3]) + (OUTCOME[split],)


def _nanmean(a, axis):
    """nanmean without the all-NaN warning (those entries stay NaN)."""
    a = np.asarray(a, dtype=np.float64)
    n = np.sum(np.isfinite(a), axis=axis)
    s = np.nansum(a, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def step_curves(rec: dict, prefix: str = "train") -> dict:
    """(B, steps) per-step stage cost, peak error and symmetry (NaN where not defined)."""
    g = lambda k: np.asarray(rec[f"{prefix}_{k}"], dtype=np.float64)
    valid = rec[f"{prefix}_valid"].astype(bool)
    stage = _nanmean(g("score_cost" if f"{prefix}_score_cost" in rec else "stage_cost"), -1) / COST_SCALE
    peak = np.mean((g("peak_err_deg") / FAIL_PEAK_DEG) ** 2, axis=-1)
    sym = 0.5 * (np.abs(g("stance_si")) + np.abs(g("step_si")))
    nan = lambda a: np.where(valid, a, np.nan)
    return {"stage_cost": nan(stage), "peak_error": nan(peak), "symmetry": nan(sym)}


def converged_at(rec: dict, prefix: str = "train") -> np.ndarray:
    """(B,) index of the step at which each trial converged, -1 if never (from `active`)."""
    active = rec[f"{prefix}_active"].astype(bool)
    n_active = active.sum(axis=1)
    return np.where(n_active < active.shape[1], n_active - 1, -1)


def per_trial(rec: dict, prefix: str = "train", window: int = 10) -> dict:
    curves = step_curves(rec, prefix)
    active = rec[f"{prefix}_active"].astype(bool)
    last = active.sum(axis=1)  # steps the trial was active
    steps = np.arange(active.shape[1])
    win = (steps[None, :] < last[:, None]) & (steps[None, :] >= (last - window)[:, None])
    out = {}
    for k, c in curves.items():
        out[k] = _nanmean(np.where(win, c, np.nan), -1)
    conv = converged_at(rec, prefix)
    out["convergence_steps"] = np.where(conv >= 0, conv + 1, np.nan).astype(np.float64)
    if prefix == "train":
        out["converged"] = (conv >= 0).astype(np.float64)
    if prefix == "eval":  # the evaluation pass never stops early: success = holding the band at its end
        band = rec["eval_band"] if "eval_band" in rec else rec["eval_status"] == 1
        held = np.sum(band[:, -window:], axis=1) >= CONV_MIN
        out["success"] = np.all(held, axis=-1).astype(np.float64)
    if prefix == "kept":  # the kept impedance held: every phase in the band in >= 70 % of its walks (7 of 10)
        band = rec["kept_band"]
        held = np.sum(band, axis=1) >= np.ceil(CONV_MIN / 10 * band.shape[1] - 1e-9)
        out["kept_success"] = np.all(held, axis=-1).astype(np.float64)
    out["safety_resets"] = rec[f"{prefix}_reset"].any(axis=-1).sum(axis=1).astype(np.float64)
    if f"{prefix}_status" in rec:  # (records written before these metrics may lack the status)
        unsafe = (rec[f"{prefix}_status"] == -1).any(axis=-1) | ~rec[f"{prefix}_valid"].astype(bool)
        out["unsafe_walks"] = np.sum(unsafe & active, axis=1).astype(np.float64)
        in_band = rec[f"{prefix}_band"].all(axis=-1) if f"{prefix}_band" in rec else (rec[f"{prefix}_status"] == 1).all(-1)
        first = np.argmax(in_band & active, axis=1)
        out["walks_to_band"] = np.where((in_band & active).any(axis=1), first + 1, np.nan).astype(np.float64)
    if f"{prefix}_diverged" in rec:
        out["diverged"] = rec[f"{prefix}_diverged"].any(axis=1).astype(np.float64)
    return out


def describe(values, bounds=(-np.inf, np.inf)) -> dict:
    """mean, std, n and the 95 % CI of the mean (t distribution) over the finite values, clipped
    to `bounds` (the quantity's range: a t interval knows no range); ci95 [None, None] from
    fewer than MIN_CI_N values (a t interval from 2 values is 12.7 standard errors wide)."""
    from scipy import stats

    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    n = int(a.size)
    if n == 0:
        return {"mean": None, "std": None, "n": 0, "ci95": [None, None]}
    mean = float(a.mean())
    std = float(a.std(ddof=1)) if n > 1 else 0.0
    if n < MIN_CI_N:
        return {"mean": mean, "std": std, "n": n, "ci95": [None, None]}
    half = float(stats.t.ppf(0.975, n - 1) * std / np.sqrt(n))
    lo, hi = bounds
    return {"mean": mean, "std": std, "n": n, "ci95": [float(max(mean - half, lo)), float(min(mean + half, hi))]}


def describe_proportion(outcomes) -> dict:
    """k of n (the 1s of a 0/1 outcome), the rate (mean) and its Clopper-Pearson exact 95 %
    interval: the one interval of a proportion everywhere (summary.json, Table 1, figures);
    unlike a t interval it stays within [0, 1], is not [0, 0] at 0 of n, and is exact at any n."""
    from scipy import stats

    s = np.asarray(outcomes, dtype=np.float64)
    s = s[np.isfinite(s)]
    n, k = int(s.size), int(np.sum(s))
    if n == 0:
        return {"k": 0, "n": 0, "mean": None, "ci95": [None, None]}
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    return {"k": k, "n": n, "mean": k / n, "ci95": [float(ci.low), float(ci.high)]}


def summary(rec: dict, prefix: str = "train", window: int = 10) -> dict:
    t = per_trial(rec, prefix, window)
    outcome = OUTCOME[prefix]
    out = {k: describe(v, VALUE_RANGES.get(k, (-np.inf, np.inf))) for k, v in t.items() if k not in (outcome, "diverged")}
    out[outcome] = describe_proportion(t[outcome])
    out["diverged"] = int(t["diverged"].sum()) if "diverged" in t else None
    out["trials"] = int(len(rec["seeds"]))
    out["seeds"] = int(len(np.unique(rec["seeds"])))
    out["initial_impedances"] = int(len(np.unique(rec["rows"])))
    if f"{prefix}_invalid_reason" in rec:
        out["invalid_evaluations"] = invalid_counts(rec[f"{prefix}_invalid_reason"])
    return out


def invalid_counts(reason) -> dict:
    """Evaluations that gave no usable gait, by why (hpcjax.env.rollout.INVALID_REASONS)."""
    from hpcjax.env.rollout import INVALID_REASONS

    return {name: int(np.sum(np.asarray(reason) == code)) for code, name in enumerate(INVALID_REASONS) if code > 0}


def proportion_counts(outcomes) -> dict:
    """describe_proportion as the study reports keep it: k, n, rate and the Clopper-Pearson CI."""
    d = describe_proportion(outcomes)
    return {"k": d["k"], "n": d["n"], "rate": d["mean"], "ci95": d["ci95"]}


BOOTSTRAP_RESAMPLES = 10_000


def bootstrap_mean_ci(values, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> dict:
    """mean, n and the percentile bootstrap 95 % CI of the mean of the finite values (a paired
    comparison passes the per-pair differences: the paired mean difference and its CI). The
    resamples come from a fixed seed, so a report regenerates to the same digits."""
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    n = int(a.size)
    if n == 0:
        return {"mean": None, "n": 0, "ci95": [None, None]}
    rng = np.random.default_rng(seed)
    means = a[rng.integers(0, n, size=(resamples, n))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"mean": float(a.mean()), "n": n, "ci95": [float(lo), float(hi)]}
