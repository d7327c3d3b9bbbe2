"""The one chunked loop: a group's trials in one vmapped, jitted program on a ('trials',) mesh
(one device is the smallest mesh; several devices or jax.distributed processes are larger
ones), driven by a Python loop of jitted chunks that checkpoints, resumes bit for bit (trial i
keeps its lane) and reports to a Brax-style `progress_fn(evaluations_done, metrics)`.

Each program is a shard_map of the per-trial vmap: every device runs the vmap over its own
block of trials with no collective. (A plain jit of the vmap would make the SPMD partitioner
all-reduce the predicate of every batched while loop, e.g. dHDP's epoch loop, across all
devices and hosts once per iteration.) A lane's result does not depend on its neighbours.
The trial axis is padded to a multiple of the devices; padded lanes are dropped. Every program
is compiled with `compiler_options()` (one vector code path per lane), so a trial's records do
not depend on its batch, its lane or the device count. The evaluation pass and the
kept-impedance check run the learning chunk itself, from their own first states in their own
traced mode (trial.Mode): one program per algorithm walks.

Compaction (TrialConfig.compact, default on; see its comment): a converged trial (done, stop_on_convergence)
keeps its impedance and human action, so from its first step done on it is `frozen` and its
later steps need no walk (trial.make_step(frozen=True) gives the same records bit for bit from
the noise-free gait it keeps). Between chunks the loop runs the frozen chunk on every lane, and
the walking chunk only on the lanes that are not frozen, gathered into a smaller batch (a size
of the ladder `compact_sizes`: the device count times powers of two, so few programs compile),
and scatters those back: the full-size state and records buffer (what is checkpointed) are the
same as without compaction, bit for bit.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from hpcjax import io
from hpcjax.run import configs
from hpcjax.run import store

# ----------------------------------------------------------------------------- compile bookkeeping

_CACHE_HITS = {"n": 0, "listening": False}


def _count_hits(event, **_):
    if event == "/jax/compilation_cache/cache_hits":
        _CACHE_HITS["n"] += 1


# A trial's bits are its own: XLA CPU vectorises a fused loop over the batch, and LLVM gives the
# loop a vector body and an epilogue for the lanes left over, which round differently (the same
# trial, in every lane of a 16-lane batch, gave other bits in lanes 12-15 than in lanes 0-11;
# which lanes fall in the epilogue depends on the batch size and on what else is fused, so a
# trial's records depended on its neighbours, its lane and the batch size). With the preferred
# vector width at one float64 (64 bits) there is one code path for every lane: the same trial
# gives the same bits alone, in any lane of any batch and on any device count
# (tests/test_trial_bits.py); the cost in walks/s is in docs/performance.md.
CPU_COMPILER_OPTIONS = {"xla_cpu_prefer_vector_width": 64}


def compiler_options(platform: str | None = None) -> dict:
    """The options every engine program is compiled with (CPU_COMPILER_OPTIONS on CPU)."""
    import jax

    return dict(CPU_COMPILER_OPTIONS) if (platform or jax.default_backend()) == "cpu" else {}


def _compile(fn, *args) -> tuple[object, dict]:
    """fn.lower(*args).compile(compiler_options()), timed, noting whether the persistent cache
    served it."""
    import jax

    if not _CACHE_HITS["listening"]:
        jax.monitoring.register_event_listener(_count_hits)
        _CACHE_HITS["listening"] = True
    before = _CACHE_HITS["n"]
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile(compiler_options())
    return compiled, {"compile_s": time.perf_counter() - t0, "from_cache": _CACHE_HITS["n"] > before}


class Programs:
    """The jitted programs of one (config, algorithm): init, chunk, evaluate and the records
    buffer update, each taking (…, hparams, task). With task_input "traced" the task is an
    argument, so every task (and hyper-parameter point) shares one compiled program; with
    "constant" the config's own task is compiled in and the argument is unused."""

    def __init__(self, cfg, algo, walker, chunk: int, eval_steps: int, mesh, task_input: str = "traced",
                 keep_walks: int = 0):
        import jax
        import jax.numpy as jnp
        from jax import lax
        from jax.sharding import PartitionSpec as P

        from hpcjax.scale import devices
        from hpcjax.train import trial

        if task_input not in ("traced", "constant"):
            raise ValueError(f"task_input {task_input!r}: 'traced' or 'constant'")
        self.sharding = s = devices.trial_sharding(mesh)
        if task_input == "traced":
            with_hp = lambda hp, task: configs.apply_hparams(cfg, hp).replace(task=task)
        else:
            with_hp = lambda hp, task: configs.apply_hparams(cfg, hp)
        rows = P(devices.AXIS)

        def per_device(f, n_in):
            body = jax.vmap(f, in_axes=(0,) * (n_in - 1) + (None,))
            return jax.jit(jax.shard_map(body, mesh=mesh, in_specs=(rows,) * (n_in - 1) + (P(),), out_specs=rows,
                                         check_vma=False))  # the walker linearises with unvarying tangents

        self.init = per_device(lambda k, i, hp, task: trial.init(with_hp(hp, task), algo, k, i), 4)
        self.chunk = per_device(lambda st, hp, task: trial.make_chunk(with_hp(hp, task), algo, walker, chunk)(st), 3)
        # the evaluation pass and (keep_walks) the kept-impedance check: their first states
        # (trial.evaluation_start, trial.keep_start), one small program, then the learning
        # chunk in their modes: no second program that walks
        self.passes = {}
        if eval_steps:
            self.passes["eval"] = eval_steps
            if keep_walks:
                self.passes["kept"] = keep_walks

        def starts(st, hp, task):
            c = with_hp(hp, task)
            begin = {"eval": trial.evaluation_start, "kept": trial.keep_start}
            return {name: begin[name](c, algo, st) for name in self.passes}

        self.evaluate = per_device(starts, 3) if self.passes else None
        # compaction: the chunk of frozen (converged) lanes, without the walk, and the gather
        # of the walking lanes into a smaller batch and their scatter back (idx: lane indices,
        # out-of-range ones mark the small batch's padding: gathered clipped, never scattered)
        self.frozen = per_device(
            lambda st, hp, task: trial.make_chunk(with_hp(hp, task), algo, walker, chunk, frozen=True)(st), 3)
        self.take = jax.jit(lambda tree, idx: jax.tree.map(lambda a: jnp.take(a, idx, axis=0, mode="clip"), tree),
                            out_shardings=s)
        self.scatter = jax.jit(
            lambda full, part, idx: jax.tree.map(lambda f, p: f.at[idx].set(p, mode="drop"), full, part),
            donate_argnums=0, out_shardings=s)
        self.put = jax.jit(
            lambda buf, rec, off: jax.tree.map(lambda b, r: lax.dynamic_update_slice_in_dim(b, r, off, axis=1), buf, rec),
            donate_argnums=0, out_shardings=s)
        self.compiled = {}
        self.compile_info = {}
        self.on_compile = None  # called with a program's name before it compiles (the progress bar says so)

    def get(self, name: str, *args, size: int | None = None):
        """The compiled program `name` for args (compiled once; `size` names a batch size of
        the ladder, compaction's smaller walking batches: "chunk[8]")."""
        key = name if size is None else f"{name}[{size}]"
        if key not in self.compiled:
            if self.on_compile is not None:
                self.on_compile(key)
            self.compiled[key], self.compile_info[key] = _compile(getattr(self, name), *args)
        return self.compiled[key]


def _replicated(tree, mesh):
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    s = NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(lambda a: jax.make_array_from_callback(np.shape(a), s, lambda idx: np.asarray(a)[idx]), tree)


def local_count(n: int, mesh) -> int:
    """How many real (unpadded) trials this process's devices hold."""
    import jax

    size = -(-n // mesh.size) * mesh.size
    per = size // mesh.size
    mine = [i for i, d in enumerate(mesh.devices.flat) if d.process_index == jax.process_index()]
    return int(sum(max(0, min(n, (i + 1) * per) - i * per) for i in mine))


# ----------------------------------------------------------------------------- compaction


MIN_LANES = 2  # per device: a vmap over one lane is compiled with the batch axis dropped, and
# its walk rounds differently from the same lane's in any larger batch (measured: from tick 104
# of the first walk); batches of 2, 3, 4, ... 32 lanes gave the same bits as each other


def compact_sizes(size: int, n_devices: int) -> list[int]:
    """The batch sizes compaction runs the walking chunk at: n_devices times a power of two
    (MIN_LANES or more per device), below the full (padded) size `size`, the ladder's top."""
    out, m = [], n_devices * MIN_LANES
    while m < size:
        out.append(m)
        m *= 2
    return out + [size]


def compaction_off_reason(cfg) -> str | None:
    """Why this group runs without compaction (None: it compacts)."""
    import jax

    if not cfg.compact:
        return "compact = false"
    if not cfg.stop_on_convergence:
        return "stop_on_convergence = false: no trial is ever frozen"
    if jax.process_count() > 1:
        # which lanes walk is read from the state on the host; across processes every process
        # would have to agree on it (an all-gather per chunk) and the small batch would move
        # trials between hosts. Not done: a multi-process run walks every lane.
        return "multi-process run (jax.distributed): compaction is per single process only"
    return None


def walking_size(current: int, walking: int, ladder: list[int], policy: str, *, remaining_chunks: int,
                 chunk: int, min_saving: int) -> int:
    """The batch size the walking lanes run at next: the ladder's smallest that holds them
    ("eager"), or ("cost") that only when it saves at least `min_saving` lane-steps of walking
    over the remaining chunks, against compiling its program (on this machine a cold compile
    of a chunk, 13-15 s, is worth about 15,000 lane-steps of walking). The choice depends on
    counts only, never on timing, so a re-run picks the same sizes and finds their programs in
    the persistent compilation cache. Never larger than `current`: frozen lanes stay frozen."""
    m = 0 if walking == 0 else next(s for s in ladder if s >= walking)  # 0: only the frozen chunk
    if m >= current:
        return current
    if policy == "eager":
        return m
    return m if (current - m) * chunk * remaining_chunks >= min_saving else current


def _compact_chunk(programs: Programs, state, hp, task, walk, m: int, size: int):
    """One chunk with compaction -> (state, records). The lanes not frozen run the walking
    chunk, gathered into a batch of m lanes (the full batch, as without compaction, when m is
    the full size); the frozen ones run the frozen chunk. (Padded lanes repeat the last
    trial, so they freeze with it.) walk: the indices of the lanes not frozen."""
    if m == size:
        return programs.get("chunk", state, hp, task)(state, hp, task)
    f_state, f_rec = programs.get("frozen", state, hp, task)(state, hp, task)
    if m == 0:
        return f_state, f_rec
    idx = np.full(m, size, np.int32)  # the small batch's padding: gathered clipped, dropped on scatter
    idx[:walk.size] = walk
    sub = programs.get("take", (state, hp), idx, size=m)((state, hp), idx)
    part = programs.get("chunk", *sub, task, size=m)(*sub, task)
    full = programs.get("scatter", (f_state, f_rec), part, idx, size=m)
    return full((f_state, f_rec), part, idx)


# ----------------------------------------------------------------------------- the loop


@dataclasses.dataclass
class GroupResult:
    """This process's rows of one group (numpy): trials, records (Record, (B, steps, ...)),
    the evaluation pass and the kept-impedance check (or None), the final state, and timing."""

    rows: np.ndarray  # indices into the group's trials
    trials: object  # run.trials.Trials of those rows
    records: object
    eval: object
    state: object
    timing: dict
    kept: object = None


def _chunk_metrics(rec, state, n: int) -> dict:
    """The watchable metrics of one chunk over this process's real trials (run.progress)."""
    from hpcjax.run import progress
    from hpcjax.scale import devices

    rows, (r, conv) = devices.local_rows((rec, state.converged_at))
    keep = rows < n
    host = {f"train_{f.name}": np.asarray(getattr(r, f.name))[keep] for f in dataclasses.fields(r)}
    return progress.chunk_metrics(host, np.asarray(conv)[keep]) if keep.any() else {}


def run_group(programs: Programs, cfg, algo_name: str, trials, task, mesh, *, steps: int, chunk: int,
              eval_steps: int = 0, checkpoint_dir=None, checkpoint_every: int = 1, resume: bool = False,
              progress_fn: Callable | None = None, fingerprint_extra: dict | None = None) -> GroupResult:
    """Train a group's trials for `steps` learning steps in chunks (all processes together),
    checkpointing every `checkpoint_every` chunks into checkpoint_dir, then run the evaluation
    pass. progress_fn(walks, metrics) is called after every chunk (walks: learning steps times
    this process's trials; metrics: the walk rates without and with compile time, compile time,
    and the chunk's watchable metrics under "metrics", hpcjax.run.progress), after the
    evaluation pass, and with walks 0 and metrics {"compiling": program} before a program
    compiles (minutes cold), so that a bar can say what it waits for."""
    import jax

    from hpcjax.run.checkpoint import Checkpointer
    from hpcjax.scale import devices

    if steps % chunk:
        raise ValueError(f"steps ({steps}) must be a multiple of the chunk length ({chunk})")
    t_begin = time.perf_counter()
    compiled_before = set(programs.compile_info)
    # this group's hook (a program shared by several groups compiles once, in the first)
    programs.on_compile = None if progress_fn is None else (lambda name: progress_fn(0, {"compiling": name}))
    n = len(trials)
    size = devices.padded_size(n, mesh.size)
    host = devices.pad((np.asarray(trials.keys()), trials.inits, trials.hparams), size)
    keys, inits, hp = devices.put_global(host, mesh)
    task = _replicated(jax.tree.map(np.float64, task), mesh)
    state = programs.get("init", keys, inits, hp, task)(keys, inits, hp, task)
    chunk_c = programs.get("chunk", state, hp, task)
    shapes = chunk_c.out_info[1]
    zeros = jax.jit(lambda: jax.tree.map(lambda s: jax.numpy.zeros((s.shape[0], steps) + s.shape[2:], s.dtype), shapes),
                    out_shardings=programs.sharding)
    records = zeros()
    start, ckpt = 0, None
    if checkpoint_dir is not None:
        fp = store.fingerprint(cfg, algo_name, trials, chunk, padded_trials=size, devices=mesh.size,
                               processes=jax.process_count(), **(fingerprint_extra or {}))
        ckpt = Checkpointer(checkpoint_dir, fingerprint=fp, keep=2)
        if resume:
            got = ckpt.restore({"state": state, "records": records})
            if got is not None:
                start, saved = got
                state, records = saved["state"], saved["records"]
                if progress_fn is not None and start:  # the checkpoint's own chunk's metrics.csv rows, written
                    a, b = (start - 1) * chunk, start * chunk  # again: a row the stopped run cut short is whole
                    progress_fn(0, {"chunk": start, "step": b, "restored": True,
                                    "metrics": _chunk_metrics(jax.tree.map(lambda x: x[:, a:b], records), state, n)})
        elif ckpt.latest_step() is not None:
            w = io.words()
            raise ValueError(f"{checkpoint_dir} already holds checkpoints: pass {w['resume']} to continue, or choose "
                             f"{w['another']}")
    rows = devices.local_rows(keys)[0]
    n_local = int(np.sum(rows < n))
    n_chunks = steps // chunk
    compile_s = programs.compile_info["chunk"]["compile_s"] if "chunk" not in compiled_before else None
    off_reason = compaction_off_reason(cfg)
    ladder = compact_sizes(size, mesh.size)
    walked = 0  # lane-steps through the walking chunk (the padding of its batch included)
    walks = 0  # learning steps times this process's real trials, this call's chunks
    compiling = lambda: sum(v["compile_s"] for v in programs.compile_info.values())
    put = None
    t_run = 0.0
    lanes = size
    for c in range(start, n_chunks):
        t0, c0 = time.perf_counter(), compiling()
        if off_reason is None:
            walk = np.flatnonzero(~np.asarray(state.frozen))
            lanes = walking_size(lanes, walk.size, ladder, cfg.compact_policy, remaining_chunks=n_chunks - c,
                                 chunk=chunk, min_saving=cfg.compact_min_saving)
            state, rec = _compact_chunk(programs, state, hp, task, walk, lanes, size)
        else:
            (state, rec), lanes = chunk_c(state, hp, task), size
        walked += lanes * chunk
        if put is None:
            put = programs.get("put", records, rec, np.int32(0))
        records = put(records, rec, np.int32(c * chunk))
        jax.block_until_ready(records)
        dt = time.perf_counter() - t0 - (compiling() - c0)  # compaction's smaller batches compile in the loop
        t_run += dt
        walks += chunk * n_local
        # the chunk's metrics (metrics.csv) before its checkpoint: a run stopped between the two
        # resumes from the checkpoint before and writes the same rows again; the other order
        # lost the rows of a chunk whose checkpoint had committed
        if progress_fn is not None:
            progress_fn(chunk * n_local, {"walks_per_s": walks / max(t_run, 1e-9),
                                          "walks_per_s_with_compile": walks / max(time.perf_counter() - t_begin, 1e-9),
                                          "compile_s": compile_s,
                                          "chunk": c + 1, "step": (c + 1) * chunk, "trials": n_local,
                                          "walking_lanes": lanes,
                                          "metrics": _chunk_metrics(rec, state, n)})
        if ckpt is not None and ((c + 1) % checkpoint_every == 0 or c + 1 == n_chunks):
            ckpt.save(c + 1, {"state": state, "records": records})
    if ckpt is not None:
        ckpt.close()
    t_learned = time.perf_counter() - t_begin  # the learning loop with its compiles, init and checkpoints
    passes, t_eval = {}, 0.0
    if programs.evaluate is not None:
        t0 = time.perf_counter()
        begin = programs.get("evaluate", state, hp, task)(state, hp, task)
        for name, length in programs.passes.items():  # the learning chunk, in the pass's mode
            st, parts = begin[name], []
            for _ in range(-(-length // chunk)):
                st, r = chunk_c(st, hp, task)
                parts.append(devices.local_rows(r)[1])
            passes[name] = jax.tree.map(lambda *a: np.concatenate(a, axis=1)[:, :length], *parts)
        t_eval = time.perf_counter() - t0
        if progress_fn is not None:
            progress_fn(eval_steps * n_local, {"walks_per_s": eval_steps * n_local / max(t_eval, 1e-9),
                                               "step": steps, "trials": n_local, "evaluation": True})
    rows, local = devices.local_rows({"train": records, "state": state})
    keep = rows < n  # padded lanes are dropped here
    sel = rows[keep]
    local = jax.tree.map(lambda a: a[keep], {**local, **passes})
    steps_run = (n_chunks - start) * chunk
    timing = {
        "process": jax.process_index(), "trials": int(sel.size), "padded_trials": size, "devices": mesh.size,
        # programs compiled (or loaded from the persistent cache) for this group; later groups of
        # the same program reuse them
        "compiled": {k: v for k, v in programs.compile_info.items() if k not in compiled_before},
        "compile_s": sum(v["compile_s"] for k, v in programs.compile_info.items() if k not in compiled_before),
        "run_s": t_run, "eval_s": t_eval, "wall_s": time.perf_counter() - t_begin,
        "evaluations_per_s": steps_run * int(sel.size) / t_run if t_run else None,
        "learning_steps_per_s": steps_run * int(sel.size) / t_run if t_run else None,
        # the same walks over the learning loop's wall time: compiling, init and checkpoints included
        "learning_steps_per_s_with_compile": steps_run * int(sel.size) / t_learned if steps_run else None,
        "resumed_from_step": start * chunk,
        # compaction: lane-steps (padded lanes included) that walked the 2.2 s simulation, and
        # those that did not (frozen: converged trials, replayed from their noise-free gait)
        "compact": off_reason is None, "compact_off": off_reason, "compact_sizes": ladder,
        "lane_steps": steps_run * size, "simulated_lane_steps": walked, "skipped_lane_steps": steps_run * size - walked,
    }
    return GroupResult(rows=sel, trials=trials.select(sel), records=local["train"], eval=local.get("eval"),
                       kept=local.get("kept"),
                       state=local["state"], timing=timing)


def train(cfg, algo, trials, *, chunk: int = 25, eval_steps: int = 0, walker=None, mesh=None,
          checkpoint_dir=None, checkpoint_every: int = 1, resume: bool = False,
          progress_fn: Callable | None = None, keep_walks: int = 0) -> GroupResult:
    """The Python API: train `trials` (run.trials.batch(seeds, inits)) of one config and algorithm
    for cfg.steps learning steps (the task an argument of the programs, as in every command); no
    files unless checkpoint_dir."""
    from hpcjax.scale import devices
    from hpcjax.sim import model

    walker = walker or model.load()
    mesh = mesh or devices.mesh(1)
    programs = Programs(cfg, algo, walker, chunk, eval_steps, mesh, keep_walks=keep_walks)
    return run_group(programs, cfg, algo.name, trials, cfg.task, mesh, steps=cfg.steps, chunk=chunk,
                     eval_steps=eval_steps, checkpoint_dir=checkpoint_dir, checkpoint_every=checkpoint_every,
                     resume=resume, progress_fn=progress_fn)


# ----------------------------------------------------------------------------- progress


def walk_rates(run_only: float | None, with_compile: float | None) -> str:
    """Walks per second (one walk: one 2.2 s evaluation of one trial, i.e. one learning step),
    both rates labelled: the console line after a group, `sweep`'s lines and the bar say it so."""
    fmt = lambda r: "-" if r is None else f"{r:.0f}"
    return f"walks/s {fmt(run_only)} (run only), {fmt(with_compile)} with compiling"


class ProgressBar:
    """The default progress_fn: one tqdm bar over walks (one 2.2 s walk of one trial: a learning
    or evaluation step), with the walk rates without and with compile time, the compile time,
    trials finished, and of the last chunk the fraction of trials converged and the mean stage
    cost; tqdm gives the ETA. While a program compiles the bar says "compiling PROGRAM"."""

    # no {rate_fmt}: tqdm's first rate counts a compile as one walk's time
    FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} walks [{elapsed}<{remaining}{postfix}]"

    def __init__(self, total: int, done: int = 0, total_trials: int = 0, done_trials: int = 0, label: str = "train",
                 enabled: bool = True, file=None):
        self.bar = None
        self.label = label
        self.total_trials, self.done_trials = total_trials, done_trials
        if enabled:
            from tqdm import tqdm

            # no tqdm rate: its first one counts the compile as one walk's time
            self.bar = tqdm(total=total, initial=done, unit="walk", desc=label, dynamic_ncols=True,
                            bar_format=self.FORMAT, file=file)

    def __call__(self, walks: int, metrics: dict):
        if self.bar is None:
            return
        if "compiling" in metrics:
            self.bar.set_description_str(f"{self.label} compiling {metrics['compiling']}", refresh=True)
            return
        self.bar.set_description_str(self.label, refresh=False)
        if metrics.get("evaluation"):  # its compile is not in its walks' time
            post = [f"evaluation pass: walks/s {metrics.get('walks_per_s', 0):.0f} (run only)"]
        else:
            post = [walk_rates(metrics.get("walks_per_s"), metrics.get("walks_per_s_with_compile"))]
        if metrics.get("compile_s") is not None:
            post.append(f"compile {metrics['compile_s']:.1f} s")
        if self.total_trials:
            post.append(f"trials {self.done_trials}/{self.total_trials}")
        m = metrics.get("metrics") or {}
        if "converged" in m:
            post.append(f"converged {m['converged']['mean']:.2f}")
        if "stage_cost" in m and np.isfinite(m["stage_cost"]["mean"]):
            post.append(f"cost {m['stage_cost']['mean']:.3g}")
        self.bar.set_postfix_str(", ".join(post), refresh=False)
        self.bar.update(walks)
        self.bar.refresh()  # every chunk's rates shown (update draws only after its interval)

    def trials_done(self, k: int):
        self.done_trials += k

    def close(self):
        if self.bar is not None:
            self.bar.close()
