"""What the learners see of one gait cycle, and what of their human action the walker feels.

`cfg` is the trial's config (hpcjax.train.config.TrialConfig); the functions read the fields
they name. Leg and phase order as in hpcjax.env.rollout.
"""
from __future__ import annotations

import jax.numpy as jnp

from hpcjax.env.rollout import Gait
from hpcjax.gait import safety

STATE_FORMS = ("authors", "engine-v1")


def observe(cfg, g: Gait):
    """(f, x, z): the normalised features f (4 phases x [stance symmetry, step symmetry, dP, dD])
    that the cost reads, and the networks' robot state x = state_scale f and human state
    z = state_scale [stance symmetry, step symmetry] (rule 2). Invalid gaits keep their NaNs
    (the learner skips them); a valid gait's non-finite entries read as 0."""
    dp, dd = safety.normalise(cfg.sim.bounds, g.peak_err_deg, g.duration_err)
    if cfg.state_form == "authors":  # MARL_framework.m l.203-204: [state, STSI, SLSI]
        tau, lam = g.stance_si, g.step_si
    else:
        tau, lam = g.stance_err / cfg.stance_bound, g.step_err / cfg.step_bound
    f = jnp.stack([jnp.full(4, tau), jnp.full(4, lam), dp, dd], axis=1)
    f = jnp.where(g.valid, jnp.nan_to_num(f, nan=0.0, posinf=0.0, neginf=0.0), f)
    z = jnp.stack([tau, lam])
    return f, cfg.state_scale * f, cfg.state_scale * z


def human_offset(cfg, v, uses_human: bool):
    """The step-length offset (m) the walker's human channel receives: the phases' human
    actions v (4,) averaged under human_model "hip_swing", nothing under "none" (rule 1);
    nothing from a learner without a human (uses_human False)."""
    if cfg.human_model == "none":
        return jnp.zeros(())
    return jnp.mean(v) * cfg.learn.human_bound * uses_human
