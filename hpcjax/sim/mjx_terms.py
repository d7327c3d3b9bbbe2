"""The walker's rigid-body terms computed by MuJoCo MJX from the MJCF itself.

MJX works on all six joints; with the hips prescribed, the free rows give
M_ff qdd_f = -bias_f - M_fh hdd_h + contact. This is the general path (any MJCF edit shows up
here); `dynamics.mass_matrix`/`rigid_forces` are its closed form for this model, about an
order of magnitude cheaper per step, and the tests hold the two together.
"""
from __future__ import annotations

import contextlib
import io

import jax.numpy as jnp
import mujoco
import numpy as np

from hpcjax import provenance
from hpcjax.sim import dynamics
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


def rigid_terms(mx, q, v, hip):
    """(M_ff, F_rigid) from MJX at a state with the hips on their prescribed trajectory."""
    h, hd, hdd = hip
    qpos = jnp.stack([q[0], q[1], h[0], q[2], h[1], q[3]])
    qvel = jnp.stack([v[0], v[1], hd[0], v[2], hd[1], v[3]])
    d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)
    d = mjx.kinematics(mx, d)
    d = mjx.com_pos(mx, d)
    d = mjx.crb(mx, d)
    d = mjx.com_vel(mx, d)
    d = mjx.rne(mx, d)
    full = mjx.full_m(mx, d)
    m_ff = full[FREE][:, FREE]
    m_fh = full[FREE][:, HIPS]
    return m_ff, -d.qfrc_bias[FREE] - m_fh @ hdd


def make(w: Walker, task: Task):
    mx = mjx.put_model(load_mujoco())

    def terms(q, v, hip):
        m_ff, f_rigid = rigid_terms(mx, q, v, hip)
        fc, foot_fy = dynamics.contact_forces(w, task, q, v, hip)
        return m_ff, f_rigid + fc, foot_fy

    return terms
