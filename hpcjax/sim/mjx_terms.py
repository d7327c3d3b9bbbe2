"""The walker's rigid-body terms computed by MuJoCo MJX from the MJCF itself.

MJX works on all six joints; with the hips prescribed, the free rows give
M_ff qdd_f = -bias_f - M_fh hdd_h + contact. This is the general path (any MJCF edit shows up
here); `dynamics.mass_matrix`/`rigid_forces` are its closed form for this model, and the tests
hold the two together.

One MJX pass per physics step: kinematics, com_pos, crb (M), com_vel and rne with the hips'
prescribed accelerations as qacc, so qfrc_bias holds bias + M_fh hdd_h directly (no full M
row gather for the hips). `make`'s terms go through `scalarise`: MJX's program is evaluated
once, at trace time, on the model's constants, leaving only the scalar arithmetic that depends
on the state (about ten times fewer operations per step than MJX itself, and none of its
gathers and small dots); the result is the same function to rounding. `dynamics.linearise`
linearises it in the velocities, so dF/dv includes MJX's own d(bias)/d(qvel) (the closed form
writes d(rigid_forces)/dv out); the contact forces and their Jacobian are the closed form's,
shared by both backends.

Nothing here holds a traced value: the device model is made once under
`jax.ensure_compile_time_eval` (so it is concrete even when first asked for inside a trace)
and the scalarised program is traced again for every program that uses it.
"""
from __future__ import annotations

import contextlib
import functools
import io

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hpcjax import provenance
from hpcjax.sim.scalarise import scalarise
from hpcjax.sim.model import Walker, load_mujoco
from hpcjax.sim.tasks import Task

# MJX's optional GPU backend (warp) prints these two lines on every import when it is absent;
# the CPU path never uses it, so they are dropped (anything else MJX prints is passed on)
_WARP_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_mjx():
    """mujoco.mjx, after checking it belongs to the installed engine (a clear error otherwise)."""
    problem = provenance.mjx_mismatch(mujoco.__version__, provenance.version("mujoco-mjx"))
    if problem:
        raise provenance.MJXVersionError(problem)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx
    for line in buf.getvalue().splitlines():
        if not line.startswith(_WARP_NOISE):
            print(line)
    return mjx


mjx = _import_mjx()

FREE = np.array([0, 1, 3, 5])  # pelvis_tx, pelvis_ty, knee_l, knee_r
HIPS = np.array([2, 4])


@functools.lru_cache(maxsize=4)
def device_model(path: str | None = None):
    """mjx.put_model of the walker MJCF, made once per process and never inside a trace."""
    with jax.ensure_compile_time_eval():
        return mjx.put_model(load_mujoco(path))


def _pick(a, rows, cols=None):
    """a[rows][:, cols] with static indices as slices (no gather)."""
    if cols is None:
        return jnp.stack([a[int(i)] for i in rows])
    return jnp.stack([jnp.stack([a[int(i), int(j)] for j in cols]) for i in rows])


def rigid_terms(mx, q, v, hip):
    """(M_ff, F_rigid) from MJX at a state with the hips on their prescribed trajectory."""
    h, hd, hdd = hip
    z = jnp.zeros_like(q[0])
    qpos = jnp.stack([q[0], q[1], h[0], q[2], h[1], q[3]])
    qvel = jnp.stack([v[0], v[1], hd[0], v[2], hd[1], v[3]])
    qacc = jnp.stack([z, z, hdd[0], z, hdd[1], z])  # rne(flg_acc): qfrc_bias = bias + M qacc
    d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel, qacc=qacc)
    d = mjx.kinematics(mx, d)
    d = mjx.com_pos(mx, d)
    d = mjx.crb(mx, d)
    d = mjx.com_vel(mx, d)
    d = mjx.rne(mx, d, flg_acc=True)
    return _pick(mjx.full_m(mx, d), FREE, FREE), -_pick(d.qfrc_bias, FREE)


def specialised(mx):
    """`rigid_terms` on this model, scalarised (see the module docstring): same values."""
    return scalarise(lambda q, v, hip: rigid_terms(mx, q, v, hip))


def make(w: Walker, task: Task):
    """terms(q, v, hip) -> (M, F_rigid) for `dynamics.linearise`: MJX's rigid-body terms (the
    closed-form contact and knee-limit forces are added there, for both sources alike)."""
    return specialised(device_model())
