"""What action the learner is handed. engine-v1 (critic_action "applied"): the one applied,
the robot's exploration noise included, and the human explores when learn.human_noise > 0.
authors ("policy"): the policy's own action (after the in-band x 0.2); the noise only moves
the walker."""
import jax
import jax.numpy as jnp
import numpy as np

from hpcjax.control import fsic
from hpcjax.learn import registry
from hpcjax.train import protocol, trial


def test_learner_sees_applied_actions_and_human_explores(walker):
    algo = registry.get("cmarl")
    cfg = protocol.config("engine-v1").replace(steps=2)
    cfg = cfg.replace(learn=cfg.learn.replace(actuator_noise=0.5, human_noise=0.5))
    init = np.asarray(fsic.TARGET) * 1.05
    s0 = trial.init(cfg, algo, jax.random.PRNGKey(3), init)
    s1, rec = jax.jit(trial.make_step(cfg, algo, walker))(s0, None)
    s1, rec = jax.tree.map(np.asarray, (s1, rec))
    bounds = np.asarray(cfg.learn.action_bounds)
    # the action stored for the next update is the applied increment in network units
    np.testing.assert_allclose(s1.u * bounds, rec.u, rtol=1e-12, atol=1e-15)
    greedy_u, greedy_v = jax.tree.map(np.asarray, algo.act(s1.learner, jnp.asarray(s1.x), jnp.asarray(s1.z)))
    explored = rec.status != 1
    assert explored.any()
    assert not np.allclose(s1.u[explored], greedy_u[explored])  # noise on phases out of the band
    np.testing.assert_allclose(s1.u[~explored], greedy_u[~explored], rtol=1e-12)
    assert not np.allclose(s1.v, greedy_v) and np.all(np.abs(s1.v) <= 1.0)  # the human explored
    # and the applied impedance moved by exactly the recorded increment
    np.testing.assert_allclose(s1.impedance, trial.clip_impedance(cfg, init + rec.u.reshape(12)), rtol=1e-12)


def test_authors_learner_sees_the_policy_action(walker):
    algo = registry.get("cmarl")
    cfg = trial.TrialConfig(steps=2)
    cfg = cfg.replace(learn=cfg.learn.replace(actuator_noise=0.5))
    init = np.asarray(fsic.TARGET) * 1.05
    s0 = trial.init(cfg, algo, jax.random.PRNGKey(3), init)
    s1, rec = jax.tree.map(np.asarray, jax.jit(trial.make_step(cfg, algo, walker))(s0, None))
    greedy_u, _ = jax.tree.map(np.asarray, algo.act(s1.learner, jnp.asarray(s1.x), jnp.asarray(s1.z)))
    band = rec.band
    np.testing.assert_allclose(s1.u, np.where(band[:, None], 0.2, 1.0) * greedy_u, rtol=1e-12)
    bounds = np.asarray(cfg.learn.action_bounds)
    assert (~band).any() and not np.allclose(rec.u[~band], s1.u[~band] * bounds[~band])  # the walker got noise
