"""What the COMA and MADDPG baselines share: reading the split cost they receive (`as_parts`),
the centralised critic's input, Adam steps, soft target updates, and the
checks that turn a transition into per-phase training data (phases to skip, inputs zeroed
where not finite) the way `dhdp.update` does.

The split itself is the environment's: hpcjax.env.cost.split_cost.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from hpcjax.learn import dhdp
from hpcjax.learn import networks as nets
from hpcjax.learn.config import N_PHASES, LearnConfig

N_CENTRAL_IN = nets.N_X + nets.N_Z + nets.N_U + nets.N_V  # centralised critic reads [x; z; u; v]


def as_parts(U) -> dict:
    """The cost an update receives, as {'total', 'robot', 'human'}: a dict from hpcjax.env.cost.split_cost (a part
    it lacks is the total), or one array that is every agent's cost (e.g. a test plant's)."""
    if isinstance(U, dict):
        if "total" not in U:
            raise ValueError(f"cost dict must hold the shared cost under 'total'; got keys {sorted(U)}")
        return {k: U.get(k, U["total"]) for k in ("total", "robot", "human")}
    return {"total": U, "robot": U, "human": U}


def check_static(cfg: LearnConfig, minimum: dict) -> None:
    """ValueError naming each static size field below its minimum (shapes and loop lengths:
    known at trace time, so checked in Python)."""
    bad = [f"{k} = {getattr(cfg, k)} (must be >= {m})" for k, m in minimum.items() if getattr(cfg, k) < m]
    if bad:
        raise ValueError("LearnConfig: " + "; ".join(bad))


def central_input(x, z, u, v):
    """The centralised critic's input for one phase: both agents' observations and actions."""
    return jnp.concatenate([x, z, u, jnp.reshape(v, (nets.N_V,))])


def q(params, x, z, u, v):
    """Q(x, z, u, v) of one phase's biased centralised critic."""
    return nets.biased_critic_apply(params, central_input(x, z, u, v))


def init_networks(key, n_hidden: int, critic_hidden: int, critics: tuple) -> dict:
    """Per phase: robot (4->n->3) and human (2->n->1) tanh actors drawn as dHDP's (uniform in
    [-1, 1], no biases) and one biased centralised critic per name in critics, from one
    uniform draw (a draw per matrix costs seconds of compile time inside jit)."""
    actor_shapes = {k: nets.shapes(n_hidden)[k] for k in ("robot", "human")}
    a_leaves, a_tree = jax.tree.flatten(actor_shapes, is_leaf=lambda s: isinstance(s, tuple))
    a_sizes = [math.prod(s) for s in a_leaves]
    c_size = nets.biased_critic_size(N_CENTRAL_IN, critic_hidden)
    w = jax.random.uniform(key, (N_PHASES, sum(a_sizes) + c_size * len(critics)), minval=-1.0, maxval=1.0)
    parts = jnp.split(w, np.cumsum(a_sizes + [c_size] * len(critics))[:-1], axis=1)
    out = a_tree.unflatten([p.reshape((N_PHASES,) + s) for p, s in zip(parts, a_leaves)])
    for name, p in zip(critics, parts[len(a_sizes):]):
        out[name] = nets.biased_critic_from_uniform(p, N_CENTRAL_IN, critic_hidden)
    return out


ADAM_B1, ADAM_B2, ADAM_EPS = 0.9, 0.999, 1e-8
_ADAM = optax.scale_by_adam(b1=ADAM_B1, b2=ADAM_B2, eps=ADAM_EPS)  # the step's direction; lr is traced


def adam_init(params):
    """Adam state (optax) for one phase's network, over its weights as one flat vector."""
    return _ADAM.init(ravel_pytree(params)[0])


def adam_step(params, grads, opt, lr):
    """One Adam step (optax's bias-corrected scale_by_adam) with learning rate lr (traced). The
    network is updated as one flat vector: a few fused operations instead of a chain per
    weight matrix, which keeps the compile time of the learners (inside every trainer
    program) down."""
    flat, unravel = ravel_pytree(params)
    direction, opt = _ADAM.update(ravel_pytree(grads)[0], opt)
    return unravel(flat - lr * direction), opt


def soft_update(target, online, tau):
    """target <- (1 - tau) target + tau online."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def raw_key(key):
    """A PRNG key as raw uint32 data (what the state holds: checkpoints and jnp.where take it)."""
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    return jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key


def draw(key, n: int):
    """(next key, n uint32 words) from one threefry call on the raw key: the next key is two
    of the generator's output words, the way jax.random.split makes keys. One call (plus the
    conversions below) compiles in a fifth of the time of split + normal, and these learners
    sit inside every trainer program."""
    w = jax.random.bits(key, (n + 2,), jnp.uint32)
    return w[:2], w[2:]


def uniform01(words):
    """Uniform in the open interval (0, 1) from uint32 words (resolution 2^-32)."""
    return (words.astype(jnp.float64) + 0.5) / 2.0**32


def normal(words):
    """Standard normal draws from uint32 words (inverse CDF of uniform01)."""
    return jax.scipy.special.ndtri(uniform01(words))


def phase_finite(tree):
    """(4,) bool: every floating leaf of a per-phase pytree (leading axis 4) is finite in that
    row (the rows raveled into one vector per phase: one reduction, not one per leaf)."""
    leaves = [a.reshape(a.shape[0], -1) for a in jax.tree.leaves(tree) if jnp.issubdtype(a.dtype, jnp.inexact)]
    if not leaves:
        return jnp.ones(N_PHASES, bool)
    return jnp.all(jnp.isfinite(jnp.concatenate(leaves, 1)), 1)


def keep_where(mask, new, old):
    """Per phase: new where mask (4,) else old, for pytrees with a leading axis of 4."""
    pick = lambda a, b: jnp.where(jnp.reshape(mask, (N_PHASES,) + (1,) * (a.ndim - 1)), a, b)
    return jax.tree.map(pick, new, old)


def transitions(x, z, u, v, U, x_next, z_next, valid, terminal):
    """The per-phase training data of one transition and the phases to train.

    Returns (ok (4,) bool, data): data holds x, z, u, v, x_next, z_next, terminal and the
    costs c_total, c_robot, c_human, each with a leading axis of 4 (z broadcast to every
    phase). A phase trains where valid and all its inputs (and the shared z, z') are finite;
    elsewhere its inputs are zeroed so nothing non-finite reaches the arithmetic."""
    n = N_PHASES
    parts = as_parts(U)
    c = {f"c_{k}": jnp.broadcast_to(jnp.asarray(a, float), (n,)) for k, a in parts.items()}
    v = jnp.broadcast_to(jnp.asarray(v, float), (n,))
    ok = jnp.broadcast_to(jnp.asarray(valid, bool), (n,))
    for a in (x, z, u, v, x_next, z_next, *c.values()):
        ok = ok & dhdp._rows_finite(a, n)
    data = {"x": x, "z": jnp.broadcast_to(z, (n, nets.N_Z)), "u": u, "v": v, **c,
            "x_next": x_next, "z_next": jnp.broadcast_to(z_next, (n, nets.N_Z)),
            "terminal": jnp.broadcast_to(jnp.asarray(terminal, float), (n,))}
    data = {k: jnp.where(jnp.reshape(ok, (n,) + (1,) * (jnp.ndim(a) - 1)), jnp.asarray(a, float), 0.0)
            for k, a in data.items()}
    return ok, data
