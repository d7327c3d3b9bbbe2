"""COMA (Foerster et al. 2018) for the four phase controllers, tailored to the prosthesis's
continuous actions, as pure JAX (registered as "coma").

Per phase (vmap over phases, as dHDP): one centralised critic Q(x, z, u, v) (a biased tanh
network, `networks.biased_critic_apply`) that sees both agents' observations and actions
and learns the shared total cost U by TD(0) (COMA's one critic for the team), and two
Gaussian policies: robot u ~ N(pi_u(x), sigma^2 I) (pi_u 4->6->3 tanh) and human
v ~ N(pi_v(z), sigma^2) (2->6->1 tanh), sigma = cfg.coma_sigma. `act` returns the means (the
greedy policy); the trainer's actuator noise (and cfg.human_noise) explores on the walker.

Counterfactual baseline, robot (the human's likewise, the robot's action held): with the
human's action v fixed as taken, draw M = cfg.coma_samples robot actions u_j ~ N(pi_u(x),
sigma^2) (clipped to [-1, 1] for the critic), A_j = Q(x, z, u_j, v) - b_j with b_j the mean of
Q over the other M - 1 samples (the counterfactual baseline: what the robot's policy gets on
average with the human's action fixed; leaving u_j out keeps the estimate unbiased). The
robot follows the advantage: the policy-gradient estimate mean_j A_j grad log pi(u_j | x) is
descended (costs). The actions are sampled from the policy and scored by the critic rather
than taken from the transition, so the policy gradient does not rest on the exploration in
the recorded actions (the trainer's is small, 1 % of the bounds, and the human's is off by
default); the critic still learns only the actions it sees.

One `update` per gait cycle, per phase, cfg.coma_steps times: an Adam step of the critic on
0.5 (Q(x, z, u, v) - y)^2, y = U / value_scale + gamma Q'(x', z', pi_u(x'), pi_v(z')) with the
target critic Q' (soft-updated, cfg.target_tau; COMA's target network), then one Adam step of
each policy on its counterfactual policy gradient through the new critic. Fixed loop
lengths: no lane of a vmap depends on another.
"""
from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
from flax import struct
from jax import lax

from hpcjax.learn import marl
from hpcjax.learn import networks as nets
from hpcjax.learn.config import N_PHASES, LearnConfig


def _check(cfg: LearnConfig):
    # the leave-one-out baseline needs two samples
    marl.check_static(cfg, {"coma_samples": 2, "coma_steps": 1, "critic_hidden": 1, "n_hidden": 1})


@struct.dataclass
class COMAState:
    """Every leaf has a leading axis of N_PHASES except key (raw uint32 PRNG key data)."""

    net: dict  # {'robot', 'human', 'critic'}
    target_critic: dict
    opt: dict  # Adam state per network
    key: jnp.ndarray


def init(key, cfg: LearnConfig = LearnConfig()) -> COMAState:
    """Fresh policies (means drawn as dHDP's actors), critic and an identical target."""
    _check(cfg)
    k_net, key = jax.random.split(marl.raw_key(key))
    net = marl.init_networks(k_net, cfg.n_hidden, cfg.critic_hidden, ("critic",))
    return COMAState(net=net, target_critic=net["critic"],
                     opt={k: jax.vmap(marl.adam_init)(w) for k, w in net.items()}, key=key)


def act(state: COMAState, x, z):
    """The policies' means in [-1, 1]: x (4, 4), z (2,) -> u (4, 3), v (4,)."""
    u = jax.vmap(nets.actor_apply)(state.net["robot"], x)
    v = jax.vmap(nets.actor_apply, in_axes=(0, None))(state.net["human"], z)[:, 0]
    return u, v




# ----------------------------------------------------------------------------- losses (one phase)


def td_target(target_critic, robot, human, cfg: LearnConfig, tr):
    """y = U / value_scale + gamma (1 - terminal) Q'(x', z', pi_u(x'), pi_v(z')), a constant."""
    u_n = nets.actor_apply(robot, tr["x_next"])
    v_n = nets.actor_apply(human, tr["z_next"])[0]
    q_next = marl.q(target_critic, tr["x_next"], tr["z_next"], u_n, v_n)
    return lax.stop_gradient(tr["c_total"] / cfg.value_scale + cfg.gamma * (1.0 - tr["terminal"]) * q_next)


def critic_loss(critic, tr, y):
    return 0.5 * (marl.q(critic, tr["x"], tr["z"], tr["u"], tr["v"]) - y) ** 2


def counterfactual_advantages(q_samples):
    """A_j = q_j - mean of the other samples' q (the leave-one-out counterfactual baseline)."""
    m = q_samples.shape[0]
    baseline = (jnp.sum(q_samples) - q_samples) / (m - 1)
    return q_samples - baseline


def robot_policy_loss(robot, critic, cfg: LearnConfig, tr, eps):
    """Surrogate whose gradient is mean_j A_j grad log N(u_j; pi_u(x), sigma^2), u_j = pi_u(x)
    + sigma eps_j drawn with the human's action fixed (eps (M, 3) standard normal). Returns
    (surrogate, mean A_j^2 as a diagnostic)."""
    mean = nets.actor_apply(robot, tr["x"])
    u_j = lax.stop_gradient(mean + cfg.coma_sigma * eps)
    q_j = jax.vmap(lambda a: marl.q(critic, tr["x"], tr["z"], jnp.clip(a, -1.0, 1.0), tr["v"]))(u_j)
    adv = lax.stop_gradient(counterfactual_advantages(q_j))
    logp = -0.5 * jnp.sum((u_j - mean) ** 2, -1) / cfg.coma_sigma**2
    return jnp.mean(adv * logp), jnp.mean(adv**2)


def human_policy_loss(human, critic, cfg: LearnConfig, tr, eps):
    """As robot_policy_loss for the human (eps (M,)), the robot's action fixed as taken."""
    mean = nets.actor_apply(human, tr["z"])[0]
    v_j = lax.stop_gradient(mean + cfg.coma_sigma * eps)
    q_j = jax.vmap(lambda a: marl.q(critic, tr["x"], tr["z"], tr["u"], jnp.clip(a, -1.0, 1.0)))(v_j)
    adv = lax.stop_gradient(counterfactual_advantages(q_j))
    logp = -0.5 * (v_j - mean) ** 2 / cfg.coma_sigma**2
    return jnp.mean(adv * logp), jnp.mean(adv**2)


# ----------------------------------------------------------------------------- update


def _step(cfg: LearnConfig, tr, carry, eps):
    """One critic step, then one step of each policy (one phase); eps (M, 4) standard normal
    draws: the robot's counterfactual actions from eps[:, :3], the human's from eps[:, 3]."""
    net, target, opt = carry
    net, opt = dict(net), dict(opt)
    y = td_target(target, net["robot"], net["human"], cfg, tr)
    l_c, g = jax.value_and_grad(critic_loss)(net["critic"], tr, y)
    net["critic"], opt["critic"] = marl.adam_step(net["critic"], g, opt["critic"], cfg.coma_lr_critic)
    (_, a_u), g_u = jax.value_and_grad(robot_policy_loss, has_aux=True)(
        net["robot"], net["critic"], cfg, tr, eps[:, : nets.N_U])
    (_, a_v), g_v = jax.value_and_grad(human_policy_loss, has_aux=True)(
        net["human"], net["critic"], cfg, tr, eps[:, nets.N_U])
    net["robot"], opt["robot"] = marl.adam_step(net["robot"], g_u, opt["robot"], cfg.coma_lr_robot)
    net["human"], opt["human"] = marl.adam_step(net["human"], g_v, opt["human"], cfg.coma_lr_human)
    target = marl.soft_update(target, net["critic"], cfg.target_tau)
    return (net, target, opt), {"critic_error": l_c, "robot_advantage": a_u, "human_advantage": a_v}


def _update_phase(cfg: LearnConfig, net, target, opt, eps, tr):
    (net, target, opt), info = lax.scan(partial(_step, cfg, tr), (net, target, opt), eps)
    return net, target, opt, jax.tree.map(lambda a: a[-1], info)


def update(state: COMAState, cfg: LearnConfig, x, z, u, v, U, x_next, z_next, valid=True, terminal=False):
    """One COMA learning step on the transition (x, z) --(u, v)--> (x', z') with cost U.

    x, x_next (4, 4); z, z_next (2,); u (4, 3), v (4,) network units (the actions applied);
    U the dict from hpcjax.env.cost.split_cost (its 'total' is learned) or one (4,) array; valid (4,) or scalar:
    phases to train; terminal: no bootstrap. A phase that is not valid, whose inputs are not
    finite, or whose step would leave a weight not finite keeps its networks and optimiser
    state (info['skipped']).

    Returns (state, info), info values (4,): critic_error (0.5 TD error^2 before the last
    critic step, value_scale units), robot_advantage, human_advantage (mean squared
    counterfactual advantage of the last policy step's samples), skipped, finite.
    """
    _check(cfg)
    ok, tr = marl.transitions(x, z, u, v, U, x_next, z_next, valid, terminal)
    shape = (N_PHASES, cfg.coma_steps, cfg.coma_samples, nets.N_U + nets.N_V)
    key, words = marl.draw(state.key, math.prod(shape))  # every phase's and step's draws at once
    eps = marl.normal(words).reshape(shape)
    net, target, opt, info = jax.vmap(partial(_update_phase, cfg))(state.net, state.target_critic, state.opt, eps, tr)
    ok = ok & marl.phase_finite((net, target, opt))
    keep = lambda new, old: marl.keep_where(ok, new, old)
    new = COMAState(net=keep(net, state.net), target_critic=keep(target, state.target_critic),
                    opt=keep(opt, state.opt), key=key)
    info = jax.tree.map(lambda a: jnp.where(ok, a, jnp.nan), info)
    return new, {**info, "skipped": ~ok, "finite": is_finite(new)}


def is_finite(state: COMAState):
    """(4,) bool: every network weight of the phase (online and target) is finite."""
    return marl.phase_finite((state.net, state.target_critic))
