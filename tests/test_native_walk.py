"""The native walk (SimConfig.backend="native": the closed form's tick generated as C++ and run
as one CPU kernel per call) against the JAX closed form it is generated from: traces to 1e-9
relative, the same phases, features, status and validity, over the +-10 % and +-20 % starting
impedances on every task; and a lane's bits are its own (alone, at any position of any batch,
on any number of threads)."""
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from hpcjax.data import REFERENCE
from hpcjax.env import rollout
from hpcjax.run import engine
from hpcjax.sim import codegen, kernel_source, model, native, tasks

pytestmark = pytest.mark.skipif(not native.available(), reason="no C++ compiler for the native walk")

SETS = {s: np.loadtxt(REFERENCE / f"initial_impedances_{s}.csv", delimiter=",", skiprows=1) for s in ("pm10", "pm20")}
TRACE_RTOL = 1e-9
ROOT = Path(__file__).resolve().parents[1]


def _trace_rel(a, b):
    """Largest difference of a trace relative to that trace's size: max over ticks of |a - b|
    over max over ticks of |a|, per lane and coordinate (an elementwise ratio is meaningless
    where a coordinate crosses zero: the pelvis x at its start is 1e-6 m)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert np.array_equal(np.isfinite(a), np.isfinite(b)), "non-finite values differ"
    a, b = np.where(np.isfinite(a), a, 0.0), np.where(np.isfinite(b), b, 0.0)
    size = np.abs(a).max(axis=1, keepdims=True)
    d = np.abs(a - b) / np.where(size > 0, size, 1.0)
    return float(d.max()) if d.size else 0.0


def _feature_close(a, b, rtol=TRACE_RTOL):
    """Elementwise |a - b| <= rtol max(|a|, |b|) + 1e-12 (the floor for errors near zero), the same NaNs."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    same_nan = np.array_equal(np.isnan(a), np.isnan(b))
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    ok = np.abs(a - b) <= rtol * np.maximum(np.abs(a), np.abs(b)) + 1e-12
    return same_nan and bool(ok.all()), float(np.max(np.abs(a - b))) if a.size else 0.0


def _walks(backend, task, imps, actions, keys):
    w = model.load()
    cfg = rollout.SimConfig(backend=backend)

    def one(t, imp, a, k):
        tr = rollout.simulate(w, cfg, t, imp, a)
        return tr, rollout.gait_features(cfg, tr, k)

    args = (task, jnp.asarray(imps), jnp.asarray(actions), keys)
    # the engine's options (one vector code path per lane), what every trial runs with
    return jax.jit(jax.vmap(one)).lower(*args).compile(engine.compiler_options())(*args)


def _compare(name, ref, nat, rtol=TRACE_RTOL):
    """Assert the native walk equals the closed form (traces and float features to rtol);
    the largest differences found."""
    (tr_a, g_a), (tr_n, g_n) = ref, nat
    worst = {}
    for k in ("q", "foot_load", "foot", "hip"):
        worst[k] = _trace_rel(getattr(tr_a, k), getattr(tr_n, k))
        assert worst[k] <= rtol, f"{name}: trace {k} differs by {worst[k]:.3g} of its size"
    assert np.array_equal(np.asarray(tr_a.phase), np.asarray(tr_n.phase)), f"{name}: phases differ"
    for path, a in jax.tree_util.tree_flatten_with_path(g_a)[0]:
        b = g_n
        for p in path:
            b = getattr(b, p.name)
        a, b = np.asarray(a), np.asarray(b)
        key = jax.tree_util.keystr(path)
        if np.issubdtype(a.dtype, np.floating):
            ok, worst[key] = _feature_close(a, b, rtol)
            assert ok, f"{name}: feature {key} differs by {worst[key]:.3g}"
        else:
            assert np.array_equal(a, b), f"{name}: {key} differs: {a[a != b][:5]} vs {b[a != b][:5]}"
    return worst


def _all_tasks(backends):
    """{task: {backend: (trace, gait)}} over both starting sets, a human action and a
    sensor-noise key per lane (the task traced, as in sweeps and reproductions)."""
    imps = np.concatenate([SETS["pm10"], SETS["pm20"]])
    n = len(imps)
    actions = np.linspace(-0.05, 0.05, n)
    keys = jax.random.split(jax.random.key(7), n)
    out = {}
    for name in sorted(tasks.TASKS):
        task = tasks.stack([tasks.get(name)] * n)
        out[name] = {b: jax.tree.map(np.asarray, _walks(b, task, imps, actions, keys)) for b in backends}
    return out


def _no_fma_run(out):
    """(child process) Both backends on every task, saved flat to `out`."""
    flat = {}
    for name, r in _all_tasks(("analytic", "native")).items():
        for b, tree in r.items():
            for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]:
                flat[f"{name}|{b}|{jax.tree_util.keystr(path)}"] = np.asarray(x)
    np.savez(out, **flat)


def _no_fma(tmp_path) -> dict:
    """_no_fma_run in a process whose XLA is held to AVX: no fused multiply-adds, so XLA
    rounds every operation on its own, as the kernel does."""
    out = tmp_path / "nofma.npz"
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_cpu_max_isa=AVX").strip()
    code = f"import sys; sys.path.insert(0, 'tests'); import conftest, test_native_walk as t; t._no_fma_run({str(out)!r})"
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.slow
@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="xla_cpu_max_isa is an x86 flag")
def test_native_walk_equals_closed_form(tmp_path):
    """Every task, both starting sets (60 impedances), a human action and a sensor-noise key
    per lane, the task traced.

    1. Against the closed form compiled without fused multiply-adds: bit for bit, every
       trace, feature, status and flag.
    2. Against the closed form as XLA compiles it by default (with FMA where the CPU has
       it): the same phases, status, validity, reasons and transition lists; traces and
       float features within 1e-9 of their size, or, on the tasks whose walk amplifies a
       last-bit difference, within 4x the closed form's own move between its FMA and
       no-FMA compilations (a reference defined to that spread can be met no closer)."""
    nofma = _no_fma(tmp_path)
    ana = [k for k in nofma if "|analytic|" in k]
    assert len(ana) > 7 * 20
    for k in ana:
        assert np.array_equal(nofma[k], nofma[k.replace("|analytic|", "|native|")], equal_nan=True), f"{k}: not bit-identical"
    for name, r in _all_tasks(("analytic", "native")).items():
        spread = max(_trace_rel(r["analytic"][0].q, nofma[f"{name}|analytic|[0].q"]),
                     _trace_rel(r["analytic"][0].foot_load, nofma[f"{name}|analytic|[0].foot_load"]))
        rtol = max(TRACE_RTOL, 4 * spread)
        worst = _compare(name, r["analytic"], r["native"], rtol)
        print(f"{name}: closed form FMA vs no-FMA {spread:.2e}; native vs closed form", {k: f"{v:.2e}" for k, v in worst.items() if v})
        assert r["analytic"][1].valid.any(), f"{name}: no valid walk, the comparison says little"


def test_native_walk_equals_closed_form_level_quick():
    """The quick tier's check: four +-20 % impedances on level ground and on the ramp in one
    batch (the task traced per lane), against the closed form."""
    imps = SETS["pm20"][:4]
    names = ["level", "level", "ramp", "ramp"]
    task = tasks.stack([tasks.get(n) for n in names])
    keys = jax.random.split(jax.random.key(3), 4)
    actions = np.array([0.0, 0.03, -0.02, 0.0])
    ref = _walks("analytic", task, imps, actions, keys)
    nat = _walks("native", task, imps, actions, keys)
    _compare("level+ramp", ref, nat)


def _native_trace(imps, threads=1, monkeypatch=None):
    w = model.load()
    cfg = rollout.SimConfig(backend="native")
    task = tasks.get("level")
    if monkeypatch is not None:
        monkeypatch.setenv(native.THREADS_ENV, str(threads))
    f = jax.jit(jax.vmap(lambda imp: rollout.simulate(w, cfg, task, imp).q))
    x = jnp.asarray(imps)
    # the engine's options: the XLA part around the kernel (hip path, initial state) with one code path per lane
    return np.asarray(f.lower(x).compile(engine.compiler_options())(x))


def test_native_lane_bits_are_its_own(monkeypatch):
    """The same impedance gives the same bits at every position of batches of 2, 5 and 7 (other
    neighbours), the 7 split over 3 threads. (A batch of 1 is left out: XLA compiles the hip
    path and initial state around the kernel differently for a size-1 batch, for the closed
    form as for this; the kernel's own lanes are checked at batch 1 in test_kernel_lanes.)"""
    imps = SETS["pm20"]
    two = _native_trace(np.stack([imps[0], imps[7]]))
    five = _native_trace(np.stack([imps[3], imps[0], imps[4], imps[0], imps[5]]))
    seven = _native_trace(np.concatenate([imps[8:14], imps[:1]]), threads=3, monkeypatch=monkeypatch)
    for got in (five[1], five[3], seven[6]):
        assert np.array_equal(got, two[0])
    assert np.array_equal(two[1], _native_trace(np.stack([imps[7], imps[2]]))[0])
    assert not np.array_equal(five[0], two[0])  # the neighbours do walk differently


def _toy_step(p, c, x):
    """A step that exercises the code generator's rules: integer powers, sign, max / min with
    a NaN-free clamp, selects, an integer remainder, transcendentals, a small matrix product,
    a sum, a scatter."""
    a, m = p
    s, k = c
    y = jnp.sin(s * a) + jnp.cos(x[0]) * jnp.sqrt(jnp.abs(s) + 1.0)
    y = y + jnp.clip(s, -0.5, 0.5) ** 2 - (s + 2.0) ** -2 + jnp.sign(s - x[1]) * 0.01
    y = jnp.where(k % 3 == 1, y * 0.9, jnp.maximum(y, -1.0))
    z = m @ y + jnp.sum(y * x[0]) + jnp.zeros(3).at[1].set(x[1])
    return (z / (1.0 + jnp.abs(z)), (k + 1) % 7), (z[0], k)


def test_kernel_lanes_and_codegen_rules():
    """native.scan of a toy step equals lax.scan of it (to rounding: XLA contracts some products
    into fused multiply-adds, the kernel none) and its lanes are bit-identical at batch 1 and 3."""
    rng = np.random.default_rng(0)
    a, m = rng.normal(size=3), rng.normal(size=(3, 3)) * 0.3
    s0, xs = rng.normal(size=(3, 3)), rng.normal(size=(3, 50, 2))
    k0 = np.array([0, 1, 2], np.int32)
    ref = jax.vmap(lambda s, k, x: jax.lax.scan(lambda c, xx: _toy_step((a, m), c, xx), (s, k), x))(s0, k0, xs)
    step = lambda k, p, c, x: _toy_step(k, c, x)
    nat = jax.jit(jax.vmap(lambda s, k, x: native.scan(step, (a, m), (), (s, k), x)))(s0, k0, xs)
    for r, n in zip(jax.tree.leaves(ref), jax.tree.leaves(nat)):
        np.testing.assert_allclose(np.asarray(n), np.asarray(r), rtol=1e-12, atol=1e-13)
    one = jax.jit(jax.vmap(lambda s, k, x: native.scan(step, (a, m), (), (s, k), x)))(s0[1:2], k0[1:2], xs[1:2])
    for r, n in zip(jax.tree.leaves(one), jax.tree.leaves(nat)):
        assert np.array_equal(np.asarray(r)[0], np.asarray(n)[1])


def test_a_libm_call_reuses_an_equal_argument_only():
    """sin(x - p) and sin((x - p) + y), next to sin(x) and sin(x + y), reuse those results where the
    parameter p is 0 and call libm where it is not: NumPy's sines bit for bit in both lanes, and
    the generated source shows the reuse (the walk's foot sines on level ground)."""
    def step(k, p, c, x):
        s = jnp.sin(c) + jnp.sin(c + x)
        f = jnp.sin(c - p) + jnp.sin((c - p) + x)
        return c + 0.1, (s, f)

    xs = np.linspace(-2.0, 2.0, 7)
    c0, p = np.array([0.3, -1.1]), np.array([0.0, 0.25])  # lane 0 reuses, lane 1 calls libm
    _, (s, f) = jax.jit(jax.vmap(lambda pp, cc: native.scan(step, (), pp, cc, xs)))(p, c0)
    for lane in range(2):
        for t in range(7):  # the kernel's order: c + 0.1 each step, then the sums as written
            c_t = c0[lane]
            for _ in range(t):
                c_t = c_t + 0.1
            want = np.sin(c_t - p[lane]) + np.sin((c_t - p[lane]) + xs[t])
            assert np.asarray(f)[lane, t] == want
            assert np.asarray(s)[lane, t] == np.sin(c_t) + np.sin(c_t + xs[t])
    src, _ = kernel_source.scan_source(lambda pp, cc, xx: step((), pp[0], cc[0], xx[0]),
                                       [jax.ShapeDtypeStruct((), np.float64)], [jax.ShapeDtypeStruct((), np.float64)],
                                       [jax.ShapeDtypeStruct((), np.float64)], 7, "toy")
    assert src.count("hj_sin_as(") == 2 and src.count("hj_sin(") == 2
    # a sine and a cosine of one value are one hj_sincos call (glibc's sincos: the same bits)
    pair = lambda k, p, c, x: (c + 0.1, jnp.sin(c * x) + jnp.cos(c * x))
    src, _ = kernel_source.scan_source(lambda pp, cc, xx: pair((), pp[0], cc[0], xx[0]),
                                       [jax.ShapeDtypeStruct((), np.float64)], [jax.ShapeDtypeStruct((), np.float64)],
                                       [jax.ShapeDtypeStruct((), np.float64)], 7, "toy")
    body = src[src.index("walk_group"):]
    assert body.count("hj_sincos(") == 1 and "hj_sin(" not in body and "hj_cos(" not in body
    lanes = np.array([0.3, 0.3, -0.7])  # two equal lanes (one copies the other) and another
    _, y = jax.jit(jax.vmap(lambda cc: native.scan(pair, (), (), cc, xs)))(lanes)
    for lane, c in enumerate(lanes):
        for t in range(7):
            c_t = c
            for _ in range(t):
                c_t = c_t + 0.1
            assert np.asarray(y)[lane, t] == np.sin(c_t * xs[t]) + np.cos(c_t * xs[t])


def test_a_traced_configuration_field_is_a_kernel_input():
    """A SimConfig field traced (a hyper-parameter swept by vmap, as configs.apply_hparams does)
    becomes an input of the kernel: each lane's walk is its own (the sweep reversed gives the
    same lanes, bit for bit) and equals the closed form swept alike (level: within 1e-9)."""
    w = model.load()
    task = tasks.get("level")
    imp = jnp.asarray(SETS["pm10"][3])
    leaves, tree = jax.tree.flatten(rollout.SimConfig().rules)
    scales = np.array([1.0, 0.8])

    def sweep(backend, sc):
        cfg = rollout.SimConfig(backend=backend)

        def walk(scale):
            rules = jax.tree.unflatten(tree, [leaf * scale for leaf in leaves])
            return rollout.simulate(w, cfg.replace(rules=rules), task, imp).q

        return np.asarray(jax.jit(jax.vmap(walk)).lower(sc).compile(engine.compiler_options())(sc))

    swept = sweep("native", scales)
    assert np.array_equal(sweep("native", scales[::-1])[::-1], swept)
    assert not np.array_equal(swept[0], swept[1])  # the field does change the walk
    closed = sweep("analytic", scales)
    for k in range(2):
        assert _trace_rel(closed[k][None], swept[k][None]) <= TRACE_RTOL, k


def test_shadow_values_are_what_the_kernel_computes():
    """codegen.shadow_values (NumPy, operation by operation) gives the kernel's bits for one
    step of the walk's own tick, from a state mid-stride."""
    w = model.load()
    cfg = rollout.SimConfig(backend="native")
    task = tasks.get("ramp")
    imp = jnp.stack([jnp.asarray(task.intact), jnp.asarray(SETS["pm20"][4])])
    amp = jnp.ones(2)
    knees = rollout.fsic.KneeState(phase=jnp.array([0, 2], jnp.int32), rate_avg=jnp.array([-0.3, 0.7]))
    carry = (jnp.array([0.3, 0.93, -0.4, -0.1]), jnp.array([1.2, 0.05, -2.0, 1.5]), knees)
    path = jnp.array([[[0.3, -0.2], [1.1, -0.9], [-3.0, 4.0]]])
    params = (task, imp, amp, jnp.zeros(()))
    step = lambda k, p, c, x: rollout._tick(*k, *p, None, c, x)
    kernel = jax.jit(lambda c, x: native.scan(step, (w, cfg), params, c, x[None]))(carry, path)
    shadow = codegen.shadow_values(lambda p, c, x: rollout._tick(w, cfg, *p, None, c, x), params, carry, path)
    got = jax.tree.leaves(kernel[0]) + [np.asarray(y)[0] for y in jax.tree.leaves(kernel[1])]
    assert len(got) == len(shadow)
    for g, s in zip(got, shadow):
        assert np.array_equal(np.asarray(g), s), (g, s)


def test_codegen_refuses_what_it_cannot_generate():
    """A primitive without a C++ rule is named, not miscompiled."""
    step = lambda k, p, c, x: (jnp.cumsum(c * x), c[0])
    with pytest.raises(NotImplementedError, match="cumsum"):
        jax.jit(lambda c, x: native.scan(step, (), (), c, x))(np.ones(3), np.ones((4, 3)))


def test_native_lanes_same_bits_scalar_or_vector(monkeypatch):
    """The kernel with 1 lane per group (scalar code) and with 4 (vector code) gives the same bits."""
    imps = SETS["pm10"][:5]
    monkeypatch.setenv(native.WIDTH_ENV, "1")
    scalar = _native_trace(imps)
    monkeypatch.setenv(native.WIDTH_ENV, "4")
    assert np.array_equal(scalar, _native_trace(imps))


def test_native_walk_unbatched_and_eager():
    """Without vmap or jit (every parameter a constant compiled into the kernel) the walk is
    the batched one's lane, to rounding (eager XLA computes the hip path around the kernel
    without the fused multiply-adds of a compiled program)."""
    w = model.load()
    cfg = rollout.SimConfig(backend="native")
    imp = SETS["pm10"][2]
    eager = rollout.simulate(w, cfg, tasks.get("level"), imp)
    batched = _native_trace(imp[None])[0]
    assert _trace_rel(np.asarray(eager.q)[None], batched[None]) <= 1e-12


def test_missing_compiler_is_named(monkeypatch):
    monkeypatch.setenv(native.COMPILER_ENV, "no-such-c++-compiler")
    with pytest.raises(native.CompilerMissing, match="no-such-c\\+\\+-compiler.*backend='analytic'"):
        native.build("int main() { return 0; }")


def test_simulate_without_a_compiler_stops_in_one_line(monkeypatch, capsys):
    """`hpcjax simulate --backend native` where no compiler is found: exit 2, one line naming it."""
    from hpcjax import cli

    monkeypatch.setenv(native.COMPILER_ENV, "no-such-c++-compiler")
    monkeypatch.setattr(native, "_REGISTERED", {})  # as in a fresh process: the kernel must be built
    assert cli.main(["simulate", "--impedance", "target", "--backend", "native", "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no-such-c++-compiler" in err[0] and "backend='analytic'" in err[0], err


def test_auto_is_native_on_a_cpu_with_a_compiler_and_else_the_closed_form(monkeypatch):
    """The default backend: native here (a CPU, g++); the closed form on a GPU, silently, and on a
    CPU without a compiler with one warning line, once; and `hpcjax simulate` (default backend)
    still walks there."""
    from hpcjax import cli

    assert rollout.SimConfig().backend == "auto" and rollout.resolve_backend("auto") == "native"
    assert rollout.resolve_backend("analytic") == "analytic"
    with pytest.raises(ValueError, match="unknown simulator backend 'fast'"):
        rollout.resolve_backend("fast")
    monkeypatch.setattr(rollout, "_WARNED_NO_COMPILER", [])
    monkeypatch.setenv(native.COMPILER_ENV, "no-such-c++-compiler")
    with pytest.warns(RuntimeWarning, match="no-such-c\\+\\+-compiler.*analytic") as seen:
        assert rollout.resolve_backend("auto") == "analytic"
        assert rollout.resolve_backend("auto") == "analytic"
    assert len(seen) == 1 and "\n" not in str(seen[0].message)
    monkeypatch.setattr(native, "_REGISTERED", {})  # as in a fresh process: nothing built
    assert cli.main(["simulate", "--impedance", "target", "--json"]) == 0
    monkeypatch.delenv(native.COMPILER_ENV)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert rollout.resolve_backend("auto") == "analytic"


def test_native_is_refused_off_the_cpu(monkeypatch):
    """On a GPU the closed form is the path: the native backend says so instead of failing in XLA."""
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    with pytest.raises(ValueError, match="CPU only.*'gpu'.*backend='analytic'"):
        rollout.simulate(model.load(), rollout.SimConfig(backend="native"), tasks.get("level"), SETS["pm10"][0])


def test_bad_threads_is_named(monkeypatch):
    monkeypatch.setenv(native.THREADS_ENV, "two")
    with pytest.raises(ValueError, match="HPCJAX_NATIVE_THREADS=.two.: expected an integer"):
        native.threads()
