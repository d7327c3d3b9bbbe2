"""Gait features by the authors' rules (their two-leg `getFeature`), without Python control flow
on values (fixed-size masks, argmin/argmax, cumulative sums), so they jit and vmap with the
simulation.

The rules, as the authors wrote them (OpenSim Model/human_prosthesis.m, two-leg getFeature;
summarised in the project's reference notes, "Features, state and cost"):

- The knee angle is sampled at n = T*rate + 1 points over [0, T] (T = 2.2 s, 300 Hz: 661
  samples, sample j at time (j - 1) T/(n - 1) in MATLAB's 1-based indexing).
- A knee's *transition list* is t = 0 followed by the time of every phase change of the run.
  A list whose length is not 9-10 (on either knee) means no valid features.
- Each transition time becomes the sample index floor(n t / T); the *phase cuts* are the
  midpoints ceil((i_k + i_{k+1})/2) of consecutive indices.
- The peaks are a chain of windows (1-based, both ends included). Prosthetic knee, whose
  analysed cycle starts at entry 5 of its list: STF = min over cuts 5..6; its index is then
  advanced by one sample (the authors' `stfi = stfi + phacut(5)` without the -1); STE = max from
  that index to cut 7; SWF = min from the STE peak to cut 8; SWE = max from the SWF peak to
  cut 9, or to the end of the trace when the list has 9 entries (8 cuts). Intact knee, cycle
  from entry 3: the same with cuts 3..4, 5, 6 and 7.
- Duration of a phase: the time of its peak sample minus that of the previous peak (the first
  from the cycle's start entry), over the cycle (entries 9 - 5 prosthetic, 7 - 3 intact).
- Stance: entries 7 - 5 (prosthetic), 5 - 3 (intact).
- Step lengths: foot x = 0.5 (sin hip + sin(hip + knee)) per leg (the pelvis cancels in the
  difference); d = smooth(L - R, 10), MATLAB's moving average (an even span is reduced to the odd
  span - 1 = 9, and the window shrinks symmetrically at the ends: 1, 3, 5, 7 samples); peaks by
  MATLAB's `findpeaks` (strict local maxima, a flat peak counted once at its first sample, the
  end samples never peaks). Left step = the 2nd positive peak of d; right step = the 3rd
  positive peak of -d when the first peak of -d (of any sign) lies before (1-based) sample 100,
  else the 2nd.

On top of the authors' rules (where MATLAB would error or return garbage) a knee's features are
incomplete when a chained window is empty or a step peak is missing, and *degenerate* when a
phase of the transition list's analysed part is shorter than `MIN_PHASE_S` (see
`degenerate_phase`).
"""
from __future__ import annotations

import math

import jax.numpy as jnp
from flax import struct

# Transition-list slots kept (t = 0 included); a valid list has 9 or 10 entries, so 12 slots
# are enough to tell "too many" from "9-10". NumPy-free Python constants only at module level.
TRANSITION_SLOTS = 12
LIST_MIN, LIST_MAX = 9, 10
# Where each knee's analysed cycle starts in its transition list (1-based, t = 0 is entry 1).
FIRST_ENTRY = {"prosthetic": 5, "intact": 3}
SMOOTH_SPAN = 10
# A phase shorter than this makes the gait degenerate (invalid). On level, fast and ramp at all
# 60 rows of the +-10 % and +-20 % sets every phase lasts either 1 ms (the intact knee running
# STE -> SWF -> SWE -> STF in 2 ms on the ramp, skipping its swing) or at least 40 ms.
MIN_PHASE_S = 0.010


@struct.dataclass
class KneeFeatures:
    peak: jnp.ndarray  # (4,) rad
    peak_time: jnp.ndarray  # (4,) s: time of the sample the duration uses (STF one sample late, as the authors')
    duration: jnp.ndarray  # (4,) fraction of the cycle
    transitions: jnp.ndarray  # (5,) s: the analysed cycle's heel strike, STE, SWF, SWE, next heel strike
    stance: jnp.ndarray  # s
    step: jnp.ndarray  # m
    cycle: jnp.ndarray  # s
    complete: jnp.ndarray  # bool: transition list of 9-10 entries, non-empty windows, step peak found
    n_transitions: jnp.ndarray  # int32: length of the transition list, t = 0 included
    min_phase: jnp.ndarray  # s: the shortest phase of the list's analysed part
    degenerate: jnp.ndarray  # bool: min_phase < the minimum phase duration


def transition_list(phase, dt, slots: int = TRANSITION_SLOTS, inside=None):
    """Per-tick phase trace (N,) -> (times (slots,), length): t = 0, then the tick time of each
    phase change (only at ticks where `inside` (N,) bool holds, when given: the feature
    window). Slots past the list's end hold the time of the last tick (finite, unused)."""
    n = phase.shape[0]
    change = jnp.concatenate([jnp.zeros(1, bool), phase[1:] != phase[:-1]])
    if inside is not None:
        change = change & inside
    count = jnp.cumsum(change)
    k = jnp.arange(1, slots)
    at = jnp.argmax(count[None, :] >= k[:, None], axis=1)
    at = jnp.where(count[-1] >= k, at, n - 1)
    times = jnp.concatenate([jnp.zeros(1), at * dt])
    return times, (count[-1] + 1).astype(jnp.int32)


def _window(profile, lo, hi, lowest):
    """min (lowest) or max of profile(lo:hi), MATLAB 1-based inclusive: (value, 1-based index of
    its first occurrence, window non-empty)."""
    i1 = jnp.arange(1, profile.shape[0] + 1)
    m = (i1 >= lo) & (i1 <= hi)
    j = jnp.argmin(jnp.where(m, profile if lowest else -profile, jnp.inf))
    return profile[j], j + 1, lo <= hi


def chain_peaks(profile, times, length, duration, role: str):
    """The authors' chained peak search on one knee's sampled profile (n,), with its transition
    list (times (slots,), length). -> (peaks (4,), 1-based sample indices (4,) as the duration
    uses them, all windows non-empty)."""
    if role not in FIRST_ENTRY:
        raise ValueError(f"unknown knee role {role!r}; choose one of {sorted(FIRST_ENTRY)}")
    n = profile.shape[0]
    tp = jnp.floor(n * times / duration).astype(jnp.int32)
    cut = jnp.ceil((tp[:-1] + tp[1:]) / 2).astype(jnp.int32)  # cut[k - 1] is MATLAB's phacut(k)
    c = lambda k: cut[k - 1]
    e = FIRST_ENTRY[role]
    stf, stfi, ok0 = _window(profile, c(e), c(e + 1), True)
    # the authors' `stfi = stfi + phacut(5)`: the argmin's place within the window (1-based)
    # plus the cut, without the -1, is the sample after the minimum
    stfi = stfi + 1
    ste, stei_l, ok1 = _window(profile, stfi, c(e + 2), False)
    swf, swfi, ok2 = _window(profile, stei_l, c(e + 3), True)
    last = c(e + 4)
    if role == "prosthetic":  # 8 cuts (a 9-entry list): to the end of the trace
        last = jnp.where(length == LIST_MIN, n, last)
    swe, swei, ok3 = _window(profile, swfi, last, False)
    ok = ok0 & ok1 & ok2 & ok3 & (stfi <= n)
    return jnp.stack([stf, ste, swf, swe]), jnp.stack([stfi, stei_l, swfi, swei]), ok


def degenerate_phase(times, length, role: str):
    """Shortest phase among the list's phases from the analysed cycle's start entry up to the
    last entry the chained windows use (prosthetic entries 5-10, intact 3-8; a 9-entry
    prosthetic list stops at 9), in s."""
    e = FIRST_ENTRY[role]
    k = jnp.arange(times.shape[0] - 1)  # phase k runs from entry k + 1 to entry k + 2 (1-based)
    d = times[1:] - times[:-1]
    use = (k + 1 >= e) & (k + 2 <= e + 5) & (k + 2 <= length)
    return jnp.min(jnp.where(use, d, jnp.inf))


def knee_features(profile, times, length, duration, role: str, min_phase: float = MIN_PHASE_S) -> KneeFeatures:
    """One knee's features (step length left at NaN; `step_lengths` gives both legs').
    profile: (n,) knee angle at n = duration*rate + 1 evenly spaced samples over [0, duration];
    times, length: its transition list (`transition_list`)."""
    n = profile.shape[0]
    e = FIRST_ENTRY[role]
    peaks, idx, ok = chain_peaks(profile, times, length, duration, role)
    ts = (idx - 1) * (duration / (n - 1))  # MATLAB ts = linspace(0, T, n), 1-based
    start, stop = times[e - 1], times[e + 3]
    cycle = stop - start
    dur = jnp.diff(jnp.concatenate([start[None], ts])) / jnp.where(cycle > 0, cycle, 1.0)
    listed = (length >= LIST_MIN) & (length <= LIST_MAX)
    shortest = degenerate_phase(times, length, role)
    return KneeFeatures(
        peak=peaks,
        peak_time=ts,
        duration=dur,
        transitions=times[e - 1 : e + 4],
        stance=times[e + 1] - times[e - 1],
        step=jnp.full((), jnp.nan),
        cycle=cycle,
        complete=listed & ok,
        n_transitions=length,
        min_phase=shortest,
        degenerate=listed & (shortest < min_phase),
    )


def matlab_smooth(y, span: int = SMOOTH_SPAN):
    """MATLAB `smooth(y, span)` (moving average): an even span becomes span - 1; sample i
    averages the 2h + 1 samples about it with h = min((span - 1)//2, i, n - 1 - i)."""
    if span < 1:
        raise ValueError(f"smoothing span must be >= 1, got {span}")
    width = span - 1 + span % 2
    half = (width - 1) // 2
    n = y.shape[0]
    i = jnp.arange(n)
    h = jnp.minimum(jnp.minimum(i, n - 1 - i), half)
    total = jnp.zeros_like(y)
    for s in range(-half, half + 1):  # same order of additions at every sample
        shifted = jnp.roll(y, -s)
        total = total + jnp.where(jnp.abs(s) <= h, shifted, 0.0)
    return total / (2 * h + 1)


def findpeaks_mask(y):
    """MATLAB `findpeaks(y)` locations as a mask: a run of equal samples is a peak when the
    samples either side of it are both lower; it is reported at its first sample; runs that
    touch either end are not peaks."""
    n = y.shape[0]
    i = jnp.arange(n)
    prev = jnp.concatenate([y[:1], y[:-1]])
    start = (i == 0) | (y != prev)
    run = jnp.cumsum(start) - 1
    runs = run[-1] + 1
    run_val = jnp.zeros_like(y).at[run].set(y)
    nxt_run = jnp.minimum(run + 1, n - 1)
    return start & (i > 0) & (prev < y) & (run + 1 < runs) & (run_val[nxt_run] < y)


def _kth(mask, k):
    """0-based index of the k-th (1-based) True of mask, and whether there is one."""
    c = jnp.cumsum(mask)
    return jnp.argmax(c >= k), c[-1] >= k


def step_lengths(foot_l, foot_r, span: int = SMOOTH_SPAN):
    """Left and right step lengths (m) from the feet's x at the feature samples (n,) each, and
    whether the peaks the rule needs exist."""
    d = matlab_smooth(foot_l - foot_r, span)
    pk_l = findpeaks_mask(d)
    pk_r = findpeaks_mask(-d)
    jl, okl = _kth(pk_l & (d > 0), 2)
    first_r, any_r = _kth(pk_r, 1)
    kr = jnp.where(any_r & (first_r + 1 < 100), 3, 2)  # MATLAB: locs_R(1) < 100, 1-based
    jr, okr = _kth(pk_r & (-d > 0), kr)
    return d[jl], -d[jr], okl & okr & any_r


def sample_count(duration: float, rate: float) -> int:
    """n = duration*rate + 1 samples over [0, duration] (661 for 2.2 s at 300 Hz)."""
    n = duration * rate
    if not (n > 0 and math.isfinite(n)) or abs(n - round(n)) > 1e-6:
        raise ValueError(f"duration*rate must be a positive whole number of samples, got {duration}*{rate}")
    return int(round(n)) + 1
