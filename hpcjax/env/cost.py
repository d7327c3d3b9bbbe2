"""The stage cost of one gait cycle (paper eq. 7) and its split between the two agents.

The cost is the environment's; a learner only consumes it (hpcjax.learn.registry binds which
of these each algorithm learns). Its parameters are the `learn.*` fields of the one
LearnConfig (R_x, R_u, R_v, mu, human_bound, lam_ref, cost_form, cost_mix); `cfg` below is
that LearnConfig. Inputs: x (..., 4) the normalised features [dtau, dlam, dP, dD] (the
`f` of hpcjax.env.observe), u (..., 3) and v (...) in network units, lam_intact the intact
leg's step length (m).

The split (the paper's appendix on how its baselines were tailored is not available; this
follows its text, "the shared cost is broken apart"):
  robot part = R_x[2] dP^2 + R_x[3] dD^2 + R_u . u^2       (knee kinematics, own effort)
  human part = R_x[0] dtau^2 + R_x[1] dlam^2 + R_v v^2 + mu h^2   (symmetry, own effort)
which sum to the shared U. Each agent's cost is its own part plus cfg.cost_mix times the
other's (0: fully split; 1: both get U).
"""
from __future__ import annotations

import jax.numpy as jnp


def human_target(cfg, lam_intact):
    """vbar = clip((lam_i - lam_o) / human_bound, -1, 1): the action the human should take."""
    return jnp.clip((lam_intact - cfg.lam_ref) / cfg.human_bound, -1.0, 1.0)


def h_term(cfg, v, lam_intact):
    """The human's deviation h in the cost's mu h^2 term (paper eq. 7: h = v - vbar).
    cost_form "authors": in metres, mu = lam_i - b_v v - lam_o (MARL_framework.m l.194, the
    human bound b_v = GameActionBound 0.15 m); "engine-v1": in action units,
    v - clip((lam_i - lam_o) / b_v, -1, 1)."""
    if cfg.cost_form == "authors":
        return lam_intact - cfg.human_bound * v - cfg.lam_ref
    return v - human_target(cfg, lam_intact)


def robot_cost(cfg, x, u):
    """x^T R_x x + u^T R_u u: the stage cost without any human term (what Table 1 scores)."""
    return jnp.sum(cfg.R_x * x**2, -1) + jnp.sum(cfg.R_u * u**2, -1)


def stage_cost(cfg, x, u, v, lam_intact, use_human: bool = True):
    """Paper eq. 7 per phase -> U (...). Without the human, v and the h-term are dropped
    (R_v = mu = 0): the wout/human learner's cost."""
    U = robot_cost(cfg, x, u)
    if use_human is False:
        return U
    with_human = U + cfg.R_v * v**2 + cfg.mu * h_term(cfg, v, lam_intact) ** 2
    return with_human if use_human is True else jnp.where(use_human, with_human, U)  # traced: Mode.human


def cost_parts(cfg, x, u, v, lam_intact):
    """The robot's and the human's parts of the shared cost, per phase -> (robot (...),
    human (...)); robot + human = U."""
    robot = cfg.R_x[2] * x[..., 2] ** 2 + cfg.R_x[3] * x[..., 3] ** 2 + jnp.sum(cfg.R_u * u**2, -1)
    h = h_term(cfg, v, lam_intact)
    human = cfg.R_x[0] * x[..., 0] ** 2 + cfg.R_x[1] * x[..., 1] ** 2 + cfg.R_v * v**2 + cfg.mu * h**2
    return robot, human


def split_cost(cfg, x, u, v, lam_intact) -> dict:
    """{'total': the shared U (stage_cost with the human, so every learner is scored alike),
    'robot': robot part + cost_mix * human part, 'human': human part + cost_mix * robot part},
    each (4,)."""
    robot, human = cost_parts(cfg, x, u, v, lam_intact)
    return {"total": stage_cost(cfg, x, u, v, lam_intact, use_human=True),
            "robot": robot + cfg.cost_mix * human, "human": human + cfg.cost_mix * robot}


def total(U):
    """The shared cost of what a learner's cost returned: U itself, or a split's 'total'."""
    return U["total"] if isinstance(U, dict) else U


def score_cost(rule: str, cfg, x, u, U_total):
    """The cost Table 1 compares (protocol rule 8): "authors": U without the human terms
    (robot_cost; paper Table 1 caption); "engine-v1": the learner's own U_total."""
    return robot_cost(cfg, x, u) if rule == "authors" else U_total
