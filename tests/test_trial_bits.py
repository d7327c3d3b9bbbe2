"""A trial's bits are its own: the same 8 trials give bit-identical records (training, the
evaluation pass and the final state) run alone, inside a batch of 160 whose walking lanes
compaction gathers into smaller batches, and with that batch split over 2 host devices
(hpcjax.run.engine.CPU_COMPILER_OPTIONS says why this needs one vector code path per lane)."""
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import reference as ref
from hpcjax.learn import registry
from hpcjax.run import engine, trials
from hpcjax.scale import devices
from hpcjax.train import trial

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
# conv_window 3, conv_min 2: trials converge within the first chunks, so compaction moves the
# walking lanes to smaller batches ("eager": at every size of the ladder) for the later ones
CFG = trial.TrialConfig(steps=20, conv_window=3, conv_min=2, compact=True, compact_policy="eager")
BACKENDS = ("analytic", "native")  # the closed form in XLA, and as one native kernel (hpcjax.sim.native)
PICK = np.r_[0:4, 80:84]  # seeds 0 and 1, impedance rows 0-3


def _batch():
    rows = np.loadtxt(ref.PM10, delimiter=",", skiprows=1)
    inits = np.concatenate([rows, rows * 1.01, rows * 0.99])[:80]  # 80 distinct initial impedances
    return trials.batch([0, 1], inits)


def run(which: str, n_devices: int, backend: str = "analytic") -> tuple[dict, dict]:
    """The 8 trials' records ({leaf path: array}, in PICK's order) and the run's timing."""
    big = _batch()
    t = big.select(PICK) if which == "alone" else big
    cfg = CFG.replace(sim=CFG.sim.replace(backend=backend))
    r = engine.train(cfg, registry.get("cmarl"), t, chunk=5, eval_steps=3, mesh=devices.mesh(n_devices))
    out = {"train": r.records, "eval": r.eval, "state": r.state}
    pos = {int(i): k for k, i in enumerate(r.rows)}
    order = np.arange(len(PICK)) if which == "alone" else np.array([pos[int(i)] for i in PICK])
    leaves = {jax.tree_util.keystr(p): np.asarray(x)[order] for p, x in jax.tree_util.tree_flatten_with_path(out)[0]}
    return leaves, r.timing


def _two_devices(tmp_path, backend: str) -> dict:
    """run("big", 2) in a process that sees 2 host devices."""
    out = tmp_path / "two.npz"
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    code = ("import sys, numpy as np; sys.path.insert(0, 'tests'); import conftest, test_trial_bits as t; "
            f"leaves, timing = t.run('big', 2, {backend!r}); assert timing['devices'] == 2; np.savez({str(out)!r}, **leaves)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def _differences(a: dict, b: dict) -> list[str]:
    assert a.keys() == b.keys()
    return [k for k in a if a[k].shape != b[k].shape or not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")]


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_trial_gives_the_same_bits_alone_in_a_compacted_batch_and_on_two_devices(tmp_path, backend):
    alone, t_alone = run("alone", 1, backend)
    big, t_big = run("big", 1, backend)
    # compaction did move the walking lanes: the second chunk walked a smaller batch
    assert t_big["compact"] and t_big["simulated_lane_steps"] < t_big["lane_steps"], t_big
    assert any(k.startswith("chunk[") for k in t_big["compiled"]), t_big["compiled"]
    assert t_alone["padded_trials"] == 8 and t_big["padded_trials"] == 160
    assert _differences(alone, big) == []
    assert _differences(alone, _two_devices(tmp_path, backend)) == []
    # the comparison compares something: trials that learned, walked and differ from each other
    assert np.all(np.isfinite(alone["['train'].peak_err_deg"]))
    assert len(np.unique(alone["['train'].impedance"][:, -1], axis=0)) == len(PICK)


def test_the_engine_compiles_every_program_with_one_code_path_per_lane():
    assert engine.compiler_options("cpu") == {"xla_cpu_prefer_vector_width": 64}
    assert engine.compiler_options("gpu") == {}
