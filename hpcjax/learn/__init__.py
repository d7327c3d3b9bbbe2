"""Learners for the phase controllers: dHDP (cMARL w/human and single-agent wout/human) as
pure, jittable, vmappable JAX transforms, and a registry of algorithms by name."""
from hpcjax.learn.dhdp import (
    ACTION_BOUNDS,
    DHDPConfig,
    DHDPState,
    act,
    actor_loss,
    critic_loss,
    explore,
    human_target,
    init,
    is_finite,
    reinit_if_bad,
    scale_actions,
    stage_cost,
    td_error,
    update,
)
from hpcjax.learn.config import LearnConfig
from hpcjax.learn.registry import ALGORITHMS, Algorithm, get, register

__all__ = [
    "ACTION_BOUNDS", "ALGORITHMS", "Algorithm", "DHDPConfig", "DHDPState", "LearnConfig", "act", "actor_loss",
    "critic_loss", "explore", "get", "human_target", "init", "is_finite", "register",
    "reinit_if_bad", "scale_actions", "stage_cost", "td_error", "update",
]
