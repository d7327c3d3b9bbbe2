"""The authors' feature rules (hpcjax.gait.features) on OpenSim's own traces, MATLAB's smooth and
findpeaks semantics, and the invalid-gait reasons (degenerate phase included)."""
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference as ref
from hpcjax.control import fsic
from hpcjax.gait import features as F
from hpcjax.env import rollout

DATA = Path(__file__).parent / "data"


def _runs():
    runs = [(lab, r) for lab, r in ref.opensim_runs() if "traces_300Hz" in r]
    for name in ("fast_target.json", "ramp_target.json"):
        runs.append((name, json.loads((ref.ROOT / "opensim" / name).read_text())["result"]))
    runs.append(("osim_ramp_slope_start", json.loads((DATA / "osim_ramp_slope_start.json").read_text())["result"]))
    return runs


RUNS = _runs()


def _padded(times):
    out = np.full(F.TRANSITION_SLOTS, 2.2)
    out[: len(times)] = times
    return jnp.asarray(out), jnp.int32(len(times))


@pytest.mark.parametrize("label, run", RUNS, ids=[lab for lab, _ in RUNS])
def test_rules_reproduce_the_reference_features_from_its_own_traces(label, run):
    """Fed OpenSim's 300 Hz traces and transition lists, the jitted rules give the reference's
    features: peaks to the traces' 7-digit rounding, sample times, durations and stance exactly,
    steps to the rounding."""
    tr = run["traces_300Hz"]
    assert len(tr["t"]) == F.sample_count(2.2, 300.0) == 661
    f = jax.jit(F.knee_features, static_argnames=("duration", "role"))
    for role, key, col in (("prosthetic", "prosthetic_R", "RKnee_rz"), ("intact", "intact_L", "LKnee_rz")):
        times, n = _padded([e["t"] for e in run["transitions"][key]])
        k = f(jnp.asarray(tr[col]), times, n, duration=2.2, role=role)
        assert bool(k.complete) and not bool(k.degenerate), (label, role)
        for i, ph in enumerate(fsic.PHASES):
            r = run[role][ph]
            assert abs(float(k.peak[i]) - r["peak_rad"]) < 1e-6, (label, role, ph)
            assert abs(float(k.peak_time[i]) - r["peak_time_s"]) < 1e-9, (label, role, ph)
            assert abs(float(k.duration[i]) - r["duration_frac"]) < 1e-9, (label, role, ph)
        side = "R" if role == "prosthetic" else "L"
        assert abs(float(k.stance) - run["stance_time_s"][side]) < 1e-9, (label, role)
    foot = lambda s: 0.5 * (np.sin(tr[f"{s}Hip_rz"]) + np.sin(np.add(tr[f"{s}Hip_rz"], tr[f"{s}Knee_rz"])))
    left, right, ok = jax.jit(F.step_lengths)(jnp.asarray(foot("L")), jnp.asarray(foot("R")))
    assert bool(ok)
    assert abs(float(left) - run["step_length_m"]["L"]) < 1e-6, label
    assert abs(float(right) - run["step_length_m"]["R"]) < 1e-6, label


def _matlab_smooth_by_hand(y, width):
    h = (width - 1) // 2
    n = len(y)
    return np.array([np.mean(y[i - min(h, i, n - 1 - i): i + min(h, i, n - 1 - i) + 1]) for i in range(n)])


def test_matlab_smooth():
    y = np.random.default_rng(0).normal(size=40)
    s10 = np.asarray(F.matlab_smooth(jnp.asarray(y), 10))
    np.testing.assert_allclose(s10, _matlab_smooth_by_hand(y, 9), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(s10, np.asarray(F.matlab_smooth(jnp.asarray(y), 9)))  # even span -> span - 1
    # the ends shrink symmetrically: 1, 3, 5, 7 samples, then the full 9
    assert s10[0] == y[0] and s10[-1] == y[-1]
    np.testing.assert_allclose(s10[[1, 2, 3, 4]], [y[:3].mean(), y[:5].mean(), y[:7].mean(), y[:9].mean()], atol=1e-14)
    np.testing.assert_allclose(s10[-2], y[-3:].mean(), atol=1e-14)
    np.testing.assert_array_equal(np.asarray(F.matlab_smooth(jnp.full(20, 0.3), 10)), np.full(20, 0.3))
    with pytest.raises(ValueError, match="span"):
        F.matlab_smooth(jnp.asarray(y), 0)


@pytest.mark.parametrize("y, locs", [
    ([0, 1, 0], [1]),
    ([0, 2, 2, 1], [1]),  # a flat peak, at its first sample
    ([0, 2, 2, 3, 0], [3]),  # a shoulder is no peak
    ([3, 1, 2], []),  # the end samples never are
    ([0, 1, 1], []),  # nor a plateau that runs to the end
    ([1, 1, 0, 1, 0, 2, 2, 2, 0], [3, 5]),
    ([5, 5, 5], []),
])
def test_findpeaks_semantics(y, locs):
    m = np.asarray(jax.jit(F.findpeaks_mask)(jnp.asarray(y, jnp.float64)))
    assert np.flatnonzero(m).tolist() == locs


def test_step_rule_picks_the_peak_the_authors_pick():
    """Left = 2nd positive peak of smooth(L - R); right = 3rd positive peak of smooth(R - L) when
    its first peak (any sign) lies before sample 100 (1-based), else the 2nd."""
    t = np.arange(661)

    def bumps(centres, heights, n=661):
        return sum(h * np.exp(-0.5 * ((t - c) / 12.0) ** 2) for c, h in zip(centres, heights))

    # R - L has peaks 0.1 (sample 50), 0.2, 0.3; L - R peaks 0.4, 0.5 in between
    d = bumps([150, 350], [0.4, 0.5]) - bumps([50, 250, 450], [0.1, 0.2, 0.3])
    left, right, ok = F.step_lengths(jnp.asarray(d), jnp.zeros(661))
    assert bool(ok) and abs(float(left) - 0.5) < 0.02 and abs(float(right) - 0.3) < 0.02  # smoothing lowers the bumps ~2 %
    d = bumps([150, 350], [0.4, 0.5]) - bumps([120, 250, 450], [0.1, 0.2, 0.3])  # first R peak at 120: the 2nd
    left, right, ok = F.step_lengths(jnp.asarray(d), jnp.zeros(661))
    assert bool(ok) and abs(float(right) - 0.2) < 0.02
    _, _, ok = F.step_lengths(jnp.asarray(bumps([150], [0.4]) - bumps([250, 450], [0.1, 0.2])), jnp.zeros(661))
    assert not bool(ok)  # only one left peak: no step length


def test_transition_list():
    ph = jnp.asarray([2, 2, 3, 3, 3, 0, 1, 1, 2], jnp.int32)
    times, n = F.transition_list(ph, 0.001, slots=6)
    assert int(n) == 5
    np.testing.assert_allclose(np.asarray(times)[:5], [0.0, 0.002, 0.005, 0.006, 0.008])


# ---------------------------------------------------------------- invalid reasons on real traces
@pytest.fixture(scope="module")
def level_trace(walker, sim_cfg):
    from hpcjax.sim import tasks

    tr = jax.jit(lambda i: rollout.simulate(walker, sim_cfg, tasks.get("level"), i))(jnp.asarray(fsic.TARGET))
    return jax.tree.map(np.asarray, tr)


def _features(cfg, tr, **kw):
    return jax.tree.map(np.asarray, jax.jit(lambda t: rollout.gait_features(cfg, t, **kw))(tr))


def test_degenerate_phase_invalidates_the_gait(level_trace, sim_cfg):
    """A 1 ms swing-flexion phase on the intact knee (its STE -> SWF -> SWE within 1 ms, the
    rest of the list unchanged) makes the gait invalid with reason DEGENERATE; min_phase=0
    accepts it; the unmodified trace is valid."""
    g = _features(sim_cfg, level_trace)
    assert g.valid and g.invalid_reason == rollout.VALID
    assert g.intact.min_phase > 0.05 and g.prosthetic.min_phase > 0.05
    ph = level_trace.phase.copy()
    left = ph[:, 0]
    i_swf = int(np.flatnonzero((left[1:] == fsic.SWF) & (left[:-1] == fsic.STE))[0]) + 1
    i_swe = int(np.flatnonzero((left[1:] == fsic.SWE) & (left[:-1] == fsic.SWF) & (np.arange(1, len(left)) > i_swf))[0]) + 1
    left[i_swf + 1 : i_swe] = fsic.SWE  # SWF now lasts one tick
    bad = level_trace.replace(phase=ph)
    gb = _features(sim_cfg, bad)
    assert int(gb.intact.n_transitions) == int(g.intact.n_transitions)
    assert abs(float(gb.intact.min_phase) - sim_cfg.tick) < 1e-9
    assert not gb.valid and gb.invalid_reason == rollout.DEGENERATE
    assert np.all(gb.status == -1) and np.all(gb.cost == 1.0)
    assert _features(sim_cfg, bad, min_phase=0.0).valid


def test_invalid_reasons(level_trace, sim_cfg):
    nan = level_trace.replace(q=np.where(np.arange(len(level_trace.t))[:, None] > 1500, np.nan, level_trace.q))
    assert _features(sim_cfg, nan).invalid_reason == rollout.NONFINITE
    low = level_trace.replace(q=level_trace.q.copy())
    low.q[1800:, 1] = 0.5
    assert _features(sim_cfg, low).invalid_reason == rollout.FELL
    ph = level_trace.phase.copy()
    ph[1700:, 1] = ph[1700, 1]  # the prosthetic knee stops changing phase: 8 list entries
    g = _features(sim_cfg, level_trace.replace(phase=ph))
    assert g.invalid_reason == rollout.INCOMPLETE and int(g.prosthetic.n_transitions) < F.LIST_MIN
    assert rollout.INVALID_REASONS[rollout.DEGENERATE] == "degenerate_phase"


def test_features_vmap(level_trace, sim_cfg):
    """In a batch, each lane's features are its own bit for bit. Alone (an unbatched program) they
    equal it but for the step lengths' last bit: XLA rewrites the smoothing's division by the
    sample counts into a product with their reciprocals where the counts are a broadcast (in a
    batch) and divides where they are not (alone). The engine's programs are all batched; the
    shipped human weights and old runs hold those roundings, so the rule stays as it is."""
    batch = jax.tree.map(lambda x: np.stack([x, x]), level_trace)
    g = jax.jit(jax.vmap(lambda t: rollout.gait_features(sim_cfg, t)))(batch)
    one = _features(sim_cfg, level_trace)
    assert g.invalid_reason.shape == (2,)
    for leaf in jax.tree.leaves(g):
        assert np.array_equal(np.asarray(leaf)[0], np.asarray(leaf)[1], equal_nan=True)
    np.testing.assert_array_equal(np.asarray(g.prosthetic.peak)[1], one.prosthetic.peak)
    np.testing.assert_array_equal(np.asarray(g.status)[0], one.status)
    np.testing.assert_array_max_ulp(np.asarray(g.intact.step)[0], one.intact.step, maxulp=1)
    np.testing.assert_array_max_ulp(np.asarray(g.prosthetic.step)[0], one.prosthetic.step, maxulp=1)
