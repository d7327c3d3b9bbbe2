"""Gait features of one knee's second gait cycle, read off a simulated trace without Python
control flow (masks and argmin/argmax), so they vmap with the simulation.

Cycle: a knee's first to second heel strike (SWE -> STF), timed on the control ticks.
Peaks are read, as the authors did, from the angle sampled at 300 Hz: a phase's window runs
from its first sample at or after the phase began to the first sample after it ended (both
included). Peak: STF min, STE max, SWF min, SWE max of the knee angle in its window. Duration: time from the previous peak (the first from heel
strike) over the cycle time. Stance: heel strike to toe-off (STE -> SWF). Step length: the
largest forward distance of this foot ahead of the other during this leg's STF window, with
foot x = 0.5 (sin hip + sin(hip + knee)) relative to the pelvis.
"""
from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from hpcjax.control.fsic import STE, STF, SWE, SWF


@struct.dataclass
class KneeFeatures:
    peak: jnp.ndarray  # (4,) rad
    peak_time: jnp.ndarray  # (4,) s
    duration: jnp.ndarray  # (4,) fraction of the cycle
    transitions: jnp.ndarray  # (5,) s: heel strike, STE, SWF, SWE, next heel strike
    stance: jnp.ndarray  # s
    step: jnp.ndarray  # m
    cycle: jnp.ndarray  # s
    complete: jnp.ndarray  # bool: two heel strikes were found


def knee_features(q, phase, foot_ahead, dt, sample_t, sample_q) -> KneeFeatures:
    """q, phase, foot_ahead: (N,) per-tick traces of one knee (foot_ahead: own foot x minus the
    other's); sample_t, sample_q: the angle at the feature sampling rate."""
    n = q.shape[0]
    idx = jnp.arange(n)
    prev = jnp.concatenate([phase[:1], phase[:-1]])
    hs = (phase == STF) & (prev == SWE)
    count = jnp.cumsum(hs)
    i1 = jnp.argmax(count >= 1)
    i2 = jnp.argmax(count >= 2)
    complete = count[-1] >= 2
    after = idx > i1
    first = lambda p: jnp.argmax(after & (phase == p) & (prev != p))
    i_ste, i_swf, i_swe = first(STE), first(SWF), first(SWE)
    edges = jnp.stack([i1, i_ste, i_swf, i_swe, i2])
    et = edges * dt
    prev_t = jnp.concatenate([sample_t[:1] - 1.0, sample_t[:-1]])
    eps = 1e-9
    peaks, where = [], []
    for k, lowest in enumerate((True, False, True, False)):
        m = (sample_t >= et[k] - eps) & (prev_t <= et[k + 1] + eps)
        j = jnp.argmin(jnp.where(m, sample_q if lowest else -sample_q, jnp.inf))
        peaks.append(sample_q[j])
        where.append(sample_t[j])
    where = jnp.stack(where)
    cycle = jnp.maximum(i2 - i1, 1) * dt
    dur = jnp.diff(jnp.concatenate([et[:1], where])) / cycle
    stf = (idx >= i1) & (idx <= i_ste)
    step = jnp.max(jnp.where(stf, foot_ahead, -jnp.inf))
    return KneeFeatures(
        peak=jnp.stack(peaks),
        peak_time=where,
        duration=dur,
        transitions=et,
        stance=(i_swf - i1) * dt,
        step=step,
        cycle=(i2 - i1) * dt,
        complete=complete,
    )
