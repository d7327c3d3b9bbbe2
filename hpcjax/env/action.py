"""The action side of the environment: network units -> impedance increments, exploration
noise on the applied impedance, the impedance's bounds, and the next impedance to evaluate.

Impedance layout (12,): (K, B, theta_e) for STF, STE, SWF, SWE (hpcjax.control.fsic.COLUMNS);
actions u (4, 3) in network units, one unit = learn.action_bounds (hpcjax.env.spaces).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from hpcjax.control import fsic


def scale_actions(cfg, u, v):
    """Network units to plant units (cfg a LearnConfig): u (4, 3) -> impedance increments
    u * action_bounds; v (4,) -> step-length offsets v * human_bound (m). How four phases' v
    make one offset is the caller's choice (e.g. their mean)."""
    return u * cfg.action_bounds, v * cfg.human_bound


def explore(key, u_scaled, bounds, in_band_mask, scale):
    """Actuator noise scale * bounds * N(0, 1) on phases not yet in the success band
    (in_band_mask (4,) bool); u_scaled and bounds (4, 3) in impedance units."""
    noise = scale * bounds * jax.random.normal(key, jnp.shape(u_scaled))
    return u_scaled + jnp.where(jnp.asarray(in_band_mask)[:, None], 0.0, noise)


def explore_human(key, v, in_band_mask, scale):
    """The human's exploration: scale * N(0, 1) on v (network units; learn.human_noise, 0 in
    the reference) unless every phase is in the band, then clipped to [-1, 1]."""
    v_noise = scale * jax.random.normal(key, v.shape)
    return jnp.clip(v + jnp.where(jnp.all(in_band_mask), 0.0, v_noise), -1.0, 1.0)


def network_units(u_scaled, bounds):
    """Impedance increments back to network units (0 where a bound is 0)."""
    return jnp.where(bounds > 0, u_scaled / jnp.where(bounds > 0, bounds, 1.0), 0.0)


def clip_impedance(cfg, imp):
    """K and B within [0, k_max_factor |target|] (cfg a TrialConfig); theta_e unbounded."""
    top = cfg.k_max_factor * jnp.abs(jnp.asarray(fsic.TARGET))
    lo = jnp.where(jnp.arange(12) % 3 == 2, -jnp.inf, 0.0)
    hi = jnp.where(jnp.arange(12) % 3 == 2, jnp.inf, top)
    return jnp.clip(imp, lo, hi)


def next_impedance(cfg, impedance, init_impedance, u_scaled, reset):
    """The impedance to evaluate next: impedance + u_scaled (4, 3), clipped; a phase flagged in
    reset (4,) goes back to its initial impedance instead."""
    stepped = clip_impedance(cfg, impedance + u_scaled.reshape(12))
    return jnp.where(jnp.repeat(reset, 3), init_impedance, stepped)
