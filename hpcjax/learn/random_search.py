"""Random search as a tuner (registered as "random"): every walk tries an impedance drawn
uniformly within cfg.random_radius action bounds of the best walked so far, and keeps it if it
walked better. The floor any tuning method must beat: it uses nothing but the ranking of walks.
The recommendation is the best walk's impedance."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hpcjax.learn import tuner
from hpcjax.learn.config import LearnConfig


@struct.dataclass
class RandomState:
    best: jnp.ndarray  # (12,) the impedance of the best walk so far
    best_cost: jnp.ndarray  # its walk cost
    walks: jnp.ndarray  # int32
    pending: jnp.ndarray  # bool: the next walk is a candidate (False: the start)
    key: jnp.ndarray  # draws the next candidate


def init(key, cfg: LearnConfig = LearnConfig(), impedance=None) -> RandomState:
    start = jnp.zeros(12) if impedance is None else jnp.asarray(impedance, jnp.float64)
    return RandomState(best=start, best_cost=jnp.asarray(tuner.FAIL_COST, jnp.float64),
                       walks=jnp.zeros((), jnp.int32), pending=jnp.zeros((), bool), key=key)


def act(state: RandomState, cfg: LearnConfig):
    y = jax.random.uniform(state.key, (12,), jnp.float64, -1.0, 1.0)
    return state.best + cfg.random_radius * tuner.scale(cfg) * y


def recommend(state: RandomState, cfg: LearnConfig):
    return state.best


def update(state: RandomState, cfg: LearnConfig, walked, cost, valid=True) -> RandomState:
    """Keep the walk if it is the start or walked better than the best; draw anew."""
    valid = jnp.asarray(valid, bool)
    f = tuner.scalar(cost)
    take = valid & (~state.pending | (f < state.best_cost))
    return RandomState(best=jnp.where(take, walked, state.best), best_cost=jnp.where(take, f, state.best_cost),
                       walks=state.walks + valid.astype(jnp.int32), pending=state.pending | valid,
                       key=jnp.where(valid, jax.random.split(state.key)[0], state.key))
