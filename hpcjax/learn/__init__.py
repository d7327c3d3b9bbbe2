"""Learners for the phase controllers: dHDP (cMARL w/human and single-agent wout/human) as
pure, jittable, vmappable JAX transforms, and a registry of algorithms by name. They are
written against the environment's shapes (hpcjax.env.spaces) and consume its cost
(hpcjax.env.cost); the action bounds, exploration and cost live there."""
from hpcjax.learn.dhdp import (
    DHDPConfig,
    DHDPState,
    act,
    actor_loss,
    critic_loss,
    init,
    is_finite,
    reinit_if_bad,
    td_error,
    update,
)
from hpcjax.learn.config import LearnConfig
from hpcjax.learn.registry import ALGORITHMS, Algorithm, get, register

__all__ = [
    "ALGORITHMS", "Algorithm", "DHDPConfig", "DHDPState", "LearnConfig", "act", "actor_loss",
    "critic_loss", "get", "init", "is_finite", "register", "reinit_if_bad", "td_error", "update",
]
