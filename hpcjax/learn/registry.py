"""Learning algorithms by name, each a bundle of pure functions with one interface, so a
trainer can swap them: dHDP with and without the human, and the COMA and MADDPG baselines
(hpcjax.learn.coma, hpcjax.learn.maddpg); more can be added with `register`.

An Algorithm's functions (state: any pytree of learner state; x (4, 4), z (2,); actions in
network units [-1, 1]):
  init(key, cfg) -> state
  act(state, x, z) -> (u (4, 3), v (4,))
  update(state, cfg, x, z, u, v, U, x_next, z_next, valid=True, terminal=False) -> (state, info)
  cost(cfg, x, u, v, lam_intact) -> U (4,), or a dict of cost parts (e.g. one per agent)
      holding the shared stage cost under "total"; update receives it as returned, and the
      trainer records and reports "total", so every algorithm is scored on the same cost.
cfg is the one LearnConfig (hpcjax.learn.config) for every algorithm; each reads its fields.
State may hold anything (replay buffers, target networks, a PRNG key); the trainer checks all
its floating leaves for finiteness and re-initialises it with init on NaN or repeated failure.
"""
from __future__ import annotations

import dataclasses
from functools import partial
from typing import Callable

from hpcjax.learn import coma, dhdp, maddpg


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """Hashable (usable as a jit static argument); the functions are pure and jittable."""

    name: str
    init: Callable
    act: Callable
    update: Callable
    cost: Callable
    uses_human: bool
    description: str = ""


def _dhdp(name: str, use_human: bool, description: str) -> Algorithm:
    return Algorithm(
        name=name,
        init=dhdp.init,
        act=partial(dhdp.act, use_human=use_human),
        update=partial(dhdp.update, use_human=use_human),
        cost=partial(dhdp.stage_cost, use_human=use_human),
        uses_human=use_human,
        description=description,
    )


ALGORITHMS: dict[str, Algorithm] = {}


def register(algorithm: Algorithm) -> Algorithm:
    """Add an algorithm under its name (a name may be registered once)."""
    if algorithm.name in ALGORITHMS:
        raise ValueError(f"algorithm {algorithm.name!r} is already registered")
    ALGORITHMS[algorithm.name] = algorithm
    return algorithm


register(_dhdp("cmarl", True, "w/human: dHDP robot and human actors sharing one critic per phase"))
register(_dhdp("single", False, "wout/human: dHDP robot actor only; v = 0 and no h-term in the cost"))
register(Algorithm("coma", coma.init, coma.act, coma.update, coma.cost, True,
                   "COMA: one centralised critic per phase on the shared cost, Gaussian policies "
                   "following counterfactual advantages (the other agent's action fixed)"))
register(Algorithm("maddpg", maddpg.init, maddpg.act, maddpg.update, maddpg.cost, True,
                   "MADDPG: a centralised critic per agent and phase on its part of the split "
                   "cost, deterministic policy gradients, target networks, a replay buffer"))


def get(name: str) -> Algorithm:
    """The registered algorithm called name; ValueError naming it and the valid ones."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; valid: {', '.join(sorted(ALGORITHMS))}") from None
