"""What to run, checked: a `Spec` of groups (algorithm x task [x variant]), each a batch of
trials = hyper-parameter point x seed x initial impedance (outer to inner).

The three commands build a Spec here and nowhere else: `hpcjax train` from its flags
(`for_train`), `hpcjax reproduce` from a protocol file (`for_protocol`), `hpcjax sweep` from a
grid file (`for_sweep`). The builders are the only validator: every key, value and path is
checked before anything is written or compiled (the config at its fields, hpcjax.run.configs;
counts and memory, hpcjax.run.checks; seeds and impedance rows, hpcjax.run.trials), and a
ValueError names what is wrong.

Config files (JSON or TOML) hold nested overrides of TrialConfig over a learning protocol
(`learn` and `sim` sub-tables for the learner and the simulator); unknown keys are refused by
name. A grid key must be a traced field (a hyper-parameter that varies inside one vmap) that
every algorithm of the spec reads (`Algorithm.reads`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from pathlib import Path

import numpy as np

from hpcjax import data as data_files, fields
from hpcjax.fields import INT32_MAX, config_dict, flatten
from hpcjax.io import did_you_mean
from hpcjax.run.checks import (chunk_length, check_plan, check_records_memory, default_chunk, eval_steps_for,
                               integer, keep_walks_count, names)
from hpcjax.run.configs import OWN_KEYS, apply_hparams, check_key, grid_values, protocol_config, read_table
from hpcjax.run.trials import ImpedanceSet, Trials, impedance_set, impedance_sets, pick_rows, rows_text, seeds_from
from hpcjax.train.config import check_config, config_from_dict, defaults
from hpcjax.train.protocol import PROTOCOLS

# One vocabulary (train flags, protocol [trials], sweep files): seeds (a count, or a sweep's
# list) and seed0 (the first seed), impedances (a CSV) and rows, config (base config file or
# table, over protocol), steps, chunk, eval_steps; and --set KEY=VALUE over all of it.
SWEEP_KEYS = ("name", "algos", "tasks", "seeds", "seed0", "steps", "chunk", "checkpoint_every", "eval_steps",
              "keep_walks", "protocol", "config", "impedances", "rows", "grid", "variants")
PROTOCOL_SCHEMA = {
    "trials": {
        "impedances": (str, True), "rows": (str, False), "seeds": (int, True), "seed0": (int, False),
        "steps": (int, True), "chunk": (int, False), "eval_steps": (int, True), "eval_seeds": (int, False),
        "config": (str, False), "protocol": (str, False),
    },
    "benchmark": {"task": (str, True), "algorithms": (list, True), "reference": (str, False)},
    "reliability": {"algorithm": (str, True), "tasks": (list, True), "starts": (str, False)},
}
PROTOCOL_SECTIONS = ("trials", "benchmark")
# [reliability].starts: each task from its own screened set (the paper's procedure, issue 33) or
# every task from [trials].impedances (a level-tuned knee put on the task: the transfer study)
RELIABILITY_STARTS = ("task", "benchmark")


# ----------------------------------------------------------------------------- the spec


@dataclasses.dataclass(frozen=True)
class Group:
    """One (algorithm, task[, variant]) batch of trials: one row of the work list."""

    id: str
    algo: str
    task: str
    variant: str | None = None
    starts: int = 0  # layout "studies": the group's starting set, an index of Spec.impedances


@dataclasses.dataclass
class Spec:
    """What to run. `layout` says where results go (hpcjax.run.store): "run" (one group in
    `out` itself: `hpcjax train`), "studies" (each group in out/<group id>: `hpcjax reproduce`)
    or "sweep" (out/records/<group>.npz, results.csv). `task_input` says how the task enters
    the compiled program: "traced" (the default: the task is an argument, so the groups of one
    algorithm share a program, and `hpcjax train`, a sweep and a reproduction of the same
    algorithm, config and shapes compile one program, the second command served from the
    persistent cache) or "constant" (the task compiled in: one program per group)."""

    name: str
    layout: str
    groups: list  # [Group]
    seeds: list
    impedances: list  # [ImpedanceSet]
    steps: int
    chunk: int
    checkpoint_every: int
    eval_steps: int
    cfg: object  # TrialConfig (steps set); a group's variant may replace it
    grid: dict = dataclasses.field(default_factory=dict)  # key -> (n_values, *shape) array, file order
    variants: dict = dataclasses.field(default_factory=dict)  # name -> TrialConfig
    task_input: str = "traced"
    paper: dict | None = None  # reproduce: benchmark, reliability, eval_seeds, ... (hpcjax.report)
    fingerprint: dict | None = None  # what a resume must match; None: to_dict()
    # the kept-impedance check after training (trial.make_keep_check): walks at the impedance the
    # trial keeps, with sensor noise (0: none; it runs with the evaluation pass, in its program)
    keep_walks: int = 0

    @property
    def algos(self) -> list[str]:
        return list(dict.fromkeys(g.algo for g in self.groups))

    @property
    def tasks(self) -> list[str]:
        return list(dict.fromkeys(g.task for g in self.groups))

    def cfg_for(self, group: Group):
        """The TrialConfig of a group, task set."""
        from hpcjax.sim import tasks

        base = self.cfg if group.variant is None else self.variants[group.variant]
        return base.replace(task=tasks.get(group.task))

    def group(self, gid: str) -> Group:
        return next(g for g in self.groups if g.id == gid)

    def points(self) -> list[dict]:
        """The hyper-parameter points (the product of the grid's axes, last key fastest)."""
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*(list(self.grid[k]) for k in keys))]

    def trials(self, group: Group | None = None) -> "Trials":
        """The trials of a group: in layout "studies" those of its own starting set
        (Group.starts), in the others every set's."""
        pts = self.points()
        sets = [group.starts] if group is not None and self.layout == "studies" else range(len(self.impedances))
        rows = [(s, r) for s in sets for r in range(len(self.impedances[s].rows))]
        idx = [(p, seed, s, r) for p in range(len(pts)) for seed in self.seeds for s, r in rows]
        return Trials(
            point=np.array([i[0] for i in idx], dtype=np.int64),
            seeds=np.array([i[1] for i in idx], dtype=np.int64),
            impedance_set=np.array([i[2] for i in idx], dtype=np.int64),
            rows=np.array([self.impedances[s].rows[r] for _, _, s, r in idx], dtype=np.int64),
            inits=np.stack([self.impedances[s].table[r] for _, _, s, r in idx]).astype(np.float64),
            hparams={k: np.stack([np.asarray(pts[p][k]) for p, _, _, _ in idx]) for k in self.grid},
            files=[str(imp.file) for imp in self.impedances],
        )

    def group_meta(self, group: Group) -> dict:
        """What a run folder's config.json records of one group; a resume must match it."""
        imp = self.impedances[group.starts]
        return json.loads(json.dumps({
            "algo": group.algo, "task": group.task, "seeds": sorted(self.seeds), "impedances": imp.name or str(imp.file),
            "rows": [int(r) for r in imp.rows], "steps": self.steps, "chunk_steps": self.chunk,
            "eval_steps": self.eval_steps, "config": config_dict(self.cfg_for(group)),
            **human_meta(self.cfg_for(group)), **({"keep_walks": self.keep_walks} if self.keep_walks else {}),
        }))

    def to_dict(self) -> dict:
        """JSON view of the whole spec that a resume must match (the base config fully resolved)."""
        if self.fingerprint is not None:
            return self.fingerprint
        return json.loads(json.dumps({
            "name": self.name, "algos": self.algos, "tasks": self.tasks, "seeds": self.seeds,
            "steps": self.steps, "chunk": self.chunk, "checkpoint_every": self.checkpoint_every,
            "eval_steps": self.eval_steps, **({"keep_walks": self.keep_walks} if self.keep_walks else {}),
            "impedances": [{"file": str(i.file), "rows": [int(r) for r in i.rows]} for i in self.impedances],
            "grid": {k: v.tolist() for k, v in self.grid.items()},
            "config": config_dict(self.cfg), **human_meta(self.cfg),
            **({"variants": {k: config_dict(c) for k, c in self.variants.items()}} if self.variants else {}),
        }))


def human_meta(cfg) -> dict:
    """What config.json records of the physical human beyond its config keys: the model and
    the sha256 of its weights file (nothing under "none", so earlier folders still resume)."""
    from hpcjax.env import human

    if cfg.human not in human.NETWORK_MODELS:
        return {} if cfg.human == "none" else {"human": {"model": cfg.human}}
    path = cfg.human_weights or str(human.WEIGHTS_PATH)
    return {"human": {"model": cfg.human, "weights": path, "weights_sha256": human.weights_sha256(path)}}


# ----------------------------------------------------------------------------- builders


def state_bytes(cfgs, algos) -> int:
    """Bytes of one trial's state (hpcjax.train.trial.TrialState: the learner's networks, buffers
    or population, the histories, the gait), the most over configs x algorithms, from the shapes
    of its init (jax.eval_shape: nothing computed or compiled)."""
    import jax

    from hpcjax.learn import registry
    from hpcjax.sim import tasks
    from hpcjax.train import trial

    most = 0
    for cfg in cfgs:
        cfg = cfg.replace(task=tasks.get("level"))  # the task changes no shape
        for a in algos:
            algo = registry.get(a)
            shapes = jax.eval_shape(lambda k, i: trial.init(cfg, algo, k, i), jax.random.PRNGKey(0),
                                    jax.ShapeDtypeStruct((12,), np.float64))
            most = max(most, sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree.leaves(shapes)))
    return most



def for_train(*, algo: str, task: str, impedances, rows=None, seeds: int = 4, seed0: int = 0, steps: int | None = None,
              chunk: int | None = None, checkpoint_every: int = 1, eval_steps: int | None = None,
              protocol: str = "authors", config=None, overrides=None, keep_walks: int = 0) -> Spec:
    """`hpcjax train`: one algorithm on one task, seeds x the rows of one impedance file.
    steps None: TrialConfig's. chunk None: the largest divisor of steps up to DEFAULT_CHUNK; a
    chunk given must divide steps.
    eval_steps None: checks.eval_steps_for's default (at most DEFAULT_EVAL_STEPS, at most steps)."""
    from hpcjax import io
    from hpcjax.learn import registry
    from hpcjax.sim import tasks

    registry.get(algo)
    tasks.get(task)
    seeds = integer(seeds, "--seeds")
    seed0 = integer(seed0, "--seed0", minimum=0, maximum=2**32 - 1)
    if seed0 + seeds > 2**32:
        raise ValueError(f"--seed0 {seed0} --seeds {seeds}: seeds must lie in 0 .. 2**32 - 1")
    steps = integer(defaults()["steps"] if steps is None else steps, "--steps")
    chunk = default_chunk(steps) if chunk is None else chunk_length(chunk, steps, "--chunk", "--steps")
    checkpoint_every = integer(checkpoint_every, "--checkpoint-every")
    eval_steps = eval_steps_for(eval_steps, steps, "--eval-steps")
    keep_walks = keep_walks_count(keep_walks, eval_steps, "--keep-walks", "--eval-steps")
    table = io.read_impedance_csv(Path(impedances))
    try:
        picked = pick_rows(rows, len(table))
    except ValueError as e:
        raise ValueError(f"--rows: {e} ({impedances})") from None
    sizes = f"--seeds {seeds} x --rows ({len(picked)})"
    check_plan(1, seeds * len(picked), sizes)
    check_records_memory(seeds * len(picked), steps, eval_steps, f"{sizes} x (--steps {steps} + --eval-steps {eval_steps})")
    imp = ImpedanceSet(file=Path(impedances), rows=picked, table=table[picked], name=str(impedances))
    if protocol not in PROTOCOLS:
        raise ValueError(f"--protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    cfg = protocol_config(protocol, config, Path("."), "--config", overrides).replace(steps=steps)
    check_records_memory(seeds * len(picked), steps, eval_steps, f"{sizes} x (--steps {steps} + --eval-steps "
                         f"{eval_steps}), --algo {algo}", state_bytes=state_bytes([cfg], [algo]))
    return Spec(name=f"{algo}-{task}", layout="run", groups=[Group(f"{algo}-{task}", algo, task)],
                seeds=list(range(seed0, seed0 + seeds)), impedances=[imp], steps=steps,
                chunk=chunk, checkpoint_every=checkpoint_every, eval_steps=eval_steps, cfg=cfg, keep_walks=keep_walks)


def for_sweep(data, base_dir: Path = Path("."), name: str = "sweep", overrides=None) -> Spec:
    """A sweep file's table (or its path): groups = [variant x] algorithm x task, all sharing one
    trial layout; nothing is compiled."""
    from hpcjax.learn import registry
    from hpcjax.sim import tasks as tasks_mod

    if isinstance(data, (str, Path)):
        path = Path(data)
        return for_sweep(read_table(path, "sweep file"), path.resolve().parent, path.stem, overrides)
    if not isinstance(data, dict):
        raise ValueError("sweep: the spec must be a table of keys")
    unknown = [k for k in data if k not in SWEEP_KEYS]
    if unknown:
        raise ValueError(f"sweep: unknown key {unknown[0]!r}{did_you_mean(unknown[0], SWEEP_KEYS)}; "
                         f"valid: {', '.join(SWEEP_KEYS)}")
    algos = names(data.get("algos"), "sweep: 'algos'", registry.get)
    tasks = names(data.get("tasks"), "sweep: 'tasks'", tasks_mod.get)
    seeds = seeds_from(data.get("seeds"), seed0=data.get("seed0"))
    if "steps" not in data:
        raise ValueError("sweep: 'steps' is required")
    steps = integer(data["steps"], "sweep: 'steps'")
    chunk = integer(data.get("chunk", default_chunk(steps)), "sweep: 'chunk'")
    if steps % chunk:
        raise ValueError(f"sweep: 'chunk' ({chunk}) must divide 'steps' ({steps})")
    every = integer(data.get("checkpoint_every", 1), "sweep: 'checkpoint_every'")
    eval_steps = eval_steps_for(data.get("eval_steps"), steps, "sweep: 'eval_steps'")
    keep_walks = keep_walks_count(data.get("keep_walks", 0), eval_steps, "sweep: 'keep_walks'", "'eval_steps'")
    imps = data.get("impedances")
    if isinstance(imps, str):  # impedances = "file.csv" with rows = "A:B": train's and reproduce's words
        imps = {"file": imps, **({"rows": data["rows"]} if "rows" in data else {})}
    elif "rows" in data:
        raise ValueError("sweep: 'rows' goes with impedances = \"file.csv\"; in [[impedances]] tables give "
                         "each set its own rows")
    impedances = impedance_sets(imps, base_dir)
    try:
        cfg = protocol_config(data.get("protocol", "authors"), data.get("config"), base_dir, "sweep: config", overrides)
    except ValueError as e:
        raise ValueError(str(e) if str(e).startswith(("sweep", "/")) else f"sweep: {e}") from None
    cfg = cfg.replace(steps=steps)
    variants = _variants(data.get("variants"), cfg)
    grid_in = data.get("grid", {})
    if not isinstance(grid_in, dict):
        raise ValueError("sweep: 'grid' must be a table of key = [values]")
    grid = {k: grid_values(k, check_key(cfg, k, algos), v) for k, v in flatten(grid_in).items()}
    setters = {k: "grid" for k in grid}  # a --set key that the grid or a variant also sets: theirs would win
    for n, over in (data.get("variants") or {}).items():
        setters.update({k: f"variants.{n}" for k in flatten(over)} if isinstance(over, dict) else {})
    for o in overrides or {}:
        for k, where in setters.items():
            if o == k or k.startswith(f"{o}.") or o.startswith(f"{k}."):
                raise ValueError(f"--set {o}: the sweep's {where} sets {k} too, so --set would be ignored; "
                                 f"change it in the sweep file")
    n_points = math.prod(len(v) for v in grid.values())
    n_rows = sum(len(i.rows) for i in impedances)
    sizes = f"sweep: {n_points} grid point(s) x {len(seeds)} seed(s) x {n_rows} impedance row(s)"
    check_plan(n_points, n_points * len(seeds) * n_rows, sizes)  # before each point is checked
    if grid:  # each point within its config's relations (conv_min <= conv_window, ...)
        keys = list(grid)
        for vals in itertools.product(*(list(grid[k]) for k in keys)):
            hp = dict(zip(keys, vals))
            for vname, c in [(None, cfg), *variants.items()]:
                check_config(apply_hparams(c, hp), f"sweep: grid point {{{', '.join(f'{k} = {fields.show(v)}' for k, v in hp.items())}}}"
                             + (f" of variant {vname}" if vname else ""))
    nm = data.get("name", name)
    if not isinstance(nm, str) or not nm:
        raise ValueError("sweep: 'name' must be a non-empty string")
    check_records_memory(n_points * len(seeds) * n_rows, steps, eval_steps,
                         f"{sizes} x ('steps' {steps} + 'eval_steps' {eval_steps})",
                         state_bytes=state_bytes([cfg, *variants.values()], algos))
    if variants:
        groups = [Group(f"{v}-{a}-{t}", a, t, v) for v in variants for a in algos for t in tasks]
    else:
        groups = [Group(f"{a}-{t}", a, t) for a in algos for t in tasks]
    return Spec(name=nm, layout="sweep", groups=groups, seeds=seeds, impedances=impedances, steps=steps, chunk=chunk,
                checkpoint_every=every, eval_steps=eval_steps, cfg=cfg, grid=grid, variants=variants,
                task_input="traced", keep_walks=keep_walks)


def _variants(v, cfg) -> dict:
    """[variants] NAME = {dotted key = value, ...}: each a config over the base (static switches
    too: every variant compiles its own programs). Names must be distinct group-id prefixes."""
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
        for k in OWN_KEYS:
            if k in flat:
                raise ValueError(f"sweep: variants.{name}.{k}: set by the sweep's own {'tasks' if k == 'task' else k} key")
        out[name] = config_from_dict(fields.nested(flat), cfg, f"sweep: variants.{name}")
    return out


def _check_section(data, where: str, path) -> dict:
    """Keys of one protocol section against PROTOCOL_SCHEMA: unknown, missing and mistyped keys
    refused by name."""
    schema = PROTOCOL_SCHEMA[where]
    if not isinstance(data, dict):
        raise ValueError(f"{path}: [{where}] must be a table")
    unknown = sorted(set(data) - set(schema))
    if unknown:
        hint = "".join(did_you_mean(k, schema) for k in unknown)
        raise ValueError(f"{path}: unknown key(s) {', '.join(f'[{where}].{k}' for k in unknown)}{hint}; "
                         f"valid: {', '.join(sorted(schema))}")
    for k, (typ, required) in schema.items():
        if k not in data:
            if required:
                raise ValueError(f"{path}: missing [{where}].{k}")
            continue
        v = data[k]
        if typ is int and (isinstance(v, bool) or not isinstance(v, int)):
            raise ValueError(f"{path}: [{where}].{k} must be an integer, got {v!r}")
        if typ is str and not isinstance(v, str):
            raise ValueError(f"{path}: [{where}].{k} must be a string, got {v!r}")
        if typ is list and (not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v)):
            raise ValueError(f"{path}: [{where}].{k} must be a non-empty list of names, got {v!r}")
        if typ is list and len(set(v)) != len(v):
            raise ValueError(f"{path}: [{where}].{k} names an entry twice: {v!r}")
    return data


def for_protocol(path, overrides=None) -> Spec:
    """`hpcjax reproduce`: the benchmark (algorithms on one task) and the reliability study (one
    algorithm on further tasks) of a protocol file, each (algorithm, task) a study in its own
    folder. Relative paths are relative to the protocol file's folder."""
    from hpcjax.learn import registry
    from hpcjax.sim import tasks

    path = Path(path)
    data = read_table(path, "protocol file")
    unknown = sorted(set(data) - set(PROTOCOL_SCHEMA))
    if unknown:
        hint = "".join(did_you_mean(k, PROTOCOL_SCHEMA) for k in unknown)
        raise ValueError(f"{path}: unknown section(s) {', '.join(unknown)}{hint}; valid: {', '.join(PROTOCOL_SCHEMA)}")
    for s in PROTOCOL_SECTIONS:
        if s not in data:
            raise ValueError(f"{path}: missing section [{s}]")
    tr = _check_section(data["trials"], "trials", path)
    bench = _check_section(data["benchmark"], "benchmark", path)
    rel = _check_section(data["reliability"], "reliability", path) if "reliability" in data else None
    for k in ("seeds", "steps", "eval_steps"):
        integer(tr[k], f"{path}: [trials].{k}")
    for k in ("chunk", "seed0", "eval_seeds"):
        if k in tr:
            integer(tr[k], f"{path}: [trials].{k}", minimum=0, maximum=2**32 - 1 if k == "seed0" else INT32_MAX)
    if tr.get("seed0", 0) + tr["seeds"] > 2**32:
        raise ValueError(f"{path}: [trials].seed0 + seeds: seeds must lie in 0 .. 2**32 - 1")
    eval_seeds = tr.get("eval_seeds", tr["seeds"])
    if not 1 <= eval_seeds <= tr["seeds"]:
        raise ValueError(f"{path}: [trials].eval_seeds must be within 1..seeds ({tr['seeds']}), got {eval_seeds}")
    if tr.get("chunk", 1) < 1 or tr.get("seed0", 0) < 0:
        raise ValueError(f"{path}: [trials].chunk must be >= 1 and seed0 >= 0")

    algos = [registry.get(a).name for a in bench["algorithms"]]
    reference = bench.get("reference", algos[0])
    if reference not in algos:
        raise ValueError(f"{path}: [benchmark].reference {reference!r} is not among [benchmark].algorithms {algos}")
    tasks.get(bench["task"])
    groups = [Group(f"{bench['task']}_{a}", a, bench["task"]) for a in algos]
    starts = rel.get("starts", "benchmark") if rel is not None else "benchmark"  # absent: as before issue 33
    if starts not in RELIABILITY_STARTS:
        raise ValueError(f"{path}: [reliability].starts {starts!r}: choose one of {', '.join(RELIABILITY_STARTS)} "
                         f"(task: each task's own screened set, data/starts/<task>_pm10.csv; benchmark: "
                         f"[trials].impedances, a level-tuned start on every task)")
    if rel is not None:
        registry.get(rel["algorithm"])
        for t in rel["tasks"]:
            tasks.get(t)
            if t == bench["task"] and rel["algorithm"] in algos:
                continue  # the benchmark already has this study
            own = starts == "task" and t != bench["task"]
            groups.append(Group(f"{t}_{rel['algorithm']}", rel["algorithm"], t, starts=1 + rel["tasks"].index(t) if own else 0))

    base = path.parent
    imp_path = (base / tr["impedances"]).resolve()
    if not imp_path.is_file():
        raise ValueError(
            f"impedance file not found: {imp_path} (named by [trials].impedances = {tr['impedances']!r} in {path}, "
            f"relative to that file's folder). The paper's ±10 % set is data/reference/initial_impedances_pm10.csv "
            f"in the repository (experiments/reproduce.toml names it); `hpcjax reproduce --quick` runs the project's own "
            f"small protocol.")
    imp = impedance_set(imp_path, tr.get("rows"), name=tr["impedances"])
    sets = [imp]
    if starts == "task" and rel is not None:  # one set per reliability task (an unused one for the benchmark's)
        for t in rel["tasks"]:
            try:
                f = data_files.task_starts(t)
            except ValueError as e:
                raise ValueError(f"{path}: [reliability].starts = 'task': {e}") from None
            sets.append(impedance_set(f, tr.get("rows"), name=f"data/starts/{f.name}"))
    sizes = f"{path}: [trials].seeds {tr['seeds']} x rows ({len(imp.rows)})"
    check_plan(1, tr["seeds"] * len(imp.rows), sizes)
    memory = lambda **kw: check_records_memory(tr["seeds"] * len(imp.rows), tr["steps"], tr["eval_steps"],
                                               f"{sizes} x (steps {tr['steps']} + eval_steps {tr['eval_steps']})", **kw)
    memory()
    cfg = protocol_config(tr.get("protocol", "authors"), tr.get("config"), base, "[trials].config", overrides)
    memory(state_bytes=state_bytes([cfg], sorted({g.algo for g in groups})))
    if cfg.score == "authors" and tr["eval_steps"] < 10:
        raise ValueError(f"{path}: the protocol reads success from the evaluation pass (score = 'authors'); "
                         f"[trials].eval_steps must be >= 10, got {tr['eval_steps']}")
    seeds = list(range(tr.get("seed0", 0), tr.get("seed0", 0) + tr["seeds"]))
    chunk = (chunk_length(tr["chunk"], tr["steps"], f"{path}: [trials].chunk", "[trials].steps") if "chunk" in tr
             else default_chunk(tr["steps"]))
    cfg = cfg.replace(steps=tr["steps"])
    benchmark = {"task": bench["task"], "algorithms": algos, "reference": reference}
    reliability = None if rel is None else {"algorithm": rel["algorithm"], "tasks": rel["tasks"], "starts": starts}
    fingerprint = json.loads(json.dumps({
        "trials": {
            "impedances": tr["impedances"],
            "impedances_sha256": hashlib.sha256(np.ascontiguousarray(imp.table).tobytes()).hexdigest(),
            **({"starts": {s.name: hashlib.sha256(np.ascontiguousarray(s.table).tobytes()).hexdigest()
                           for s in sets[1:]}} if len(sets) > 1 else {}),
            "rows": imp.rows, "seeds": seeds, "steps": tr["steps"], "chunk_steps": chunk,
            "eval_steps": tr["eval_steps"], "eval_seeds": eval_seeds,
        },
        "training": config_dict(cfg),
        "benchmark": benchmark,
        "reliability": reliability,
        "studies": [g.id for g in groups],
    }))
    paper = {"path": path, "benchmark": benchmark, "reliability": reliability, "eval_seeds": eval_seeds,
             "impedances_name": Path(tr["impedances"]).name, "rows_text": rows_text(imp.rows)}
    # the task traced: the reliability studies (cmarl on ramp and fast) run the level study's
    # compiled programs, a third of the cold compile time of the full reproduction
    return Spec(name=path.stem, layout="studies", groups=groups, seeds=seeds, impedances=sets, steps=tr["steps"],
                chunk=chunk, checkpoint_every=1, eval_steps=tr["eval_steps"], cfg=cfg, paper=paper,
                fingerprint=fingerprint, task_input="traced")
