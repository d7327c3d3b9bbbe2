"""The COMA and MADDPG baselines (hpcjax.learn.coma, hpcjax.learn.maddpg): the cost split,
known answers on a linear-quadratic plant with both agents acting, the counterfactual
policy gradient against its exact value, targets and the replay buffer, NaN handling, batch
independence, and a short walker run of each through the unchanged trainer."""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import test_learn_dhdp as lqd  # the LQ plant and its Riccati optimum (module import: its tests are not re-collected)
from hpcjax import learn
from hpcjax.env import cost as env_cost
from hpcjax.learn import coma, maddpg, marl
from hpcjax.learn import networks as nets
from hpcjax.learn import registry
import linear_standin

# outside the quick tier (-m "not slow"): the baselines' walker runs; the quick tier keeps test_learn_dhdp
pytestmark = pytest.mark.slow

NAMES = ("coma", "maddpg")
ROOT = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- cost split


def _random_inputs(key):
    k = jax.random.split(key, 4)
    x = jax.random.normal(k[0], (4, 4))
    u = jax.random.uniform(k[1], (4, 3), minval=-1, maxval=1)
    v = jax.random.uniform(k[2], (4,), minval=-1, maxval=1)
    return x, u, v


@pytest.mark.parametrize("cost_form", ["authors", "engine-v1"])
def test_cost_split_sums_to_the_shared_cost(cost_form):
    cfg = learn.LearnConfig(cost_form=cost_form, human_bound=0.15 if cost_form == "authors" else 0.05)
    x, u, v = _random_inputs(jax.random.key(0))
    lam = 0.78
    c = env_cost.split_cost(cfg, x, u, v, lam)
    np.testing.assert_array_equal(c["total"], env_cost.stage_cost(cfg, x, u, v, lam, use_human=True))
    np.testing.assert_allclose(c["robot"] + c["human"], c["total"], rtol=1e-13)
    if cost_form == "authors":  # mu = lam_i - 0.15 v - lam_o, in metres
        h = lam - 0.15 * v - cfg.lam_ref
    else:  # v - vbar in action units
        h = v - (lam - cfg.lam_ref) / cfg.human_bound
    robot = 25.0 * (x[:, 2] ** 2 + x[:, 3] ** 2) + 0.25 * jnp.sum(u**2, -1)
    human = 6.25 * (x[:, 0] ** 2 + x[:, 1] ** 2) + 2.5 * v**2 + 25.0 * h**2
    np.testing.assert_allclose(c["robot"], robot, rtol=1e-13)
    np.testing.assert_allclose(c["human"], human, rtol=1e-13)
    # cost_mix adds a share of the other agent's part; 1 gives both the shared cost
    half = env_cost.split_cost(cfg.replace(cost_mix=0.5), x, u, v, lam)
    np.testing.assert_allclose(half["robot"], robot + 0.5 * human, rtol=1e-13)
    np.testing.assert_allclose(half["human"], human + 0.5 * robot, rtol=1e-13)
    one = env_cost.split_cost(cfg.replace(cost_mix=1.0), x, u, v, lam)
    np.testing.assert_allclose(one["robot"], c["total"], rtol=1e-13)
    np.testing.assert_allclose(one["human"], c["total"], rtol=1e-13)
    for name in NAMES:
        got = learn.get(name).cost(cfg, x, u, v, lam)
        assert set(got) == {"total", "robot", "human"}
        np.testing.assert_array_equal(got["total"], c["total"])
    with pytest.raises(ValueError, match="'total'"):
        marl.as_parts({"robot": c["robot"]})


def test_bad_sizes_are_refused_by_name():
    with pytest.raises(ValueError, match=r"coma_samples = 1 \(must be >= 2\)"):
        coma.init(jax.random.key(0), learn.LearnConfig(coma_samples=1))
    with pytest.raises(ValueError, match=r"maddpg_batch = 0 .*maddpg_steps = 0"):
        maddpg.init(jax.random.key(0), learn.LearnConfig(maddpg_batch=0, maddpg_steps=0))
    # and the config files reach the new fields
    from hpcjax.train.config import config_from_dict

    cfg = config_from_dict({"learn": {"cost_mix": 0.25, "maddpg_batch": 8, "coma_sigma": 0.1}})
    assert cfg.learn.cost_mix == 0.25 and cfg.learn.maddpg_batch == 8 and cfg.learn.coma_sigma == 0.1


# ----------------------------------------------------------------------------- interface


def _batch(key):
    k = jax.random.split(key, 4)
    x = 0.5 * jax.random.normal(k[0], (4, 4))
    z = 0.5 * jax.random.normal(k[1], (2,))
    return x, z, 0.9 * x, 0.9 * z


@pytest.mark.parametrize("name", NAMES)
def test_interface_through_the_registry(name):
    alg = registry.get(name)
    assert alg.name == name and alg.uses_human and alg.description
    cfg = learn.LearnConfig()
    state = jax.jit(alg.init)(jax.random.PRNGKey(0), cfg)  # the trainer's raw uint32 keys
    same = alg.init(jax.random.key(0), cfg)  # and typed keys
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(same)):
        np.testing.assert_array_equal(a, b)
    x, z, xn, zn = _batch(jax.random.key(1))
    u, v = alg.act(state, x, z)
    assert u.shape == (4, 3) and v.shape == (4,)
    assert bool(jnp.all(jnp.abs(u) <= 1.0)) and bool(jnp.all(jnp.abs(v) <= 1.0))
    U = alg.cost(cfg, xn, u, v, 0.77)
    new, info = jax.jit(alg.update)(state, cfg, x, z, u, v, U, xn, zn)
    assert jax.tree.structure(new) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(state)):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert all(np.shape(a) == (4,) for a in info.values()), {k: np.shape(a) for k, a in info.items()}
    assert not bool(jnp.any(info["skipped"])) and bool(jnp.all(info["finite"]))
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in info.values())
    # every network moved, and the key advanced
    for k in new.net:
        assert not np.allclose(new.net[k]["W1"], state.net[k]["W1"]), k
    assert not np.array_equal(new.key, state.key)
    # a plain (4,) cost is every agent's cost
    ok, tr = marl.transitions(x, z, u, v, U["total"], xn, zn, True, False)
    assert bool(jnp.all(ok))
    for k in ("c_total", "c_robot", "c_human"):
        np.testing.assert_array_equal(tr[k], U["total"])


def test_maddpg_networks_and_buffer():
    """Targets start as copies and follow by soft updates; the buffer is circular and holds
    what it was given."""
    cfg = learn.LearnConfig(maddpg_buffer=3, maddpg_batch=4, target_tau=0.1)
    state = maddpg.init(jax.random.key(0), cfg)
    assert set(state.net) == {"robot", "human", "critic_robot", "critic_human"}
    assert state.net["critic_robot"]["W1"].shape == (4, cfg.critic_hidden, 10)  # [x; z; u; v]
    assert state.buffer.shape == (4, 3, maddpg.ROW)
    for a, b in zip(jax.tree.leaves(state.net), jax.tree.leaves(state.target)):
        np.testing.assert_array_equal(a, b)
    update = jax.jit(maddpg.update)
    given = []
    for i in range(5):
        x, z, xn, zn = _batch(jax.random.key(10 + i))
        u, v = maddpg.act(state, x, z)
        U = env_cost.split_cost(cfg, xn, u, v, 0.77)
        old = state
        state, info = update(state, cfg, x, z, u, v, U, xn, zn)
        given.append({"x": x, "z": jnp.broadcast_to(z, (4, 2)), "u": u, "v": v, "c_robot": U["robot"],
                      "c_human": U["human"], "x_next": xn, "z_next": jnp.broadcast_to(zn, (4, 2)),
                      "terminal": jnp.zeros(4)})
        t_expect = jax.tree.map(lambda t, o: 0.9 * t + 0.1 * o, old.target, state.net)
        for a, b in zip(jax.tree.leaves(state.target), jax.tree.leaves(t_expect)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(state.pushes, 5)
    np.testing.assert_array_equal(info["stored"], 3)
    stored = maddpg.from_rows(state.buffer)
    for slot, i in ((0, 3), (1, 4), (2, 2)):  # pushes 3 and 4 overwrote slots 0 and 1
        for k, a in given[i].items():
            np.testing.assert_array_equal(stored[k][:, slot], a, err_msg=k)


# ----------------------------------------------------------------------------- COMA's gradient


def test_counterfactual_baseline_and_policy_gradient():
    """The leave-one-out baseline, and the score-function gradient through the counterfactual
    samples against the exact gradient of the objective it estimates, E Q(pi(x) + sigma eps)
    with the other agent's action held (Gauss-Hermite quadrature; sigma small enough that
    clipping to [-1, 1] does not touch the nodes). Observed errors at these sizes over six
    initial networks: 0.4-2.5 %."""
    q = jnp.array([1.0, 2.0, 4.0, 7.0])
    np.testing.assert_allclose(coma.counterfactual_advantages(q), q - (q.sum() - q) / 3, rtol=1e-15)

    sigma = 0.1
    cfg = learn.LearnConfig(coma_sigma=sigma)
    p = jax.tree.map(lambda w: w[0], coma.init(jax.random.key(2), cfg).net)
    p["critic"] = jax.tree.map(lambda w: 10.0 * w, p["critic"])  # a curved critic
    x, z, _, _ = _batch(jax.random.key(3))
    tr = {"x": x[0], "z": z, "u": jnp.array([0.2, -0.3, 0.1]), "v": jnp.array(0.4)}
    nodes, w = np.polynomial.hermite_e.hermegauss(20)  # E f(eps), eps ~ N(0, 1)
    w = w / w.sum()
    nodes3 = np.stack(np.meshgrid(nodes, nodes, nodes, indexing="ij"), -1).reshape(-1, 3)
    w3 = np.prod(np.stack(np.meshgrid(w, w, w, indexing="ij"), -1).reshape(-1, 3), -1)
    q_u = lambda a: marl.q(p["critic"], tr["x"], tr["z"], a, tr["v"])  # the human's action held
    q_v = lambda a: marl.q(p["critic"], tr["x"], tr["z"], tr["u"], a)  # the robot's held

    def exact_robot(robot, e, w):
        mean = nets.actor_apply(robot, tr["x"])
        return jnp.sum(w * jax.vmap(q_u)(mean + sigma * e))

    def exact_human(human, e, w):
        mean = nets.actor_apply(human, tr["z"])[0]
        return jnp.sum(w * jax.vmap(q_v)(mean + sigma * e))

    m = 40_000  # antithetic pairs (eps, -eps)
    eps_u = jax.random.normal(jax.random.key(4), (m, 3))
    eps_v = jax.random.normal(jax.random.key(5), (m,))
    cases = ((coma.robot_policy_loss, exact_robot, "robot", jnp.concatenate([eps_u, -eps_u]), nodes3, w3),
             (coma.human_policy_loss, exact_human, "human", jnp.concatenate([eps_v, -eps_v]), nodes, w))
    for loss, exact, actor, eps, e, we in cases:
        g_sf = jax.jit(jax.grad(lambda a, eps: loss(a, p["critic"], cfg, tr, eps)[0]))(p[actor], eps)
        g_ex = jax.jit(jax.grad(exact))(p[actor], jnp.asarray(e), jnp.asarray(we))
        a, b = (ravel_pytree(g)[0] for g in (g_sf, g_ex))
        assert float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b)) < 0.05, actor


# ----------------------------------------------------------------------------- NaN safety


def _phase_equal(a, b, i):
    """Phase i of two states is the same (the key, shared by the phases, is left out)."""
    strip = lambda s: s.replace(key=jnp.zeros(2, jnp.uint32))
    return all(np.array_equal(u[i], w[i]) for u, w in zip(jax.tree.leaves(strip(a)), jax.tree.leaves(strip(b)))
               if np.ndim(u) and np.shape(u)[0] == 4)


@pytest.mark.parametrize("name", NAMES)
def test_nan_inputs_skip_the_phase(name):
    alg = learn.get(name)
    cfg = learn.LearnConfig()
    state = alg.init(jax.random.key(0), cfg)
    x, z, xn, zn = _batch(jax.random.key(1))
    u, v = alg.act(state, x, z)
    U = alg.cost(cfg, xn, u, v, 0.77)
    jitted = jax.jit(alg.update)
    all4 = jnp.ones(4, bool)
    update = lambda *a, valid=all4: jitted(*a, valid)  # one signature: one compile

    bad_U = {**U, "human": U["human"].at[2].set(jnp.nan)}
    new, info = update(state, cfg, x.at[1, 2].set(jnp.nan), z, u, v, bad_U, xn.at[3, 0].set(jnp.inf), zn)
    np.testing.assert_array_equal(info["skipped"], [False, True, True, True])
    assert bool(jnp.all(info["finite"])) and all(bool(jnp.all(jnp.isfinite(w))) for w in jax.tree.leaves(new)
                                                 if jnp.issubdtype(w.dtype, jnp.inexact))
    for i in (1, 2, 3):
        assert _phase_equal(new, state, i)  # networks, optimiser, and buffer (MADDPG)
    assert not _phase_equal(new, state, 0)

    new, info = update(state, cfg, x, z.at[0].set(jnp.nan), u, v, U, xn, zn)  # the shared z
    assert bool(jnp.all(info["skipped"])) and all(_phase_equal(new, state, i) for i in range(4))
    new, info = update(state, cfg, x, z, u, v, U, xn, zn, valid=jnp.array([True, False, True, True]))
    np.testing.assert_array_equal(info["skipped"], [False, True, False, False])
    assert _phase_equal(new, state, 1)
    assert np.isnan(info["critic_error" if name == "coma" else "critic_robot_error"][1])

    # a step that would make a weight non-finite is refused too (an infinite learning rate)
    lr = {"coma": "coma_lr_critic", "maddpg": "maddpg_lr_critic"}[name]
    new, info = update(state, cfg.replace(**{lr: jnp.inf}), x, z, u, v, U, xn, zn)
    assert bool(jnp.all(info["skipped"])) and all(_phase_equal(new, state, i) for i in range(4))


# ----------------------------------------------------------------------------- vmap and jit


def _short_run(name, cfg, key, n_steps=12):
    """A random linear walker stand-in, the human state moving with the robot's."""
    return linear_standin.short_run(name, cfg, key, n_steps)


@pytest.mark.parametrize("name", NAMES)
def test_vmap_over_seeds_matches_separate_runs(name):
    cfg = learn.LearnConfig(maddpg_buffer=8, maddpg_batch=4)
    keys = jax.random.split(jax.random.key(5), 2)
    batched = jax.jit(jax.vmap(lambda k: _short_run(name, cfg, k)))(keys)
    single = jax.jit(lambda c, k: _short_run(name, c, k))
    for i in range(2):
        state, info = single(cfg, keys[i])
        for a, b in zip(jax.tree.leaves(batched[0]), jax.tree.leaves(state)):
            np.testing.assert_allclose(a[i], b, rtol=0, atol=1e-12)
    assert not np.allclose(batched[0].net["robot"]["W1"][0], batched[0].net["robot"]["W1"][1])
    # traced hyper-parameters do not recompile
    p = name + "_lr_critic"
    other = single(cfg.replace(gamma=0.9, cost_mix=0.3, target_tau=0.2, value_scale=10.0, **{p: 0.05}), keys[0])
    assert single._cache_size() == 1
    assert not np.allclose(other[0].net["robot"]["W1"], state.net["robot"]["W1"])


# ----------------------------------------------------------------------------- known answer (LQ)
# The dHDP test's plant (s' = A s + B.u in the dP slot of x, cost Q s'^2 + R |u|^2, Riccati
# optimum p s^2) with the human acting too: the split cost of `env_cost.split_cost` with R_x = (0, 0,
# Q, 0), R_u = R, R_v, mu, and a constant human state z (the human's optimum does not depend
# on s): the robot part is the LQ cost, the human part R_v v^2 + mu (v - vbar)^2 is least at
# v* = mu vbar / (R_v + mu). Both agents explore with N(0, 0.3) noise, clipped to [-1, 1].

Z = jnp.array([0.5, 0.5])
LAM, VBAR = 0.78, 0.6  # (LAM - lam_ref) / human_bound
R_V, MU = 0.1, 1.0
V_STAR = MU * VBAR / (R_V + MU)
HORIZON = 100


def lq_config(**kw):
    # the h-term in action units (cost_form engine-v1), so vbar = (LAM - lam_ref) / human_bound
    return learn.LearnConfig(gamma=lqd.GAMMA, value_scale=1.0, R_x=jnp.array([0.0, 0.0, lqd.Q, 0.0]),
                             R_u=jnp.full(3, lqd.R), R_v=R_V, mu=MU, cost_form="engine-v1",
                             human_bound=0.05).replace(**kw)


def human_optimum():
    """The least discounted human cost over HORIZON steps: R_v mu vbar^2 / (R_v + mu) a step."""
    return R_V * MU * VBAR**2 / (R_V + MU) * (1 - lqd.GAMMA**HORIZON) / (1 - lqd.GAMMA)


def greedy_costs(alg, cfg, state, s0=1.0):
    """Discounted robot and human parts of the greedy policy's cost from s0, per phase, and
    the human's action."""
    def f(s, t):
        u, v = alg.act(state, lqd.embed(s), Z)
        s_next = lqd.plant(s, u)
        c = alg.cost(cfg, lqd.embed(s_next), u, v, LAM)
        return s_next, (lqd.GAMMA**t * c["robot"], lqd.GAMMA**t * c["human"], v)

    _, (c_r, c_h, v) = jax.lax.scan(f, jnp.full(4, s0), jnp.arange(HORIZON))
    return c_r.sum(0), c_h.sum(0), v[-1]


def lq_train(alg, cfg, key, n_steps, episode=5, noise=0.3, n_checks=5):
    """Episodes of `episode` steps from s0 ~ U[0.5, 1]. Returns the greedy costs and v at
    n_checks + 1 points (the first: the initial policy)."""
    k0, k1, k2 = jax.random.split(key, 3)
    state = alg.init(k0, cfg)
    starts = jax.random.uniform(k1, (n_steps // episode + 1, 4), minval=0.5, maxval=1.0)

    def step(carry, t):
        state, s, key = carry
        key, ku, kv = jax.random.split(key, 3)
        s = jnp.where(t % episode == 0, starts[t // episode], s)
        u, v = alg.act(state, lqd.embed(s), Z)
        u = jnp.clip(u + noise * jax.random.normal(ku, u.shape), -1.0, 1.0)
        v = jnp.clip(v + noise * jax.random.normal(kv, v.shape), -1.0, 1.0)
        s_next = lqd.plant(s, u)
        U = alg.cost(cfg, lqd.embed(s_next), u, v, LAM)
        state, _ = alg.update(state, cfg, lqd.embed(s), Z, u, v, U, lqd.embed(s_next), Z)
        return (state, s_next, key), None

    per = n_steps // n_checks

    def check(carry, i):
        carry, _ = jax.lax.scan(step, carry, i * per + jnp.arange(per))
        return carry, greedy_costs(alg, cfg, carry[0])

    _, later = jax.lax.scan(check, (state, jnp.zeros(4), k2), jnp.arange(n_checks))
    first = greedy_costs(alg, cfg, state)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, later)


def lq_ratios(name, seed=0, n_steps=2000, seeds=4):
    """(robot cost / p s0^2, human cost / its optimum, v), each (seeds, checks + 1, phases)."""
    alg = learn.get(name)
    keys = jax.random.split(jax.random.key(seed), seeds)
    c_r, c_h, v = jax.jit(jax.vmap(lambda k: lq_train(alg, lq_config(), k, n_steps)))(keys)
    return np.asarray(c_r) / lqd.riccati_value(), np.asarray(c_h) / human_optimum(), np.asarray(v)


# Bounds: the test runs seed set 0; they hold with margin over 8 seed sets (seeds 0-7) of 16
# learners each (4 seeds x 4 phases, 2000 steps, default hyper-parameters but value_scale 1
# for this plant's unit costs). Observed at the end over the 8 sets, as robot cost / Riccati
# optimum, human cost / its optimum, |v - v*| (v* = 0.545); "2nd" is the second-worst of 16:
#   maddpg: robot mean 1.31-1.38, 2nd 1.42-1.62, worst 1.47-1.87; human mean 1.03-1.32,
#           2nd 1.05-1.11 (one learner in 128 left the optimum late: 5.5); |v - v*| median
#           0.027-0.041, 2nd 0.040-0.056; after 400 steps the robot is at 1.4-2.0 on average
#   coma:   robot mean 1.37-1.82, 2nd 1.80-3.12, worst 1.81-3.56; human mean 1.18-1.30,
#           2nd 1.44-2.30; |v - v*| median 0.041-0.095, 2nd 0.115-0.196; after 400 steps the
#           robot is at 4.3-141 on average: slower, and still improving at 2000. Its one critic
#           learns the human's small part of the shared cost next to the robot's larger one.
#   initial policies: median 14-1000x the robot's optimum, 2.4-22x the human's.
# The plateaus are the critics' approximation error.
LQ_BOUNDS = {
    # name: robot (mean, 2nd, worst), human (mean, 2nd), |v - v*| (median, 2nd)
    "coma": ((2.2, 4.0, 5.0), (1.5, 2.8), (0.13, 0.25)),
    "maddpg": ((1.6, 2.0, 2.5), (1.5, 1.3), (0.06, 0.1)),
}


def _second_worst(a):
    return np.sort(np.ravel(a))[-2]


@pytest.mark.parametrize("name", NAMES)
def test_lq_plant_both_agents_approach_the_optimum(name):
    robot, human, v = lq_ratios(name)
    (r_mean, r_2nd, r_max), (h_mean, h_2nd), (v_med, v_2nd) = LQ_BOUNDS[name]
    assert np.median(robot[:, 0]) > 5.0 and np.median(human[:, 0]) > 2.0  # the initial policies are poor
    r, h, dv = robot[:, -1], human[:, -1], np.abs(v[:, -1] - V_STAR)
    assert r.mean() < r_mean and _second_worst(r) < r_2nd and r.max() < r_max
    assert h.mean() < h_mean and _second_worst(h) < h_2nd
    assert np.median(dv) < v_med and _second_worst(dv) < v_2nd
    assert robot.min() >= 1.0 - 1e-9 and human.min() >= 1.0 - 1e-9  # nothing beats the optimum


# ----------------------------------------------------------------------------- the walker


@pytest.mark.parametrize("name", NAMES)
def test_short_walker_run_through_the_runner(name, walker):
    """2 trials x 4 learning steps on the walker with the unchanged trainer: finite records
    and learner state, the shared cost recorded, and the learner trained where it could."""
    from hpcjax.io import read_impedance_csv
    from hpcjax.run import engine
    from hpcjax.run.trials import batch as make_batch
    from hpcjax.train import trial

    alg = learn.get(name)
    imps = read_impedance_csv(ROOT / "experiments" / "quick_impedances.csv")[:2]
    batch = make_batch([0], imps)
    cfg = trial.TrialConfig(steps=4)
    out = engine.train(cfg, alg, batch, chunk=4, walker=walker)
    rec, state = out.records, out.state
    assert rec.stage_cost.shape == (2, 4, 4) and rec.impedance.shape == (2, 4, 12)
    assert np.isfinite(rec.impedance).all() and np.isfinite(rec.u).all() and np.isfinite(rec.v).all()
    assert np.isnan(rec.stage_cost[:, 0]).all()  # no transition before the first step
    assert np.isfinite(rec.stage_cost[:, 1:]).all() and (rec.stage_cost[:, 1:] >= 0).all()
    assert all(np.isfinite(a).all() for a in jax.tree.leaves(state.learner) if np.asarray(a).dtype.kind == "f")
    fresh = jax.vmap(lambda k: alg.init(jax.random.split(k)[0], cfg.learn))(batch.keys())
    moved = np.abs(np.asarray(state.learner.net["robot"]["W1"]) - np.asarray(fresh.net["robot"]["W1"])).max((2, 3))
    trained = rec.valid[:, 1:].any(1)  # a trial with a valid transition updated its learner
    assert trained.any() and (moved[trained] > 0).any(1).all()
    if name == "maddpg":
        assert (state.learner.pushes[trained] > 0).any(1).all()
