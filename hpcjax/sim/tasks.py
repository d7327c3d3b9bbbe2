"""Walking tasks as a params pytree, kept apart from the simulation state (gymnax style).

A task only changes how the world is set up, so one compiled evaluation vmaps over tasks:
`level` is the nominal gait; `fast` time-compresses the prescribed hip trajectory by 1.12
(a 0.893 s cycle); `ramp` inclines the platform 11.5 deg uphill about x = 0 and starts on it:
the level initial state put into the slope frame (`hpcjax.sim.dynamics.initial_state`: pelvis
velocity rotated by the slope, pelvis lifted so the feet sink into the ramp as deep as they
sink into level ground at the level start). `ramp_level_start` is the same ramp with the level
initial state as it is (the stance foot then starts 97.5 mm into the ramp, 84 N): the set-up
of ../shared/reference/opensim/ramp_target.json, kept to compare against it.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Task:
    time_scale: float = 1.0  # hip trajectory speed-up factor
    slope: float = 0.0  # platform incline, rad (positive: uphill in +x)
    # 1: start in the slope frame (rotated, lifted level start); 0: the level initial state as
    # it is; values between blend the lift and the rotation (kept numeric so tasks vmap)
    slope_start: float = 1.0


TASKS = {
    "level": Task(),
    "fast": Task(time_scale=1.12),
    "ramp": Task(slope=math.radians(11.5)),
    "ramp_level_start": Task(slope=math.radians(11.5), slope_start=0.0),
}


def get(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        from hpcjax.io import did_you_mean

        raise ValueError(f"unknown task {name!r}{did_you_mean(name, TASKS)}; choose one of {sorted(TASKS)}") from None


def stack(tasks) -> Task:
    """Batch a list of tasks along a leading axis for vmap."""
    return Task(
        time_scale=jnp.asarray([t.time_scale for t in tasks], dtype=jnp.float64),
        slope=jnp.asarray([t.slope for t in tasks], dtype=jnp.float64),
        slope_start=jnp.asarray([t.slope_start for t in tasks], dtype=jnp.float64),
    )
