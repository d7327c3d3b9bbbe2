"""Finite-state impedance control of a knee: four gait phases, each a spring-damper.

Phases cycle STF -> STE -> SWF -> SWE -> STF. The rules read the knee angle q, its rate qd,
a running average of qd (u <- (u + qd)/2 every control tick) and the feet's vertical contact
forces. The actuator command is c = K (q - theta_e) + B qd and the knee receives -gear * c
(a restoring spring-damper). All functions are jittable and branch-free.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from flax import struct

from hpcjax.fields import FINITE, GE0, field

PHASES = ("STF", "STE", "SWF", "SWE")
STF, STE, SWF, SWE = range(4)
PARAMS = ("K", "B", "theta_e")
COLUMNS = tuple(f"{p}_{n}" for p in PHASES for n in PARAMS)

TARGET = np.array(
    [2.2, 0.11, -0.295, 0.18, 0.1008, -0.0925, 0.04, 0.0052, -1.04, 0.0553, 0.0058, -0.2398]
)


@struct.dataclass
class Rules:
    """Thresholds of the transition rules (angles in rad, rates in rad/s, forces in N)."""

    stf_angle: float = field(math.radians(-5.0), doc="STF -> STE once the knee angle is below this, settled",
                             check=FINITE, unit="rad")
    swf_angle: float = field(math.radians(-10.0), doc="SWF -> SWE once the knee angle is below this, settled",
                             check=FINITE, unit="rad")
    rate: float = field(-0.08, doc="settled: the knee rate and its running average at least this", check=FINITE,
                        unit="rad/s")
    load: float = field(0.5, doc="a foot carries weight above this vertical contact force (STE -> SWF, SWE -> STF)",
                        check=GE0, unit="N")


@struct.dataclass
class KneeState:
    phase: jnp.ndarray  # int32
    rate_avg: jnp.ndarray


def next_phase(rules: Rules, s: KneeState, q, qd, own_load, other_load) -> KneeState:
    """One control tick of the phase machine."""
    u = 0.5 * (s.rate_avg + qd)
    # the average is updated after the check: the rule reads the average up to the last tick
    settled = (qd >= rules.rate) & (s.rate_avg >= rules.rate)
    go = _by_phase(
        s.phase,
        (
            (q < rules.stf_angle) & settled & (other_load == 0.0),  # STF -> STE
            other_load > rules.load,  # STE -> SWF: the other leg took the weight
            (q < rules.swf_angle) & settled,  # SWF -> SWE
            own_load > rules.load,  # SWE -> STF: heel strike
        ),
    )
    phase = jnp.where(go, (s.phase + 1) % 4, s.phase).astype(jnp.int32)
    return KneeState(phase=phase, rate_avg=u)


def _by_phase(phase, values):
    """values[phase] for a tuple of 4 per-phase values, as selects (elementwise, so it fuses
    with the arithmetic around it; an indexed gather is its own kernel on XLA CPU)."""
    out = values[3]
    for k in (2, 1, 0):
        out = jnp.where(phase == k, values[k], out)
    return out


def command(impedance, phase, q, qd):
    """c = K (q - theta_e) + B qd with the active phase's (K, B, theta_e); impedance is (12,)."""
    kbt = jnp.reshape(impedance, (4, 3))
    k, b, te = (_by_phase(phase, tuple(kbt[p, j] for p in range(4))) for j in range(3))
    return k * (q - te) + b * qd


def validate_impedance(values, name: str = "impedance") -> np.ndarray:
    """Reject what the controller cannot run, before anything is traced: wrong count, NaN or
    infinity, negative stiffness or damping."""
    a = np.asarray(values, dtype=np.float64)
    if a.shape[-1:] != (12,):
        raise ValueError(f"{name}: expected 12 values ({', '.join(COLUMNS)}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    kb = a.reshape(a.shape[:-1] + (4, 3))[..., :2]
    if np.any(kb < 0):
        bad = [COLUMNS[3 * p + j] for p in range(4) for j in range(2) if np.any(kb[..., p, j] < 0)]
        raise ValueError(f"{name}: stiffness and damping must be >= 0; negative: {', '.join(bad)}")
    return a
