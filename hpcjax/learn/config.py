"""The learners' hyper-parameters: one config for every algorithm (each reads its fields),
so the trainer, config files and sweeps treat them alike. Traced fields can be swept by vmap
without a recompile; static ones (shapes, loop bounds) are part of the jit key."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from hpcjax.env.spaces import ACTION_BOUNDS, N_PHASES  # noqa: F401 (the environment's shape and bounds, re-exported)


@struct.dataclass
class LearnConfig:
    """Reference defaults (the authors' dHDP scripts) for the shared fields."""

    lr_critic: float = 0.1
    lr_robot: float = 0.1
    lr_human: float = 0.1
    gamma: float = 0.90  # Agent/dHDP.m (0.95 in other scripts; engine-v1 used 0.95)
    # the environment's cost (hpcjax.env.cost), its parameters here under learn.*:
    # stage cost U = x^T diag(R_x) x + R_v v^2 + u^T diag(R_u) u + mu h^2 (x: dtau, dlam, dP, dD)
    # NumPy float64 defaults: a config made before hpcjax.configure() (float64) must not hold float32
    R_x: jnp.ndarray = struct.field(default_factory=lambda: 25.0 * np.array([0.25, 0.25, 1.0, 1.0]))
    R_u: jnp.ndarray = struct.field(default_factory=lambda: 25.0 * 0.01 * np.ones(3))
    R_v: float = 25.0 * 0.1
    mu: float = 25.0
    human_bound: float = 0.15  # m of step length per unit human action (GameActionBound; engine-v1: 0.05)
    lam_ref: float = 0.75  # m, reference step length lambda_o
    action_bounds: jnp.ndarray = struct.field(default_factory=lambda: np.array(ACTION_BOUNDS, dtype=np.float64))
    critic_tol: float = 1e-3  # stop once 0.5 eps^2 < critic_tol
    actor_tol: float = 1e-2  # stop once 0.5 Q^2 < actor_tol
    actuator_noise: float = 0.01  # exploration, in units of the action bound
    human_noise: float = 0.0  # the human's exploration, std in network units (none in the reference)
    max_epochs: int = struct.field(pytree_node=False, default=100)
    n_hidden: int = struct.field(pytree_node=False, default=6)
    # dHDP critic with biases (hidden and output): off in the authors' scripts. Without them the
    # critic is odd in [x; v; u] and cannot fit a cost-to-go that is even around the target.
    critic_bias: bool = struct.field(pytree_node=False, default=False)
    # ---- rule switches of the learning protocol (hpcjax.train.protocol; static strings) ----
    cost_form: str = struct.field(pytree_node=False, default="authors")  # the h-term: "authors" | "engine-v1"
    activation: str = struct.field(pytree_node=False, default="tansig")  # dHDP networks: "tansig" | "tanh"
    gradients: str = struct.field(pytree_node=False, default="exact")  # "exact" | "authors" (mlp_backward.m)
    actor_rule: str = struct.field(pytree_node=False, default="paper")  # "paper" (eq. 10) | "published"
    actor_state: str = struct.field(pytree_node=False, default="new")  # actors descend at: "new" | "previous"
    critic_action: str = struct.field(pytree_node=False, default="policy")  # "policy" | "applied"

    # ---- COMA and MADDPG baselines (hpcjax.learn.coma, hpcjax.learn.maddpg) ----
    # Cost split (hpcjax.env.cost.split_cost): the robot's part is the kinematic terms
    # R_x[2:] . (dP, dD)^2 + R_u . u^2, the human's the symmetry terms R_x[:2] . (dtau, dlam)^2
    # + R_v v^2 + mu h^2; they sum to the shared U. Each agent's cost is its own part plus
    # cost_mix times the other's: 0 splits fully, 1 gives both the shared U.
    cost_mix: float = 0.0
    # the critics model cost-to-go / value_scale (their targets are U / value_scale): keeps
    # the networks' outputs of order 1 whatever the cost's units (actors are scale-free)
    value_scale: float = 100.0
    target_tau: float = 0.01  # soft update of the target networks (both): w' <- (1 - tau) w' + tau w
    critic_hidden: int = struct.field(pytree_node=False, default=16)  # biased centralised critics
    # MADDPG (Adam on every network)
    maddpg_lr_critic: float = 1e-2
    maddpg_lr_robot: float = 1e-3
    maddpg_lr_human: float = 1e-3
    maddpg_buffer: int = struct.field(pytree_node=False, default=1024)  # replay transitions per phase
    maddpg_batch: int = struct.field(pytree_node=False, default=32)  # minibatch (newest transition included)
    maddpg_steps: int = struct.field(pytree_node=False, default=1)  # minibatch gradient steps per update
    # COMA (Adam on every network)
    coma_lr_critic: float = 1e-2
    coma_lr_robot: float = 3e-4  # at 1e-3 the LQ test's policies wander off after converging
    coma_lr_human: float = 3e-4
    coma_sigma: float = 0.2  # std of the Gaussian policies around their tanh means, network units
    coma_samples: int = struct.field(pytree_node=False, default=16)  # counterfactual actions per agent
    coma_steps: int = struct.field(pytree_node=False, default=2)  # critic and policy steps per update

    # ---- black-box tuners (hpcjax.learn.tuner; cmaes, random_search, coordinate) ----
    # a tuner's coordinates: one unit per parameter = one action bound, from the initial impedance
    cmaes_sigma: float = 1.0  # CMA-ES's initial step size, action bounds (the +-10 % starts lie a few away)
    # lambda, candidates per generation (walks per generation): 4 + floor(3 ln 12), Hansen's default
    cmaes_population: int = struct.field(pytree_node=False, default=11)
    random_radius: float = 1.0  # random search: candidates uniform within this many bounds of the best walk
    coord_step: float = 1.0  # coordinate descent: each knob's first step, action bounds
    coord_shrink: float = 0.5  # coordinate descent: a knob's step after both ways failed, times this
