"""The rules of one learning step, piece by piece on hand-made inputs (nothing walks): the
safety resets and the network re-initialisation (hpcjax.env.resets.safety), the convergence
rule (trial.convergence), what the learner is handed and what the walker gets (trial._act:
the in-band scaling, exploration only out of the band), the impedance's bounds and reset
(hpcjax.env.action), and what the next step may learn from (trial._next_state: have_prev).

Sources: the authors' Scripts/MARL_framework.m (line numbers of the published script), the
task's reference (shared/reference/README.md, "Safety" and the convergence rule), and the
protocol table (hpcjax/train/protocol.py, rules 4 and 6). The thresholds are TrialConfig's
defaults (protocol `authors`)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hpcjax.control import fsic
from hpcjax.env import action, resets, rollout
from hpcjax.gait.features import KneeFeatures
from hpcjax.learn import registry
from hpcjax.train import protocol, trial

CFG = trial.TrialConfig()  # protocol authors
V1 = protocol.config("engine-v1")
TARGET = np.asarray(fsic.TARGET)
BOUNDS = np.asarray(CFG.learn.action_bounds)
tree_np = lambda t: jax.tree.map(np.asarray, t)


def stub(u=0.5, v=0.3, updated=7.0):
    """A learner that acts (u, v) everywhere and whose update sets its one weight vector to
    `updated` (NaN: an update that blew up) when it may train any phase (valid); fresh weights
    are uniform draws from the key."""
    return dataclasses.replace(
        registry.get("cmarl"), name="stub", human_switch=False,
        init=lambda key, cfg: {"w": jax.random.uniform(key, (3,))},
        act=lambda st, x, z: (jnp.full((4, 3), u), jnp.full(4, v)),
        update=lambda st, cfg, x, z, u, v, U, xn, zn, valid=True: (
            {"w": jnp.where(jnp.any(valid), 0.0 * st["w"] + updated, st["w"])}, {}))


def gait(status=(0, 0, 0, 0), valid=True):
    """A Gait with the given status and validity, every feature 0."""
    zeros = lambda cls: cls(**{f.name: np.zeros(()) for f in dataclasses.fields(cls)})
    g = zeros(rollout.Gait).replace(prosthetic=zeros(KneeFeatures), intact=zeros(KneeFeatures))
    return g.replace(status=np.asarray(status, np.int32), valid=np.asarray(valid), peak_err_deg=np.zeros(4),
                     duration_err=np.zeros(4), cost=np.zeros(4))


def outcome(in_band=(False,) * 4, g=None, U=1.0, score=0.5):
    return trial.Outcome(gait=g if g is not None else gait(), offset=jnp.zeros(()), x=jnp.ones((4, 4)),
                         z=jnp.ones(2), cost=jnp.full(4, U), U=jnp.full(4, U), score=jnp.full(4, score),
                         in_band=jnp.asarray(in_band))


def safety(status, valid=True, fail_streak=(0, 0, 0, 0), since_reset=10, quick_fails=0, bad_net=False, cfg=CFG):
    return tree_np(resets.safety(cfg, jnp.asarray(status, jnp.int32), jnp.asarray(valid),
                                 jnp.asarray(fail_streak, jnp.int32), jnp.int32(since_reset), jnp.int32(quick_fails),
                                 None if bad_net is None else jnp.asarray(bad_net)))


def test_the_default_thresholds():
    assert (CFG.reset_all_after, CFG.quick_fail_steps, CFG.reinit_after) == (3, 5, 3)
    assert (CFG.conv_window, CFG.conv_min, CFG.stop_on_convergence) == (10, 7, True)
    assert (CFG.in_band_scale, CFG.k_max_factor) == (0.2, 3.0)
    for name in ("reset_all_after", "quick_fail_steps", "reinit_after", "conv_window", "conv_min", "k_max_factor"):
        assert getattr(V1, name) == getattr(CFG, name)  # no protocol switch touches them


# ----------------------------------------------------------------------------- safety resets


def test_a_failing_phase_alone_goes_back_to_its_initial_impedance():
    """A phase whose status is -1 is reset to its initial (K, B, theta_e); the other phases
    take their step (MARL_framework.m l.122-127: failureReset(md, phase, initImpedance(phase)))."""
    sf = safety([0, -1, 1, 0])
    np.testing.assert_array_equal(sf.reset, [False, True, False, False])
    assert not sf.reset_all and sf.any_reset and sf.since_reset == 0
    np.testing.assert_array_equal(sf.fail_streak, [0, 1, 0, 0])
    imp = TARGET * 1.1
    nxt = np.asarray(action.next_impedance(CFG, imp, TARGET, jnp.full((4, 3), 1e-3), sf.reset))
    np.testing.assert_array_equal(nxt[3:6], TARGET[3:6])
    keep = np.r_[0:3, 6:12]
    np.testing.assert_array_equal(nxt[keep], np.asarray(trial.clip_impedance(CFG, imp + 1e-3))[keep])


def test_without_a_failure_nothing_is_reset_and_the_counters_run_on():
    sf = safety([0, 1, 0, 1], fail_streak=[0, 0, 0, 0], since_reset=10, quick_fails=2)
    assert not sf.reset.any() and not sf.reset_all and not sf.any_reset and not sf.reinit
    assert sf.since_reset == 11 and sf.quick_fails == 2


def test_failure_streaks_count_consecutive_failures_per_phase():
    """A failing phase's streak grows by one; a phase that does not fail starts again at 0."""
    sf = safety([0, -1, -1, 0], fail_streak=[2, 1, 0, 0])
    np.testing.assert_array_equal(sf.fail_streak, [0, 2, 1, 0])
    assert not sf.reset_all


def test_the_third_consecutive_failure_of_a_phase_resets_all_four():
    """After reset_all_after (3) consecutive failures of any phase all 12 values go back to the
    initial impedance and every streak restarts (reference: "all 12 if it keeps failing";
    MARL_framework.m l.131-134 re-simulates from the whole initImpedance when a failure
    survives the per-phase reset)."""
    sf = safety([0, -1, 0, 0], fail_streak=[0, 2, 0, 0])
    assert sf.reset_all and sf.reset.all() and sf.any_reset
    np.testing.assert_array_equal(sf.fail_streak, [0, 0, 0, 0])
    nxt = action.next_impedance(CFG, TARGET * 1.1, TARGET, jnp.full((4, 3), 1e-3), sf.reset)
    np.testing.assert_array_equal(nxt, TARGET)
    assert not safety([0, -1, 0, 0], fail_streak=[0, 1, 0, 0]).reset_all  # the second is not enough


def test_an_invalid_gait_resets_all_four():
    """A fall, missing heel strikes or NaN (valid False) resets all 12, whatever the status says
    (the walker reports every status -1 then)."""
    for status in ([-1] * 4, [0, 1, 0, 1]):
        sf = safety(status, valid=False)
        assert sf.reset_all and sf.reset.all()


# ----------------------------------------------------------------------------- network re-initialisation


def test_a_reset_within_quick_fail_steps_of_the_last_is_a_quick_failure():
    """since_reset counts the steps since the last reset (0 at the trial's start); a reset with
    since_reset < quick_fail_steps (5) adds one quick failure."""
    assert safety([-1, 0, 0, 0], since_reset=4).quick_fails == 1
    assert safety([-1, 0, 0, 0], since_reset=5).quick_fails == 0
    assert safety([0, 0, 0, 0], since_reset=0, quick_fails=1).quick_fails == 1  # no reset, no count


def test_networks_are_reinitialised_after_three_quick_failures():
    """reinit_after (3) quick failures give fresh networks and the count starts again
    (MARL_framework.m l.156-158: resetANN / resetNetwork of all phases once failures come
    quickly; reference: "networks are re-initialised after repeated quick failures")."""
    streak, since, quick = np.zeros(4, np.int32), 0, 0  # as trial.init leaves them
    seen = []
    for status in ([-1, 0, 0, 0], [0, -1, 0, 0], [-1, 0, 0, 0]):  # three steps, a failure each
        sf = safety(status, fail_streak=streak, since_reset=since, quick_fails=quick)
        streak, since, quick = sf.fail_streak, sf.since_reset, sf.quick_fails
        seen.append((bool(sf.reinit), int(sf.quick_fails), bool(sf.reset_all)))
    assert seen == [(False, 1, False), (False, 2, False), (True, 0, False)]
    assert not safety([-1, 0, 0, 0], since_reset=5, quick_fails=2).reinit  # a slow failure does not count


def test_non_finite_weights_reinitialise_at_once_and_learning_off_never_does():
    """Weights that are not all finite give fresh networks on the spot (the quick-failure count
    restarts; MARL_framework.m l.234-244 resets a network whose action is NaN); with learning
    off (bad_net None) nothing is re-initialised and the count is kept."""
    sf = safety([0, 0, 0, 0], quick_fails=1, bad_net=True)
    assert sf.reinit and sf.quick_fails == 0
    sf = safety([-1, 0, 0, 0], since_reset=0, quick_fails=2, bad_net=None)
    assert not sf.reinit and sf.quick_fails == 3


def test_reinit_draws_fresh_networks_and_an_update_that_blew_up_is_caught():
    algo, key = stub(updated=np.nan), jax.random.key(4)
    s = trial.init(CFG, algo, jax.random.PRNGKey(0), TARGET).replace(have_prev=jnp.ones((), bool))
    learner, learned, bad = trial._update(CFG, algo, s, outcome(g=gait([0, 1, 0, 0])), jnp.ones((), bool))
    assert bool(bad) and np.isnan(learner["w"]).all()
    np.testing.assert_array_equal(learned, [True, False, True, True])  # rule 4: in-band phase 1 not updated
    fresh = trial._reinit(CFG, algo, learner, jnp.ones((), bool), key, TARGET)
    np.testing.assert_array_equal(fresh["w"], algo.init(key, CFG.learn)["w"])
    np.testing.assert_array_equal(trial._reinit(CFG, algo, learner, jnp.zeros((), bool), key, TARGET)["w"], learner["w"])
    off = CFG.replace(learn_enabled=False)
    assert trial._reinit(off, algo, learner, jnp.ones((), bool), key, TARGET) is learner
    kept, learned, bad = trial._update(off, algo, s, outcome(), jnp.ones((), bool))
    assert kept is s.learner and bad is None and not np.asarray(learned).any()


def test_no_update_without_a_previous_transition_or_once_done():
    """The learner updates only on a transition it saw (have_prev) and while the trial is
    active; otherwise its weights are kept exactly."""
    algo = stub(updated=7.0)
    s = trial.init(CFG, algo, jax.random.PRNGKey(0), TARGET)
    for have_prev, active in ((False, True), (True, False)):
        st = s.replace(have_prev=jnp.asarray(have_prev))
        learner, learned, bad = trial._update(CFG, algo, st, outcome(), jnp.asarray(active))
        np.testing.assert_array_equal(learner["w"], s.learner["w"])
        assert not np.asarray(learned).any() and not bool(bad)
    learner, learned, _ = trial._update(CFG, algo, s.replace(have_prev=jnp.ones((), bool)), outcome(), jnp.ones((), bool))
    np.testing.assert_array_equal(learner["w"], 7.0)
    np.testing.assert_array_equal(learned, True)


# ----------------------------------------------------------------------------- convergence


def window_of(window, dropped=(True,) * 4):
    """(band_hist, in_band) whose next window (the last conv_window steps, most recent last) is
    `window`; `dropped` is the oldest row, which falls out."""
    window = np.asarray(window, bool)
    return np.concatenate([np.asarray(dropped, bool)[None], window[:-1]]), window[-1]


def converge(window, step, converged_at=-1, done=False, active=True, cfg=CFG, dropped=(True,) * 4):
    hist, now = window_of(window, dropped)
    return tree_np(trial.convergence(cfg, jnp.int32(step), jnp.asarray(hist), jnp.int32(converged_at),
                                     jnp.asarray(done), jnp.asarray(now), jnp.asarray(active)))


SEVEN = np.r_[np.zeros((3, 4), bool), np.ones((7, 4), bool)]  # every phase in band 7 of the last 10


def test_converged_when_every_phase_is_in_band_seven_of_the_last_ten_steps():
    """Reference: "converged when, in the last 10 steps, every phase was in the success band
    at least 7 times"; converged_at is the step that completed the window, and with
    stop_on_convergence the trial is done."""
    c = converge(SEVEN, step=9)
    assert c.converged_at == 9 and c.done
    np.testing.assert_array_equal(c.band_hist, SEVEN)  # the window slid by one
    six = SEVEN.copy()
    six[4, 2] = False  # phase SWF only 6 times
    c = converge(six, step=30)
    assert c.converged_at == -1 and not c.done


def test_the_oldest_step_falls_out_of_the_window():
    six = SEVEN.copy()
    six[3] = False
    assert converge(six, step=20, dropped=(True,) * 4).converged_at == -1  # the dropped row does not count


def test_not_before_conv_window_steps_have_been_seen():
    """Step k has seen k + 1 steps: no convergence before step conv_window - 1 (9), however
    many of them were in band."""
    assert converge(np.ones((10, 4), bool), step=8).converged_at == -1
    assert converge(np.ones((10, 4), bool), step=9).converged_at == 9


def test_the_first_convergence_is_kept_and_only_an_active_trial_converges():
    c = converge(SEVEN, step=40, converged_at=12, done=True)
    assert c.converged_at == 12 and c.done
    c = converge(SEVEN, step=40, active=False)
    assert c.converged_at == -1 and not c.done


def test_without_stop_on_convergence_the_trial_goes_on():
    c = converge(SEVEN, step=9, cfg=CFG.replace(stop_on_convergence=False))
    assert c.converged_at == 9 and not c.done


# ----------------------------------------------------------------------------- acting


def act(cfg, in_band, key=0, **stub_kw):
    return tree_np(trial._act(cfg, stub(**stub_kw), None, outcome(in_band), jax.random.key(key), TARGET))


BAND = (True, False, True, False)


def test_phases_in_the_band_act_at_a_fifth():
    """Rule 4 (authors): a phase in the band acts x in_band_scale (0.2) (MARL_framework.m
    l.256-260); engine-v1 acts at full size. u is in network units, the applied increment
    u_imp = u * action_bounds."""
    cfg = CFG.replace(explore=False)
    u, v, u_imp = act(cfg, BAND)
    np.testing.assert_array_equal(u, np.where(np.asarray(BAND)[:, None], 0.2 * 0.5, 0.5) * np.ones((4, 3)))
    np.testing.assert_array_equal(u_imp, u * BOUNDS)
    np.testing.assert_array_equal(v, 0.3)
    u, _, u_imp = act(V1.replace(explore=False), BAND)
    np.testing.assert_allclose(u, 0.5, rtol=1e-15)
    np.testing.assert_array_equal(u_imp, 0.5 * BOUNDS)


def test_exploration_noise_only_out_of_the_band():
    """Actuator noise actuator_noise * bound * N(0, 1) goes on the applied increment of phases
    not in the band (MARL_framework.m l.171: actuatorNoise .* randn .* (1 - status));
    phases in the band get exactly their (scaled) action."""
    cfg = CFG.replace(learn=CFG.learn.replace(actuator_noise=0.5))
    u, _, u_imp = act(cfg, BAND)
    band = np.asarray(BAND)
    np.testing.assert_array_equal(u_imp[band], (0.2 * 0.5 * BOUNDS)[band])
    assert (u_imp[~band] != 0.5 * BOUNDS[~band]).all()
    # rule 6 (authors): the learner is handed the policy's action; the noise only moves the walker
    np.testing.assert_array_equal(u, np.where(band[:, None], 0.1, 0.5) * np.ones((4, 3)))
    u_v1, _, u_imp_v1 = act(V1.replace(learn=V1.learn.replace(actuator_noise=0.5)), BAND)
    np.testing.assert_allclose(u_v1 * BOUNDS, u_imp_v1, rtol=1e-12)  # engine-v1: the applied one


def test_the_human_explores_unless_every_phase_is_in_the_band():
    """learn.human_noise (0 in the reference) on v, network units, clipped to [-1, 1]; none once
    every phase is in the band, none without exploration."""
    cfg = CFG.replace(learn=CFG.learn.replace(human_noise=5.0))
    _, v, _ = act(cfg, BAND)
    assert (v != 0.3).any() and (np.abs(v) <= 1.0).all() and (np.abs(v) == 1.0).any()
    np.testing.assert_array_equal(act(cfg, (True,) * 4)[1], 0.3)
    np.testing.assert_array_equal(act(cfg.replace(explore=False), BAND)[1], 0.3)
    np.testing.assert_array_equal(act(CFG, BAND)[1], 0.3)  # the reference's human_noise 0


def test_the_evaluation_pass_neither_learns_nor_explores():
    e = trial.evaluation_config(CFG, steps=7)
    assert (e.steps, e.learn_enabled, e.explore, e.sensor_noise, e.stop_on_convergence) == (7, False, False, False, False)
    # the runs use the training program with these switches traced (trial.Mode)
    m = trial.EVALUATE
    assert (m["learn"], m["explore"], m["noise"], m["stop"], m["hold"]) == (False, False, False, False, False)
    k, kc = trial.KEEP, trial.keep_config(CFG)
    assert (k["learn"], k["explore"], k["noise"], k["stop"], k["hold"]) == (
        kc.learn_enabled, kc.explore, kc.sensor_noise, kc.stop_on_convergence, kc.hold)


# ----------------------------------------------------------------------------- impedance


def test_stiffness_and_damping_stay_within_zero_and_three_times_the_target():
    """K and B are clipped to [0, k_max_factor |target|]; theta_e is not bounded."""
    high = np.asarray(trial.clip_impedance(CFG, 5.0 * TARGET))
    kb = np.arange(12) % 3 != 2
    np.testing.assert_array_equal(high[kb], 3.0 * np.abs(TARGET[kb]))
    np.testing.assert_array_equal(high[~kb], 5.0 * TARGET[~kb])
    low = np.asarray(trial.clip_impedance(CFG, -5.0 * TARGET))
    np.testing.assert_array_equal(low[kb], 0.0)
    np.testing.assert_array_equal(low[~kb], -5.0 * TARGET[~kb])
    np.testing.assert_array_equal(trial.clip_impedance(CFG, TARGET), TARGET)


# ----------------------------------------------------------------------------- carrying over


def test_after_a_reset_the_next_step_has_no_transition_to_learn_from():
    """have_prev: the next step learns only if this gait was valid and nothing was reset
    (MARL_framework.m l.188-192: a failure ends the trial before the update; the next trial
    starts from the reset impedance without a previous transition)."""
    algo = stub()
    s = trial.init(CFG, algo, jax.random.PRNGKey(0), TARGET)
    conv = trial.convergence(CFG, s.step, s.band_hist, s.converged_at, s.done, jnp.zeros(4, bool), jnp.ones((), bool))
    u, v = jnp.zeros((4, 3)), jnp.zeros(4)

    def have_prev(status, valid, active=True):
        g = gait(status, valid)
        sf = resets.safety(CFG, jnp.asarray(status), jnp.asarray(valid), s.fail_streak, s.since_reset, s.quick_fails, None)
        nxt = trial._next_state(s, s.key, s.learner, outcome(g=g), u, v, s.impedance, sf, conv, jnp.asarray(active), g,
                                s.human)
        return bool(nxt.have_prev)

    assert have_prev([0, 1, 0, 0], True)
    assert not have_prev([0, -1, 0, 0], True)  # a phase was reset
    assert not have_prev([-1] * 4, False)  # an invalid gait
    assert not have_prev([0, 1, 0, 0], True, active=False)  # a finished trial keeps what it had (False at init)


def test_a_finished_trial_keeps_its_state_and_records_nothing_as_done():
    """Once done (converged, stop_on_convergence) a trial still steps (step, key) but keeps its
    impedance, states and counters, and its records say it did nothing."""
    algo = stub()
    s = trial.init(CFG, algo, jax.random.PRNGKey(0), TARGET).replace(have_prev=jnp.ones((), bool))
    g = gait([-1, 0, 0, 0], True)
    sf = resets.safety(CFG, g.status, g.valid, s.fail_streak, s.since_reset, s.quick_fails, jnp.ones((), bool))
    conv = trial.convergence(CFG, s.step, s.band_hist, s.converged_at, s.done, jnp.ones(4, bool), jnp.zeros((), bool))
    o = outcome(g=g)
    moved_human = s.human.replace(impedance=s.human.impedance + 1.0)  # what the human would do: not kept
    nxt = tree_np(trial._next_state(s, s.key, s.learner, o, jnp.ones((4, 3)), jnp.ones(4), s.impedance + 1.0, sf, conv,
                                    jnp.zeros((), bool), g, moved_human))
    np.testing.assert_array_equal(nxt.human.impedance, np.asarray(s.human.impedance))
    for name in ("impedance", "x", "z", "u", "v", "have_prev", "fail_streak", "since_reset", "quick_fails", "band_hist"):
        np.testing.assert_array_equal(getattr(nxt, name), np.asarray(getattr(s, name)), err_msg=name)
    assert nxt.step == 1
    rec = tree_np(trial._record(s, o, jnp.ones(4, bool), sf, jnp.ones((4, 3)), jnp.zeros((), bool)))
    assert not rec.active and not rec.learned.any() and not rec.reset.any() and not rec.reset_all and not rec.reinit


def test_the_first_step_records_no_cost():
    """stage_cost and score_cost are the cost of the previous action's outcome: NaN on a step
    without a previous transition (the first, and after a reset)."""
    algo = stub()
    s = trial.init(CFG, algo, jax.random.PRNGKey(0), TARGET)
    g = gait()
    sf = resets.safety(CFG, g.status, g.valid, s.fail_streak, s.since_reset, s.quick_fails, None)
    rec = tree_np(trial._record(s, outcome(g=g, U=2.0, score=1.5), jnp.zeros(4, bool), sf, jnp.zeros((4, 3)),
                                jnp.ones((), bool)))
    assert np.isnan(rec.stage_cost).all() and np.isnan(rec.score_cost).all() and rec.active
    rec = tree_np(trial._record(s.replace(have_prev=jnp.ones((), bool)), outcome(g=g, U=2.0, score=1.5),
                                jnp.zeros(4, bool), sf, jnp.zeros((4, 3)), jnp.ones((), bool)))
    np.testing.assert_array_equal(rec.stage_cost, 2.0)
    np.testing.assert_array_equal(rec.score_cost, 1.5)


def test_an_invalid_gait_is_recorded_with_its_reason():
    """A gait with a degenerate phase (issue #12) is invalid for learning: every phase reset,
    the reason kept in the records, and summary.json counts such evaluations by reason."""
    from hpcjax.run import metrics

    algo = stub()
    s = trial.init(CFG, algo, jax.random.PRNGKey(0), TARGET)
    code = rollout.INVALID_REASONS.index("degenerate_phase")
    g = gait(status=[-1] * 4, valid=False).replace(invalid_reason=np.int32(code))
    sf = resets.safety(CFG, g.status, g.valid, s.fail_streak, s.since_reset, s.quick_fails, None)
    rec = tree_np(trial._record(s, outcome(g=g), jnp.zeros(4, bool), sf, jnp.zeros((4, 3)), jnp.ones((), bool)))
    assert rec.invalid_reason == code and not rec.valid and rec.reset_all
    reasons = np.array([[0, code, code, rollout.INVALID_REASONS.index("fell")]])
    assert metrics.invalid_counts(reasons) == {"nonfinite": 0, "fell": 1, "incomplete": 0, "degenerate_phase": 2}


def test_diverged_marks_a_non_finite_cost_or_weights():
    """Record.diverged: the learner's cost of a valid gait (with a previous transition) is not
    finite, or its weights are not (bad_net), on an active step; nothing else."""
    algo = stub()
    s = trial.init(CFG, algo, jax.random.PRNGKey(0), TARGET).replace(have_prev=jnp.ones((), bool))
    g = gait()
    sf = resets.safety(CFG, g.status, g.valid, s.fail_streak, s.since_reset, s.quick_fails, None)
    on, off, u = jnp.ones((), bool), jnp.zeros((), bool), jnp.zeros((4, 3))
    rec = lambda st=s, o=outcome(g=g), active=on, bad=off: bool(
        trial._record(st, o, jnp.zeros(4, bool), sf, u, active, bad).diverged)
    assert not rec()
    assert rec(o=outcome(g=g, U=np.inf)) and rec(o=outcome(g=g, U=np.nan))
    assert rec(bad=on)
    assert not rec(o=outcome(g=g, U=np.inf), active=off) and not rec(bad=on, active=off)  # a finished trial
    assert not rec(st=s.replace(have_prev=off), o=outcome(g=g, U=np.nan))  # no transition: the cost is not read
    assert not rec(o=outcome(g=gait([-1] * 4, False), U=np.nan))  # an invalid gait has no cost to read
    assert not bool(trial._record(s, outcome(g=g), jnp.zeros(4, bool), sf, u, on).diverged)  # learning off


@pytest.mark.parametrize("name", ["cmarl", "single", "coma", "maddpg"])
def test_every_learner_gets_the_environments_cost(name):
    """The stage cost is the environment's (hpcjax.env.cost); each learner names the form it
    consumes: cmarl the shared U, single U without the human terms, COMA and MADDPG the split."""
    from hpcjax.env import cost

    lc, algo = CFG.learn, registry.get(name)
    x, u, v = jnp.full((4, 4), 0.1), jnp.full((4, 3), 0.2), jnp.full(4, 0.3)
    got = algo.cost(lc, x, u, v, 0.78)
    want = {"cmarl": cost.stage_cost(lc, x, u, v, 0.78), "single": cost.robot_cost(lc, x, u),
            "coma": cost.split_cost(lc, x, u, v, 0.78), "maddpg": cost.split_cost(lc, x, u, v, 0.78)}[name]
    jax.tree.map(np.testing.assert_array_equal, got, want)
    np.testing.assert_array_equal(cost.total(got), cost.stage_cost(lc, x, u, v, 0.78, use_human=algo.uses_human))
