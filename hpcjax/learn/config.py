"""The learners' hyper-parameters: one config for every algorithm (each reads its fields),
so the trainer, config files and sweeps treat them alike. Traced fields can be swept by vmap
without a recompile; static ones (shapes, loop bounds) are part of the jit key. Each field states
its default, doc, range and (a rule switch) its protocol rule and source (hpcjax.fields.field)."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from hpcjax.env.spaces import ACTION_BOUNDS, N_PHASES  # noqa: F401 (the environment's shape and bounds, re-exported)
from hpcjax.fields import (FLAG, GE0, GT0, MAX_EPOCHS, MAX_HIDDEN, MAX_LENGTH, MAX_TOL, OPEN_UNIT, UNIT, Choice, count,
                           field, upto)
from hpcjax.learn import networks as nets


@struct.dataclass
class LearnConfig:
    """Reference defaults (the authors' dHDP scripts) for the shared fields."""

    lr_critic: float = field(0.1, doc="dHDP critic learning rate", check=GE0)
    lr_robot: float = field(0.1, doc="dHDP robot actor learning rate", check=GE0)
    lr_human: float = field(0.1, doc="dHDP human actor learning rate", check=GE0)
    # Agent/dHDP.m (0.95 in other scripts; engine-v1 used 0.95)
    gamma: float = field(0.90, doc="discount of the cost-to-go", check=OPEN_UNIT, rule=7)
    # the environment's cost (hpcjax.env.cost), its parameters here under learn.*:
    # stage cost U = x^T diag(R_x) x + R_v v^2 + u^T diag(R_u) u + mu h^2 (x: dtau, dlam, dP, dD)
    # NumPy float64 defaults: a config made before hpcjax.configure() (float64) must not hold float32
    R_x: jnp.ndarray = field(default_factory=lambda: 25.0 * np.array([0.25, 0.25, 1.0, 1.0]),
                             doc="cost weights of the state (dtau, dlam, dP, dD)", check=GE0)
    R_u: jnp.ndarray = field(default_factory=lambda: 25.0 * 0.01 * np.ones(3),
                             doc="cost weights of the robot's action (K, B, theta_e)", check=GE0)
    R_v: float = field(25.0 * 0.1, doc="cost weight of the human's action", check=GE0)
    mu: float = field(25.0, doc="cost weight of the human term h^2", check=GE0)
    human_bound: float = field(0.15, doc="step length per unit human action (GameActionBound)", check=GE0, unit="m",
                               rule=3)
    lam_ref: float = field(0.75, doc="reference step length lambda_o of the cost", check=upto(MAX_LENGTH), unit="m")
    action_bounds: jnp.ndarray = field(default_factory=lambda: np.array(ACTION_BOUNDS, dtype=np.float64),
                                       doc="impedance change per unit robot action (K, B, theta_e)", check=GE0)
    critic_tol: float = field(1e-3, doc="the critic stops once 0.5 eps^2 is below this",
                              check=upto(MAX_TOL, lo_open=False))
    actor_tol: float = field(1e-2, doc="the actors stop once 0.5 Q^2 is below this", check=upto(MAX_TOL, lo_open=False))
    actuator_noise: float = field(0.01, doc="exploration noise std, in units of the action bound", check=GE0)
    human_noise: float = field(0.0, doc="the human's exploration noise std, network units (none in the reference)",
                               check=GE0)
    max_epochs: int = field(100, doc="dHDP gradient steps per phase and learning step, at most", check=count(MAX_EPOCHS),
                            static=True)
    n_hidden: int = field(6, doc="hidden units of the dHDP networks", check=count(MAX_HIDDEN), static=True)
    # off in the authors' scripts. Without them the critic is odd in [x; v; u] and cannot fit a
    # cost-to-go that is even around the target.
    critic_bias: bool = field(False, doc="dHDP critic with biases (hidden and output)", check=FLAG, static=True)
    # ---- rule switches of the learning protocol (hpcjax.train.protocol; static strings) ----
    cost_form: str = field("authors", doc="the cost's human term h", check=Choice(("authors", "engine-v1")),
                           static=True, rule=3, source="paper eq. 7; MARL_framework.m l.194-201 (GameActionBound 0.15 m)")
    activation: str = field("tansig", doc="the dHDP networks' nonlinearity", check=Choice(nets.ACTIVATIONS), static=True,
                            rule=7, source="mlp_forward.m; dHDP.m (gamma = 0.90); ANN.m/CNN.m (100 epochs, lr 0.1, "
                            "tolerances)")
    gradients: str = field("exact", doc="the dHDP networks' gradients: the chain rule or mlp_backward.m's arithmetic",
                           check=Choice(nets.GRADIENTS), static=True)
    actor_rule: str = field("paper", doc="the actors' learning rule: eq. 10 or the published code's (frozen actors)",
                            check=Choice(("paper", "published")), static=True, rule=9,
                            source="paper eq. 10; the published dHDP.m passes an empty target, so its actors never move")
    actor_state: str = field("new", doc="the state the actors descend at", check=Choice(("new", "previous")),
                             static=True, rule=6, source="dHDP.m update(): prevAction = ann.getAction(prevState); "
                             "ann.bpUpdateQLearning(cnn, state, …)")
    critic_action: str = field("policy", doc="the critic's previous action: the current policy's or the applied one",
                               check=Choice(("policy", "applied")), static=True, rule=6)

    # ---- COMA and MADDPG baselines (hpcjax.learn.coma, hpcjax.learn.maddpg) ----
    # Cost split (hpcjax.env.cost.split_cost): the robot's part is the kinematic terms
    # R_x[2:] . (dP, dD)^2 + R_u . u^2, the human's the symmetry terms R_x[:2] . (dtau, dlam)^2
    # + R_v v^2 + mu h^2; they sum to the shared U. Each agent's cost is its own part plus
    # cost_mix times the other's: 0 splits fully, 1 gives both the shared U.
    cost_mix: float = field(0.0, doc="each agent's cost: its own part plus this times the other's", check=UNIT)
    # the critics' targets are U / value_scale: keeps the networks' outputs of order 1 whatever
    # the cost's units (actors are scale-free)
    value_scale: float = field(100.0, doc="the baselines' critics model cost-to-go / value_scale", check=GT0)
    target_tau: float = field(0.01, doc="soft update of the target networks: w' <- (1 - tau) w' + tau w", check=UNIT)
    critic_hidden: int = field(16, doc="hidden units of the biased centralised critics", check=count(MAX_HIDDEN),
                               static=True)
    # MADDPG (Adam on every network); replay rows (4, buffer, ~40) and minibatch draws (4,
    # steps, batch) are per trial
    maddpg_lr_critic: float = field(1e-2, doc="MADDPG critic learning rate (Adam)", check=GE0)
    maddpg_lr_robot: float = field(1e-3, doc="MADDPG robot actor learning rate (Adam)", check=GE0)
    maddpg_lr_human: float = field(1e-3, doc="MADDPG human actor learning rate (Adam)", check=GE0)
    maddpg_buffer: int = field(1024, doc="MADDPG replay transitions per phase", check=count(2**20), static=True)
    maddpg_batch: int = field(32, doc="MADDPG minibatch (newest transition included)", check=count(2**16), static=True)
    maddpg_steps: int = field(1, doc="MADDPG minibatch gradient steps per update", check=count(1000), static=True)
    # COMA (Adam on every network); counterfactual draws (4, steps, samples, 16) are per trial
    # and update
    coma_lr_critic: float = field(1e-2, doc="COMA critic learning rate (Adam)", check=GE0)
    # at 1e-3 the LQ test's policies wander off after converging
    coma_lr_robot: float = field(3e-4, doc="COMA robot policy learning rate (Adam)", check=GE0)
    coma_lr_human: float = field(3e-4, doc="COMA human policy learning rate (Adam)", check=GE0)
    coma_sigma: float = field(0.2, doc="std of the Gaussian policies around their tanh means, network units",
                              check=GT0)
    # the baseline compares at least two counterfactual actions (learn/coma.py's minimum)
    coma_samples: int = field(16, doc="COMA counterfactual actions per agent", check=count(1024, lo=2), static=True)
    coma_steps: int = field(2, doc="COMA critic and policy steps per update", check=count(100), static=True)
    # cmarl_pred (hpcjax.learn.predictive): its human estimator's recursive least squares; the
    # weight of a walk halves after ln 0.5 / ln forget walks (34 at 0.98)
    pred_forget: float = field(0.98, doc="cmarl_pred: forgetting factor of the human estimator's least squares",
                               check=OPEN_UNIT)

    # ---- black-box tuners (hpcjax.learn.tuner; cmaes, random_search, coordinate, one_plus_one, bayes_opt) ----
    # a tuner's coordinates: one unit per parameter = one action bound, from the initial
    # impedance; a generation's (lambda, 12) candidates are per trial, in every checkpoint
    # (the +-10 % starts lie a few away)
    cmaes_sigma: float = field(1.0, doc="CMA-ES's initial step size, action bounds", check=upto(100.0))
    # 4 + floor(3 ln 12), Hansen's default
    cmaes_population: int = field(11, doc="CMA-ES candidates per generation (walks per generation)",
                                  check=count(10**4, lo=2), static=True)
    random_radius: float = field(1.0, doc="random search: candidates uniform within this many bounds of the best walk",
                                 check=upto(100.0))
    coord_step: float = field(1.0, doc="coordinate descent: each knob's first step, action bounds", check=upto(100.0))
    coord_shrink: float = field(0.5, doc="coordinate descent: a knob's step after both ways failed, times this",
                                check=OPEN_UNIT)
    es_sigma: float = field(1.0, doc="(1+1)-ES: initial step size, action bounds (then the 1/5th success rule)",
                            check=upto(100.0))
    bo_window: int = field(64, doc="Bayesian optimisation: walks the Gaussian process holds (the latest)",
                           check=count(1024, lo=2), static=True)
    bo_lengthscale: float = field(2.0, doc="Bayesian optimisation: the Matern-5/2 kernel's length scale, action bounds",
                                  check=upto(100.0))
    bo_kappa: float = field(2.0, doc="Bayesian optimisation: the acquisition, lower confidence bound mean - kappa x sd",
                            check=upto(100.0, lo_open=False))
    bo_radius: float = field(1.0, doc="Bayesian optimisation: candidates' spread around the best walk, action bounds",
                             check=upto(100.0))
    bo_noise: float = field(0.1, doc="Bayesian optimisation: observation noise variance of the standardised log cost",
                            check=upto(100.0))
