"""Run many trials at once: seeds x initial impedances in one vmapped, jitted program, driven
by a Python loop of jitted chunks that reports throughput and ETA, checkpoints every few
chunks with orbax, and resumes bit-for-bit (same batch layout: trial i keeps its lane).
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from hpcjax.io import atomic_write_bytes, atomic_write_json
from hpcjax.learn.registry import Algorithm
from hpcjax.sim import model
from hpcjax.train import trial
from hpcjax.train.checkpoint import Checkpointer


@dataclasses.dataclass
class Batch:
    """The trial layout: trial b = (seed seeds[b], initial impedance inits[b], row rows[b])."""

    seeds: np.ndarray  # (B,) int
    rows: np.ndarray  # (B,) int, the row of the impedance file
    inits: np.ndarray  # (B, 12)

    @staticmethod
    def grid(seeds, inits, rows=None) -> "Batch":
        seeds = np.asarray(list(seeds), dtype=np.int64)
        inits = np.asarray(inits, dtype=np.float64)
        rows = np.arange(len(inits)) if rows is None else np.asarray(rows)
        s, r = np.meshgrid(seeds, np.arange(len(inits)), indexing="ij")
        return Batch(seeds=s.ravel(), rows=rows[r.ravel()], inits=inits[r.ravel()])

    def __len__(self):
        return len(self.seeds)

    def keys(self):
        return jax.vmap(jax.random.PRNGKey)(jnp.asarray(self.seeds))


def fingerprint(cfg: trial.TrialConfig, algo: Algorithm, batch: Batch, chunk: int) -> dict:
    """What must match for a checkpoint to be resumed."""
    return {
        "algo": algo.name,
        "config": config_dict(cfg),
        "chunk_steps": chunk,
        "trials": len(batch),
        "layout_sha256": hashlib.sha256(
            np.ascontiguousarray(batch.seeds).tobytes() + np.ascontiguousarray(batch.inits).tobytes()
        ).hexdigest(),
    }


def config_dict(cfg) -> dict:
    """A JSON-able view of a (nested) flax.struct config."""

    def conv(x):
        if dataclasses.is_dataclass(x):
            return {f.name: conv(getattr(x, f.name)) for f in dataclasses.fields(x)}
        a = np.asarray(x)
        return a.tolist() if a.ndim else a.item()

    return conv(cfg)


def _empty_records(chunk_fn, state, steps: int):
    shapes = jax.eval_shape(chunk_fn, state)[1]
    return jax.tree.map(lambda s: np.zeros((s.shape[0], steps) + s.shape[2:], s.dtype), shapes)


class Progress:
    """A tqdm bar over learning steps with learning steps/s and evaluations/s."""

    def __init__(self, total_steps: int, trials: int, initial: int = 0, enabled: bool = True, label: str = ""):
        self.trials = trials
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total_steps, initial=initial, unit="step", desc=label or "train", dynamic_ncols=True)

    def __call__(self, done_steps: int, new_steps: int, seconds: float, compile_s: float | None):
        if self.bar is None:
            return
        rate = new_steps / max(seconds, 1e-9)
        post = {"evals/s": f"{rate * self.trials:.0f}", "trials": self.trials}
        if compile_s is not None:
            post["compile_s"] = f"{compile_s:.1f}"
        self.bar.set_postfix(post)
        self.bar.update(new_steps)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_trials(
    cfg: trial.TrialConfig,
    algo: Algorithm,
    batch: Batch,
    *,
    chunk: int = 25,
    checkpoint_dir: str | Path | None = None,
    checkpoint_every: int = 1,
    resume: bool = False,
    progress: bool | Callable = True,
    eval_steps: int = 0,
    walker: model.Walker | None = None,
    label: str = "",
) -> dict:
    """Train all trials of `batch` for cfg.steps learning steps. Returns numpy results:
    {'records': Record (B, steps, ...), 'state': final TrialState, 'eval': Record or None,
    'timing': {...}}."""
    if cfg.steps % chunk:
        raise ValueError(f"steps ({cfg.steps}) must be a multiple of the chunk length ({chunk})")
    walker = walker or model.load()
    chunk_fn = trial.make_chunk(cfg, algo, walker, chunk)
    run_chunk = jax.jit(jax.vmap(chunk_fn))
    init = jax.jit(jax.vmap(lambda k, i: trial.init(cfg, algo, k, i)))
    state = init(batch.keys(), jnp.asarray(batch.inits))
    records = _empty_records(jax.vmap(chunk_fn), state, cfg.steps)
    start = 0
    ckpt = None
    if checkpoint_dir is not None:
        ckpt = Checkpointer(checkpoint_dir, fingerprint=fingerprint(cfg, algo, batch, chunk), keep=3)
        if resume:
            got = ckpt.restore({"state": state, "records": records})
            if got is not None:
                start, saved = got
                state, records = saved["state"], jax.tree.map(np.asarray, saved["records"])
        elif ckpt.latest_step() is not None:
            raise ValueError(f"{checkpoint_dir} already holds checkpoints: pass --resume to continue, or choose another --out")
    n_chunks = cfg.steps // chunk
    if callable(progress):
        report = progress
    else:
        report = Progress(cfg.steps, len(batch), initial=start * chunk, enabled=bool(progress), label=label or algo.name)
    compile_s = None
    t_run = 0.0
    t_begin = time.perf_counter()
    for c in range(start, n_chunks):
        t0 = time.perf_counter()
        if compile_s is None:
            compiled = run_chunk.lower(state).compile()
            compile_s = time.perf_counter() - t0
            t0 = time.perf_counter()
        state, rec = compiled(state)
        rec = jax.tree.map(np.asarray, rec)
        dt = time.perf_counter() - t0
        t_run += dt
        for dst, src in zip(jax.tree.leaves(records), jax.tree.leaves(rec)):
            dst[:, c * chunk : (c + 1) * chunk] = src
        report((c + 1) * chunk, chunk, dt, compile_s)
        if ckpt is not None and ((c + 1) % checkpoint_every == 0 or c + 1 == n_chunks):
            ckpt.save(c + 1, {"state": state, "records": records})
    if hasattr(report, "close"):
        report.close()
    if ckpt is not None:
        ckpt.close()
    steps_run = (n_chunks - start) * chunk
    ev = None
    t_eval = 0.0
    if eval_steps:
        t0 = time.perf_counter()
        ev = jax.tree.map(np.asarray, jax.jit(jax.vmap(trial.make_evaluate(cfg, algo, walker, eval_steps)))(state))
        t_eval = time.perf_counter() - t0
    return {
        "records": records,
        "state": jax.tree.map(np.asarray, state),
        "eval": ev,
        "timing": {
            "compile_s": compile_s or 0.0,
            "run_s": t_run,
            "wall_s": time.perf_counter() - t_begin,
            "eval_s": t_eval,
            "learning_steps_per_s": steps_run * len(batch) / t_run if t_run else None,
            "trials": len(batch),
            "resumed_from_step": start * chunk,
        },
    }


def save_records(path, batch: Batch, records, eval_records=None, extra: dict | None = None) -> None:
    """Per-trial records as one npz (written atomically): train_<field> (B, steps, ...),
    eval_<field>, seeds, rows, inits, and any `extra` arrays (e.g. a sweep's trial index)."""
    arrays = {"seeds": batch.seeds, "rows": batch.rows, "inits": batch.inits}
    for k, v in (extra or {}).items():
        if k in arrays or k.startswith(("train_", "eval_")):
            raise ValueError(f"save_records: extra array {k!r} would shadow a record")
        arrays[k] = np.asarray(v)
    for f in dataclasses.fields(records):
        arrays[f"train_{f.name}"] = np.asarray(getattr(records, f.name))
        if eval_records is not None:
            arrays[f"eval_{f.name}"] = np.asarray(getattr(eval_records, f.name))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def load_records(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"records not found: {path}")
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # a truncated or foreign file
        raise ValueError(f"{path}: unreadable records ({e})") from None


def write_json(path, obj) -> None:
    atomic_write_json(path, json.loads(json.dumps(obj, default=float)))
