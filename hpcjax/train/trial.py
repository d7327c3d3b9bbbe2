"""One trial of learning: up to `steps` gait cycles from one initial impedance with one seed.

Per learning step k: evaluate the walker at impedance I_k (human action v_k) -> features ->
normalised states x_k (per phase) and z_k -> the learner updates on the transition it just
saw, (x_{k-1}, z_{k-1}) --(u_{k-1}, v_{k-1})--> (x_k, z_k) with the stage cost of its outcome
U(x_k, u_{k-1}, v_{k-1}) (Si & Wang's dHDP: the critic learns Q(x, u) ~ r(t+1) + gamma Q') ->
new actions -> safety -> I_{k+1} = I_k + bounded u_k (+ actuator noise on phases not yet in
the success band).

Safety (pure functions of the records): a phase whose status is -1 is reset to its initial
impedance; after `reset_all_after` consecutive failures of any phase, or an invalid gait
(fall, missing heel strikes, NaN), all 12 are reset; networks are re-initialised after
`reinit_after` failures that come within `quick_fail_steps` steps of the previous reset, and
whenever their weights stop being finite.

`make_train(cfg, algo) -> train(key, init_impedance)` is one pure function whose loop is a
`lax.scan`; `init` and `make_chunk` give the same computation in pieces for the chunked
runner (progress, checkpoints, resume).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hpcjax.control import fsic
from hpcjax.gait import safety
from hpcjax.learn import dhdp
from hpcjax.learn.config import LearnConfig
from hpcjax.learn.registry import Algorithm
from hpcjax.sim import model, rollout
from hpcjax.sim.tasks import Task

N_PHASES = 4


@struct.dataclass
class TrialConfig:
    sim: rollout.SimConfig = rollout.SimConfig()
    learn: LearnConfig = LearnConfig()
    task: Task = Task()
    steps: int = struct.field(pytree_node=False, default=300)
    conv_window: int = struct.field(pytree_node=False, default=10)
    conv_min: int = 7  # phases in the success band at least this often in the window
    stop_on_convergence: bool = struct.field(pytree_node=False, default=True)
    sensor_noise: bool = struct.field(pytree_node=False, default=True)
    explore: bool = struct.field(pytree_node=False, default=True)
    learn_enabled: bool = struct.field(pytree_node=False, default=True)
    stance_bound: float = 0.05  # s: normalises the stance-time error for the networks
    step_bound: float = 0.05  # m: normalises the step-length error
    reset_all_after: int = 3
    quick_fail_steps: int = 5
    reinit_after: int = 3
    k_max_factor: float = 3.0  # impedance stays within [0, k_max_factor * target] for K and B


@struct.dataclass
class TrialState:
    step: jnp.ndarray
    key: jnp.ndarray
    learner: object
    impedance: jnp.ndarray  # (12,) to evaluate next
    init_impedance: jnp.ndarray
    x: jnp.ndarray  # (4, 4) last observed normalised robot state
    z: jnp.ndarray  # (2,)
    u: jnp.ndarray  # (4, 3) last actions, network units
    v: jnp.ndarray  # (4,)
    have_prev: jnp.ndarray  # bool: a transition is available to learn from
    fail_streak: jnp.ndarray  # (4,) int32
    since_reset: jnp.ndarray  # int32
    quick_fails: jnp.ndarray  # int32
    band_hist: jnp.ndarray  # (conv_window, 4) bool, most recent last
    converged_at: jnp.ndarray  # int32, -1 while not converged
    done: jnp.ndarray  # bool


@struct.dataclass
class Record:
    """What one learning step saw and did (all per trial, stacked over steps)."""

    impedance: jnp.ndarray  # (12,) evaluated this step
    peak_err_deg: jnp.ndarray  # (4,)
    duration_err: jnp.ndarray  # (4,)
    stance_err: jnp.ndarray
    step_err: jnp.ndarray
    stance_si: jnp.ndarray
    step_si: jnp.ndarray
    status: jnp.ndarray  # (4,) int32
    phase_cost: jnp.ndarray  # (4,) the authors' smooth per-phase cost
    stage_cost: jnp.ndarray  # (4,) U of the outcome of the previous action
    u: jnp.ndarray  # (4, 3) impedance increment applied after this step (impedance units)
    v: jnp.ndarray  # human step-length offset used in this step's evaluation, m
    valid: jnp.ndarray
    reset: jnp.ndarray  # (4,) phases reset to their initial impedance
    reset_all: jnp.ndarray
    reinit: jnp.ndarray
    active: jnp.ndarray  # False once the trial has converged and stopped learning


def observe(cfg: TrialConfig, g: rollout.Gait):
    """Normalised robot state x (4 phases x [dtau, dlam, dP, dD]) and human state z."""
    dp, dd = safety.normalise(cfg.sim.bounds, g.peak_err_deg, g.duration_err)
    tau = g.stance_err / cfg.stance_bound
    lam = g.step_err / cfg.step_bound
    z = jnp.stack([tau, lam])
    x = jnp.stack([jnp.full(4, tau), jnp.full(4, lam), dp, dd], axis=1)
    return x, z


def clip_impedance(cfg: TrialConfig, imp):
    top = cfg.k_max_factor * jnp.abs(jnp.asarray(fsic.TARGET))
    lo = jnp.where(jnp.arange(12) % 3 == 2, -jnp.inf, 0.0)
    hi = jnp.where(jnp.arange(12) % 3 == 2, jnp.inf, top)
    return jnp.clip(imp, lo, hi)


def init(cfg: TrialConfig, algo: Algorithm, key, init_impedance) -> TrialState:
    k_net, key = jax.random.split(key)
    imp = jnp.asarray(init_impedance, jnp.float64)
    return TrialState(
        step=jnp.zeros((), jnp.int32),
        key=key,
        learner=algo.init(k_net, cfg.learn),
        impedance=imp,
        init_impedance=imp,
        x=jnp.zeros((4, 4)),
        z=jnp.zeros(2),
        u=jnp.zeros((4, 3)),
        v=jnp.zeros(4),
        have_prev=jnp.zeros((), bool),
        fail_streak=jnp.zeros(4, jnp.int32),
        since_reset=jnp.zeros((), jnp.int32),
        quick_fails=jnp.zeros((), jnp.int32),
        band_hist=jnp.zeros((cfg.conv_window, 4), bool),
        converged_at=jnp.full((), -1, jnp.int32),
        done=jnp.zeros((), bool),
    )


def all_finite(tree):
    """One bool: every leaf of a learner state is finite (any algorithm's state pytree)."""
    leaves = [jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(tree) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.ones((), bool)


def human_offset(cfg: TrialConfig, algo: Algorithm, v):
    """The human's one step-length offset per gait cycle: the phases' human actions averaged."""
    return jnp.mean(v) * cfg.learn.human_bound * algo.uses_human


def make_step(cfg: TrialConfig, algo: Algorithm, walker: model.Walker):
    lc = cfg.learn

    def step(s: TrialState, _):
        key, k_noise, k_explore, k_reinit = jax.random.split(s.key, 4)
        v_m = human_offset(cfg, algo, s.v)
        g = rollout.evaluate(walker, cfg.sim, cfg.task, s.impedance, v_m, k_noise if cfg.sensor_noise else None)
        x, z = observe(cfg, g)
        x = jnp.where(g.valid, jnp.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0), x)
        lam_i = g.intact.step
        U = algo.cost(lc, x, s.u, s.v, lam_i)  # (4,) or a dict of parts with the shared "total"
        U_total = U["total"] if isinstance(U, dict) else U
        active = ~s.done
        learner = s.learner
        reinit = jnp.zeros((), bool)
        if cfg.learn_enabled:
            new, info = algo.update(learner, lc, s.x, s.z, s.u, s.v, U, x, z, valid=g.valid & s.have_prev & active)
            learner = jax.tree.map(lambda a, b: jnp.where(active, a, b), new, learner)
            bad_net = ~all_finite(learner)
        else:
            bad_net = jnp.zeros((), bool)

        status = g.status
        failing = status == -1
        fail_streak = jnp.where(failing, s.fail_streak + 1, 0)
        reset_all = ~g.valid | jnp.any(fail_streak >= cfg.reset_all_after)
        reset = jnp.where(reset_all, True, failing)
        any_reset = jnp.any(reset)
        quick = any_reset & (s.since_reset < cfg.quick_fail_steps)
        quick_fails = s.quick_fails + quick.astype(jnp.int32)
        if cfg.learn_enabled:
            reinit = (quick_fails >= cfg.reinit_after) | bad_net
            learner = jax.tree.map(
                lambda a, b: jnp.where(reinit & active, a, b), algo.init(k_reinit, lc), learner
            )
            quick_fails = jnp.where(reinit, 0, quick_fails)
        since_reset = jnp.where(any_reset, 0, s.since_reset + 1)
        fail_streak = jnp.where(reset_all, 0, fail_streak)

        u, v = algo.act(learner, x, z)
        u_imp = u * lc.action_bounds
        if cfg.explore:
            u_imp = dhdp.explore(k_explore, u_imp, lc.action_bounds, status == 1, lc.actuator_noise)
            # the human explores too (lc.human_noise, network units; 0 in the reference)
            v_noise = lc.human_noise * jax.random.normal(jax.random.fold_in(k_explore, 1), v.shape)
            v = jnp.clip(v + jnp.where(jnp.all(status == 1), 0.0, v_noise), -1.0, 1.0)
        # the learner learns from the action applied, noise included (network units)
        u = jnp.where(lc.action_bounds > 0, u_imp / jnp.where(lc.action_bounds > 0, lc.action_bounds, 1.0), 0.0)
        reset12 = jnp.repeat(reset, 3)
        stepped = clip_impedance(cfg, s.impedance + u_imp.reshape(12))
        new_imp = jnp.where(reset12, s.init_impedance, stepped)

        band = jnp.concatenate([s.band_hist[1:], (status == 1)[None]], axis=0)
        count = jnp.sum(band, axis=0)
        conv_now = (s.step + 1 >= cfg.conv_window) & jnp.all(count >= cfg.conv_min)
        converged_at = jnp.where((s.converged_at < 0) & conv_now & active, s.step, s.converged_at)
        done = s.done | (cfg.stop_on_convergence & (converged_at >= 0))

        keep = lambda a, b: jnp.where(active, a, b)
        rec = Record(
            impedance=s.impedance,
            peak_err_deg=g.peak_err_deg,
            duration_err=g.duration_err,
            stance_err=g.stance_err,
            step_err=g.step_err,
            stance_si=g.stance_si,
            step_si=g.step_si,
            status=status,
            phase_cost=g.cost,
            stage_cost=jnp.where(s.have_prev, U_total, jnp.nan),
            u=u_imp,
            v=v_m,
            valid=g.valid,
            reset=reset & active,
            reset_all=reset_all & active,
            reinit=reinit & active,
            active=active,
        )
        new_state = TrialState(
            step=s.step + 1,
            key=key,
            learner=learner,
            impedance=keep(new_imp, s.impedance),
            init_impedance=s.init_impedance,
            x=keep(x, s.x),
            z=keep(z, s.z),
            u=keep(u, s.u),
            v=keep(v, s.v),
            have_prev=keep(g.valid & ~any_reset, s.have_prev),
            fail_streak=keep(fail_streak, s.fail_streak),
            since_reset=keep(since_reset, s.since_reset),
            quick_fails=keep(quick_fails, s.quick_fails),
            band_hist=keep(band, s.band_hist),
            converged_at=converged_at,
            done=done,
        )
        return new_state, rec

    return step


def make_chunk(cfg: TrialConfig, algo: Algorithm, walker: model.Walker, length: int):
    """state -> (state, records of `length` steps)."""
    step = make_step(cfg, algo, walker)
    return lambda s: jax.lax.scan(step, s, None, length=length)


def make_train(cfg: TrialConfig, algo: Algorithm, walker: model.Walker | None = None):
    """train(key, init_impedance) -> (final state, records): the whole trial as one scan."""
    walker = walker or model.load()
    chunk = make_chunk(cfg, algo, walker, cfg.steps)

    def train(key, init_impedance):
        return chunk(init(cfg, algo, key, init_impedance))

    return train


def evaluation_config(cfg: TrialConfig, steps: int = 100) -> TrialConfig:
    """The evaluation pass: learned policy, no learning, no exploration or sensor noise."""
    return cfg.replace(steps=steps, learn_enabled=False, explore=False, sensor_noise=False, stop_on_convergence=False)


def make_evaluate(cfg: TrialConfig, algo: Algorithm, walker: model.Walker | None = None, steps: int = 100):
    """evaluate(trained_state) -> records: restart from the initial impedance with the trained
    networks and act greedily for `steps` gait cycles."""
    walker = walker or model.load()
    ecfg = evaluation_config(cfg, steps)
    chunk = make_chunk(ecfg, algo, walker, steps)

    def evaluate(trained: TrialState):
        s = init(ecfg, algo, trained.key, trained.init_impedance).replace(learner=trained.learner)
        return chunk(s)[1]

    return evaluate
