"""MADDPG (Lowe et al. 2017) for the four phase controllers, tailored to the prosthesis, as
pure JAX (registered as "maddpg").

Per phase (vmap over phases, as dHDP): a deterministic robot actor u = pi_u(x) (4->6->3 tanh)
and human actor v = pi_v(z) (2->6->1 tanh), each with its own centralised critic that sees
both agents' observations and actions, Q_r(x, z, u, v) and Q_h(x, z, u, v) (biased tanh
networks, `networks.biased_critic_apply`), learning its own agent's part of the split cost
(hpcjax.env.cost.split_cost: robot: kinematic terms and its effort; human: symmetry terms, its effort and
the h-term; cfg.cost_mix mixes in the other's part). Target copies of all four networks
follow them by soft updates (cfg.target_tau).

One `update` call per gait cycle, per phase:
1. the transition goes into a fixed-size circular replay buffer (cfg.maddpg_buffer slots,
   arrays in the state pytree);
2. cfg.maddpg_steps times: a minibatch of cfg.maddpg_batch transitions, the newest one and
   the rest drawn uniformly from the filled slots with the state's PRNG key (the newest is
   always included, "combined experience replay", so a transition is learned from when it
   arrives even in a large buffer); each critic takes one Adam step on the mean of
   0.5 (Q_i(x, z, u, v) - y_i)^2, y_i = c_i / value_scale + gamma Q_i'(x', z', pi_u'(x'),
   pi_v'(z')) (targets' networks); each actor one Adam step on the deterministic policy
   gradient of its own critic, minimising Q_r(x, z, pi_u(x), v) (robot) and
   Q_h(x, z, u, pi_v(z)) (human) with the other agent's action from the buffer (costs, so
   actors minimise); then the targets' soft updates.

Exploration is the caller's (`act` is the greedy policy; the trainer adds actuator noise
and cfg.human_noise), and update learns from the actions it is given, which should be the
ones applied. Every loop has a fixed length, so a lane of a vmap never depends on another.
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

# a transition's fields and widths: one buffer row holds them side by side, so storing and
# sampling are one scatter and one gather (not one per field)
BUFFER_FIELDS = {"x": nets.N_X, "z": nets.N_Z, "u": nets.N_U, "v": 0, "c_robot": 0, "c_human": 0,
                 "x_next": nets.N_X, "z_next": nets.N_Z, "terminal": 0}  # 0: a scalar
ROW = sum(max(w, 1) for w in BUFFER_FIELDS.values())


def to_row(tr):
    """One transition (dict of BUFFER_FIELDS) as a buffer row (ROW,)."""
    return jnp.concatenate([jnp.reshape(tr[k], (max(w, 1),)) for k, w in BUFFER_FIELDS.items()])


def from_rows(rows):
    """Buffer rows (..., ROW) as a dict of fields (..., width) or (...) for scalars."""
    out, i = {}, 0
    for k, w in BUFFER_FIELDS.items():
        out[k] = rows[..., i : i + w] if w else rows[..., i]
        i += max(w, 1)
    return out


def _check(cfg: LearnConfig):
    marl.check_static(cfg, {"maddpg_buffer": 1, "maddpg_batch": 1, "maddpg_steps": 1, "critic_hidden": 1,
                            "n_hidden": 1})


@struct.dataclass
class MADDPGState:
    """Every leaf has a leading axis of N_PHASES except key (raw uint32 PRNG key data)."""

    net: dict  # {'robot', 'human', 'critic_robot', 'critic_human'}
    target: dict  # the same four, soft-updated copies
    opt: dict  # Adam state per network
    buffer: jnp.ndarray  # (4, maddpg_buffer, ROW) transitions as rows (from_rows reads them)
    pushes: jnp.ndarray  # (4,) int32 transitions stored so far (slot = pushes % size)
    key: jnp.ndarray


def init(key, cfg: LearnConfig = LearnConfig()) -> MADDPGState:
    """Fresh actors (drawn as dHDP's), critics, identical targets, an empty buffer."""
    _check(cfg)
    k_net, key = jax.random.split(marl.raw_key(key))
    net = marl.init_networks(k_net, cfg.n_hidden, cfg.critic_hidden, ("critic_robot", "critic_human"))
    n, size = N_PHASES, cfg.maddpg_buffer
    buffer = jnp.zeros((n, size, ROW))
    return MADDPGState(net=net, target=net, opt={k: jax.vmap(marl.adam_init)(w) for k, w in net.items()},
                       buffer=buffer, pushes=jnp.zeros(n, jnp.int32), key=key)


def act(state: MADDPGState, x, z):
    """Greedy actions in [-1, 1]: x (4, 4), z (2,) -> u (4, 3), v (4,)."""
    u = jax.vmap(nets.actor_apply)(state.net["robot"], x)
    v = jax.vmap(nets.actor_apply, in_axes=(0, None))(state.net["human"], z)[:, 0]
    return u, v




# ----------------------------------------------------------------------------- losses (one phase)


def td_targets(target: dict, cfg: LearnConfig, b):
    """y_i = c_i / value_scale + gamma (1 - terminal) Q_i'(x', z', pi_u'(x'), pi_v'(z')) for
    i = robot, human over the minibatch b (dict of (B, ...) arrays), all from the target
    networks: constants for the critics' gradients."""
    def one(tr):
        u_n = nets.actor_apply(target["robot"], tr["x_next"])
        v_n = nets.actor_apply(target["human"], tr["z_next"])[0]
        boot = cfg.gamma * (1.0 - tr["terminal"])
        return tuple(tr[f"c_{i}"] / cfg.value_scale
                     + boot * marl.q(target[f"critic_{i}"], tr["x_next"], tr["z_next"], u_n, v_n)
                     for i in ("robot", "human"))

    return lax.stop_gradient(jax.vmap(one)(b))


def critic_loss(critic, b, y):
    """Mean over the minibatch of 0.5 (Q(x, z, u, v) - y)^2."""
    q = jax.vmap(marl.q, in_axes=(None, 0, 0, 0, 0))(critic, b["x"], b["z"], b["u"], b["v"])
    return jnp.mean(0.5 * (q - y) ** 2)


def robot_actor_loss(robot, critic, b):
    """Mean Q_r(x, z, pi_u(x), v) over the minibatch, v as stored: its deterministic policy
    gradient through its own critic."""
    u = jax.vmap(nets.actor_apply, in_axes=(None, 0))(robot, b["x"])
    return jnp.mean(jax.vmap(marl.q, in_axes=(None, 0, 0, 0, 0))(critic, b["x"], b["z"], u, b["v"]))


def human_actor_loss(human, critic, b):
    """Mean Q_h(x, z, u, pi_v(z)) over the minibatch, u as stored."""
    v = jax.vmap(nets.actor_apply, in_axes=(None, 0))(human, b["z"])[:, 0]
    return jnp.mean(jax.vmap(marl.q, in_axes=(None, 0, 0, 0, 0))(critic, b["x"], b["z"], b["u"], v))


# ----------------------------------------------------------------------------- update


def _minibatch_step(cfg: LearnConfig, carry, draw):
    """Both critics one Adam step, then both actors through the new critics, then the
    targets' soft update (one phase). draw (batch,) uniform in [0, 1) picks the minibatch."""
    net, target, opt, buffer, filled, newest = carry
    idx = jnp.minimum((draw * filled).astype(jnp.int32), filled - 1).at[0].set(newest)
    b = from_rows(buffer[idx])
    y_r, y_h = td_targets(target, cfg, b)
    net, opt = dict(net), dict(opt)
    losses = {}
    for name, y in (("critic_robot", y_r), ("critic_human", y_h)):
        losses[name], g = jax.value_and_grad(critic_loss)(net[name], b, y)
        net[name], opt[name] = marl.adam_step(net[name], g, opt[name], cfg.maddpg_lr_critic)
    for name, loss, lr in (("robot", robot_actor_loss, cfg.maddpg_lr_robot),
                           ("human", human_actor_loss, cfg.maddpg_lr_human)):
        losses[name], g = jax.value_and_grad(loss)(net[name], net[f"critic_{name}"], b)
        net[name], opt[name] = marl.adam_step(net[name], g, opt[name], lr)
    target = marl.soft_update(target, net, cfg.target_tau)
    return (net, target, opt, buffer, filled, newest), losses


def _update_phase(cfg: LearnConfig, net, target, opt, buffer, pushes, draws, tr):
    size = cfg.maddpg_buffer
    slot = pushes % size
    buffer = buffer.at[slot].set(to_row(tr))
    filled = jnp.minimum(pushes + 1, size)
    carry = (net, target, opt, buffer, filled, slot)
    (net, target, opt, buffer, _, _), losses = lax.scan(
        partial(_minibatch_step, cfg), carry, draws)
    info = {"critic_robot_error": losses["critic_robot"][-1], "critic_human_error": losses["critic_human"][-1],
            "q_robot": losses["robot"][-1], "q_human": losses["human"][-1]}
    return net, target, opt, buffer, pushes + 1, info


def update(state: MADDPGState, cfg: LearnConfig, x, z, u, v, U, x_next, z_next, valid=True, terminal=False):
    """One MADDPG learning step on the transition (x, z) --(u, v)--> (x', z') with cost U.

    x, x_next (4, 4); z, z_next (2,); u (4, 3), v (4,) in network units (the actions
    applied); U the dict from hpcjax.env.cost.split_cost (or one (4,) array, then every agent's cost); valid (4,)
    or scalar bool: phases to train; terminal (4,) or scalar: no bootstrap from x'. A phase
    that is not valid, whose inputs are not finite, or whose step would leave a weight not
    finite keeps its networks, buffer and optimiser state (info['skipped']).

    Returns (state, info), info values (4,): critic_robot_error, critic_human_error (the
    minibatch's 0.5 TD error^2 before the last step, in value_scale units), q_robot, q_human
    (the actors' minibatch objectives), skipped, finite, stored (transitions in the buffer).
    """
    _check(cfg)
    ok, tr = marl.transitions(x, z, u, v, U, x_next, z_next, valid, terminal)
    tr = {k: tr[k] for k in BUFFER_FIELDS}
    shape = (N_PHASES, cfg.maddpg_steps, cfg.maddpg_batch)
    key, words = marl.draw(state.key, math.prod(shape))  # every phase's and step's draws at once
    draws = marl.uniform01(words).reshape(shape)
    net, target, opt, buffer, pushes, info = jax.vmap(partial(_update_phase, cfg))(
        state.net, state.target, state.opt, state.buffer, state.pushes, draws, tr)
    ok = ok & marl.phase_finite((net, target, opt))
    keep = lambda new, old: marl.keep_where(ok, new, old)
    new = MADDPGState(net=keep(net, state.net), target=keep(target, state.target), opt=keep(opt, state.opt),
                      buffer=keep(buffer, state.buffer), pushes=keep(pushes, state.pushes), key=key)
    info = jax.tree.map(lambda a: jnp.where(ok, a, jnp.nan), info)
    return new, {**info, "skipped": ~ok, "finite": is_finite(new),
                 "stored": jnp.minimum(new.pushes, cfg.maddpg_buffer)}


def is_finite(state: MADDPGState):
    """(4,) bool: every network weight of the phase (online and target) is finite."""
    return marl.phase_finite((state.net, state.target))
