"""The black-box tuners (issue 23): CMA-ES, random search and coordinate descent as learners of
the registry, walk for walk. On a known quadratic, in the trial on the walker (one walk per
learning step, lambda walks per generation), the unsafe-walk count, and `hpcjax train --algo
<tuner>` killed and resumed bit for bit."""
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference as ref
from hpcjax.control import fsic
from hpcjax.learn import registry, tuner
from hpcjax.learn.config import LearnConfig
from hpcjax.run import metrics
from hpcjax.train import protocol, trial

# outside the quick tier (-m "not slow"): CMA-ES and random search through the runner and the CLI
pytestmark = pytest.mark.slow

TUNERS = ("cmaes", "random", "coord", "oneplusone", "bo")
CFG = LearnConfig()
START = jnp.asarray(np.loadtxt(ref.PM10, delimiter=",", skiprows=1)[0])
TARGET = jnp.asarray(fsic.TARGET)


def quadratic(imp):
    """A known bowl: the squared distance from the target in action-bound units, split by phase."""
    y = tuner.to_coords(CFG, TARGET, imp)
    return {"walk": jnp.sum(y.reshape(4, 3) ** 2, -1)}


def _tune(name, walks):
    """The tuner on the bowl for `walks` walks after the start: (state, cost of its
    recommendation after each walk)."""
    a = registry.get(name)

    def step(s, _):
        w = a.act(s, CFG)
        s = a.update(s, CFG, w, quadratic(w), True)
        return s, tuner.scalar(quadratic(a.recommend(s, CFG)))

    s0 = a.init(jax.random.PRNGKey(0), CFG, START)
    s0 = a.update(s0, CFG, START, quadratic(START), True)  # the start is walked first
    return jax.jit(lambda s: jax.lax.scan(step, s, None, length=walks))(s0)


def test_tuners_are_registered_as_tuners_with_what_they_read():
    for name in TUNERS:
        a = registry.get(name)
        assert a.tuner and a.recommend is not None and not a.uses_human and a.description
        assert {"R_x", "action_bounds"} <= a.reads and not a.reads & {"lr_robot", "gamma", "coma_sigma"}


def test_cmaes_finds_the_minimum_of_a_quadratic_within_600_walks():
    """From row 0 of the ±10 % set (cost 5.68: 2.4 bounds from the target), CMA-ES's mean is
    within 0.1 action bounds of the minimum after 600 walks (55 generations of 11)."""
    s, c = _tune("cmaes", 600)
    assert float(tuner.scalar(quadratic(START))) > 5.0
    assert float(c[-1]) < 0.01  # squared distance, bound units
    assert float(c[99]) < float(c[0]) and float(c[599]) < float(c[299]) < float(c[99])
    d = np.abs(np.asarray(registry.get("cmaes").recommend(s, CFG) - TARGET)) / np.asarray(tuner.scale(CFG))
    assert d.max() < 0.1


def test_coordinate_descent_and_random_search_descend_the_quadratic():
    _, c = _tune("coord", 300)
    assert float(c[-1]) < 1e-4  # separable: one knob at a time is exact
    _, r = _tune("random", 300)
    assert float(r[-1]) < 0.6 * float(tuner.scalar(quadratic(START)))  # the floor, but a floor that moves
    assert np.all(np.diff(np.asarray(r)) <= 0)  # random search keeps its best


def test_one_plus_one_es_descends_the_quadratic_and_follows_the_fifth_rule():
    """From 2.4 bounds away the (1+1)-ES's parent is within 0.1 bound (squared cost < 0.01)
    after 300 walks; its step size shrinks with the distance, and a run of successes grows it."""
    s, c = _tune("oneplusone", 300)
    assert float(c[-1]) < 0.01 and np.all(np.diff(np.asarray(c)) <= 0)  # it keeps its best
    assert float(s.sigma) < 0.5 and 0 < int(s.successes) < 300 and int(s.walks) == 301
    from hpcjax.learn import one_plus_one as es

    st = es.init(jax.random.PRNGKey(0), CFG, START)
    st = es.update(st, CFG, START, {"walk": jnp.ones(4)}, True)  # the start: no step-size change
    assert float(st.sigma) == CFG.es_sigma
    up = es.update(st, CFG, START, {"walk": jnp.zeros(4)}, True)  # a success
    down = es.update(st, CFG, START, {"walk": jnp.full(4, 2.0)}, True)  # a failure
    assert float(up.sigma) == pytest.approx(CFG.es_sigma * np.exp(0.8 / 7))
    assert float(down.sigma) == pytest.approx(CFG.es_sigma * np.exp(-0.2 / 7))
    same = es.update(st, CFG, START, {"walk": jnp.zeros(4)}, False)  # an invalid walk changes nothing
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), same, st))


def test_bayesian_optimisation_descends_the_quadratic_and_holds_its_window():
    """From 2.4 bounds away BO's best walk costs under a sixth of the start's after 80 walks (radius
    0.5) and never rises; its Gaussian process holds the last bo_window walks (a ring buffer), its
    posterior interpolates what it holds and is the prior far from every walk; its factor is the
    Cholesky factor; the next candidate is chosen in update and act reads it."""
    from hpcjax.learn import bayes_opt as bo

    global CFG
    cfg, CFG = CFG, LearnConfig(bo_radius=0.5)
    try:
        s, c = _tune("bo", 80)
    finally:
        CFG = cfg
    c = np.asarray(c)
    assert c[-1] < float(tuner.scalar(quadratic(START))) / 6 and np.all(np.diff(c) <= 0)
    w = CFG.bo_window
    assert bool(s.filled.all()) and int(s.slot) == 81 % w and int(s.walks) == 81
    mean, sd = bo.posterior(s, CFG, s.X)
    _, sd_far = bo.posterior(s, CFG, s.X[:1] + 50.0)
    assert float(sd_far[0]) == pytest.approx(1.0) and np.all(np.asarray(sd) < 0.6)
    y = np.asarray((s.F - s.F.mean()) / s.F.std())  # the held walks' standardised log costs
    assert np.corrcoef(np.asarray(mean), y)[0, 1] > 0.9
    a = np.cov(np.random.default_rng(0).normal(size=(12, 40))) + 0.1 * np.eye(12)
    np.testing.assert_allclose(np.asarray(bo.cholesky(jnp.asarray(a))), np.linalg.cholesky(a), rtol=0, atol=1e-14)
    b = np.random.default_rng(1).normal(size=(12, 3))
    L = np.linalg.cholesky(a)
    np.testing.assert_allclose(np.asarray(bo.solve_lower(jnp.asarray(L), jnp.asarray(b))), np.linalg.solve(L, b),
                               rtol=0, atol=1e-12)
    assert np.array_equal(np.asarray(bo.act(s, CFG)), np.asarray(tuner.to_impedance(CFG, s.start, s.next)))
    st = bo.init(jax.random.PRNGKey(0), CFG, START)
    same = bo.update(st, CFG, START, quadratic(START), False)  # an invalid walk changes nothing
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), same, st))
    fell = bo.update(st, CFG, START, {"walk": jnp.full(4, jnp.nan)}, True)  # a fall counts as the cap
    assert float(fell.F[0]) == pytest.approx(np.log1p(bo.COST_CAP)) and bool(jnp.all(jnp.isfinite(fell.next)))


def test_the_walk_counter_counts_lambda_walks_per_generation():
    lam = CFG.cmaes_population
    s, _ = _tune("cmaes", 3 * lam)
    assert int(s.walks) == 3 * lam + 1  # the start, then three generations of candidates
    assert int(s.generation) == 3 and int(s.index) == 0
    s, _ = _tune("cmaes", 3 * lam - 1)
    assert int(s.generation) == 2 and int(s.index) == lam - 1


def test_a_tuner_on_the_walker_walks_one_candidate_per_learning_step(walker):
    """In the trial: walk 0 is the start, walk k the candidate the tuner proposed after walk
    k - 1 (plus the actuator's noise); after 1 + 2 lambda walks CMA-ES has told two generations."""
    lam = CFG.cmaes_population
    cfg = protocol.config("authors").replace(steps=2 * lam + 1, stop_on_convergence=False)
    algo = registry.get("cmaes")
    final, rec = jax.jit(trial.make_train(cfg, algo, walker))(jax.random.PRNGKey(3), START)
    imp = np.asarray(rec.impedance)
    assert np.array_equal(imp[0], np.asarray(START))
    assert int(final.learner.walks) == 2 * lam + 1 and int(final.learner.generation) == 2
    assert not np.asarray(rec.reinit).any()
    # the walks of generation 1 are its asked candidates, up to the actuator's noise (1 % of a bound)
    s0 = algo.init(jax.random.split(jax.random.PRNGKey(3))[0], cfg.learn, START)
    asked = np.asarray(tuner.to_impedance(cfg.learn, START, s0.population))
    walked = imp[1:lam + 1]
    reset = np.asarray(rec.reset)[:lam]  # a reset phase walks its initial impedance instead
    ok = ~np.repeat(reset, 3, axis=1)
    bounds = np.asarray(tuner.scale(cfg.learn))
    err = np.abs(walked - np.maximum(asked, np.where(np.arange(12) % 3 == 2, -np.inf, 0.0))) / bounds
    assert np.all(err[ok] < 0.06)


def test_unsafe_walks_are_counted_on_a_case_built_to_fail():
    """Walks with a phase outside the failure bounds (status -1) or without a usable gait count;
    walks after convergence (inactive) do not."""
    B, T = 2, 8
    status = np.ones((B, T, 4), np.int32)
    valid = np.ones((B, T), bool)
    status[0, 1, 2] = -1
    status[0, 3, :] = -1
    valid[0, 5] = False
    status[1, 6, 0] = -1  # trial 1 converged at walk 3: this one is not a learning walk
    active = np.ones((B, T), bool)
    active[1, 4:] = False
    band = status == 1
    band[0, :6] = False
    rec = {"train_status": status, "train_valid": valid, "train_active": active, "train_band": band,
           "train_reset": status == -1, "train_score_cost": np.ones((B, T, 4)),
           "train_peak_err_deg": np.zeros((B, T, 4)), "train_stance_si": np.zeros((B, T)),
           "train_step_si": np.zeros((B, T))}
    t = metrics.per_trial(rec, "train")
    assert t["unsafe_walks"].tolist() == [3.0, 0.0]
    assert t["walks_to_band"].tolist() == [7.0, 1.0]


def test_unsafe_walks_on_the_walker(walker):
    """A start far outside the impedances a person walks (swing flexion's equilibrium -0.3
    instead of -1.04: the swing-flexion peak fails): the walks that fail are the ones counted."""
    cfg = protocol.config("authors").replace(steps=6)
    bad = START.at[8].set(-0.3)
    _, rec = jax.jit(trial.make_train(cfg, registry.get("random"), walker))(jax.random.PRNGKey(0), bad)
    r = {f"train_{k}": np.asarray(getattr(rec, k))[None] for k in
         ("status", "valid", "active", "band", "reset", "score_cost", "peak_err_deg", "stance_si", "step_si")}
    expect = int(np.sum(((r["train_status"] == -1).any(-1) | ~r["train_valid"]) & r["train_active"]))
    assert expect >= 1
    assert metrics.per_trial(r, "train")["unsafe_walks"].tolist() == [float(expect)]


def test_the_kept_impedance_check_walks_what_the_tuner_keeps(walker):
    cfg = protocol.config("authors").replace(steps=12)
    algo = registry.get("coord")
    final, _ = jax.jit(trial.make_train(cfg, algo, walker))(jax.random.PRNGKey(1), START)
    kept = jax.jit(trial.make_keep_check(cfg, algo, walker))(final)
    want = np.asarray(algo.recommend(final.learner, cfg.learn))
    imp = np.asarray(kept.impedance)
    assert imp.shape == (trial.KEEP_WALKS, 12)
    assert np.array_equal(imp[0], want) and np.all(imp == want)  # held (no phase failed: nothing reset)
    assert not np.asarray(kept.reset).any() and not np.asarray(kept.learned).any()


ARGS = ["--seeds", "1", "--impedances", str(ref.PM10), "--rows", "0:2",
        "--steps", "15", "--chunk", "3", "--eval-steps", "2", "--keep-walks", "3", "--quiet"]


def _records(out):
    with np.load(Path(out) / "records.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.mark.long  # the long tier
# three processes each; the kill-and-resume path is also tested for cmarl (tests/test_train_e2e.py)
@pytest.mark.parametrize("name", TUNERS)
def test_train_a_tuner_killed_and_resumed_is_bit_identical(name, tmp_path):
    """15 walks (CMA-ES: across a generation's end) in chunks of 3, killed after the first
    checkpoint and resumed: the records (training, evaluation pass, kept check) of an
    uninterrupted run, bit for bit."""
    import held

    full, out = tmp_path / "full", tmp_path / "killed"
    args = ["train", "--algo", name, *ARGS]
    subprocess.run([sys.executable, "-m", "hpcjax.cli", *args, "--out", str(full)], check=True,
                   capture_output=True, text=True)
    p = held.start([*args, "--out", str(out)], "hpcjax.run.checkpoint:Checkpointer.save", "after", 1)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not (out / "summary.json").exists()
    r = subprocess.run([sys.executable, "-m", "hpcjax.cli", *args, "--out", str(out), "--resume"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    a, b = _records(full), _records(out)
    assert a.keys() == b.keys() and {"train_valid", "eval_valid", "kept_valid"} <= a.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


def test_jacobi_eigh_matches_lapack():
    """CMA-ES's eigen decomposition in plain JAX ops (learn/cmaes.py says why not LAPACK)."""
    from hpcjax.learn import cmaes

    rng = np.random.default_rng(0)
    for scale in (1.0, 1e-6):
        m = rng.normal(size=(12, 12))
        c = scale * (m @ m.T)
        w, v = jax.jit(cmaes.jacobi_eigh)(jnp.asarray(c))
        w, v = np.asarray(w), np.asarray(v)
        np.testing.assert_allclose(np.sort(w), np.linalg.eigvalsh(c), rtol=0, atol=1e-13 * np.abs(c).max())
        np.testing.assert_allclose(v @ np.diag(w) @ v.T, c, rtol=0, atol=1e-13 * np.abs(c).max())
        np.testing.assert_allclose(v.T @ v, np.eye(12), rtol=0, atol=1e-13)


@pytest.mark.long  # the long tier: every method timed on the same walks
def test_speed_benchmark_measures_every_method_on_equal_walks(tmp_path):
    """benchmarks/tuners.py on a small case: each method makes trials x walks walks, timed."""
    import json

    out = tmp_path / "speed.json"
    r = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "benchmarks" / "tuners.py"),
                        "--json", str(out), "--trials", "2", "--walks", "3", "--algos", "cmaes,random"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert d["trials"] == 2 and d["walks_per_trial"] == 3 and set(d["methods"]) == {"cmaes", "random"}
    for m in d["methods"].values():
        assert m["walks"] == 6 and m["run_s"] > 0 and m["compile_s"] > 0
        assert m["walks_per_s"] == m["walks"] / m["run_s"] and m["walks_per_s_with_compile"] < m["walks_per_s"]


def test_keep_walks_needs_the_evaluation_pass():
    from hpcjax.run import spec as specs

    imp = str(ref.PM10)
    with pytest.raises(ValueError, match="--keep-walks 10: the kept-impedance check runs with the evaluation pass"):
        specs.for_train(algo="cmaes", task="level", impedances=imp, rows="0", steps=4, eval_steps=0, keep_walks=10)
    with pytest.raises(ValueError, match="--keep-walks"):
        specs.for_train(algo="cmaes", task="level", impedances=imp, rows="0", steps=4, keep_walks=-1)
    s = specs.for_train(algo="cmaes", task="level", impedances=imp, rows="0", steps=4, keep_walks=10)
    assert s.keep_walks == 10 and s.to_dict()["keep_walks"] == 10
    assert "keep_walks" not in specs.for_train(algo="cmaes", task="level", impedances=imp, rows="0", steps=4).to_dict()
