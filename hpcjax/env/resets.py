"""The safety rules, as one pure function of this step's status and the counters carried
from the last (the authors' MARL_framework.m; `cfg` is the trial's config):

- a phase whose status is -1 is reset to its initial impedance;
- after `reset_all_after` consecutive failures of any phase, or an invalid gait (fall,
  missing heel strikes, NaN), all four phases are reset (and the failure streaks restart);
- a reset that comes within `quick_fail_steps` steps of the previous one is a quick
  failure; after `reinit_after` of them the networks are re-initialised (and the count
  restarts), and so they are whenever their weights stop being finite.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Safety:
    """What the rules decided this step, and the counters to carry to the next."""

    reset: jnp.ndarray  # (4,) bool: phases back to their initial impedance
    reset_all: jnp.ndarray  # bool: all four (an invalid gait or a failure streak)
    any_reset: jnp.ndarray  # bool
    reinit: jnp.ndarray  # bool: fresh networks
    fail_streak: jnp.ndarray  # (4,) int32: consecutive failures per phase
    since_reset: jnp.ndarray  # int32: steps since the last reset
    quick_fails: jnp.ndarray  # int32: resets within quick_fail_steps of the previous one


def safety(cfg, status, valid, fail_streak, since_reset, quick_fails, bad_net=None, learning=True) -> Safety:
    """status (4,) int32 and valid (bool) of this step's gait; fail_streak, since_reset and
    quick_fails as carried; bad_net (bool): the networks' weights are not all finite, or None
    where there are no networks to re-initialise (learning off: no reinit, the quick-failure
    count is kept); learning (traced bool, hpcjax.train.trial.Mode): False is learning off too."""
    failing = status == -1
    fail_streak = jnp.where(failing, fail_streak + 1, 0)
    reset_all = ~valid | jnp.any(fail_streak >= cfg.reset_all_after)
    reset = jnp.where(reset_all, True, failing)
    any_reset = jnp.any(reset)
    quick = any_reset & (since_reset < cfg.quick_fail_steps)
    quick_fails = quick_fails + quick.astype(jnp.int32)
    if bad_net is None:
        reinit = jnp.zeros((), bool)
    else:
        reinit = learning & ((quick_fails >= cfg.reinit_after) | bad_net)
        quick_fails = jnp.where(reinit, 0, quick_fails)
    return Safety(
        reset=reset,
        reset_all=reset_all,
        any_reset=any_reset,
        reinit=reinit,
        fail_streak=jnp.where(reset_all, 0, fail_streak),
        since_reset=jnp.where(any_reset, 0, since_reset + 1),
        quick_fails=quick_fails,
    )


def all_finite(tree):
    """One bool: every floating leaf of a pytree (any learner's state) is finite."""
    leaves = [jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(tree) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.ones((), bool)
