"""Success band, failure bounds, per-phase status and the authors' smooth per-phase cost.

Status per phase: +1 when |dP| < 1.5 deg and |dD| < 0.02 (success band); -1 when |dP| reaches
the failure bound 2*[7, 5, 6, 4] deg (STF, STE, SWF, SWE) or |dD| >= 0.12; 0 in between.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from flax import struct

from hpcjax.fields import field, upto


@struct.dataclass
class Bounds:
    success_peak_deg: float = field(1.5, doc="success band: |peak error| below this", check=upto(180.0), unit="deg")
    success_duration: float = field(0.02, doc="success band: |duration error| below this, a fraction of the cycle",
                                    check=upto(1.0))
    # NumPy float64 defaults: a config made before hpcjax.configure() (float64) must not hold float32
    fail_peak_deg: jnp.ndarray = field(default_factory=lambda: 2.0 * np.array([7.0, 5.0, 6.0, 4.0]),
                                       doc="failure: |peak error| reaches this, per phase (STF, STE, SWF, SWE)",
                                       check=upto(180.0), unit="deg")
    fail_duration: float = field(0.12, doc="failure: |duration error| reaches this, a fraction of the cycle",
                                 check=upto(1.0))


def status(b: Bounds, dp_deg, dd):
    """(4,) phase errors -> (4,) int32 status in {-1, 0, +1}; non-finite errors fail."""
    ok = (jnp.abs(dp_deg) < b.success_peak_deg) & (jnp.abs(dd) < b.success_duration)
    bad = (jnp.abs(dp_deg) >= b.fail_peak_deg) | (jnp.abs(dd) >= b.fail_duration)
    bad = bad | ~jnp.isfinite(dp_deg) | ~jnp.isfinite(dd)
    return jnp.where(bad, -1, jnp.where(ok, 1, 0)).astype(jnp.int32)


def rounded_sum(a, b):
    """a + b with a and b each rounded on its own, whatever program it is compiled into.

    XLA on CPU contracts a multiply feeding an add into one fused multiply-add where it can;
    when both operands are products, which one it fuses depends on the program around it. The
    selects (never taken: each is NaN only where the sum is) hide the products from the add."""
    return jnp.where(jnp.isnan(b), b, a) + jnp.where(jnp.isnan(a), a, b)


def phase_cost(b: Bounds, dp_deg, dd):
    """0.8 tanh(|dP| w_P)^2 + 0.2 tanh(|dD| w_D)^2 with w = atanh(sqrt(0.95))/bound; 1 on failure."""
    w = math.atanh(math.sqrt(0.95))
    # the scales first (NumPy where the bounds are constants): XLA rewrote |dP| w / bound as
    # |dP| (w / bound) in a 2-device program and not in a 1-device one, a last-bit difference
    w_p, w_d = w / b.fail_peak_deg, w / b.fail_duration
    c = rounded_sum(0.8 * jnp.tanh(jnp.abs(dp_deg) * w_p) ** 2, 0.2 * jnp.tanh(jnp.abs(dd) * w_d) ** 2)
    return jnp.where(status(b, dp_deg, dd) == -1, 1.0, jnp.nan_to_num(c, nan=1.0))


def normalise(b: Bounds, dp_deg, dd):
    """Errors divided by their failure bounds, as the authors fed them to the networks."""
    return dp_deg / b.fail_peak_deg, dd / b.fail_duration
