"""The dHDP networks as plain pytrees (dicts of weight matrices) and pure apply functions.

As in the authors' scripts: two layers, tanh hidden units, no biases, weights uniform in
[-1, 1] (the critic's scaled by 0.1 so its first outputs are small next to the stage cost).
Each gait phase has its own three networks, drawn independently; `init_networks` stacks
them on a leading axis (one row per phase) so an update is a vmap over phases.

Note: without biases W2 tanh(W1 s) is odd in s, so Q(-s) = -Q(s). A cost-to-go is even
around the target, so the critic fits it only where the inputs keep their signs.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

N_X = 4  # robot state per phase: [dtau, dlam, dP, dD]
N_Z = 2  # human state: [dtau, dlam]
N_U = 3  # robot action: [dK, dB, dtheta_e]
N_V = 1  # human action: step-length offset
N_CRITIC_IN = N_X + N_V + N_U  # critic reads [x; v; u]
CRITIC_SCALE = 0.1


def actor_apply(params: dict, s):
    """tanh(W2 tanh(W1 s)): an action in [-1, 1] per output."""
    return jnp.tanh(params["W2"] @ jnp.tanh(params["W1"] @ s))


def critic_apply(params: dict, x, v, u):
    """Q(x, v, u) = W2 tanh(W1 [x; v; u]) as a scalar; linear output, so Q is unbounded."""
    s = jnp.concatenate([x, jnp.reshape(v, (N_V,)), u])
    return (params["W2"] @ jnp.tanh(params["W1"] @ s))[0]


def shapes(n_hidden: int = 6) -> dict:
    """Weight shapes of one phase's {'critic', 'robot', 'human'} networks."""
    return {
        "critic": {"W1": (n_hidden, N_CRITIC_IN), "W2": (1, n_hidden)},
        "robot": {"W1": (n_hidden, N_X), "W2": (N_U, n_hidden)},
        "human": {"W1": (n_hidden, N_Z), "W2": (N_V, n_hidden)},
    }


def init_networks(key, n_phases: int = 4, n_hidden: int = 6) -> dict:
    """Every phase's networks, weights uniform in [-1, 1] (critic's times CRITIC_SCALE),
    each leaf with a leading axis of n_phases. One uniform draw for all weights: a draw per
    matrix costs seconds of compile time inside jit, for nothing."""
    leaves, tree = jax.tree.flatten(shapes(n_hidden), is_leaf=lambda s: isinstance(s, tuple))
    sizes = [math.prod(s) for s in leaves]
    w = jax.random.uniform(key, (n_phases, sum(sizes)), minval=-1.0, maxval=1.0)
    parts = jnp.split(w, np.cumsum(sizes)[:-1], axis=1)
    params = tree.unflatten([p.reshape((n_phases,) + s) for p, s in zip(parts, leaves)])
    params["critic"] = jax.tree.map(lambda a: CRITIC_SCALE * a, params["critic"])
    return params
