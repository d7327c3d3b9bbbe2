"""The learners' hyper-parameters: one config for every algorithm (each reads its fields),
so the trainer, config files and sweeps treat them alike. Traced fields can be swept by vmap
without a recompile; static ones (shapes, loop bounds) are part of the jit key."""
from __future__ import annotations

import jax.numpy as jnp
from flax import struct

N_PHASES = 4
# (K, B, theta_e) bounds per phase (STF, STE, SWF, SWE), from the authors' scripts
ACTION_BOUNDS = ((0.1, 0.01, 0.02), (0.01, 0.01, 0.02), (0.005, 0.001, 0.02), (0.005, 0.001, 0.02))


@struct.dataclass
class LearnConfig:
    """Reference defaults (the authors' dHDP scripts) for the shared fields."""

    lr_critic: float = 0.1
    lr_robot: float = 0.1
    lr_human: float = 0.1
    gamma: float = 0.95
    # stage cost U = x^T diag(R_x) x + R_v v^2 + u^T diag(R_u) u + mu h^2 (x: dtau, dlam, dP, dD)
    R_x: jnp.ndarray = struct.field(default_factory=lambda: 25.0 * jnp.array([0.25, 0.25, 1.0, 1.0]))
    R_u: jnp.ndarray = struct.field(default_factory=lambda: 25.0 * 0.01 * jnp.ones(3))
    R_v: float = 25.0 * 0.1
    mu: float = 25.0
    human_bound: float = 0.05  # m of step length per unit human action
    lam_ref: float = 0.75  # m, reference step length lambda_o
    action_bounds: jnp.ndarray = struct.field(default_factory=lambda: jnp.array(ACTION_BOUNDS))
    critic_tol: float = 1e-3  # stop once 0.5 eps^2 < critic_tol
    actor_tol: float = 1e-2  # stop once 0.5 Q^2 < actor_tol
    actuator_noise: float = 0.01  # exploration, in units of the action bound
    max_epochs: int = struct.field(pytree_node=False, default=100)
    n_hidden: int = struct.field(pytree_node=False, default=6)
