"""The dHDP networks as plain pytrees (dicts of weight matrices) and pure apply functions.

As in the authors' scripts: two layers, tanh-shaped units (see `activation`), no biases, weights uniform in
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

from hpcjax.env.spaces import N_U, N_V, N_X, N_Z  # the environment's shapes

N_CRITIC_IN = N_X + N_V + N_U  # critic reads [x; v; u]
CRITIC_SCALE = 0.1


# ----------------------------------------------------------------------------- activations
# The authors' "tansig" (mlp_forward.m) is 2 / (1 + exp(-s/2)) - 1 = tanh(s/4). Their backward
# pass (mlp_backward.m) differs from the chain rule twice: it uses 1 - f^2 as the derivative
# (4x the true one), and the gradient it returns for the inputs skips the hidden layer's
# derivative altogether (nn.BV{1} is recomputed as nn.BV{2} * W{1}' after the loop). The
# actor's gradient through the critic (bp2ann) is that input gradient. `gradients="authors"`
# reproduces both (checked against their code run in Octave, tests/test_authors_arithmetic.py);
# "exact" is the chain rule.


def tansig(s):
    """tanh(s/4): the authors' tansig, differentiated exactly."""
    return jnp.tanh(0.25 * s)


@jax.custom_jvp
def tansig_authors(s):
    """tanh(s/4) whose derivative is taken as 1 - f^2, as mlp_backward.m does."""
    return jnp.tanh(0.25 * s)


@tansig_authors.defjvp
def _tansig_authors_jvp(primals, tangents):
    (s,), (ds,) = primals, tangents
    f = jnp.tanh(0.25 * s)
    return f, (1.0 - f * f) * ds


ACTIVATIONS = ("tanh", "tansig")
GRADIENTS = ("exact", "authors")


def activation(kind: str = "tanh", gradients: str = "exact"):
    """The hidden/output nonlinearity of the dHDP networks (kind and gradients are static)."""
    if kind not in ACTIVATIONS:
        raise ValueError(f"unknown activation {kind!r}; valid: {', '.join(ACTIVATIONS)}")
    if gradients not in GRADIENTS:
        raise ValueError(f"unknown gradients {gradients!r}; valid: {', '.join(GRADIENTS)}")
    if kind == "tanh":
        return jnp.tanh
    return tansig_authors if gradients == "authors" else tansig


def actor_apply(params: dict, s, act=jnp.tanh):
    """act(W2 act(W1 s)): an action in [-1, 1] per output."""
    return act(params["W2"] @ act(params["W1"] @ s))


def critic_apply(params: dict, x, v, u, act=jnp.tanh):
    """Q(x, v, u) = W2 act(W1 [x; v; u]) as a scalar; linear output, so Q is unbounded."""
    s = jnp.concatenate([x, jnp.reshape(v, (N_V,)), u])
    return (params["W2"] @ act(params["W1"] @ s))[0]


def critic_apply_linear_input_grad(params: dict, x, v, u, act=jnp.tanh):
    """critic_apply's value, with the authors' gradient in the inputs: W2 W1, as if the hidden
    layer were linear (mlp_backward.m's input gradient; see above). For the actors' loss."""
    s = jnp.concatenate([x, jnp.reshape(v, (N_V,)), u])
    linear = (params["W2"] @ (params["W1"] @ s))[0]
    q = (params["W2"] @ act(params["W1"] @ s))[0]
    return jax.lax.stop_gradient(q - linear) + linear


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


# ----------------------------------------------------------------------------- biased critics
# For the COMA and MADDPG baselines (hpcjax.learn.coma, hpcjax.learn.maddpg): their actors
# follow the critic's slope in the actions, so the critic must model a cost-to-go that is
# even around its minimum (a bias-free network is odd in its input, see the note above).
# One tanh layer with biases and a biased linear output.


def biased_critic_shapes(n_in: int, n_hidden: int) -> dict:
    return {"W1": (n_hidden, n_in), "b1": (n_hidden,), "W2": (1, n_hidden), "b2": (1,)}


def biased_critic_size(n_in: int, n_hidden: int) -> int:
    return sum(math.prod(s) for s in biased_critic_shapes(n_in, n_hidden).values())


def biased_critic_from_uniform(w, n_in: int, n_hidden: int) -> dict:
    """A biased critic per row of w (n_phases, biased_critic_size) uniform in [-1, 1]:
    LeCun-uniform weights (+-sqrt(3 / fan_in): unit-variance pre-activations for unit
    inputs), hidden biases in [-1, 1] so the units' kinks spread over the inputs' range,
    output weights times CRITIC_SCALE and output bias 0 so the first estimates are small.
    Callers draw one uniform array for all their networks: a draw per matrix costs seconds
    of compile time inside jit."""
    shapes = biased_critic_shapes(n_in, n_hidden)
    scale = {"W1": math.sqrt(3.0 / n_in), "b1": 1.0, "W2": CRITIC_SCALE * math.sqrt(3.0 / n_hidden), "b2": 0.0}
    sizes = [math.prod(s) for s in shapes.values()]
    parts = jnp.split(w, np.cumsum(sizes)[:-1], axis=1)
    return {k: scale[k] * p.reshape((w.shape[0],) + s) for (k, s), p in zip(shapes.items(), parts)}


def init_biased_critic(key, n_phases: int, n_in: int, n_hidden: int) -> dict:
    """Fresh biased critics (see biased_critic_from_uniform), a leading axis of n_phases."""
    w = jax.random.uniform(key, (n_phases, biased_critic_size(n_in, n_hidden)), minval=-1.0, maxval=1.0)
    return biased_critic_from_uniform(w, n_in, n_hidden)


def biased_critic_apply(params: dict, s):
    """W2 tanh(W1 s + b1) + b2 as a scalar (one phase; s the concatenated inputs)."""
    return (params["W2"] @ jnp.tanh(params["W1"] @ s + params["b1"]) + params["b2"])[0]
