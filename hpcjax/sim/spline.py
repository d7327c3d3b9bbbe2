"""OpenSim's SimmSpline (Forsythe-Malcolm-Moler natural cubic), which prescribes the hips.

The end conditions take third derivatives from divided differences; with them the hip angles
match OpenSim's to the traces' rounding. Coefficients are computed once in NumPy; evaluation
is a pure JAX function of time.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

TINY = 1e-10


@struct.dataclass
class Spline:
    x: jnp.ndarray
    y: jnp.ndarray
    b: jnp.ndarray
    c: jnp.ndarray
    d: jnp.ndarray


def fit(x, y) -> Spline:
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = x.size
    if n < 4 or y.size != n:
        raise ValueError(f"SimmSpline needs >= 4 matching knots, got {x.size} x and {y.size} y")
    b = np.zeros(n)
    c = np.zeros(n)
    d = np.zeros(n)
    nm1, nm2 = n - 1, n - 2
    d[0] = max(TINY, x[1] - x[0])
    c[1] = (y[1] - y[0]) / d[0]
    for i in range(1, nm1):
        d[i] = max(TINY, x[i + 1] - x[i])
        b[i] = 2.0 * (d[i - 1] + d[i])
        c[i + 1] = (y[i + 1] - y[i]) / d[i]
        c[i] = c[i + 1] - c[i]
    b[0] = -d[0]
    b[nm1] = -d[nm2]
    d31 = max(TINY, x[3] - x[1])
    d20 = max(TINY, x[2] - x[0])
    d1 = max(TINY, x[nm1] - x[n - 3])
    d2 = max(TINY, x[nm2] - x[n - 4])
    d30 = max(TINY, x[3] - x[0])
    d3 = max(TINY, x[nm1] - x[n - 4])
    c[0] = (c[2] / d31 - c[1] / d20) * d[0] * d[0] / d30
    c[nm1] = -(c[nm2] / d1 - c[n - 3] / d2) * d[nm2] * d[nm2] / d3
    for i in range(1, n):
        t = d[i - 1] / b[i - 1]
        b[i] -= t * d[i - 1]
        c[i] -= t * c[i - 1]
    c[nm1] /= b[nm1]
    for j in range(nm1):
        i = nm2 - j
        c[i] = (c[i] - d[i] * c[i + 1]) / b[i]
    b[nm1] = (y[nm1] - y[nm2]) / d[nm2] + d[nm2] * (c[nm2] + 2.0 * c[nm1])
    for i in range(nm1):
        b[i] = (y[i + 1] - y[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i])
        d[i] = (c[i + 1] - c[i]) / d[i]
        c[i] *= 3.0
    c[nm1] *= 3.0
    d[nm1] = d[nm2]
    return Spline(*(jnp.asarray(a) for a in (x, y, b, c, d)))


def periodic_knots(knots, dt: float, periods: int = 4):
    """The .osim layout: `periods` copies of one period, plus a closing knot equal to the first."""
    knots = np.asarray(knots, dtype=np.float64)
    y = np.concatenate([np.tile(knots, periods), knots[:1]])
    x = np.arange(y.size) * dt
    return x, y


def evaluate(s: Spline, t):
    """Value, first and second derivative at t (clamped to the knot range)."""
    t = jnp.clip(t, s.x[0], s.x[-1])
    i = jnp.clip(jnp.searchsorted(s.x, t, side="right") - 1, 0, s.x.shape[0] - 2)
    dx = t - s.x[i]
    b, c, d = s.b[i], s.c[i], s.d[i]
    y = s.y[i] + dx * (b + dx * (c + dx * d))
    yd = b + dx * (2.0 * c + 3.0 * d * dx)
    ydd = 2.0 * c + 6.0 * d * dx
    return y, yd, ydd
