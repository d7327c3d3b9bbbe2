"""A random linear stand-in for the walker, for short learner runs without the simulator."""
import jax
import jax.numpy as jnp

from hpcjax import learn


def short_run(name, cfg, key, n_steps, cost_of_next=True):
    """n_steps of algorithm `name` on x' = 0.8 x + 0.3 [u, v] (the human state moving with the
    robot's); the cost is read on x' (cost_of_next) or on x. Returns (state, stacked info)."""
    alg = learn.get(name)
    k0, k1 = jax.random.split(key)
    state = alg.init(k0, cfg)
    x0 = 0.5 * jax.random.normal(k1, (4, 4))

    def step(carry, _):
        state, x = carry
        z = x[0, :2]
        u, v = alg.act(state, x, z)
        x_next = 0.8 * x + 0.3 * jnp.concatenate([u, v[:, None]], 1)
        U = alg.cost(cfg, x_next if cost_of_next else x, u, v, 0.76)
        state, info = alg.update(state, cfg, x, z, u, v, U, x_next, x_next[0, :2])
        return (state, x_next), info

    (state, _), info = jax.lax.scan(step, (state, x0), None, length=n_steps)
    return state, info
