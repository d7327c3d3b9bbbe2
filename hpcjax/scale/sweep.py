"""Sweeps: a grid over algorithms, tasks, seeds, initial impedances and traced hyper-parameters.

A sweep file (TOML) names the axes; every (algorithm, task) is a *group*, and a group's trials
are hyper-parameter point x seed x initial impedance (outer to inner). All groups of one
algorithm run one compiled program: the task and each trial's hyper-parameters are inputs of
the jitted vmap (`jax.vmap` over (state, hparams); the task is a replicated argument), so a
grid over learning rates, gamma, cost weights or noise levels never recompiles, and the
persistent compilation cache serves a second run of the same sweep.

The trial axis is padded to a multiple of the devices and split over a ('trials',) mesh of
every process's devices (hpcjax.scale.devices.process_mesh); each device runs the vmap over its
own block (shard_map, no collectives). With jax.distributed the same program spans the hosts
and each process computes, checkpoints (orbax, collectively) and writes the rows of its own
devices, `groups/<group>/shard-<process>.npz`; process 0 merges. A lane's results depend only
on its trial: bit-exact across layouts with the same lanes per device, else equal to rounding
(a different batch size per device may round a few ops differently).

Layout of `--out`:
  sweep.json            the resolved spec and the process/device layout (a resume must match)
  groups/<g>/           work in progress: checkpoints/ (between chunks), shard-<p>.npz (a
                        finished process's rows: the group's done-marker), timing-<p>.json
  records/<g>.npz       per-trial records of a group (train_*, eval_*, seeds, rows, inits,
                        trial, point, impedance_set, impedance_file, hp_<key>)
  results.csv           the tidy table: one row per trial, split and metric
  summary.json          per group and hyper-parameter point: metrics.summary; written last
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import io as _io
import itertools
import json
import os
import shutil
import time
import tomllib
from pathlib import Path

import numpy as np

from hpcjax import provenance
from hpcjax.io import differing_keys, flatten

TOP_KEYS = ("name", "algos", "tasks", "seeds", "steps", "chunk", "checkpoint_every", "eval_steps", "protocol",
            "config", "impedances", "grid", "variants")
IMPEDANCE_KEYS = ("file", "rows")
DEFAULT_EVAL_STEPS = 50
METRICS = ("stage_cost", "peak_error", "symmetry", "convergence_steps", "success", "safety_resets")


# ----------------------------------------------------------------------------- the spec


@dataclasses.dataclass
class ImpedanceSet:
    file: Path
    rows: list
    table: np.ndarray  # (len(rows), 12), the selected rows


@dataclasses.dataclass
class Spec:
    name: str
    algos: list
    tasks: list
    seeds: list
    steps: int
    chunk: int
    checkpoint_every: int
    eval_steps: int
    cfg: object  # TrialConfig, steps set
    impedances: list  # [ImpedanceSet]
    grid: dict  # key -> (n_values, *shape) array, in file order
    # name -> TrialConfig: settings that shape the program (static rule switches, ...), each
    # variant its own groups and programs; empty: the base config alone
    variants: dict = dataclasses.field(default_factory=dict)

    def groups(self) -> list[tuple[str, str, str]]:
        """[(group id, algo, task)], variant- then algorithm-major (one compiled program serves
        a run of groups); with variants the id starts with the variant's name."""
        if not self.variants:
            return [(f"{a}-{t}", a, t) for a in self.algos for t in self.tasks]
        return [(f"{v}-{a}-{t}", a, t) for v in self.variants for a in self.algos for t in self.tasks]

    def variant_of(self, gid: str) -> str | None:
        return next((v for v in self.variants if gid.startswith(f"{v}-")), None) if self.variants else None

    def cfg_for(self, gid: str):
        """The TrialConfig of a group (its variant's, else the base)."""
        v = self.variant_of(gid)
        return self.cfg if v is None else self.variants[v]

    def points(self) -> list[dict]:
        """The hyper-parameter points (the product of the grid's axes, last key fastest)."""
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*(list(self.grid[k]) for k in keys))]

    def trials(self) -> "Trials":
        pts = self.points()
        rows = [(s, r) for s, imp in enumerate(self.impedances) for r in range(len(imp.rows))]
        idx = [(p, seed, s, r) for p in range(len(pts)) for seed in self.seeds for s, r in rows]
        hp = {k: np.stack([np.asarray(pts[p][k]) for p, _, _, _ in idx]) for k in self.grid}
        return Trials(
            point=np.array([i[0] for i in idx], dtype=np.int64),
            seeds=np.array([i[1] for i in idx], dtype=np.int64),
            impedance_set=np.array([i[2] for i in idx], dtype=np.int64),
            rows=np.array([self.impedances[s].rows[r] for _, _, s, r in idx], dtype=np.int64),
            inits=np.stack([self.impedances[s].table[r] for _, _, s, r in idx]).astype(np.float64),
            hparams=hp,
            files=[str(imp.file) for imp in self.impedances],
        )

    def to_dict(self) -> dict:
        """JSON view that a resume must match (the base config fully resolved)."""
        from hpcjax.train import runner

        return json.loads(json.dumps({
            "name": self.name, "algos": self.algos, "tasks": self.tasks, "seeds": self.seeds,
            "steps": self.steps, "chunk": self.chunk, "checkpoint_every": self.checkpoint_every,
            "eval_steps": self.eval_steps,
            "impedances": [{"file": str(i.file), "rows": [int(r) for r in i.rows]} for i in self.impedances],
            "grid": {k: v.tolist() for k, v in self.grid.items()},
            "config": runner.config_dict(self.cfg),
            **({"variants": {k: runner.config_dict(c) for k, c in self.variants.items()}} if self.variants else {}),
        }))


@dataclasses.dataclass
class Trials:
    """The trial layout shared by every group: trial t = (point[t], seeds[t], impedance row)."""

    point: np.ndarray
    seeds: np.ndarray
    impedance_set: np.ndarray
    rows: np.ndarray
    inits: np.ndarray
    hparams: dict  # key -> (T, *shape)
    files: list

    def __len__(self):
        return len(self.seeds)

    def batch(self, sel=slice(None)):
        from hpcjax.train import runner

        return runner.Batch(seeds=self.seeds[sel], rows=self.rows[sel], inits=self.inits[sel])

    def extra(self, sel=slice(None)) -> dict:
        """What a records file holds beyond runner.save_records' own arrays."""
        idx = np.arange(len(self))[sel]
        out = {"trial": idx, "point": self.point[sel], "impedance_set": self.impedance_set[sel],
               "impedance_file": np.array(self.files, dtype=str)[self.impedance_set[sel]]}
        out.update({f"hp_{k}": v[sel] for k, v in self.hparams.items()})
        return out


def _fields(obj) -> dict:
    return {f.name: f for f in dataclasses.fields(obj)}


def traced_keys(cfg=None) -> dict[str, tuple]:
    """Every grid key a sweep accepts -> the shape of one value: TrialConfig's traced leaves
    (pytree_node=True) outside `task`, which is its own axis."""
    from hpcjax.train.trial import TrialConfig

    out = {}

    def walk(obj, prefix):
        for name, f in _fields(obj).items():
            v = getattr(obj, name)
            if not f.metadata.get("pytree_node", True) or (not prefix and name == "task"):
                continue
            if dataclasses.is_dataclass(v):
                walk(v, f"{prefix}{name}.")
            else:
                out[f"{prefix}{name}"] = np.shape(v)

    walk(cfg if cfg is not None else TrialConfig(), "")
    return out


def _check_key(cfg, key: str):
    """The default value at `key`, or ValueError naming the key and why it cannot be swept."""
    parts = key.split(".")
    if parts[0] == "task":
        raise ValueError(f"grid: {key!r}: the task is its own axis (tasks = [...]), not a hyper-parameter")
    obj, where = cfg, ""
    for i, part in enumerate(parts):
        if not dataclasses.is_dataclass(obj):
            raise ValueError(f"grid: unknown key {key!r}: {where.rstrip('.')} is a value, not a table")
        fields = _fields(obj)
        if part not in fields:
            traced = sorted(k[len(where):] for k in traced_keys(cfg) if k.startswith(where) and "." not in k[len(where):])
            raise ValueError(f"grid: unknown key {key!r} (no field {part!r} in {where.rstrip('.') or 'the config'}; "
                             f"traced fields there: {', '.join(traced)})")
        if not fields[part].metadata.get("pytree_node", True):
            raise ValueError(f"grid: {key!r} is not traced (a static field: it shapes the compiled program, so it "
                             f"cannot vary inside one vmap); set it for the whole sweep in `config`")
        obj, where = getattr(obj, part), f"{where}{part}."
    if dataclasses.is_dataclass(obj):
        raise ValueError(f"grid: {key!r} is a table; name one of its fields, e.g. {key}.{next(iter(_fields(obj)))}")
    return obj


def _not_numeric(v) -> bool:
    if isinstance(v, list):
        return any(_not_numeric(x) for x in v)
    return isinstance(v, bool) or not isinstance(v, (int, float))


def _grid_values(key: str, default, values) -> np.ndarray:
    if not isinstance(values, list):
        raise ValueError(f"grid: {key!r} must be a list of values (an axis), got {values!r}")
    if not values:
        raise ValueError(f"grid: {key!r} is an empty axis")
    shape = np.shape(default)
    is_int = isinstance(default, int) and not isinstance(default, bool)
    out = []
    for v in values:
        if _not_numeric(v):
            raise ValueError(f"grid: {key!r} values must be numeric, got {v!r}")
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"grid: {key!r} values must be numeric, got {v!r}") from None
        if a.shape != shape:
            raise ValueError(f"grid: {key!r} values must each have shape {shape}, got {a.shape} ({v!r})")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"grid: {key!r} values must be finite, got {v!r}")
        if is_int and np.any((a != np.floor(a)) | (a < 0)):
            raise ValueError(f"grid: {key!r} takes non-negative integers, got {v!r}")
        out.append(a.astype(np.int64) if is_int else a)
    arr = np.stack(out)
    if len({a.tobytes() for a in arr}) < len(arr):
        raise ValueError(f"grid: {key!r} repeats a value")
    return arr


def _name_list(data: dict, key: str, check) -> list[str]:
    v = data.get(key)
    if v is None:
        raise ValueError(f"sweep: {key!r} is required (a list)")
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ValueError(f"sweep: {key!r} must be a list of names, got {v!r}")
    if not v:
        raise ValueError(f"sweep: {key!r} is an empty axis")
    if len(set(v)) < len(v):
        raise ValueError(f"sweep: {key!r} repeats a name")
    for x in v:
        check(x)
    return list(v)


def _pos_int(data: dict, key: str, default=None, minimum: int = 1) -> int:
    v = data.get(key, default)
    if v is None:
        raise ValueError(f"sweep: {key!r} is required")
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise ValueError(f"sweep: {key!r} must be an integer >= {minimum}, got {v!r}")
    return v


def _seeds(v) -> list[int]:
    if isinstance(v, dict):
        unknown = sorted(set(v) - {"first", "count"})
        if unknown:
            raise ValueError(f"sweep: unknown key seeds.{unknown[0]}; valid: count, first")
        first, count = v.get("first", 0), v.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or isinstance(first, bool) or not isinstance(first, int):
            raise ValueError("sweep: seeds = {first = F, count = N} takes integers")
        if count < 1:
            raise ValueError("sweep: 'seeds' is an empty axis (count < 1)")
        v = list(range(first, first + count))
    if v is None:
        raise ValueError("sweep: 'seeds' is required (a list, or {first = 0, count = N})")
    if not isinstance(v, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in v):
        raise ValueError(f"sweep: 'seeds' must be a list of integers, got {v!r}")
    if not v:
        raise ValueError("sweep: 'seeds' is an empty axis")
    if len(set(v)) < len(v):
        raise ValueError("sweep: 'seeds' repeats a seed")
    if any(s < 0 or s >= 2**32 for s in v):
        raise ValueError("sweep: seeds must lie in 0 .. 2**32 - 1")
    return list(v)


def _impedances(v, base_dir: Path) -> list[ImpedanceSet]:
    from hpcjax import io

    if v is None:
        raise ValueError("sweep: 'impedances' is required ({file = ..., rows = ...} or a list of them)")
    sets = v if isinstance(v, list) else [v]
    if not sets:
        raise ValueError("sweep: 'impedances' is an empty axis")
    out, seen = [], set()
    for i, s in enumerate(sets):
        where = f"impedances[{i}]"
        if not isinstance(s, dict):
            raise ValueError(f"sweep: {where} must be a table with file (and rows)")
        unknown = sorted(set(s) - set(IMPEDANCE_KEYS))
        if unknown:
            raise ValueError(f"sweep: unknown key {where}.{unknown[0]}; valid: {', '.join(IMPEDANCE_KEYS)}")
        if not isinstance(s.get("file"), str):
            raise ValueError(f"sweep: {where}.file is required (a CSV path, relative to the sweep file)")
        path = Path(s["file"]).expanduser()
        path = (path if path.is_absolute() else base_dir / path).resolve()
        table = io.read_impedance_csv(path)
        rows = s.get("rows")
        try:
            if rows is None or isinstance(rows, str):
                rows = io.parse_rows(rows, len(table))
            elif isinstance(rows, int) and not isinstance(rows, bool):
                rows = io.parse_rows(str(rows), len(table))
            elif isinstance(rows, list) and all(isinstance(r, int) and not isinstance(r, bool) for r in rows):
                if not rows:
                    raise ValueError("rows [] select no row (an empty axis)")
                bad = [r for r in rows if not 0 <= r < len(table)]
                if bad:
                    raise ValueError(f"rows {bad} out of range: the file has rows 0..{len(table) - 1}")
            else:
                raise ValueError(f"rows must be 'A:B', 'A,B,C' or a list of integers, got {rows!r}")
        except ValueError as e:
            raise ValueError(f"sweep: {where}.rows: {e} ({path})") from None
        for r in rows:
            if (path, r) in seen:
                raise ValueError(f"sweep: {where}.rows: row {r} of {path} is listed twice")
            seen.add((path, r))
        out.append(ImpedanceSet(file=path, rows=list(rows), table=table[rows]))
    return out


def _base_config(v, base_dir: Path, base=None):
    from hpcjax.train import config as train_config

    if v is None:
        return train_config.load(None, base)
    if isinstance(v, str):
        path = Path(v).expanduser()
        data_path = path if path.is_absolute() else base_dir / path
        cfg = train_config.load(data_path, base)  # its own checks and messages
        text = data_path.read_text()
        data = tomllib.loads(text) if data_path.suffix == ".toml" else json.loads(text)
    elif isinstance(v, dict):
        data = v
        cfg = train_config.from_dict(v, base)
    else:
        raise ValueError(f"sweep: 'config' must be a path or a table of overrides, got {v!r}")
    for k in ("task", "steps"):
        if k in data:
            raise ValueError(f"sweep: config key {k!r} is set by the sweep's own {'tasks' if k == 'task' else 'steps'} key")
    return cfg


def from_dict(data: dict, base_dir: Path = Path("."), name: str = "sweep") -> Spec:
    """Validate a whole sweep spec (nothing is compiled); ValueError names the offending key."""
    from hpcjax.learn import registry
    from hpcjax.sim import tasks as tasks_mod

    if not isinstance(data, dict):
        raise ValueError("sweep: the spec must be a table of keys")
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise ValueError(f"sweep: unknown key {unknown[0]!r}; valid: {', '.join(TOP_KEYS)}")
    algos = _name_list(data, "algos", registry.get)
    tasks = _name_list(data, "tasks", tasks_mod.get)
    seeds = _seeds(data.get("seeds"))
    steps = _pos_int(data, "steps")
    chunk = _pos_int(data, "chunk", max(d for d in range(1, min(25, steps) + 1) if steps % d == 0))
    if steps % chunk:
        raise ValueError(f"sweep: 'chunk' ({chunk}) must divide 'steps' ({steps})")
    every = _pos_int(data, "checkpoint_every", 1)
    eval_steps = _pos_int(data, "eval_steps", DEFAULT_EVAL_STEPS, minimum=0)
    impedances = _impedances(data.get("impedances"), base_dir)
    from hpcjax.train import protocol as protocols
    from hpcjax.train import trial as trial_mod

    proto = data.get("protocol", "authors")
    if not isinstance(proto, str):
        raise ValueError(f"sweep: 'protocol' must be a name ({', '.join(protocols.PROTOCOLS)}), got {proto!r}")
    cfg = _base_config(data.get("config"), base_dir, protocols.config(proto)).replace(steps=steps)
    trial_mod.check_rules(cfg)
    variants = _variants(data.get("variants"), cfg)
    grid_in = data.get("grid", {})
    if not isinstance(grid_in, dict):
        raise ValueError("sweep: 'grid' must be a table of key = [values]")
    grid = {k: _grid_values(k, _check_key(cfg, k), v) for k, v in flatten(grid_in).items()}
    nm = data.get("name", name)
    if not isinstance(nm, str) or not nm:
        raise ValueError("sweep: 'name' must be a non-empty string")
    for v, vcfg in variants.items():
        for k in grid:
            _check_key(vcfg, k)
    return Spec(name=nm, algos=algos, tasks=tasks, seeds=seeds, steps=steps, chunk=chunk, checkpoint_every=every,
                eval_steps=eval_steps, cfg=cfg, impedances=impedances, grid=grid, variants=variants)


def _variants(v, cfg) -> dict:
    """[variants] NAME = {dotted key = value, ...}: each a config over the base (static switches
    too: every variant compiles its own programs). Names must be distinct group-id prefixes."""
    from hpcjax.train import config as train_config
    from hpcjax.train import protocol as protocols
    from hpcjax.train import trial as trial_mod

    if v is None:
        return {}
    if not isinstance(v, dict) or not v:
        raise ValueError("sweep: 'variants' must be a table of NAME = {key = value, ...}")
    out = {}
    for name, over in v.items():
        if not name or not all(c.isalnum() or c in "_." for c in name):
            raise ValueError(f"sweep: variant name {name!r}: use letters, digits, '_' and '.'")
        if not isinstance(over, dict):
            raise ValueError(f"sweep: variants.{name} must be a table of config keys")
        flat = flatten(over)
        for k in ("task", "steps"):
            if k in flat:
                raise ValueError(f"sweep: variants.{name}.{k}: set by the sweep's own {'tasks' if k == 'task' else 'steps'} key")
        try:
            vcfg = train_config.from_dict(protocols.nested(flat), cfg)
            trial_mod.check_rules(vcfg)
        except ValueError as e:
            raise ValueError(f"sweep: variants.{name}: {e}") from None
        out[name] = vcfg
    return out


def load(path) -> Spec:
    """A sweep spec from TOML (or JSON); relative paths inside it are relative to its folder."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"sweep file not found: {path}")
    try:
        text = path.read_text()
        data = tomllib.loads(text) if path.suffix != ".json" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: malformed sweep file ({e})") from None
    return from_dict(data, path.resolve().parent, path.stem)


def apply_hparams(cfg, hp: dict):
    """cfg with each dotted key replaced by its (per-trial, possibly traced) value."""

    def put(obj, parts, v):
        if len(parts) == 1:
            return obj.replace(**{parts[0]: v})
        return obj.replace(**{parts[0]: put(getattr(obj, parts[0]), parts[1:], v)})

    for k, v in hp.items():
        cfg = put(cfg, k.split("."), v)
    return cfg


# ----------------------------------------------------------------------------- compile bookkeeping

_CACHE_HITS = {"n": 0, "listening": False}


def _count_hits(event, **_):
    if event == "/jax/compilation_cache/cache_hits":
        _CACHE_HITS["n"] += 1


def _compile(fn, *args) -> tuple[object, dict]:
    """fn.lower(*args).compile(), timed, noting whether the persistent cache served it."""
    import jax

    if not _CACHE_HITS["listening"]:
        jax.monitoring.register_event_listener(_count_hits)
        _CACHE_HITS["listening"] = True
    before = _CACHE_HITS["n"]
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, {"compile_s": time.perf_counter() - t0, "from_cache": _CACHE_HITS["n"] > before}


class _Programs:
    """The jitted programs of one algorithm (every task and hyper-parameter point shares them).

    Each is a shard_map of the per-trial vmap: every device runs the vmap over its own block of
    trials with no collective. (A plain jit of the vmap would make the SPMD partitioner
    all-reduce the predicate of every batched while loop, e.g. dHDP's epoch loop, across all
    devices and hosts once per iteration.) A lane's result does not depend on its neighbours."""

    def __init__(self, cfg, algo, walker, chunk: int, eval_steps: int, mesh):
        import jax
        from jax import lax
        from jax.sharding import PartitionSpec as P

        from hpcjax.scale import devices
        from hpcjax.train import trial

        self.sharding = s = devices.trial_sharding(mesh)
        with_hp = lambda hp, task: apply_hparams(cfg, hp).replace(task=task)
        rows = P(devices.AXIS)

        def per_device(f, n_in):
            body = jax.vmap(f, in_axes=(0,) * (n_in - 1) + (None,))
            return jax.jit(jax.shard_map(body, mesh=mesh, in_specs=(rows,) * (n_in - 1) + (P(),), out_specs=rows,
                                         check_vma=False))  # the walker linearises with unvarying tangents

        self.init = per_device(lambda k, i, hp, task: trial.init(with_hp(hp, task), algo, k, i), 4)
        self.chunk = per_device(lambda st, hp, task: trial.make_chunk(with_hp(hp, task), algo, walker, chunk)(st), 3)
        self.evaluate = None
        if eval_steps:
            self.evaluate = per_device(
                lambda st, hp, task: trial.make_evaluate(with_hp(hp, task), algo, walker, eval_steps)(st), 3)
        self.put = jax.jit(
            lambda buf, rec, off: jax.tree.map(lambda b, r: lax.dynamic_update_slice_in_dim(b, r, off, axis=1), buf, rec),
            donate_argnums=0, out_shardings=s)
        self.compiled = {}
        self.compile_info = {}

    def get(self, name: str, *args):
        if name not in self.compiled:
            self.compiled[name], self.compile_info[name] = _compile(getattr(self, name), *args)
        return self.compiled[name]


# ----------------------------------------------------------------------------- running


def _replicated(tree, mesh):
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    s = NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(lambda a: jax.make_array_from_callback(np.shape(a), s, lambda idx: np.asarray(a)[idx]), tree)


def _sha(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def run_group(spec: Spec, programs: _Programs, algo, task_name: str, trials: Trials, mesh, directory: Path, *,
              resume: bool, progress=None, run_id: str = "") -> dict:
    """Train one group's trials (all processes together) with checkpoints between chunks; write
    this process's rows to directory/shard-<process>.npz. Returns this process's timing."""
    import jax

    from hpcjax.scale import devices
    from hpcjax.sim import tasks as tasks_mod
    from hpcjax.train import runner
    from hpcjax.train.checkpoint import Checkpointer

    t_begin = time.perf_counter()
    compiled_before = set(programs.compile_info)
    n = len(trials)
    size = devices.padded_size(n, mesh.size)
    host = devices.pad((np.asarray(trials.batch().keys()), trials.inits, trials.hparams), size)
    keys, inits, hp = devices.put_global(host, mesh)
    task = _replicated(jax.tree.map(np.float64, tasks_mod.get(task_name)), mesh)
    state = programs.init(keys, inits, hp, task)
    chunk_c = programs.get("chunk", state, hp, task)
    shapes = chunk_c.out_info[1]
    zeros = jax.jit(lambda: jax.tree.map(lambda s: jax.numpy.zeros((s.shape[0], spec.steps) + s.shape[2:], s.dtype), shapes),
                    out_shardings=programs.sharding)
    records = zeros()
    fp = runner.fingerprint(spec.cfg_for(directory.name), algo, trials.batch(), spec.chunk)
    fp.update({"task": task_name, "padded_trials": size, "devices": mesh.size, "processes": jax.process_count(),
               "hparams_sha256": _sha(*[trials.hparams[k] for k in sorted(trials.hparams)]),
               "hparams": sorted(trials.hparams)})
    ckpt = Checkpointer(directory / "checkpoints", fingerprint=fp, keep=2)
    start = 0
    if resume:
        got = ckpt.restore({"state": state, "records": records})
        if got is not None:
            start, saved = got
            state, records = saved["state"], saved["records"]
    elif ckpt.latest_step() is not None:
        raise ValueError(f"{directory / 'checkpoints'} already holds checkpoints: pass --resume")
    rows = devices.local_rows(keys)[0]
    n_local = int(np.sum(rows < n))
    n_chunks = spec.steps // spec.chunk
    put = None
    t_run = 0.0
    for c in range(start, n_chunks):
        t0 = time.perf_counter()
        state, rec = chunk_c(state, hp, task)
        if put is None:
            put = programs.get("put", records, rec, np.int32(0))
        records = put(records, rec, np.int32(c * spec.chunk))
        jax.block_until_ready(records)
        dt = time.perf_counter() - t0
        t_run += dt
        if progress is not None:
            progress.advance(spec.chunk * n_local, dt)
        if (c + 1) % spec.checkpoint_every == 0 or c + 1 == n_chunks:
            ckpt.save(c + 1, {"state": state, "records": records})
    ckpt.close()
    ev, t_eval = None, 0.0
    if programs.evaluate is not None:
        evaluate = programs.get("evaluate", state, hp, task)
        t0 = time.perf_counter()
        ev = evaluate(state, hp, task)
        jax.block_until_ready(ev)
        t_eval = time.perf_counter() - t0
        if progress is not None:
            progress.advance(spec.eval_steps * n_local, t_eval)
    rows, local = devices.local_rows({"train": records} if ev is None else {"train": records, "eval": ev})
    keep = rows < n  # padded lanes are dropped here
    sel = rows[keep]
    local = jax.tree.map(lambda a: a[keep], local)
    rec_l, ev_l = local["train"], local.get("eval")
    timing = {
        "process": jax.process_index(), "run_id": run_id, "trials": int(sel.size), "padded_trials": size, "devices": mesh.size,
        # programs compiled (or loaded from the persistent cache) for this group; later groups of
        # the same algorithm reuse them
        "compiled": {k: v for k, v in programs.compile_info.items() if k not in compiled_before},
        "run_s": t_run, "eval_s": t_eval, "wall_s": time.perf_counter() - t_begin,
        "evaluations_per_s": (n_chunks - start) * spec.chunk * int(sel.size) / t_run if t_run else None,
        "resumed_from_step": start * spec.chunk,
    }
    p = jax.process_index()
    runner.write_json(directory / f"timing-{p}.json", timing)
    runner.save_records(directory / f"shard-{p}.npz", trials.batch(sel), rec_l, ev_l, extra=trials.extra(sel))
    if progress is not None:
        progress.trials_done(int(sel.size))
    return timing


class SweepProgress:
    """One bar for the whole sweep (this process's trials): evaluations done of all, evals/s,
    trials finished and tqdm's ETA. Built on runner.Progress's bar."""

    def __init__(self, total_evals: int, total_trials: int, done_evals: int = 0, done_trials: int = 0,
                 enabled: bool = True, label: str = "sweep"):
        from hpcjax.train import runner

        self._p = runner.Progress(total_evals, 1, initial=done_evals, enabled=enabled, label=label)
        if self._p.bar is not None:
            self._p.bar.unit = "eval"  # one evaluation: one 2.2 s walk of one trial
            self._p.bar.refresh()
        self.total_trials, self.done = total_trials, done_trials

    def advance(self, evals: int, seconds: float):
        if self._p.bar is not None:
            self._p.bar.set_postfix({"evals/s": f"{evals / max(seconds, 1e-9):.0f}",
                                     "trials": f"{self.done}/{self.total_trials}"}, refresh=False)
            self._p.bar.update(evals)

    def trials_done(self, k: int):
        self.done += k
        if self._p.bar is not None:
            self._p.bar.set_postfix({"trials": f"{self.done}/{self.total_trials}"})

    def close(self):
        self._p.close()


def _saved_chunks(ckpt_dir: Path) -> int:
    """Chunks a group's newest checkpoint holds (a peek for the progress bar; restore verifies)."""
    if not ckpt_dir.is_dir():
        return 0
    return max([int(p.name) for p in ckpt_dir.iterdir() if p.name.isdigit()], default=0)


def _layout_done(out: Path, groups, processes: int) -> dict[str, bool]:
    return {g: all((out / "groups" / g / f"shard-{p}.npz").is_file() for p in range(processes)) for g, _, _ in groups}


def run(spec: Spec, out, *, resume: bool = False, progress: bool = True, devices_per_process: int | None = None) -> dict | None:
    """Run (or resume) a sweep into `out`; every process of a jax.distributed job calls this.
    Returns the summary on process 0 (None on the others, or if it was already finished)."""
    import jax

    from hpcjax import io
    from hpcjax.learn import registry
    from hpcjax.scale import devices, distributed
    from hpcjax.sim import model

    out = Path(out)
    pid, nproc = jax.process_index(), jax.process_count()
    want = spec.to_dict()
    groups = spec.groups()
    # --- every check before anything is written (all processes alike) ---
    if (out / "summary.json").exists():
        if resume:
            return None
        raise ValueError(f"{out} holds a finished sweep (summary.json); choose another --out")
    meta_path = out / "sweep.json"
    old = None
    if meta_path.exists():
        if not resume:
            raise ValueError(f"{out} holds a sweep (sweep.json): pass --resume to continue it, or choose another --out")
        try:
            old = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{meta_path}: malformed ({e})") from None
        diff = differing_keys(old.get("spec", {}), want)
        if diff:
            raise ValueError(f"{meta_path}: --resume with a different sweep ({', '.join(diff)}); use the original file")
    elif out.is_dir() and any(out.iterdir()) and not resume:
        raise ValueError(f"{out} exists and is not empty; choose another --out")
    mesh = devices.process_mesh(devices_per_process)
    layout = {"processes": nproc, "devices": mesh.size}
    if old is not None and old.get("layout") != layout:
        old_n = int(old.get("layout", {}).get("processes", nproc))
        if not all(_layout_done(out, groups, old_n).values()):
            raise ValueError(f"{meta_path}: --resume on another layout ({layout['processes']} process(es), "
                             f"{layout['devices']} device(s)) than the run began with ({old.get('layout')}); "
                             f"unfinished groups resume only on the same layout")
        layout = old["layout"]
    done = _layout_done(out, groups, int(layout["processes"]))
    distributed.barrier("hpcjax-sweep-checked")  # no process writes before all have checked
    if pid == 0 and old is None:
        io.atomic_write_json(meta_path, {"spec": want, "layout": layout, "groups": [g for g, _, _ in groups],
                                         "trials_per_group": len(spec.trials()), "provenance": provenance.record()})
    trials = spec.trials()
    n_local = _local_count(len(trials), mesh)
    todo = [g for g in groups if not done[g[0]]]
    per_trial = spec.steps + spec.eval_steps
    bar = None
    if todo:
        total = len(groups) * n_local * per_trial
        restored = sum(_saved_chunks(out / "groups" / g / "checkpoints") for g, _, _ in todo) if resume else 0
        bar = SweepProgress(total, len(groups) * n_local,
                            done_evals=((len(groups) - len(todo)) * per_trial + restored * spec.chunk) * n_local,
                            done_trials=(len(groups) - len(todo)) * n_local, enabled=progress and pid == 0,
                            label=f"sweep {spec.name}" + (f" (process 0 of {nproc})" if nproc > 1 else ""))
    walker = model.load() if todo else None
    programs: dict[tuple, _Programs] = {}
    t0 = time.perf_counter()
    run_id = f"{time.time():.6f}-{os.getpid()}"  # tells which invocation computed a group
    for gid, algo_name, task_name in todo:
        algo = registry.get(algo_name)
        pk = (spec.variant_of(gid), algo_name)
        if pk not in programs:
            programs[pk] = _Programs(spec.cfg_for(gid), algo, walker, spec.chunk, spec.eval_steps, mesh)
        run_group(spec, programs[pk], algo, task_name, trials, mesh, out / "groups" / gid, resume=resume,
                  progress=bar, run_id=run_id)
    if bar is not None:
        bar.close()
    distributed.barrier("hpcjax-sweep-merge")
    if pid != 0:
        return None
    return merge(out, spec, layout, compute_s=time.perf_counter() - t0 if todo else None)


def _local_count(n: int, mesh) -> int:
    """How many real (unpadded) trials this process's devices hold."""
    import jax

    size = -(-n // mesh.size) * mesh.size
    per = size // mesh.size
    mine = [i for i, d in enumerate(mesh.devices.flat) if d.process_index == jax.process_index()]
    return int(sum(max(0, min(n, (i + 1) * per) - i * per) for i in mine))


def _fmt_value(v) -> str:
    a = np.asarray(v)
    return repr(a.item()) if a.ndim == 0 else json.dumps(a.tolist())


def point_label(hp: dict) -> str:
    return ",".join(f"{k}={_fmt_value(v)}" for k, v in hp.items())


def merge(out, spec: Spec, layout: dict, compute_s: float | None = None) -> dict:
    """Shards -> records/<group>.npz, results.csv and summary.json (last); then the work folders
    go. Idempotent: a merge killed half-way is redone by the next --resume."""
    from hpcjax import io
    from hpcjax.report import metrics
    from hpcjax.train import runner, trial

    out = Path(out)
    nproc = int(layout["processes"])
    trials = spec.trials()
    points = spec.points()
    keys = list(spec.grid)
    fields = [f.name for f in dataclasses.fields(trial.Record)]
    table_rows = []
    summary = {"name": spec.name, "layout": layout, "trials_per_group": len(trials), "groups": {}}
    for gid, algo, task in spec.groups():
        gdir = out / "groups" / gid
        shards = [runner.load_records(gdir / f"shard-{p}.npz") for p in range(nproc)]
        rec = {k: np.concatenate([s[k] for s in shards]) for k in shards[0]}
        order = np.argsort(rec["trial"], kind="stable")
        rec = {k: v[order] for k, v in rec.items()}
        if not np.array_equal(rec["trial"], np.arange(len(trials))):
            raise ValueError(f"{gdir}: shards do not cover trials 0..{len(trials) - 1} exactly once")
        has_eval = "eval_valid" in rec
        mk = lambda prefix: trial.Record(**{f: rec[f"{prefix}_{f}"] for f in fields})
        runner.save_records(out / "records" / f"{gid}.npz", trials.batch(), mk("train"), mk("eval") if has_eval else None,
                            extra=trials.extra())
        timing = {}
        for p in range(nproc):
            tp = gdir / f"timing-{p}.json"
            if tp.is_file():
                timing[str(p)] = json.loads(tp.read_text())
        splits = ["train"] + (["eval"] if has_eval else [])
        per = {s: metrics.per_trial(rec, s) for s in splits}
        for t in range(len(trials)):
            base = [gid] + ([spec.variant_of(gid)] if spec.variants else []) + \
                [algo, task, t, int(trials.seeds[t]), trials.files[trials.impedance_set[t]], int(trials.rows[t])]
            base += [_fmt_value(trials.hparams[k][t]) for k in keys]
            for s in splits:
                for m in METRICS:
                    table_rows.append(base + [s, m, repr(float(per[s][m][t]))])
        pts = []
        for i, hp in enumerate(points):
            mask = rec["point"] == i
            sub = {k: v[mask] for k, v in rec.items()}
            entry = {"label": point_label(hp), "hparams": {k: np.asarray(v).tolist() for k, v in hp.items()},
                     "trials": [int(x) for x in np.flatnonzero(mask)]}
            for s in splits:
                entry[s] = metrics.summary(sub, s)
            pts.append(entry)
        summary["groups"][gid] = {"algo": algo, "task": task, "points": pts, "timing": timing,
                                  **({"variant": spec.variant_of(gid)} if spec.variants else {})}
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["group"] + (["variant"] if spec.variants else []) + ["algo", "task", "trial", "seed", "impedance_file", "row", *keys, "split", "metric", "value"])
    w.writerows(table_rows)
    io.atomic_write_text(out / "results.csv", buf.getvalue())
    if compute_s is not None:
        summary["compute_s"] = compute_s
    summary["provenance"] = provenance.record()
    runner.write_json(out / "summary.json", summary)
    shutil.rmtree(out / "groups", ignore_errors=True)  # checkpoints and shards: all merged now
    return summary


def read_results(path) -> list[dict]:
    """results.csv as a list of row dicts (value as float)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["value"] = float(r["value"])
    return rows


def report_runs(d) -> dict:
    """A finished sweep folder as `hpcjax report` runs: {label: (summary in train format, records)},
    one per group and hyper-parameter point."""
    from hpcjax.train import runner

    from hpcjax.io import read_summary

    d = Path(d)
    summ = read_summary(d, "sweep")
    if not isinstance(summ.get("groups"), dict):
        raise ValueError(f"{d / 'summary.json'}: not a sweep summary (no 'groups')")
    runs = {}
    for gid, g in summ["groups"].items():
        rec = runner.load_records(d / "records" / f"{gid}.npz")
        for i, p in enumerate(g["points"]):
            mask = rec["point"] == i
            label = f"{d.name}:{gid}" + (f" {p['label']}" if p["label"] else "")
            part = {k: p[k] for k in ("train", "eval") if k in p}
            runs[label] = ({g["algo"]: {**part, "task": g["task"]}}, {k: v[mask] for k, v in rec.items()})
    return runs
