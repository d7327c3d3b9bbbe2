"""benchmarks/rollout.py: the JSON contract on tiny settings, and the MuJoCo + NumPy FS-IC peer."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import mujoco_peer  # noqa: E402

# outside the quick tier (-m "not slow"): the benchmark scripts in subprocesses
pytestmark = pytest.mark.slow

BATCHES = ("1", "4")
MJX_BATCHES = ("4",)


def _positive(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    png = tmp_path_factory.mktemp("bench") / "scaling.png"
    p = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "rollout.py"), "--json",
         "--batches", ",".join(BATCHES), "--mjx-batches", ",".join(MJX_BATCHES), "--native-batches", "4", "--repeats", "1",
         "--peer-evals", "2", "--png", str(png)],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
    )
    assert p.returncode == 0, p.stderr[-4000:]
    return json.loads(p.stdout), png  # stdout is exactly one JSON object


@pytest.fixture(scope="module")
def bench_json(bench_run):
    return bench_run[0]


@pytest.mark.long  # the long tier: the benchmark run itself (its contract)
def test_both_backends_side_by_side(bench_json):
    r = bench_json
    assert r["backend"] == "analytic" and r["backends"] == ["analytic", "native", "mjx"]
    assert r["analytic"]["evals_per_s"] == r["evals_per_s"]  # the top level is the analytic backend's
    m = r["mjx"]
    for key in ("evals_per_s", "compile_s", "first_call_s", "best_call_s"):
        assert sorted(m[key]) == sorted(MJX_BATCHES), key
        assert all(_positive(v) for v in m[key].values()), (key, m[key])
    assert sorted(m["evals_per_s_2dev"]) == ["4"] and all(_positive(v) for v in m["evals_per_s_2dev"].values())
    assert r["mjx_vs_analytic_by_batch"] == pytest.approx({"4": m["evals_per_s"]["4"] / r["evals_per_s"]["4"]})
    assert r["mjx_vs_analytic"] == pytest.approx(r["mjx_vs_analytic_by_batch"]["4"])
    # the same walks: both backends find the same gaits valid
    assert m["valid_frac"]["4"] == r["valid_frac"]["4"]


@pytest.mark.long  # the long tier: the benchmark run itself (its contract)
def test_native_kernel_beside_closed_form(bench_json):
    """The native kernel is measured in the same run: 1 device, all cores as threads, 2 devices;
    its best against the closed form's best and the peer; the same walks valid."""
    r = bench_json
    n = r["native"]
    for key in ("evals_per_s", "compile_s", "evals_per_s_2dev"):
        assert sorted(n[key]) == ["4"] and all(_positive(v) for v in n[key].values()), key
    best = max(v for key in ("evals_per_s", "evals_per_s_2dev", "evals_per_s_threads") for v in n.get(key, {}).values())
    assert r["native_best_evals_per_s"] == pytest.approx(best)
    best_ana = max(list(r["evals_per_s"].values()) + list(r["evals_per_s_2dev"].values()))
    assert r["native_vs_analytic"] == pytest.approx(best / best_ana)
    assert r["native_vs_peer"] == pytest.approx(best / r["peer_evals_per_s"])
    assert n["valid_frac"]["4"] == r["valid_frac"]["4"]


@pytest.mark.long  # the long tier: the benchmark run itself (its contract)
def test_scaling_png_is_written(bench_run):
    r, png = bench_run
    assert r["png"] == str(png)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


@pytest.mark.long  # the long tier: the benchmark run itself (its contract)
def test_json_contract(bench_json):
    r = bench_json
    for key in ("evals_per_s", "compile_s", "first_call_s"):
        assert sorted(r[key]) == sorted(BATCHES), key
        assert all(_positive(v) for v in r[key].values()), (key, r[key])
    # the 2-device split keeps the batch sizes that divide over 2 devices
    assert sorted(r["evals_per_s_2dev"]) == ["4"]
    assert all(_positive(v) for v in r["evals_per_s_2dev"].values())
    assert r["device_2dev"].startswith("2 x cpu")
    for key in ("peer_evals_per_s", "ratio_vs_peer", "peak_rss_mb", "substeps", "tick_s"):
        assert _positive(r[key]), (key, r[key])
    assert r["substeps"] == 1 and r["integrator"] == "trapezoid" and r["tick_s"] == pytest.approx(1e-3)
    assert isinstance(r["device"], str) and r["device"]
    best = max(list(r["evals_per_s"].values()) + list(r["evals_per_s_2dev"].values()))
    assert r["ratio_vs_peer"] == pytest.approx(best / r["peer_evals_per_s"])
    assert r["peer"]["evals"] == 2 and r["peer"]["finite_frac"] == 1.0
    assert all(0.0 <= v <= 1.0 for v in r["valid_frac"].values())


def test_peer_spline_matches_hpcjax():
    from hpcjax.sim import model, spline

    w = model.load()
    cfg = mujoco_peer.setup()
    t = np.linspace(0.0, 2.2, 97)
    y, yd = mujoco_peer.spline_eval(cfg["hip_r"], t)
    yj, ydj, _ = spline.evaluate(w.hip_r, t)
    np.testing.assert_allclose(y, np.asarray(yj), atol=1e-12)
    np.testing.assert_allclose(yd, np.asarray(ydj), atol=1e-10)


def test_mujoco_peer_walks():
    cfg = mujoco_peer.setup()
    peer = mujoco_peer.Peer(cfg)
    assert peer.substeps == 2 and peer.m.opt.timestep == 0.0005 and peer.ticks == 2200
    r = peer.evaluate(cfg["target"], record=True)
    assert r["finite"] and not r["fell"]
    assert np.all(np.isfinite(r["knee"]))
    assert r["distance"] > 1.0  # it walks forward
    assert min(r["heel_strikes"]) >= 1
    assert r["phases_visited"] == [[0, 1, 2, 3], [0, 1, 2, 3]]
    ph = r["phase"].astype(int)
    assert list(ph[0]) == [mujoco_peer.SWF, mujoco_peer.STF]  # left starts in swing, right in stance
    for leg in range(2):
        changes = np.flatnonzero(np.diff(ph[:, leg]))
        assert len(changes) >= 4
        # phases only ever advance one step around STF -> STE -> SWF -> SWE -> STF
        assert np.all((ph[changes + 1, leg] - ph[changes, leg]) % 4 == 1)
    # knees flex in swing and stay inside the joint range
    assert r["knee"].min() > -2.45 and r["knee"].min() < np.radians(-40)


def test_gpu_script_refuses_cleanly_without_a_gpu():
    """benchmarks/gpu_rollout.py is for a CUDA machine; here (CPU only) it says so in one line
    and exits 3 before compiling anything."""
    import os

    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gpu_rollout.py")], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr[-2000:]
    assert p.stdout == "" and len(p.stderr.strip().splitlines()) == 1
    assert "no NVIDIA GPU" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.long  # the long tier: the benchmark run itself (its contract)
def test_step_cost_breakdown_tiny():
    """benchmarks/step_cost.py: every piece timed, with kernels and XLA's static cost; the
    closed-form Jacobian assembly is cheaper in flops than the whole linearisation it is in."""
    from benchmarks import step_cost

    r = step_cost.measure(batch=2, steps=5, repeats=1)
    rows = r["rows"]
    assert {"contact forces + Jacobian", "4x4 solve", "whole tick (rollout.simulate)",
            "gait features (per evaluation / ticks)"} <= set(rows)
    assert all(_positive(v["ns_per_trial_step"]) for v in rows.values())
    for name, v in rows.items():
        if "flops" in v:
            assert v["kernels"] >= 1 and v["bytes"] > 0, name
    assert rows["contact forces"]["flops"] < rows["contact forces + Jacobian"]["flops"] < rows["linearise (all of the above)"]["flops"]
    assert r["integrator"] == "trapezoid" and r["substeps"] == 1
    assert "| piece |" in step_cost.table(r)
