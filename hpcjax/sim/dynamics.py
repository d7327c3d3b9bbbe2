"""Equations of motion of the walker's four free coordinates, and the stiff-contact integrator.

q = [pelvis_x, pelvis_y (slider), knee_l, knee_r]; both hips follow the prescribed spline.
The model is small enough to write the mass matrix and the velocity-product terms in closed
form (the knees do not couple in it); `hpcjax.sim.mjx_terms` computes the same terms with
MJX from the MJCF, and the tests hold the two together.

Contact is Simbody's Hunt-Crossley on six spheres (feet, knees, hips); with prescribed hips
a foot's effective mass is tens of grams and the friction slope at zero slip is steep, so an
explicit step above ~0.2 ms is unstable. `advance` is linearly implicit in velocity,
(M - theta h dF/dv) dv = h F, with dF/dv from forward-mode autodiff of the force function, so
its stability no longer depends on the stiffness. theta = 1/2 with the trapezoidal position
update is second order: one 1 ms step per control tick is more accurate against OpenSim than
two 0.5 ms steps of the first-order theta = 1 (engine v1's) and costs half as much.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from hpcjax.sim import spline
from hpcjax.sim.model import PLATFORM_TOP, Walker
from hpcjax.sim.tasks import Task


def hip_path(w: Walker, task: Task, t):
    """The hips' spline angle, rate and acceleration at time t before the human's scaling,
    [left, right] each. It depends on time and task only, so a rollout computes it for all
    its steps before the loop, once for the whole batch."""
    ts = task.time_scale
    out = []
    for s in (w.hip_l, w.hip_r):
        out.append(jnp.stack(spline.evaluate(s, t * ts), axis=-1))
    return jnp.stack(out, axis=-1)  # (..., 3, 2): value/rate/acceleration x [left, right]


def scale_hips(w: Walker, task: Task, path, amplitude):
    """Prescribed hip angle, rate and acceleration from `hip_path`; `amplitude` [left, right]
    scales the swing about the mean hip angle (the human's step-length channel)."""
    ts = task.time_scale
    y, yd, ydd = path[..., 0, :], path[..., 1, :], path[..., 2, :]
    return (
        w.hip_mean + amplitude * (y - w.hip_mean),
        amplitude * ts * yd,
        amplitude * ts * ts * ydd,
    )


def hips(w: Walker, task: Task, t, amplitude):
    """Prescribed hip angle, rate and acceleration at time t, [left, right] each."""
    return scale_hips(w, task, hip_path(w, task, t), amplitude)


def _u(a):  # unit vector down a segment at angle a from the vertical
    return jnp.stack([jnp.sin(a), -jnp.cos(a)])


def _n(a):  # d/da of _u
    return jnp.stack([jnp.cos(a), jnp.sin(a)])


def _cross(r, f):
    return r[0] * f[1] - r[1] * f[0]


def _perp(r):
    return jnp.stack([-r[1], r[0]])


def mass_matrix(w: Walker, q, hip):
    h = hip[0]
    phi = h + q[2:]
    mt = w.m_pelvis + 2.0 * (w.m_thigh + w.m_shank)
    js = w.m_shank * w.shank_com**2 + w.i_shank
    cl = w.m_shank * w.shank_com * _n(phi[0])
    cr = w.m_shank * w.shank_com * _n(phi[1])
    z = jnp.zeros(())
    return jnp.array(
        [
            [mt, z, cl[0], cr[0]],
            [z, mt, cl[1], cr[1]],
            [cl[0], cl[1], js, z],
            [cr[0], cr[1], z, js],
        ]
    )


def ground(task: Task):
    """Platform normal, tangent and a point on it."""
    a = task.slope
    n = jnp.stack([-jnp.sin(a), jnp.cos(a)])
    tv = jnp.stack([jnp.cos(a), jnp.sin(a)])
    return n, tv, jnp.stack([jnp.zeros(()), jnp.asarray(PLATFORM_TOP, jnp.float64)])


def foot_centres(w: Walker, q, hip_angles):
    """World positions (2, 2) of the foot-sphere centres [left, right]."""
    p = jnp.stack([q[0], PLATFORM_TOP + q[1]])
    out = []
    for i in range(2):
        knee = p + w.thigh_len * _u(hip_angles[i])
        out.append(knee + w.foot_offset * _u(hip_angles[i] + q[2 + i]))
    return jnp.stack(out)


def foot_depth(w: Walker, task: Task, q, hip_angles):
    """Penetration (m, positive into the platform, along its normal) of each foot sphere."""
    n, _, o = ground(task)
    return w.radius - (foot_centres(w, q, hip_angles) - o) @ n


def initial_state(w: Walker, task: Task):
    """(q0, v0) of an evaluation. On level ground (and with task.slope_start = 0) the walker's
    own initial state. On a slope it is put into the slope frame as far as the model allows
    (the hips are prescribed in the world frame, so the legs cannot be rotated): the pelvis
    velocity is rotated by the slope, so the walker moves along the ramp with the level start's
    speed towards the surface, and the pelvis is lifted (world vertical) until the deeper foot
    sinks into the ramp exactly as deep as at the level start (28 mm), instead of the 97.5 mm
    (84 N) of the level state placed on the 11.5 deg ramp. Both are exact no-ops at slope 0."""
    q0, v0 = w.q0, w.v0
    a = task.slope * task.slope_start
    hip0 = hips(w, task, jnp.zeros(()), jnp.ones(2))[0]
    level = Task(time_scale=task.time_scale, slope=jnp.zeros_like(jnp.asarray(task.slope)))
    d_level = jnp.max(foot_depth(w, level, q0, hip0))
    d_task = jnp.max(foot_depth(w, task, q0, hip0))
    lift = task.slope_start * (d_task - d_level) / jnp.cos(task.slope)
    c, s = jnp.cos(a), jnp.sin(a)
    vx, vy = v0[0], v0[1]
    q = q0.at[1].add(lift)
    v = v0.at[0].set(c * vx - s * vy).at[1].set(s * vx + c * vy)
    return q, v


def hunt_crossley(w: Walker, task: Task, centre, velocity_at, mu_static):
    """Force on a sphere (world frame) and its contact point. velocity_at(x) is the body's
    velocity at point x."""
    n, tv, o = ground(task)
    depth = w.radius - n @ (centre - o)
    point = centre - (w.radius - 0.5 * depth) * n
    vel = velocity_at(point)
    d = jnp.maximum(depth, 0.0)
    fh = (4.0 / 3.0) * w.hc_k * d * jnp.sqrt(w.radius * w.hc_k * d)
    f = fh * (1.0 + 1.5 * w.hc_c * (-(n @ vel)))
    f = jnp.where((depth > 0.0) & (f > 0.0), f, 0.0)
    vs = tv @ vel
    x = vs / w.v_transition
    shape = w.mu_dynamic + 2.0 * (mu_static - w.mu_dynamic) / (1.0 + x * x)
    mu = jnp.where(jnp.abs(x) < 1.0, x, jnp.sign(x)) * shape + w.mu_viscous * vs
    return f * n - f * mu * tv, point


def limit_torque(w: Walker, q, qd):
    """OpenSim CoordinateLimitForce: smooth-stepped spring and damper beyond each limit."""

    def step01(x):
        x = jnp.clip(x, 0.0, 1.0)
        return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))

    up = step01((q - w.limit_upper) / w.limit_width)
    lo = step01((w.limit_lower - q) / w.limit_width)
    return -w.limit_k * (q - w.limit_upper) * up - w.limit_k * (q - w.limit_lower) * lo - w.limit_d * qd * (up + lo)


def rigid_forces(w: Walker, q, v, hip):
    """Gravity, velocity-product and prescribed-hip terms of M(q) qdd = F (no contact)."""
    h, hd, hdd = hip
    g = w.gravity
    mtot = w.m_pelvis + 2.0 * (w.m_thigh + w.m_shank)
    fp = jnp.stack([jnp.zeros(()), -mtot * g])
    js = w.m_shank * w.shank_com**2 + w.i_shank
    fk = []
    for i in range(2):
        k, kd = q[2 + i], v[2 + i]
        phi, phid = h[i] + k, hd[i] + kd
        uh, nh, up_, np_ = _u(h[i]), _n(h[i]), _u(phi), _n(phi)
        fp = fp - w.m_thigh * w.thigh_com * (hdd[i] * nh - hd[i] ** 2 * uh)
        fp = fp - w.m_shank * (w.thigh_len * (hdd[i] * nh - hd[i] ** 2 * uh) + w.shank_com * (hdd[i] * np_ - phid**2 * up_))
        fk.append(
            -js * hdd[i]
            - w.m_shank * w.shank_com * w.thigh_len * (hdd[i] * jnp.cos(k) + hd[i] ** 2 * jnp.sin(k))
            - w.m_shank * g * w.shank_com * jnp.sin(phi)
        )
    return jnp.concatenate([fp, jnp.stack(fk)])


def contact_forces(w: Walker, task: Task, q, v, hip):
    """Generalised contact and knee-limit forces, and the world-vertical contact force on
    each foot [left, right]."""
    h, hd, _ = hip
    p = jnp.stack([q[0], PLATFORM_TOP + q[1]])
    pd = v[0:2]
    fp = jnp.zeros(2)
    fk, foot_fy = [], []
    for i in range(2):
        k, kd = q[2 + i], v[2 + i]
        phi, phid = h[i] + k, hd[i] + kd
        qk = limit_torque(w, k, kd)
        knee = p + w.thigh_len * _u(h[i])
        knee_vel = pd + w.thigh_len * hd[i] * _n(h[i])
        vel_at = lambda x, knee=knee, knee_vel=knee_vel, phid=phid: knee_vel + phid * _perp(x - knee)
        for centre, mu_s, is_foot in (
            (knee, w.mu_static_other, False),
            (knee + w.foot_offset * _u(phi), w.mu_static_foot, True),
        ):
            f, x = hunt_crossley(w, task, centre, vel_at, mu_s)
            fp = fp + f
            qk = qk + _cross(x - knee, f)
            if is_foot:
                foot_fy.append(f[1])
        fk.append(qk)
    for _ in range(2):  # hip spheres: both sit at the pelvis point in the plane
        f, _x = hunt_crossley(w, task, p, lambda x: pd, w.mu_static_other)
        fp = fp + f
    return jnp.concatenate([fp, jnp.stack(fk)]), jnp.stack(foot_fy)


def passive_forces(w: Walker, task: Task, q, v, hip):
    """Everything on the right-hand side of M(q) qdd = F except the knee actuators."""
    fc, foot_fy = contact_forces(w, task, q, v, hip)
    return rigid_forces(w, q, v, hip) + fc, foot_fy


def solve(a, b):
    """Gaussian elimination for one small dense system, unrolled (no LAPACK call per element)."""
    n = b.shape[0]
    a = [[a[i, j] for j in range(n)] for i in range(n)]
    b = [b[i] for i in range(n)]
    for k in range(n):
        inv = 1.0 / a[k][k]
        for i in range(k + 1, n):
            f = a[i][k] * inv
            for j in range(k + 1, n):
                a[i][j] = a[i][j] - f * a[k][j]
            b[i] = b[i] - f * b[k]
    x = [None] * n
    for i in reversed(range(n)):
        s = b[i]
        for j in range(i + 1, n):
            s = s - a[i][j] * x[j]
        x[i] = s / a[i][i]
    return jnp.stack(x)


def linearise(w: Walker, task: Task, q, v, hip, terms=None):
    """Mass matrix, passive force, its velocity Jacobian and the feet's vertical contact forces
    at one state with the hips at `hip` (from `hips`). `terms(q, v, hip) -> (M, F, foot_fy)`
    swaps in another source of the rigid-body terms (the MJX one), called once: M comes out of
    the same linearisation as F (its tangent is zero)."""
    if terms is None:
        mass = mass_matrix(w, q, hip)
        force = lambda vv: passive_forces(w, task, q, vv, hip)
        (f, foot_fy), jv = jax.linearize(force, v)
        jac = jax.vmap(lambda e: jv(e)[0], out_axes=1)(jnp.eye(4))
        return mass, f, jac, foot_fy
    (mass, f, foot_fy), jv = jax.linearize(lambda vv: terms(q, vv, hip), v)
    jac = jax.vmap(lambda e: jv(e)[1], out_axes=1)(jnp.eye(4))
    return mass, f, jac, foot_fy


def advance(q, v, mass, force, jac, knee_torque, h, theta=1.0):
    """Linearly implicit theta step: (M - theta h dF/dv) dv = h F, v += dv,
    q += h (v + theta dv). theta = 1 is linearly implicit Euler (q += h v_new)."""
    rhs = force + jnp.concatenate([jnp.zeros(2), knee_torque])
    dv = solve(mass - (theta * h) * jac, h * rhs)
    return q + h * (v + theta * dv), v + dv

