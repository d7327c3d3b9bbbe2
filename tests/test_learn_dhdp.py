"""Known-answer tests of the dHDP learner (hpcjax.learn): a linear-quadratic plant against its
Riccati optimum, gradients against finite differences, NaN handling, batch independence and
no recompiles over traced hyper-parameters, and the algorithm registry."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
from jax.flatten_util import ravel_pytree

from hpcjax import learn
from hpcjax.env import action as env_action, cost as env_cost
from hpcjax.learn import dhdp, networks as nets
import linear_standin

# ----------------------------------------------------------------------------- the LQ plant
# s' = A s + B.u (scalar s, all three actions act), stage cost U = Q s'^2 + R |u|^2: the cost
# of the state an action leads to, plus the action's. Its minimum over u is near 0 (the
# actors drive Q to 0, the dHDP goal) and it is still linear-quadratic, with a cross term.
# The state sits in the dP slot of x; the other inputs are 0. Starts s0 in [0.5, 1]: the
# bias-free critic is odd in its input, so the test keeps s on one side of 0 (mostly).
A, B, Q, R, GAMMA = 0.9, np.array([0.5, 0.3, 0.2]), 1.0, 0.05, 0.95
# The generic learner of these known-answer tests: tanh networks, the critic on the applied
# (explored) action and the actors at the state they acted in (protocol engine-v1's learner
# rules). The authors' rules are pinned by tests/test_protocol.py and test_authors_arithmetic.py.
ENGINE_V1 = dict(activation="tanh", critic_action="applied", actor_state="previous", cost_form="engine-v1",
                 human_bound=0.05)


def riccati_value():
    """p with V*(s) = p s^2: discounted DARE on (sqrt(g) A, sqrt(g) B) with the cross term."""
    w = np.concatenate([[A], B])  # s' = w . [s; u]
    M = Q * np.outer(w, w) + np.diag([0.0, R, R, R])  # U = [s; u]^T M [s; u]
    sg = np.sqrt(GAMMA)
    return sla.solve_discrete_are(sg * np.array([[A]]), sg * B[None, :], M[:1, :1], M[1:, 1:], s=M[:1, 1:])[0, 0]


def value_iteration():
    """The same p by iterating the scalar Bellman equation (a check on the DARE call)."""
    w = np.concatenate([[A], B])
    M = Q * np.outer(w, w) + np.diag([0.0, R, R, R])
    p = 0.0
    for _ in range(3000):
        H = M + GAMMA * p * np.outer(w, w)
        p = H[0, 0] - H[0, 1:] @ np.linalg.solve(H[1:, 1:], H[1:, 0])
    return p


def embed(s):
    return jnp.zeros((4, 4)).at[:, 2].set(s)


def plant(s, u):
    return A * s + u @ jnp.asarray(B)


def lq_cost(s, u):
    return Q * plant(s, u) ** 2 + R * jnp.sum(u**2, -1)


def greedy_cost(alg, state, s0=1.0, horizon=100):
    """Discounted cost of the greedy policy from s0, per phase (each phase is a learner)."""
    def f(s, t):
        u, _ = alg.act(state, embed(s), jnp.zeros(2))
        return plant(s, u), GAMMA**t * lq_cost(s, u)

    return jax.lax.scan(f, jnp.full(4, s0), jnp.arange(horizon))[1].sum(0)


def lq_train(alg, cfg, key, n_steps, episode=5, noise=0.3, n_checks=5):
    """dHDP on the plant: episodes of `episode` steps from s0 ~ U[0.5, 1], exploration
    N(0, noise) clipped to [-1, 1]. Returns (state, greedy cost at n_checks + 1 points)."""
    k0, k1, k2 = jax.random.split(key, 3)
    state = alg.init(k0, cfg)
    starts = jax.random.uniform(k1, (n_steps // episode + 1, 4), minval=0.5, maxval=1.0)
    z = jnp.zeros(2)

    def step(carry, t):
        state, s, key = carry
        key, kn = jax.random.split(key)
        s = jnp.where(t % episode == 0, starts[t // episode], s)
        u, v = alg.act(state, embed(s), z)
        u = jnp.clip(u + noise * jax.random.normal(kn, u.shape), -1.0, 1.0)
        s_next = plant(s, u)
        state, _ = alg.update(state, cfg, embed(s), z, u, v, lq_cost(s, u), embed(s_next), z)
        return (state, s_next, key), None

    per = n_steps // n_checks

    def check(carry, i):
        carry, _ = jax.lax.scan(step, carry, i * per + jnp.arange(per))
        return carry, greedy_cost(alg, carry[0])

    (state, _, _), costs = jax.lax.scan(check, (state, jnp.zeros(4), k2), jnp.arange(n_checks))
    return state, jnp.concatenate([greedy_cost(alg, alg.init(k0, cfg))[None], costs])


def test_riccati_reference():
    assert riccati_value() == pytest.approx(value_iteration(), rel=1e-10)


def test_lq_plant_approaches_riccati_optimum():
    """16 learners (4 seeds x 4 phases), 2000 steps each: the greedy policy's discounted cost
    from s0 = 1 falls from tens of times the optimum p to within 1.6x on average (each
    within 3x). Observed over 8 seed sets: mean 1.25-1.43x, worst 1.5-2.5x, median start
    11-310x. Learning rates are below the defaults, at which the learners wander (one
    trial at 0.1: median 1.4x, worst ~6x); the plateau near 1.3x is the bias-free tanh
    critic's approximation error, not a tolerance (1e-4/1e-5 tolerances change little)."""
    alg = learn.get("single")
    cfg = learn.DHDPConfig(gamma=GAMMA, lr_critic=0.03, lr_robot=0.01, **ENGINE_V1)
    keys = jax.random.split(jax.random.key(0), 4)
    _, costs = jax.jit(jax.vmap(lambda k: lq_train(alg, cfg, k, 2000)))(keys)
    ratio = np.asarray(costs) / riccati_value()  # (seeds, checks + 1, phases)
    start, first, end = ratio[:, 0], ratio[:, 1], ratio[:, -1]
    assert np.median(start) > 5.0
    assert end.mean() < first.mean() < start.mean()
    assert end.mean() < 1.6 and end.max() < 3.0
    assert end.min() >= 1.0 - 1e-9  # nothing beats the optimum


# ----------------------------------------------------------------------------- gradients


def _random_phase(key):
    ks = jax.random.split(key, 9)
    p = jax.tree.map(lambda w: w[0], nets.init_networks(ks[0], 1))
    p["critic"] = jax.tree.map(lambda w: 10.0 * w, p["critic"])  # Q of order 1
    data = dict(
        x=0.5 * jax.random.normal(ks[1], (4,)), z=0.5 * jax.random.normal(ks[2], (2,)),
        u=jax.random.uniform(ks[3], (3,), minval=-1, maxval=1), v=jax.random.uniform(ks[4], (), minval=-1, maxval=1),
        U=jax.random.uniform(ks[5], (), maxval=3.0),
        x_next=0.5 * jax.random.normal(ks[6], (4,)), z_next=0.5 * jax.random.normal(ks[7], (2,)),
    )
    return p, data


def _central_fd(f, w, h=1e-5):
    eye = np.eye(w.size)
    return np.array([(f(w + h * e) - f(w - h * e)) / (2 * h) for e in eye])


def _rel(g, g_fd):
    return np.linalg.norm(np.asarray(g) - g_fd) / np.linalg.norm(g_fd)


@pytest.mark.parametrize("use_human", [True, False])
def test_gradients_match_finite_differences(use_human):
    cfg = learn.DHDPConfig()
    p, d = _random_phase(jax.random.key(3))
    c0, r0, h0 = p["critic"], p["robot"], p["human"]
    args = (cfg, d["x"], d["v"], d["u"], d["U"], d["x_next"], d["z_next"], False, use_human)

    # critic: the target is a constant, so finite differences hold it at the base weights
    g = jax.grad(lambda c: dhdp.critic_loss(c, r0, h0, *args))(c0)
    w0, unravel = ravel_pytree(c0)
    f = jax.jit(lambda w: dhdp.critic_loss(unravel(w), r0, h0, *args, target_critic=c0))
    assert _rel(ravel_pytree(g)[0], _central_fd(f, w0)) < 1e-6
    g_held = jax.grad(lambda c: dhdp.critic_loss(c, r0, h0, *args, target_critic=c0))(c0)
    np.testing.assert_allclose(ravel_pytree(g_held)[0], ravel_pytree(g)[0], rtol=1e-13)

    # actors: through the critic, critic weights fixed
    actors = (r0, h0)
    g = jax.grad(lambda a: dhdp.actor_loss(a[0], a[1], c0, d["x"], d["z"], use_human))(actors)
    w0, unravel = ravel_pytree(actors)
    f = jax.jit(lambda w: dhdp.actor_loss(*unravel(w), c0, d["x"], d["z"], use_human))
    assert _rel(ravel_pytree(g)[0], _central_fd(f, w0)) < 1e-6
    human_grad = np.abs(ravel_pytree(g[1])[0]).max()
    assert (human_grad > 1e-6) if use_human else (human_grad == 0.0)


def test_td_error_definition():
    """eps = U + gamma Q(x', pi_v(z'), pi_u(x')) - Q(x, v, u); terminal drops the bootstrap."""
    cfg = learn.DHDPConfig(gamma=0.9, **ENGINE_V1)
    p, d = _random_phase(jax.random.key(4))
    c, r, h = p["critic"], p["robot"], p["human"]
    q = nets.critic_apply(c, d["x"], d["v"], d["u"])
    q_next = nets.critic_apply(c, d["x_next"], nets.actor_apply(h, d["z_next"])[0], nets.actor_apply(r, d["x_next"]))
    eps = dhdp.td_error(c, r, h, cfg, d["x"], d["v"], d["u"], d["U"], d["x_next"], d["z_next"])
    assert eps == pytest.approx(float(d["U"] + 0.9 * q_next - q), abs=1e-14)
    eps_t = dhdp.td_error(c, r, h, cfg, d["x"], d["v"], d["u"], d["U"], d["x_next"], d["z_next"], terminal=True)
    assert eps_t == pytest.approx(float(d["U"] - q), abs=1e-14)


# ----------------------------------------------------------------------------- NaN safety


def _batch(key):
    k = jax.random.split(key, 4)
    x = 0.5 * jax.random.normal(k[0], (4, 4))
    z = 0.5 * jax.random.normal(k[1], (2,))
    return x, z, 0.9 * x, 0.9 * z, jax.random.uniform(k[2], (4,), minval=1.0, maxval=2.0)


def _phase_equal(a, b, i):
    return all(np.array_equal(u[i], w[i]) for u, w in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_nan_inputs_skip_the_phase():
    alg = learn.get("cmarl")
    cfg = learn.DHDPConfig()
    state = alg.init(jax.random.key(0), cfg)
    x, z, xn, zn, U = _batch(jax.random.key(1))
    u, v = alg.act(state, x, z)
    update = jax.jit(alg.update)

    x_bad = x.at[1, 2].set(jnp.nan)
    U_bad = U.at[2].set(jnp.nan)
    xn_bad = xn.at[3, 0].set(jnp.inf)
    new, info = update(state, cfg, x_bad, z, u, v, U_bad, xn_bad, zn)
    np.testing.assert_array_equal(info["skipped"], [False, True, True, True])
    assert bool(jnp.all(learn.is_finite(new))) and bool(jnp.all(info["finite"]))
    for i in (1, 2, 3):
        assert _phase_equal(new, state, i)
    assert not _phase_equal(new, state, 0)
    assert int(info["critic_epochs"][1]) == 0 and int(info["actor_epochs"][1]) == 0

    # a NaN in the shared human state skips every phase; valid=False skips too
    new, info = update(state, cfg, x, z.at[0].set(jnp.nan), u, v, U, xn, zn)
    assert bool(jnp.all(info["skipped"])) and all(_phase_equal(new, state, i) for i in range(4))
    new, info = update(state, cfg, x, z, u, v, U, xn, zn, jnp.array([True, False, True, True]))
    np.testing.assert_array_equal(info["skipped"], [False, True, False, False])
    assert _phase_equal(new, state, 1)


def test_reinit_if_bad():
    cfg = learn.DHDPConfig()
    state = learn.init(jax.random.key(0), cfg)
    poisoned = state.replace(robot={**state.robot, "W1": state.robot["W1"].at[3, 0, 0].set(jnp.nan)})
    np.testing.assert_array_equal(learn.is_finite(poisoned), [True, True, True, False])
    fresh = jax.jit(learn.reinit_if_bad)(jax.random.key(9), poisoned, jnp.array([True, False, False, False]))
    assert bool(jnp.all(learn.is_finite(fresh)))
    for i in (1, 2):
        assert _phase_equal(fresh, state, i)
    for i in (0, 3):
        assert not _phase_equal(fresh, state, i)
    assert abs(float(jnp.max(jnp.abs(fresh.critic["W1"][0])))) <= nets.CRITIC_SCALE


def test_explore_masks_in_band_phases():
    cfg = learn.DHDPConfig()
    u = jnp.zeros((4, 3))
    in_band = jnp.array([True, False, True, False])
    noisy = jax.vmap(lambda k: env_action.explore(k, u, cfg.action_bounds, in_band, cfg.actuator_noise))(
        jax.random.split(jax.random.key(0), 4000))
    assert bool(jnp.all(noisy[:, in_band] == 0.0))
    std = np.asarray(jnp.std(noisy, axis=0))[~np.asarray(in_band)]
    np.testing.assert_allclose(std, 0.01 * np.asarray(cfg.action_bounds)[~np.asarray(in_band)], rtol=0.06)


# ----------------------------------------------------------------------------- vmap and jit


def _short_run(cfg, key, n_steps=15):
    """cmarl on a random linear walker stand-in, the human state moving with the robot's."""
    return linear_standin.short_run("cmarl", cfg, key, n_steps, cost_of_next=False)


def test_vmap_over_learning_rates_matches_separate_runs():
    key = jax.random.key(5)
    lrs = jnp.array([0.1, 0.03])
    cfg = learn.DHDPConfig()
    batched = jax.jit(jax.vmap(lambda lr: _short_run(cfg.replace(lr_critic=lr, lr_robot=lr), key)))(lrs)
    single = jax.jit(lambda c: _short_run(c, key))
    epochs = []
    for i, lr in enumerate([0.1, 0.03]):
        state, info = single(cfg.replace(lr_critic=lr, lr_robot=lr))
        for a, b in zip(jax.tree.leaves(batched[0]), jax.tree.leaves(state)):
            np.testing.assert_allclose(a[i], b, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(batched[1]["critic_epochs"][i], info["critic_epochs"])
        epochs.append(np.asarray(info["critic_epochs"]))
    assert not np.array_equal(*epochs)  # the lanes stopped at different epochs: freezing mattered
    assert single._cache_size() == 1


def test_traced_hyperparameters_do_not_recompile():
    key = jax.random.key(6)
    run = jax.jit(lambda c: _short_run(c, key, n_steps=3))
    cfg = learn.DHDPConfig()
    out = [run(cfg), run(cfg.replace(lr_critic=0.05, gamma=0.9, mu=1.0, critic_tol=1e-4,
                                     R_x=2.0 * cfg.R_x, action_bounds=0.5 * cfg.action_bounds))]
    assert run._cache_size() == 1
    assert not np.allclose(out[0][0].critic["W1"], out[1][0].critic["W1"])
    run(cfg.replace(max_epochs=5))  # a static field is part of the jit key
    assert run._cache_size() == 2


# ----------------------------------------------------------------------------- registry


def test_registry_rejects_unknown_names():
    with pytest.raises(ValueError, match=r"unknown algorithm 'qmix'.*cmarl.*coma.*maddpg.*single"):
        learn.get("qmix")
    with pytest.raises(ValueError, match="already registered"):
        learn.register(learn.ALGORITHMS["cmarl"])
    assert set(learn.ALGORITHMS) >= {"cmarl", "single"}
    assert learn.get("cmarl").uses_human and not learn.get("single").uses_human


def test_cmarl_and_single_differ_single_ignores_v():
    cmarl, single = learn.get("cmarl"), learn.get("single")
    cfg = learn.DHDPConfig(**ENGINE_V1)
    state = cmarl.init(jax.random.key(0), cfg)
    x, z, xn, zn, _ = _batch(jax.random.key(1))
    u, v = cmarl.act(state, x, z)
    assert bool(jnp.any(v != 0.0))
    u_s, v_s = single.act(state, x, z)
    np.testing.assert_array_equal(u_s, u)
    np.testing.assert_array_equal(v_s, 0.0)

    # cost: single has no v and no h-term; cmarl's h-term reads the intact step length
    lam_i = 0.78
    vbar = (lam_i - cfg.lam_ref) / cfg.human_bound
    base = jnp.sum(cfg.R_x * x**2, -1) + jnp.sum(cfg.R_u * u**2, -1)
    np.testing.assert_allclose(single.cost(cfg, x, u, v, lam_i), base, rtol=1e-14)
    np.testing.assert_allclose(cmarl.cost(cfg, x, u, v, lam_i),
                               base + cfg.R_v * v**2 + cfg.mu * (v - vbar) ** 2, rtol=1e-14)
    np.testing.assert_allclose(env_cost.human_target(cfg, 1.0), 1.0)  # clipped

    U = cmarl.cost(cfg, x, u, v, lam_i)
    upd_c, upd_s = jax.jit(cmarl.update), jax.jit(single.update)
    s_a, _ = upd_s(state, cfg, x, z, u, v, U, xn, zn)
    s_b, _ = upd_s(state, cfg, x, z, u, -v, U, xn, zn)
    for a, b in zip(jax.tree.leaves(s_a), jax.tree.leaves(s_b)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(s_a.human), jax.tree.leaves(state.human)):
        np.testing.assert_array_equal(a, b)  # single never trains the human actor
    _, info = upd_s(state, cfg, x, z.at[0].set(jnp.nan), u, v.at[1].set(jnp.nan), U, xn, zn)
    assert not bool(jnp.any(info["skipped"]))  # single reads neither v nor z
    c_a, _ = upd_c(state, cfg, x, z, u, v, U, xn, zn)
    c_b, _ = upd_c(state, cfg, x, z, u, -v, U, xn, zn)
    assert not np.allclose(c_a.critic["W1"], c_b.critic["W1"])
    assert not np.allclose(c_a.human["W1"], state.human["W1"])
    assert not np.allclose(c_a.critic["W1"], s_a.critic["W1"])


def test_biased_critic_option():
    """critic_bias=True gives the critic hidden and output biases (so Q need not be odd in its
    inputs); updates and re-initialisation keep that structure and stay finite."""
    cfg = learn.DHDPConfig(critic_bias=True)
    s = dhdp.init(jax.random.key(0), cfg)
    assert set(s.critic) == {"W1", "b1", "W2", "b2"}
    x, z = 0.1 * jnp.ones((4, 4)), 0.1 * jnp.ones(2)
    u, v = dhdp.act(s, x, z)
    q = lambda c, sign: dhdp._q(jax.tree.map(lambda a: a[0], c), sign * x[0], sign * v[0], sign * u[0])
    s2 = s.replace(critic={**s.critic, "b2": s.critic["b2"] + 1.0})
    assert abs(float(q(s2.critic, 1.0) + q(s2.critic, -1.0))) > 1.0  # not odd
    new, info = jax.jit(lambda s: dhdp.update(s, cfg, x, z, u, v, jnp.ones(4), x, z))(s)
    assert bool(jnp.all(info["finite"])) and int(jnp.max(info["critic_epochs"])) > 0
    assert not np.allclose(new.critic["b1"], s.critic["b1"])
    fresh = dhdp.reinit_if_bad(jax.random.key(1), new, True)
    assert set(fresh.critic) == {"W1", "b1", "W2", "b2"}
