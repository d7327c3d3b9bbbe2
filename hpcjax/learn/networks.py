"""The dHDP networks as plain pytrees (dicts of weight matrices) and pure apply functions.

As in the authors' scripts: two layers, tanh hidden units, no biases, weights uniform in
[-1, 1] (the critic's scaled by 0.1 so its first outputs are small next to the stage cost).
Each gait phase has its own three networks; `init_networks` stacks them on a leading axis
(one row per phase) so an update is a vmap over phases.

Note: without biases W2 tanh(W1 s) is odd in s, so Q(-s) = -Q(s). A cost-to-go is even
around the target, so the critic fits it only where the inputs keep their signs.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

N_X = 4  # robot state per phase: [dtau, dlam, dP, dD]
N_Z = 2  # human state: [dtau, dlam]
N_U = 3  # robot action: [dK, dB, dtheta_e]
N_V = 1  # human action: step-length offset
N_CRITIC_IN = N_X + N_V + N_U  # critic reads [x; v; u]
CRITIC_SCALE = 0.1


def init_mlp(key, n_in: int, n_hidden: int, n_out: int, scale: float = 1.0) -> dict:
    """{'W1': (n_hidden, n_in), 'W2': (n_out, n_hidden)}, uniform in [-scale, scale]."""
    k1, k2 = jax.random.split(key)
    return {
        "W1": scale * jax.random.uniform(k1, (n_hidden, n_in), minval=-1.0, maxval=1.0),
        "W2": scale * jax.random.uniform(k2, (n_out, n_hidden), minval=-1.0, maxval=1.0),
    }


def actor_apply(params: dict, s):
    """tanh(W2 tanh(W1 s)): an action in [-1, 1] per output."""
    return jnp.tanh(params["W2"] @ jnp.tanh(params["W1"] @ s))


def critic_apply(params: dict, x, v, u):
    """Q(x, v, u) = W2 tanh(W1 [x; v; u]) as a scalar; linear output, so Q is unbounded."""
    s = jnp.concatenate([x, jnp.reshape(v, (N_V,)), u])
    return (params["W2"] @ jnp.tanh(params["W1"] @ s))[0]


def init_phase(key, n_hidden: int = 6) -> dict:
    """One phase's {'critic', 'robot', 'human'} networks."""
    kc, kr, kh = jax.random.split(key, 3)
    return {
        "critic": init_mlp(kc, N_CRITIC_IN, n_hidden, 1, CRITIC_SCALE),
        "robot": init_mlp(kr, N_X, n_hidden, N_U),
        "human": init_mlp(kh, N_Z, n_hidden, N_V),
    }


def init_networks(key, n_phases: int = 4, n_hidden: int = 6) -> dict:
    """init_phase for each phase from independent keys, stacked on a leading axis."""
    keys = jax.random.split(key, n_phases)
    return jax.vmap(lambda k: init_phase(k, n_hidden))(keys)
