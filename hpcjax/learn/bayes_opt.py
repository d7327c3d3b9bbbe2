"""Bayesian optimisation as a tuner (registered as "bo"), as exoskeleton and prosthesis tuning on
people often runs it (for example Ding et al. 2018, Sci Robot 3:eaar5438): a Gaussian process of
the walk cost over the 12 impedances, each walk at the candidate of lowest lower confidence bound.
The recommendation is the best walk so far (as random search and the (1+1)-ES keep it).

The model: the last `bo_window` walks in a ring buffer (an unwalked slot is masked out of the
factor); y = log(1 + min(cost, COST_CAP)) standardised over the walks held (a failed walk, cost
FAIL_COST, counts as the cap, so one fall does not flatten the rest); a Matérn-5/2 kernel of
`bo_lengthscale` action bounds on the tuner coordinates (one unit per parameter = one action bound
from the trial's start), unit signal variance, observation noise variance `bo_noise` (walks are
noisy: sensor and actuator noise, the human). The acquisition mean - `bo_kappa` sd is minimised
over CANDIDATES Gaussian draws of `bo_radius` action bounds around the best walk, of four spreads
(`SCALES`), the best walk itself not among them (walked again it would teach little): a local search, as the box of 12 impedances is too large for a few dozen
walks. The next candidate is chosen in `update`, right after the walk that informs it, and held
in the state, so `act` is a read.

Why the GP is written here, in plain JAX ops, and not taken from a library (measured, issue 35):
tinygp (the lighter of the two JAX GP libraries; GPJax 1.0 adds eight dependencies) was built in
first. Its conditioning factorises the full candidate covariance (CANDIDATES^3 per walk, where
the mean and the variance's diagonal need the window's factor only), and its Cholesky is LAPACK,
whose batched form on CPU waits on the intra-op thread pool: with 160 trials on two host devices
the study did not finish in 120 s after a 0.3 s compile (the hang learn/cmaes.py describes for
eigh). GPJax calls the same LAPACK routines. Here the factor and the solves are loops of vector
ops over the window: no LAPACK call, the same ops whatever a trial's position in the batch.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hpcjax.learn import tuner
from hpcjax.learn.config import LearnConfig

CANDIDATES = 256  # acquisition candidates per walk
# each candidate's spread, bo_radius times one of these in turn: far draws explore, near ones
# refine the best walk (a 12-dimensional draw of one scale lies sqrt(12) scales away)
SCALES = np.resize(np.array([1.0, 0.5, 0.25, 0.125]), CANDIDATES)
COST_CAP = 1e3  # walk costs above this (a failed walk: tuner.FAIL_COST) count as this
JITTER = 1e-8  # added to the kernel's diagonal with the noise


@struct.dataclass
class BOState:
    start: jnp.ndarray  # (12,) the trial's initial impedance: the coordinates' origin
    X: jnp.ndarray  # (window, 12) walked coordinates (ring buffer)
    F: jnp.ndarray  # (window,) their log(1 + capped walk cost)
    filled: jnp.ndarray  # (window,) bool
    slot: jnp.ndarray  # int32: where the next walk goes
    best: jnp.ndarray  # (12,) coordinates of the best walk
    best_cost: jnp.ndarray  # its walk cost
    next: jnp.ndarray  # (12,) coordinates of the candidate to walk next
    walks: jnp.ndarray  # int32
    pending: jnp.ndarray  # bool: the next walk is a candidate (False: the start)
    key: jnp.ndarray  # draws the candidates after the next walk


def init(key, cfg: LearnConfig = LearnConfig(), impedance=None) -> BOState:
    start = jnp.zeros(12) if impedance is None else jnp.asarray(impedance, jnp.float64)
    w = cfg.bo_window
    z = jnp.zeros(12, jnp.float64)
    return BOState(start=start, X=jnp.zeros((w, 12), jnp.float64), F=jnp.zeros(w, jnp.float64),
                   filled=jnp.zeros(w, bool), slot=jnp.zeros((), jnp.int32), best=z,
                   best_cost=jnp.asarray(tuner.FAIL_COST, jnp.float64), next=z, walks=jnp.zeros((), jnp.int32),
                   pending=jnp.zeros((), bool), key=key)


def matern52(a, b, lengthscale):
    """(n, m) Matérn-5/2 kernel between rows of a (n, 12) and b (m, 12), unit variance."""
    d2 = jnp.sum((a[:, None, :] - b[None, :, :]) ** 2, -1) / lengthscale**2
    r = jnp.sqrt(5.0 * jnp.maximum(d2, 0.0) + 1e-300)
    return (1.0 + r + r**2 / 3.0) * jnp.exp(-r)


def cholesky(a):
    """Lower factor of a symmetric positive-definite (n, n) matrix, column by column in vector
    ops (no LAPACK: the module docstring)."""
    n = a.shape[0]
    rows = jnp.arange(n)

    def column(j, L):
        v = a[:, j] - L @ L[j]  # L's columns >= j are still zero
        d = jnp.sqrt(jnp.maximum(v[j], 1e-300))
        return L.at[:, j].set(jnp.where(rows >= j, v / d, 0.0))

    return jax.lax.fori_loop(0, n, column, jnp.zeros_like(a))


def solve_lower(L, b):
    """L^-1 b for lower-triangular L (n, n) and b (n, m), row by row."""
    n = L.shape[0]

    def row(i, x):
        return x.at[i].set((b[i] - L[i] @ x) / L[i, i])  # rows >= i of x are still zero

    return jax.lax.fori_loop(0, n, row, jnp.zeros_like(b))


def posterior(state: BOState, cfg: LearnConfig, points):
    """The GP's mean and standard deviation of the standardised log cost at points (m, 12);
    unwalked slots carry no information (their rows and columns of the kernel are the identity's)."""
    held = state.filled
    n = jnp.maximum(jnp.sum(held), 1)
    mu = jnp.sum(jnp.where(held, state.F, 0.0)) / n
    sd = jnp.sqrt(jnp.sum(jnp.where(held, (state.F - mu) ** 2, 0.0)) / n)
    sd = jnp.where(sd > 1e-9, sd, 1.0)
    y = jnp.where(held, (state.F - mu) / sd, 0.0)
    both = held[:, None] & held[None, :]
    K = jnp.where(both, matern52(state.X, state.X, cfg.bo_lengthscale), 0.0)
    K = K + jnp.diag(jnp.where(held, cfg.bo_noise + JITTER, 1.0))
    L = cholesky(K)
    Ks = jnp.where(held[:, None], matern52(state.X, points, cfg.bo_lengthscale), 0.0)
    V = solve_lower(L, jnp.concatenate([y[:, None], Ks], axis=1))
    mean = V[:, 0] @ V[:, 1:]  # k_*^T K^-1 y
    var = 1.0 - jnp.sum(V[:, 1:] ** 2, axis=0)
    return mean, jnp.sqrt(jnp.maximum(var, 0.0))


def acquire(state: BOState, cfg: LearnConfig, key):
    """The candidate of lowest lower confidence bound among the draws around the best walk."""
    step = jax.random.normal(key, (CANDIDATES, 12), jnp.float64) * SCALES[:, None]
    cand = state.best + cfg.bo_radius * step
    mean, sd = posterior(state, cfg, cand)
    return cand[jnp.argmin(mean - cfg.bo_kappa * sd)]


def act(state: BOState, cfg: LearnConfig):
    return tuner.to_impedance(cfg, state.start, state.next)


def recommend(state: BOState, cfg: LearnConfig):
    return tuner.to_impedance(cfg, state.start, state.best)


def update(state: BOState, cfg: LearnConfig, walked, cost, valid=True) -> BOState:
    """The walk enters the GP's window (the start too), the best walk is kept, and the next
    candidate is chosen. An invalid walk changes nothing."""
    valid = jnp.asarray(valid, bool)
    f = tuner.scalar(cost)
    y = tuner.to_coords(cfg, state.start, walked)
    put = lambda buf, v: jnp.where(valid, buf.at[state.slot].set(v), buf)
    take = valid & (~state.pending | (f < state.best_cost))
    k_cand, key = jax.random.split(state.key)
    new = state.replace(X=put(state.X, y), F=put(state.F, jnp.log1p(jnp.minimum(f, COST_CAP))),
                        filled=put(state.filled, True), slot=jnp.where(valid, (state.slot + 1) % cfg.bo_window, state.slot),
                        best=jnp.where(take, y, state.best), best_cost=jnp.where(take, f, state.best_cost),
                        walks=state.walks + valid.astype(jnp.int32), pending=state.pending | valid)
    nxt = acquire(new, cfg, k_cand)
    return new.replace(next=jnp.where(valid, nxt, state.next), key=jnp.where(valid, key, state.key))
