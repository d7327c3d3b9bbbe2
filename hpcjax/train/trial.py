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
    """One trial's settings. The defaults are protocol `authors` (hpcjax.train.protocol, which
    names each rule switch, its source and its engine-v1 value)."""

    sim: rollout.SimConfig = rollout.SimConfig()
    learn: LearnConfig = LearnConfig()
    task: Task = Task()
    steps: int = struct.field(pytree_node=False, default=300)
    protocol: str = struct.field(pytree_node=False, default="authors")  # the preset these rules came from
    # rule 1: "none": the human's v enters only the cost; "hip_swing": it also scales the
    # prosthetic hip's swing (the same walker for every algorithm: single's v is 0)
    human_model: str = struct.field(pytree_node=False, default="none")
    # rule 2: the symmetry entries of the state: "authors": the indices (L - R)/(L + R);
    # "engine-v1": stance and step errors over stance_bound / step_bound. Networks read
    # state_scale times the normalised features; the cost reads them unscaled.
    state_form: str = struct.field(pytree_node=False, default="authors")
    state_scale: float = 5.0
    # rule 4: "authors": in-band phases are not updated, act x in_band_scale and are not
    # explored; |lam_i - lam_o| > step_band forces every status to 0 (no phase counts as in band)
    in_band_rule: str = struct.field(pytree_node=False, default="authors")
    in_band_scale: float = 0.2
    step_band: float = 0.02  # m
    update_on_failure: bool = struct.field(pytree_node=False, default=False)  # rule 5
    # rule 8: "authors": score_cost is U without the human terms and success is read from the
    # evaluation pass; "engine-v1": score_cost is the learner's own U, success from training
    score: str = struct.field(pytree_node=False, default="authors")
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
    stage_cost: jnp.ndarray  # (4,) U of the outcome of the previous action (the learner's cost)
    score_cost: jnp.ndarray  # (4,) the cost Table 1 compares (rule 8: without the human terms)
    band: jnp.ndarray  # (4,) bool: in the success band, as the convergence rule counts it (rule 4)
    learned: jnp.ndarray  # (4,) bool: the learner updated this phase on this step's transition
    u: jnp.ndarray  # (4, 3) impedance increment applied after this step (impedance units)
    v: jnp.ndarray  # human step-length offset used in this step's evaluation, m
    valid: jnp.ndarray
    reset: jnp.ndarray  # (4,) phases reset to their initial impedance
    reset_all: jnp.ndarray
    reinit: jnp.ndarray
    active: jnp.ndarray  # False once the trial has converged and stopped learning


STATE_FORMS = ("authors", "engine-v1")


def observe(cfg: TrialConfig, g: rollout.Gait):
    """(f, x, z): the normalised features f (4 phases x [stance symmetry, step symmetry, dP, dD])
    that the cost reads, and the networks' robot state x = state_scale f and human state
    z = state_scale [stance symmetry, step symmetry] (rule 2). Invalid gaits keep their NaNs
    (the learner skips them); a valid gait's non-finite entries read as 0."""
    dp, dd = safety.normalise(cfg.sim.bounds, g.peak_err_deg, g.duration_err)
    if cfg.state_form == "authors":  # MARL_framework.m l.203-204: [state, STSI, SLSI]
        tau, lam = g.stance_si, g.step_si
    else:
        tau, lam = g.stance_err / cfg.stance_bound, g.step_err / cfg.step_bound
    f = jnp.stack([jnp.full(4, tau), jnp.full(4, lam), dp, dd], axis=1)
    f = jnp.where(g.valid, jnp.nan_to_num(f, nan=0.0, posinf=0.0, neginf=0.0), f)
    z = jnp.stack([tau, lam])
    return f, cfg.state_scale * f, cfg.state_scale * z


def band_status(cfg: TrialConfig, status, lam_intact):
    """The status the in-band rule acts on (rule 4): "authors" forces every phase to 0 while the
    intact step length is more than step_band from lambda_o (MARL_framework.m l.246; a failing
    gait keeps its -1s); "engine-v1" uses the status as it is."""
    if cfg.in_band_rule == "engine-v1":
        return status
    off = (jnp.abs(lam_intact - cfg.learn.lam_ref) > cfg.step_band) & ~jnp.any(status == -1)
    return jnp.where(off, 0, status)


def learn_mask(cfg: TrialConfig, status, usable):
    """(4,) bool (or the scalar `usable`): which phases the learner updates on this transition.
    Rule 5: a failing gait (any -1) gives no update unless update_on_failure; rule 4
    ("authors"): phases in the band (status +1, before the step-length rule) are not updated."""
    m = usable
    if not cfg.update_on_failure:
        m = m & ~jnp.any(status == -1)
    if cfg.in_band_rule == "authors":
        m = m & (status != 1)
    return m


def check_rules(cfg: TrialConfig) -> None:
    """ValueError naming a trial rule switch with an unknown value (checked before compiling)."""
    valid = {"human_model": ("none", "hip_swing"), "state_form": STATE_FORMS,
             "in_band_rule": ("authors", "engine-v1"), "score": ("authors", "engine-v1")}
    for k, ok in valid.items():
        if getattr(cfg, k) not in ok:
            raise ValueError(f"{k} = {getattr(cfg, k)!r}; valid: {', '.join(ok)}")
    dhdp.check_rules(cfg.learn)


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
    """The step-length offset (m) the walker's human channel receives: the phases' human
    actions averaged under human_model "hip_swing", nothing under "none" (rule 1)."""
    if cfg.human_model == "none":
        return jnp.zeros(())
    return jnp.mean(v) * cfg.learn.human_bound * algo.uses_human


def make_step(cfg: TrialConfig, algo: Algorithm, walker: model.Walker):
    check_rules(cfg)
    lc = cfg.learn

    def step(s: TrialState, _):
        key, k_noise, k_explore, k_reinit = jax.random.split(s.key, 4)
        v_m = human_offset(cfg, algo, s.v)
        g = rollout.evaluate(walker, cfg.sim, cfg.task, s.impedance, v_m, k_noise if cfg.sensor_noise else None)
        f, x, z = observe(cfg, g)
        lam_i = g.intact.step
        U = algo.cost(lc, f, s.u, s.v, lam_i)  # (4,) or a dict of parts with the shared "total"
        U_total = U["total"] if isinstance(U, dict) else U
        score = dhdp.robot_cost(lc, f, s.u) if cfg.score == "authors" else U_total
        status = g.status
        band_st = band_status(cfg, status, lam_i)
        active = ~s.done
        learner = s.learner
        reinit = jnp.zeros((), bool)
        learned = jnp.zeros(4, bool)
        if cfg.learn_enabled:
            mask = learn_mask(cfg, status, g.valid & s.have_prev & active)
            new, info = algo.update(learner, lc, s.x, s.z, s.u, s.v, U, x, z, valid=mask)
            learner = jax.tree.map(lambda a, b: jnp.where(active, a, b), new, learner)
            bad_net = ~all_finite(learner)
            learned = jnp.broadcast_to(mask, (4,))
        else:
            bad_net = jnp.zeros((), bool)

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
        in_band = band_st == 1
        if cfg.in_band_rule == "authors":  # a smaller action where the phase is in the band
            u = jnp.where(in_band[:, None], cfg.in_band_scale * u, u)
        u_imp = u * lc.action_bounds
        if cfg.explore:
            u_imp = dhdp.explore(k_explore, u_imp, lc.action_bounds, in_band, lc.actuator_noise)
            # the human explores too (lc.human_noise, network units; 0 in the reference)
            v_noise = lc.human_noise * jax.random.normal(jax.random.fold_in(k_explore, 1), v.shape)
            v = jnp.clip(v + jnp.where(jnp.all(in_band), 0.0, v_noise), -1.0, 1.0)
        if lc.critic_action == "applied":  # the learner learns from the action applied, noise included
            u = jnp.where(lc.action_bounds > 0, u_imp / jnp.where(lc.action_bounds > 0, lc.action_bounds, 1.0), 0.0)
        # else u stays the policy's (after the in-band scaling): what the cost charges, as the
        # authors' reward does; the critic re-reads the policy at the previous state itself
        reset12 = jnp.repeat(reset, 3)
        stepped = clip_impedance(cfg, s.impedance + u_imp.reshape(12))
        new_imp = jnp.where(reset12, s.init_impedance, stepped)

        band = jnp.concatenate([s.band_hist[1:], in_band[None]], axis=0)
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
            score_cost=jnp.where(s.have_prev, score, jnp.nan),
            band=in_band,
            learned=learned & active,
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
