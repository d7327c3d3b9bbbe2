"""Walking tasks as a params pytree, kept apart from the simulation state (gymnax style).

A task only changes how the world is set up, so one compiled evaluation vmaps over tasks:
`level` is the nominal gait; `fast` time-compresses the prescribed hip trajectory by 1.12
(a 0.893 s cycle); `ramp` inclines the platform 11.5 deg uphill about x = 0.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Task:
    time_scale: float = 1.0  # hip trajectory speed-up factor
    slope: float = 0.0  # platform incline, rad (positive: uphill in +x)


TASKS = {
    "level": Task(),
    "fast": Task(time_scale=1.12),
    "ramp": Task(slope=math.radians(11.5)),
}


def get(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; choose one of {sorted(TASKS)}") from None


def stack(tasks) -> Task:
    """Batch a list of tasks along a leading axis for vmap."""
    return Task(
        time_scale=jnp.asarray([t.time_scale for t in tasks], dtype=jnp.float64),
        slope=jnp.asarray([t.slope for t in tasks], dtype=jnp.float64),
    )
