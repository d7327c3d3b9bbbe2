"""Coordinate descent as a tuner (registered as "coord"), the way a prosthetist tunes an
impedance controller by hand: one knob at a time, phase by phase (STF, STE, SWF, SWE; K, B,
theta_e in each), turn it by a step, keep the turn if the walk was better and turn it again,
else try the other way; when both ways fail, halve that knob's step (cfg.coord_shrink) and go
to the next. Steps start at cfg.coord_step action bounds. The recommendation is the kept
setting (the base). Unlike CMA-ES it learns no correlations between knobs; unlike random
search it exploits the controller's structure (each knob mostly moves its own phase)."""
from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from hpcjax.learn import tuner
from hpcjax.learn.config import LearnConfig


@struct.dataclass
class CoordState:
    base: jnp.ndarray  # (12,) the kept setting
    base_cost: jnp.ndarray  # the walk cost it was kept on
    knob: jnp.ndarray  # int32: the parameter being turned, 0..11
    sign: jnp.ndarray  # +1.0 or -1.0: the way it is turned
    step: jnp.ndarray  # (12,) each knob's step, action bounds
    walks: jnp.ndarray  # int32
    pending: jnp.ndarray  # bool: the next walk is a turn (False: the start)


def init(key, cfg: LearnConfig = LearnConfig(), impedance=None) -> CoordState:
    start = jnp.zeros(12) if impedance is None else jnp.asarray(impedance, jnp.float64)
    return CoordState(base=start, base_cost=jnp.asarray(tuner.FAIL_COST, jnp.float64),
                      knob=jnp.zeros((), jnp.int32), sign=jnp.ones((), jnp.float64),
                      step=jnp.full(12, 1.0, jnp.float64) * cfg.coord_step, walks=jnp.zeros((), jnp.int32),
                      pending=jnp.zeros((), bool))


def act(state: CoordState, cfg: LearnConfig):
    turn = jnp.zeros(12).at[state.knob].set(state.sign * state.step[state.knob])
    return state.base + tuner.scale(cfg) * turn


def recommend(state: CoordState, cfg: LearnConfig):
    return state.base


def update(state: CoordState, cfg: LearnConfig, walked, cost, valid=True) -> CoordState:
    valid = jnp.asarray(valid, bool)
    f = tuner.scalar(cost)
    turn = valid & state.pending
    better = turn & (f < state.base_cost)
    keep = valid & (~state.pending | better)  # the start, or a turn that walked better
    flip = turn & ~better & (state.sign > 0)  # the other way next
    give_up = turn & ~better & (state.sign < 0)  # both ways failed: a smaller step, the next knob
    step = jnp.where(give_up, state.step.at[state.knob].multiply(cfg.coord_shrink), state.step)
    return CoordState(base=jnp.where(keep, walked, state.base), base_cost=jnp.where(keep, f, state.base_cost),
                      knob=jnp.where(give_up, (state.knob + 1) % 12, state.knob),
                      sign=jnp.where(flip, -1.0, jnp.where(give_up, 1.0, state.sign)), step=step,
                      walks=state.walks + valid.astype(jnp.int32), pending=state.pending | valid)
