"""The physical human's own learner (hpcjax.env.human): dHDP as in `Agent/dHDP.m`, on the
human's networks (per phase a 1 -> 6 -> 3 actor and a (1 + 3) -> 6 -> 1 critic, tansig, no
biases) and its own cost, 25 (state_h / 2 cm)^2 (hpcjax.env.human.own_cost).

Used twice, with the same rule: to pre-train the `authors` human before any trial
(hpcjax.train.human_pretrain), and online during a trial for the `adaptive` human (beyond
the paper: Si & Wang's dHDP, the rule the driver's `dHDP_multi` human agent was built with,
kept running, so the robot faces a partner that changes). One update on the transition
(s, a) -> s' with cost c:

1. critic: at most MAX_EPOCHS gradient steps on 0.5 eps^2, eps = c + gamma Q(s', pi(s')) - Q(s, a)
   (the target read from the critic on entry; a the action taken at s);
2. actor: at most MAX_EPOCHS steps on 0.5 Q(s', pi(s'))^2 through the new critic (paper eq. 10,
   trained at the new state as dHDP.m does), stopping below the authors' tolerances.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from hpcjax.env import human as env_human
from hpcjax.learn import dhdp

CRITIC_TOL, ACTOR_TOL, MAX_EPOCHS = 1e-3, 1e-2, 100  # CNN.m / ANN.m, as the robot's learner
CRITIC_SCALE = 0.1  # the critic's first weights, as hpcjax.learn.networks


def fresh(key) -> dict:
    """Fresh networks {'actor', 'critic'}: weights uniform in [-1, 1] (critic's x 0.1)."""
    shapes = env_human.SHAPES
    ka, kc = jax.random.split(key)
    u = lambda k, s: jax.random.uniform(k, s, minval=-1.0, maxval=1.0)
    k = jax.random.split(ka, 2)
    actor = {"W1": u(k[0], shapes["actor"]["W1"]), "W2": u(k[1], shapes["actor"]["W2"])}
    k = jax.random.split(kc, 2)
    critic = {n: CRITIC_SCALE * u(kk, shapes["critic"][n]) for n, kk in zip(("W1", "W2"), k)}
    return {"actor": actor, "critic": critic}


def q(critic_phase: dict, s, a):
    """Q(s, a) of one phase: W2 tansig(W1 [s; a]), a linear output."""
    x = jnp.concatenate([jnp.reshape(s, (1,)), a])
    return (critic_phase["W2"] @ env_human.tansig(critic_phase["W1"] @ x))[0]


def _act1(actor_phase, s):
    t = env_human.tansig
    return t(actor_phase["W2"] @ t(actor_phase["W1"] @ jnp.reshape(s, (1,))))


def _update_phase(critic, actor, s, a, c, s_next, skip, lr, gamma):
    on_entry = critic

    def critic_loss(cr):
        target = jax.lax.stop_gradient(c + gamma * q(on_entry, s_next, _act1(actor, s_next)))
        return 0.5 * (target - q(cr, s, a)) ** 2

    (critic,), _, _ = dhdp._descend(critic_loss, (critic,), (lr,), CRITIC_TOL, MAX_EPOCHS, skip)
    (actor,), _, _ = dhdp._descend(lambda ac: 0.5 * q(critic, s_next, _act1(ac, s_next)) ** 2,
                                   (actor,), (lr,), ACTOR_TOL, MAX_EPOCHS, skip)
    return critic, actor


def update(nets: dict, s, a, c, s_next, valid, lr, gamma) -> dict:
    """One dHDP step for the four phases on (s, a (4, 3)) -> s' with cost c (4,); valid
    (bool): learn at all (a non-finite input is skipped too). -> {'actor', 'critic'}."""
    ok = valid & jnp.isfinite(s) & jnp.isfinite(s_next) & jnp.all(jnp.isfinite(a)) & jnp.all(jnp.isfinite(c))
    zero = lambda x: jnp.where(ok, x, 0.0)
    s, s_next, a, c = zero(s), zero(s_next), zero(a), zero(c)
    critic, actor = jax.vmap(_update_phase, in_axes=(0, 0, None, 0, 0, None, None, None, None))(
        nets["critic"], nets["actor"], s, a, c, s_next, ~ok, lr, gamma)
    return {"actor": actor, "critic": critic}
