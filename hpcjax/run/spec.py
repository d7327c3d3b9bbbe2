"""What to run, checked: a `Spec` of groups (algorithm x task [x variant]), each a batch of
trials = hyper-parameter point x seed x initial impedance (outer to inner).

The three commands build a Spec here and nowhere else: `hpcjax train` from its flags
(`for_train`), `hpcjax reproduce` from a protocol file (`for_protocol`), `hpcjax sweep` from a
grid file (`for_sweep`). This module is the only validator: every key, value and path is
checked before anything is written or compiled, and a ValueError names what is wrong.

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
import tomllib
from pathlib import Path

import numpy as np

from hpcjax.io import did_you_mean, flatten

DEFAULT_EVAL_STEPS = 50
DEFAULT_CHUNK = 25
# One vocabulary (train flags, protocol [trials], sweep files): seeds (a count, or a sweep's
# list) and seed0 (the first seed), impedances (a CSV) and rows, config (base config file or
# table, over protocol), steps, chunk, eval_steps; and --set KEY=VALUE over all of it.
SWEEP_KEYS = ("name", "algos", "tasks", "seeds", "seed0", "steps", "chunk", "checkpoint_every", "eval_steps",
              "keep_walks", "protocol", "config", "impedances", "rows", "grid", "variants")
IMPEDANCE_KEYS = ("file", "rows")
PROTOCOL_SCHEMA = {
    "trials": {
        "impedances": (str, True), "rows": (str, False), "seeds": (int, True), "seed0": (int, False),
        "steps": (int, True), "chunk": (int, False), "eval_steps": (int, True), "eval_seeds": (int, False),
        "config": (str, False), "protocol": (str, False),
    },
    "benchmark": {"task": (str, True), "algorithms": (list, True), "reference": (str, False)},
    "reliability": {"algorithm": (str, True), "tasks": (list, True)},
}
PROTOCOL_SECTIONS = ("trials", "benchmark")


# ----------------------------------------------------------------------------- the spec


@dataclasses.dataclass
class ImpedanceSet:
    file: Path
    rows: list
    table: np.ndarray  # (len(rows), 12), the selected rows
    name: str = ""  # the file as the user named it (train and reproduce record this)


@dataclasses.dataclass(frozen=True)
class Group:
    """One (algorithm, task[, variant]) batch of trials: one row of the work list."""

    id: str
    algo: str
    task: str
    variant: str | None = None


@dataclasses.dataclass
class Spec:
    """What to run. `layout` says where results go (hpcjax.run.store): "run" (one group in
    `out` itself: `hpcjax train`), "studies" (each group in out/<group id>: `hpcjax reproduce`)
    or "sweep" (out/records/<group>.npz, results.csv). `task_input` says how the task enters
    the compiled program: "constant" (one program per group) or "traced" (the groups of one
    algorithm share a program and the task is an argument: a sweep, a reproduction)."""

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
    task_input: str = "constant"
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

    def trials(self) -> "Trials":
        pts = self.points()
        rows = [(s, r) for s, imp in enumerate(self.impedances) for r in range(len(imp.rows))]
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
        from hpcjax.run.store import config_dict

        imp = self.impedances[0]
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
        from hpcjax.run.store import config_dict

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
    if cfg.human == "none":
        return {}
    from hpcjax.env import human

    path = cfg.human_weights or str(human.WEIGHTS_PATH)
    return {"human": {"model": cfg.human, "weights": path, "weights_sha256": human.weights_sha256(path)}}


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

    def keys(self):
        """The trials' PRNG keys, PRNGKey(seed) each."""
        import jax
        import jax.numpy as jnp

        return jax.vmap(jax.random.PRNGKey)(jnp.asarray(self.seeds))

    def select(self, sel) -> "Trials":
        return Trials(point=self.point[sel], seeds=self.seeds[sel], impedance_set=self.impedance_set[sel],
                      rows=self.rows[sel], inits=self.inits[sel], hparams={k: v[sel] for k, v in self.hparams.items()},
                      files=self.files)

    def extra(self, sel=slice(None)) -> dict:
        """What a sweep's records file holds beyond the trial layout (store.save_records)."""
        idx = np.arange(len(self))[sel]
        out = {"trial": idx, "point": self.point[sel], "impedance_set": self.impedance_set[sel],
               "impedance_file": np.array(self.files, dtype=str)[self.impedance_set[sel]]}
        out.update({f"hp_{k}": v[sel] for k, v in self.hparams.items()})
        return out


def batch(seeds, inits, rows=None) -> Trials:
    """Trials of seeds x initial impedances (seed-major) with no grid: the Python API's batch."""
    seeds = np.asarray(list(seeds), dtype=np.int64)
    inits = np.asarray(inits, dtype=np.float64)
    rows = np.arange(len(inits)) if rows is None else np.asarray(rows, dtype=np.int64)
    s, r = np.meshgrid(seeds, np.arange(len(inits)), indexing="ij")
    n = s.size
    return Trials(point=np.zeros(n, np.int64), seeds=s.ravel(), impedance_set=np.zeros(n, np.int64),
                  rows=rows[r.ravel()], inits=inits[r.ravel()], hparams={}, files=[""])


# ----------------------------------------------------------------------------- ranges


@dataclasses.dataclass(frozen=True)
class Range:
    """What every entry of a numeric value must be: within [lo, hi] (an open end excludes its
    bound); `integer` for the int fields. Values are finite in any case."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def ok(self, a) -> bool:
        a = np.asarray(a, dtype=np.float64)
        lo = a > self.lo if self.lo_open else a >= self.lo
        hi = a < self.hi if self.hi_open else a <= self.hi
        return bool(np.all(np.isfinite(a) & lo & hi & ((a == np.floor(a)) if self.integer else True)))

    def text(self) -> str:
        kind = "an integer " if self.integer else ""
        num = lambda x: str(int(x)) if self.integer else f"{x:g}"  # a count's bound in full: 2147483647
        if self.lo == -math.inf and self.hi == math.inf:
            return kind.strip() or "finite"
        if self.hi == math.inf:
            return f"{kind}{'>' if self.lo_open else '>='} {num(self.lo)}"
        if self.lo == -math.inf:
            return f"{kind}{'<' if self.hi_open else '<='} {num(self.hi)}"
        return f"{kind}in {'(' if self.lo_open else '['}{num(self.lo)}, {num(self.hi)}{')' if self.hi_open else ']'}"


@dataclasses.dataclass(frozen=True)
class Choice:
    """A string field: one of `values` (None: a rule switch, checked by trial.check_rules)."""

    values: tuple | None = None


# Upper bounds: every count, size, duration and tolerance has one, from what the compiled
# program and the machine can hold, so that a typo (1e20) is refused by name instead of
# failing inside JAX, wrapping in int32 or filling the memory.
INT32_MAX = 2**31 - 1  # a count the compiled program holds or compares as int32 (the step counter)
MAX_TICKS = 10**6  # 1 ms ticks of one walk (sim.duration / sim.tick): its trace is held per trial
MAX_SUBSTEPS = 100  # physics steps per tick are unrolled into the compiled tick (100: a 10 us step)
MAX_EPOCHS = 10**6  # dHDP's gradient steps per phase and learning step (an int32 while-loop counter)
MAX_HIDDEN = 1024  # hidden units of a network (the weights are per trial, in every checkpoint)
MAX_WINDOW = 10**6  # conv_window: the (conv_window, 4) band history is per trial, in every checkpoint
MAX_TOL = 1e6  # a stopping threshold on a loss (defaults 1e-3, 1e-2): larger is a typo
MAX_DURATION = 600.0  # s: one evaluation's walk (the paper's is 2.2 s)
MAX_LENGTH = 10.0  # m: a step length, a height, a normalising length (the walker's legs are ~1 m)

FINITE = Range()
GE0 = Range(0.0)  # a weight, a bound, a noise level
GT0 = Range(0.0, lo_open=True)  # a scale
UNIT = Range(0.0, 1.0)  # a mixing fraction
COUNT = Range(1, INT32_MAX, integer=True)  # a number of steps (compared with the int32 step counter)
FLAG = Choice((False, True))
RULE = Choice()


def count(hi) -> Range:
    """An integer in [1, hi]."""
    return Range(1, hi, integer=True)


def upto(hi, lo_open: bool = True) -> Range:
    """A duration, length or tolerance: in (0, hi] (lo_open False: [0, hi])."""
    return Range(0.0, hi, lo_open=lo_open)

# Every leaf of TrialConfig by dotted key (tests/test_bad_input.py checks the table covers them
# all): applied to every config a command builds (the protocol's preset, a config file or
# --config, a sweep's config, variants and grid values) before anything is written or compiled.
RANGES = {
    # the simulator (hpcjax.env.rollout.SimConfig)
    "sim.duration": upto(MAX_DURATION), "sim.tick": upto(1.0), "sim.substeps": count(MAX_SUBSTEPS),
    "sim.backend": Choice(("analytic", "mjx")), "sim.integrator": Choice(("trapezoid", "euler")),
    "sim.feature_rate": upto(1e5),  # Hz: the gait's samples are duration x rate per walk
    "sim.rules.stf_angle": FINITE, "sim.rules.swf_angle": FINITE, "sim.rules.rate": FINITE, "sim.rules.load": GE0,
    "sim.bounds.success_peak_deg": upto(180.0), "sim.bounds.success_duration": upto(1.0),
    "sim.bounds.fail_peak_deg": upto(180.0), "sim.bounds.fail_duration": upto(1.0),  # degrees; fractions of a cycle
    "sim.ref_step": upto(MAX_LENGTH), "sim.human_gain": FINITE, "sim.human_hips": Choice(("prosthetic", "both")),
    "sim.fall_height": upto(MAX_LENGTH, lo_open=False), "sim.sensor_noise_deg": upto(180.0, lo_open=False),
    # the learners (hpcjax.learn.config.LearnConfig)
    "learn.lr_critic": GE0, "learn.lr_robot": GE0, "learn.lr_human": GE0,
    "learn.gamma": Range(0.0, 1.0, lo_open=True, hi_open=True),
    "learn.R_x": GE0, "learn.R_u": GE0, "learn.R_v": GE0, "learn.mu": GE0, "learn.human_bound": GE0,
    "learn.lam_ref": upto(MAX_LENGTH), "learn.action_bounds": GE0, "learn.critic_tol": upto(MAX_TOL, lo_open=False),
    "learn.actor_tol": upto(MAX_TOL, lo_open=False),
    "learn.actuator_noise": GE0, "learn.human_noise": GE0, "learn.max_epochs": count(MAX_EPOCHS),
    "learn.n_hidden": count(MAX_HIDDEN),
    "learn.critic_bias": FLAG, "learn.cost_form": RULE, "learn.activation": RULE, "learn.gradients": RULE,
    "learn.actor_rule": RULE, "learn.actor_state": RULE, "learn.critic_action": RULE,
    "learn.cost_mix": UNIT, "learn.value_scale": GT0, "learn.target_tau": UNIT, "learn.critic_hidden": count(MAX_HIDDEN),
    "learn.maddpg_lr_critic": GE0, "learn.maddpg_lr_robot": GE0, "learn.maddpg_lr_human": GE0,
    # replay rows (4, buffer, ~40) and minibatch draws (4, steps, batch) are per trial
    "learn.maddpg_buffer": count(2**20), "learn.maddpg_batch": count(2**16), "learn.maddpg_steps": count(1000),
    "learn.coma_lr_critic": GE0, "learn.coma_lr_robot": GE0, "learn.coma_lr_human": GE0, "learn.coma_sigma": GT0,
    # counterfactual draws (4, steps, samples, 16) are per trial and update
    # (COMA's baseline compares at least two counterfactual actions: learn/coma.py's minimum)
    "learn.coma_samples": Range(2, 1024, integer=True), "learn.coma_steps": count(100),
    # the tuners: a generation's (lambda, 12) candidates are per trial, in every checkpoint
    "learn.cmaes_sigma": upto(100.0), "learn.cmaes_population": Range(2, 10**4, integer=True),
    "learn.random_radius": upto(100.0), "learn.coord_step": upto(100.0), "learn.coord_shrink": Range(0.0, 1.0, lo_open=True, hi_open=True),
    # the task (set by the command's task names, never by a config file)
    "task.time_scale": GT0, "task.slope": Range(-math.pi / 2, math.pi / 2, lo_open=True, hi_open=True),
    "task.slope_start": UNIT,  # 1: the start rotated into the slope, 0: the level start on the incline
    "task.start_rotate": UNIT, "task.hip_frame": UNIT, "task.cycle_window": UNIT,
    "task.hip_flexion": Range(-math.pi / 2, math.pi / 2, lo_open=True, hi_open=True), "task.hip_gain": upto(2.0),
    # 12 impedance values: K, B >= 0 and theta_e within a turn are checked where they are read
    # (models/ramp_intact*.json, hpcjax.sim.tasks); a stiffness or damping above 1000 is a typo
    "task.intact": Range(-math.pi, 1000.0),
    # the trial (hpcjax.train.trial.TrialConfig)
    "steps": COUNT, "protocol": Choice(("authors", "engine-v1")), "human_model": RULE, "state_form": RULE,
    "state_scale": GT0, "in_band_rule": RULE, "in_band_scale": GE0, "step_band": upto(MAX_LENGTH, lo_open=False),
    "update_on_failure": FLAG,
    "score": RULE, "conv_window": count(MAX_WINDOW), "conv_min": count(MAX_WINDOW), "stop_on_convergence": FLAG,
    "compact": FLAG, "compact_policy": Choice(("cost", "eager")), "compact_min_saving": COUNT,
    "sensor_noise": FLAG, "explore": FLAG, "learn_enabled": FLAG, "hold": FLAG, "stance_bound": upto(MAX_DURATION),
    "step_bound": upto(MAX_LENGTH), "reset_all_after": COUNT, "quick_fail_steps": COUNT, "reinit_after": COUNT,
    "k_max_factor": GT0,
    # the physical human (hpcjax.env.human)
    "human": RULE, "human_weights": RULE, "human_range": Range(0.0, 1.0, hi_open=True),
    "human_lr": GE0, "human_gamma": Range(0.0, 1.0, lo_open=True, hi_open=True), "critic_prev_state": RULE,
}
# relations between fields: (key, must not exceed key)
NOT_ABOVE = (("conv_min", "conv_window"), ("sim.tick", "sim.duration"))


def _show(v) -> str:
    a = np.asarray(v)
    return repr(a.item()) if a.ndim == 0 else json.dumps(a.tolist())


def check_value(key: str, v, where: str = "config") -> None:
    """ValueError naming `key` when `v` is outside the range RANGES declares for it."""
    rule = RANGES.get(key)
    if rule is None:
        raise ValueError(f"{where}: {key} has no declared range (hpcjax.run.spec.RANGES)")
    if isinstance(rule, Choice):
        if rule.values is not None and v not in rule.values:
            raise ValueError(f"{where}: {key} = {v!r}; valid: {', '.join(map(str, rule.values))}")
        return
    if not rule.ok(v):
        each = "every entry " if np.ndim(v) else ""
        raise ValueError(f"{where}: {key} = {_show(v)} is out of range: {each}must be {rule.text()}")


def check_config(cfg, where: str = "config") -> None:
    """Every leaf of a TrialConfig against RANGES and NOT_ABOVE, and the rule switches
    (trial.check_rules): ValueError naming the first key out of range."""
    from hpcjax.run.store import config_dict
    from hpcjax.train import trial

    flat = flatten(config_dict(cfg))
    for key, v in flat.items():
        check_value(key, v, where)
    for low, high in NOT_ABOVE:
        if np.any(np.asarray(flat[low]) > np.asarray(flat[high])):
            raise ValueError(f"{where}: {low} = {_show(flat[low])} must not exceed {high} = {_show(flat[high])}")
    for per_s, what in (("sim.tick", "ticks"), ("sim.feature_rate", "gait samples")):
        d, x = flat["sim.duration"], flat[per_s]
        n = d / x if per_s == "sim.tick" else d * x
        if n > MAX_TICKS:
            raise ValueError(f"{where}: sim.duration = {_show(d)} with {per_s} = {_show(x)} is {n:.3g} {what} per walk, "
                             f"more than {MAX_TICKS} (the walk's trace is held per trial)")
    try:
        trial.check_rules(cfg)
        trial.human_weights(cfg)  # a missing or damaged weights file, before anything is written
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


# ----------------------------------------------------------------------------- configs


def _value(cur, v, key: str, label: str):
    """One override `v` of the field whose default is `cur`, type and shape checked."""
    if isinstance(cur, str):
        if not isinstance(v, str):
            raise ValueError(f"{label}: {key} must be a string, got {v!r}")
        return v
    if isinstance(cur, bool):
        if not isinstance(v, bool):
            raise ValueError(f"{label}: {key} must be true or false, got {v!r}")
        return v
    if _not_numeric(v):
        raise ValueError(f"{label}: {key} must be numeric, got {v!r}")
    shape = np.shape(cur)
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{label}: {key} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{label}: {key} must be finite, got {v!r}")
    if isinstance(cur, int):
        if float(v) != math.floor(float(v)):
            raise ValueError(f"{label}: {key} must be an integer, got {v!r}")
        return int(v)
    return arr if shape else float(v)


def _apply(obj, overrides: dict, where: str, label: str = "config"):
    fields = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    for k, v in overrides.items():
        if k not in fields:
            raise ValueError(f"{label}: unknown key {where}{k!r}{did_you_mean(k, fields)}; "
                             f"valid: {', '.join(sorted(fields))}")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            if not isinstance(v, dict):
                raise ValueError(f"{label}: {where}{k} must be a table")
            changes[k] = _apply(cur, v, f"{where}{k}.", label)
            continue
        changes[k] = _value(cur, v, f"{where}{k}", label)
    return obj.replace(**changes)


def config_from_dict(data: dict, base=None, label: str = "config"):
    """TrialConfig: `data`'s nested keys over `base` (default TrialConfig(), protocol authors),
    every value range-checked (RANGES); ValueError messages begin with `label`."""
    from hpcjax.train.trial import TrialConfig

    cfg = _apply(base or TrialConfig(), data, "", label)
    check_config(cfg, label)
    return cfg


def _read_table(path: Path, what: str) -> dict:
    """A TOML (or JSON) file as a table; ValueError naming the file when missing or malformed."""
    if not path.is_file():
        raise ValueError(f"{what} not found: {path}")
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark is not part of the table
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: malformed {what} ({e})") from None
    except OSError as e:
        raise ValueError(f"cannot read {path}: {e.strerror}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the {what} must be a table of keys")
    return data


def parse_set(items) -> dict:
    """--set KEY=VALUE ... -> {dotted key: value}; VALUE is read as a TOML value (0.001, true,
    [1, 2], "tanh"), a bare word as a string."""
    out = {}
    for item in items or ():
        key, eq, text = str(item).partition("=")
        key = key.strip()
        if not eq or not key:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. --set learn.lr_robot=0.001")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        if key in out:
            raise ValueError(f"--set {key}: given twice")
        out[key] = value
    return out


# config keys that a config file, a variant or --set may not hold: the command sets them (a
# value there would be recorded in config.json while the run used the command's)
OWN_KEYS = {"task": "tasks setting", "steps": "steps setting",
            "protocol": "protocol setting (train --protocol; a sweep's or reproduction's `protocol` key)"}


def protocol_config(name, config=None, base_dir: Path = Path("."), where: str = "config", overrides=None):
    """TrialConfig of learning protocol `name` with `config` (a file path, relative to
    base_dir, or a table of overrides) over it, then `overrides` ({dotted key: value}, the
    command line's --set); the rule switches checked."""
    from hpcjax.train import protocol as protocols

    if not isinstance(name, str) or name not in protocols.PROTOCOLS:
        raise ValueError(f"protocol must be one of {', '.join(protocols.PROTOCOLS)}, got {name!r}")
    base = protocols.config(name)
    label = where
    if config is None:
        data = {}
    elif isinstance(config, (str, Path)):
        path = Path(config).expanduser()
        path = path if path.is_absolute() else base_dir / path
        data, label = _read_table(path, "config file"), f"{where} {path}"
    elif isinstance(config, dict):
        data = config
    else:
        raise ValueError(f"{where} must be a path or a table of overrides, got {config!r}")
    for k in OWN_KEYS:
        if k in data:
            raise ValueError(f"{label} key {k!r} is set by the command's own {OWN_KEYS[k]}")
        if any(o == k or o.startswith(f"{k}.") for o in overrides or {}):
            raise ValueError(f"--set {k}: set by the command's own {OWN_KEYS[k]}")
    cfg = config_from_dict(data, base, label)
    if overrides:
        from hpcjax.train.protocol import nested

        cfg = config_from_dict(nested(overrides), cfg, "--set")
    return cfg


# ----------------------------------------------------------------------------- grid keys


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


def check_key(cfg, key: str, algos=()):
    """The default value at `key`, or ValueError naming the key and why it cannot be swept:
    unknown, static, a table, the task, or a learner field that one of `algos` does not read."""
    from hpcjax.learn import registry

    parts = key.split(".")
    if parts[0] == "task":
        raise ValueError(f"grid: {key!r}: the task is its own axis (tasks = [...]), not a hyper-parameter")
    obj, where = cfg, ""
    for part in parts:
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
    if parts[0] == "learn" and len(parts) == 2:
        for name in algos:
            algo = registry.get(name)
            if parts[1] not in algo.reads:
                own = sorted(f"learn.{k}" for k in algo.reads)
                raise ValueError(f"grid: {key!r} is not read by algorithm {name!r}, so sweeping it would change "
                                 f"nothing; {name} reads {', '.join(own)}")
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
        a = np.asarray(v, dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"grid: {key!r} values must each have shape {shape}, got {a.shape} ({v!r})")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"grid: {key!r} values must be finite, got {v!r}")
        if is_int and np.any(a != np.floor(a)):
            raise ValueError(f"grid: {key!r} takes integers, got {v!r}")
        check_value(key, a, "grid")
        out.append(a.astype(np.int64) if is_int else a)
    arr = np.stack(out)
    if len({a.tobytes() for a in arr}) < len(arr):
        raise ValueError(f"grid: {key!r} repeats a value")
    return arr


def apply_hparams(cfg, hp: dict):
    """cfg with each dotted key replaced by its (per-trial, possibly traced) value."""

    def put(obj, parts, v):
        if len(parts) == 1:
            return obj.replace(**{parts[0]: v})
        return obj.replace(**{parts[0]: put(getattr(obj, parts[0]), parts[1:], v)})

    for k, v in hp.items():
        cfg = put(cfg, k.split("."), v)
    return cfg


# ----------------------------------------------------------------------------- values


def _count(v, what: str, minimum: int = 1, maximum: int = INT32_MAX) -> int:
    """An integer flag or key in [minimum, maximum] (default: what the compiled program's int32
    counters hold)."""
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {v!r}")
    if v > maximum:
        raise ValueError(f"{what} {v} is too large: at most {maximum}" + (" (an int32 count)" if maximum == INT32_MAX else ""))
    return v


def _keep_walks(v, eval_steps: int, what: str, eval_what: str) -> int:
    """The kept-impedance check's walks (0: none); it runs with the evaluation pass."""
    n = _count(v, what, minimum=0, maximum=MAX_WINDOW)
    if n and not eval_steps:
        raise ValueError(f"{what} {n}: the kept-impedance check runs with the evaluation pass; {eval_what} is 0")
    return n


def _divisors(n: int) -> list[int]:
    """The divisors of n, ascending, by trial division up to sqrt(n) (n <= INT32_MAX: 46341 tries)."""
    small = [d for d in range(1, math.isqrt(n) + 1) if n % d == 0]
    return sorted(set(small + [n // d for d in small]))


def _chunk(chunk, steps: int, what: str, steps_what: str) -> int:
    """A chunk length the user gave: it must divide the steps (every chunk has one length)."""
    chunk = _count(chunk, what)
    if steps % chunk:
        fit = max(d for d in _divisors(steps) if d <= chunk)
        raise ValueError(f"{what} {chunk} must divide {steps_what} {steps} (every chunk has the same length); "
                         f"e.g. {what} {fit}")
    return chunk


# Bytes of one learning (or evaluation) step's records per trial: the fields of
# hpcjax.train.trial.Record (tests/test_bad_input.py compares it with a run's records.npz).
RECORD_BYTES = 569


def machine_memory() -> int:
    """Bytes of physical memory of this machine."""
    import os

    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_records_memory(trials: int, steps: int, eval_steps: int, what: str) -> None:
    """Refuse a batch whose records (trials x (steps + eval_steps) x RECORD_BYTES: held whole
    on the device, then on the host and written as one npz) would take more than half the
    machine's memory; `what` names the flags or keys that set the sizes."""
    need = trials * (steps + eval_steps) * RECORD_BYTES
    bound = machine_memory() // 2
    if need > bound:
        raise ValueError(f"{what}: the records would take {need / 1e9:.3g} GB ({trials} trial(s) x {steps + eval_steps} "
                         f"steps x {RECORD_BYTES} bytes), more than half this machine's memory ({bound / 1e9:.3g} GB); "
                         f"use fewer steps or trials")


def default_chunk(steps: int, want: int = DEFAULT_CHUNK) -> int:
    """The largest divisor of `steps` not above `want`: every chunk has the same length."""
    return max(d for d in range(1, min(want, steps) + 1) if steps % d == 0)


def _names(v, what: str, check) -> list[str]:
    if v is None:
        raise ValueError(f"{what} is required (a list)")
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ValueError(f"{what} must be a list of names, got {v!r}")
    if not v:
        raise ValueError(f"{what} is an empty axis")
    if len(set(v)) < len(v):
        raise ValueError(f"{what} repeats a name")
    for x in v:
        check(x)
    return list(v)


def seeds_from(v, what: str = "sweep: 'seeds'", seed0=None) -> list[int]:
    """A seed axis: a count N (with seed0, default 0: seeds seed0 .. seed0 + N - 1), a list of
    integers, or {first = F, count = N}."""
    if seed0 is not None and (isinstance(v, (list, dict))):
        raise ValueError(f"{what}: seed0 goes with a count of seeds (seeds = N), not with a list")
    if isinstance(v, int) and not isinstance(v, bool):
        s0 = 0 if seed0 is None else seed0
        if isinstance(s0, bool) or not isinstance(s0, int):
            raise ValueError(f"sweep: 'seed0' must be an integer, got {s0!r}")
        v = {"first": s0, "count": v}
    if isinstance(v, dict):
        unknown = sorted(set(v) - {"first", "count"})
        if unknown:
            raise ValueError(f"sweep: unknown key seeds.{unknown[0]}; valid: count, first")
        first, count = v.get("first", 0), v.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or isinstance(first, bool) or not isinstance(first, int):
            raise ValueError("sweep: seeds = {first = F, count = N} takes integers")
        if count < 1:
            raise ValueError(f"{what} is an empty axis (count < 1)")
        v = list(range(first, first + count))
    if v is None:
        raise ValueError(f"{what} is required (a list, or {{first = 0, count = N}})")
    if not isinstance(v, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in v):
        raise ValueError(f"{what} must be a list of integers, got {v!r}")
    if not v:
        raise ValueError(f"{what} is an empty axis")
    if len(set(v)) < len(v):
        raise ValueError(f"{what} repeats a seed")
    if any(s < 0 or s >= 2**32 for s in v):
        raise ValueError("seeds must lie in 0 .. 2**32 - 1")
    return list(v)


def _rows(rows, n: int) -> list[int]:
    from hpcjax import io

    if rows is None or isinstance(rows, str):
        return io.parse_rows(rows, n)
    if isinstance(rows, int) and not isinstance(rows, bool):
        return io.parse_rows(str(rows), n)
    if isinstance(rows, list) and all(isinstance(r, int) and not isinstance(r, bool) for r in rows):
        if not rows:
            raise ValueError("rows [] select no row (an empty axis)")
        bad = [r for r in rows if not 0 <= r < n]
        if bad:
            raise ValueError(f"rows {bad} out of range: the file has rows 0..{n - 1}")
        if len(set(rows)) < len(rows):
            dup = next(r for i, r in enumerate(rows) if r in rows[:i])
            raise ValueError(f"rows {rows}: row {dup} is listed twice (the same trials twice)")
        return list(rows)
    raise ValueError(f"rows must be 'A:B', 'A,B,C' or a list of integers, got {rows!r}")


def impedance_set(path: Path, rows, name: str = "") -> ImpedanceSet:
    from hpcjax import io

    table = io.read_impedance_csv(path)
    rows = _rows(rows, len(table))
    return ImpedanceSet(file=path, rows=rows, table=table[rows], name=name)


def _impedance_sets(v, base_dir: Path) -> list[ImpedanceSet]:
    from hpcjax import io

    if v is None:
        raise ValueError("sweep: 'impedances' is required (a CSV path with rows, {file = ..., rows = ...} "
                         "or a list of them)")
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
        try:
            rows = _rows(s.get("rows"), len(table))
        except ValueError as e:
            raise ValueError(f"sweep: {where}.rows: {e} ({path})") from None
        imp = ImpedanceSet(file=path, rows=rows, table=table[rows])
        for r in imp.rows:
            if (path, r) in seen:
                raise ValueError(f"sweep: {where}.rows: row {r} of {path} is listed twice")
            seen.add((path, r))
        out.append(imp)
    return out


# ----------------------------------------------------------------------------- builders


def for_train(*, algo: str, task: str, impedances, rows=None, seeds: int = 4, seed0: int = 0, steps: int = 300,
              chunk: int | None = None, checkpoint_every: int = 1, eval_steps: int = DEFAULT_EVAL_STEPS,
              protocol: str = "authors", config=None, overrides=None, keep_walks: int = 0) -> Spec:
    """`hpcjax train`: one algorithm on one task, seeds x the rows of one impedance file.
    chunk None: the largest divisor of steps up to DEFAULT_CHUNK; a chunk given must divide steps."""
    from hpcjax import io
    from hpcjax.learn import registry
    from hpcjax.sim import tasks

    registry.get(algo)
    tasks.get(task)
    seeds = _count(seeds, "--seeds")
    seed0 = _count(seed0, "--seed0", minimum=0, maximum=2**32 - 1)
    if seed0 + seeds > 2**32:
        raise ValueError(f"--seed0 {seed0} --seeds {seeds}: seeds must lie in 0 .. 2**32 - 1")
    steps = _count(steps, "--steps")
    chunk = default_chunk(steps) if chunk is None else _chunk(chunk, steps, "--chunk", "--steps")
    checkpoint_every = _count(checkpoint_every, "--checkpoint-every")
    eval_steps = _count(eval_steps, "--eval-steps", minimum=0)
    keep_walks = _keep_walks(keep_walks, eval_steps, "--keep-walks", "--eval-steps")
    table = io.read_impedance_csv(Path(impedances))
    try:
        picked = _rows(rows, len(table))
    except ValueError as e:
        raise ValueError(f"--rows: {e} ({impedances})") from None
    check_records_memory(seeds * len(picked), steps, eval_steps,
                         f"--seeds {seeds} x --rows ({len(picked)}) x (--steps {steps} + --eval-steps {eval_steps})")
    imp = ImpedanceSet(file=Path(impedances), rows=picked, table=table[picked], name=str(impedances))
    if protocol not in ("authors", "engine-v1"):
        raise ValueError(f"--protocol {protocol!r}; valid: authors, engine-v1")
    cfg = protocol_config(protocol, config, Path("."), "--config", overrides).replace(steps=steps)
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
        return for_sweep(_read_table(path, "sweep file"), path.resolve().parent, path.stem, overrides)
    if not isinstance(data, dict):
        raise ValueError("sweep: the spec must be a table of keys")
    unknown = [k for k in data if k not in SWEEP_KEYS]
    if unknown:
        raise ValueError(f"sweep: unknown key {unknown[0]!r}{did_you_mean(unknown[0], SWEEP_KEYS)}; "
                         f"valid: {', '.join(SWEEP_KEYS)}")
    algos = _names(data.get("algos"), "sweep: 'algos'", registry.get)
    tasks = _names(data.get("tasks"), "sweep: 'tasks'", tasks_mod.get)
    seeds = seeds_from(data.get("seeds"), seed0=data.get("seed0"))
    if "steps" not in data:
        raise ValueError("sweep: 'steps' is required")
    steps = _count(data["steps"], "sweep: 'steps'")
    chunk = _count(data.get("chunk", default_chunk(steps)), "sweep: 'chunk'")
    if steps % chunk:
        raise ValueError(f"sweep: 'chunk' ({chunk}) must divide 'steps' ({steps})")
    every = _count(data.get("checkpoint_every", 1), "sweep: 'checkpoint_every'")
    eval_steps = _count(data.get("eval_steps", DEFAULT_EVAL_STEPS), "sweep: 'eval_steps'", minimum=0)
    keep_walks = _keep_walks(data.get("keep_walks", 0), eval_steps, "sweep: 'keep_walks'", "'eval_steps'")
    imps = data.get("impedances")
    if isinstance(imps, str):  # impedances = "file.csv" with rows = "A:B": train's and reproduce's words
        imps = {"file": imps, **({"rows": data["rows"]} if "rows" in data else {})}
    elif "rows" in data:
        raise ValueError("sweep: 'rows' goes with impedances = \"file.csv\"; in [[impedances]] tables give "
                         "each set its own rows")
    impedances = _impedance_sets(imps, base_dir)
    try:
        cfg = protocol_config(data.get("protocol", "authors"), data.get("config"), base_dir, "sweep: config", overrides)
    except ValueError as e:
        raise ValueError(str(e) if str(e).startswith(("sweep", "/")) else f"sweep: {e}") from None
    cfg = cfg.replace(steps=steps)
    variants = _variants(data.get("variants"), cfg)
    grid_in = data.get("grid", {})
    if not isinstance(grid_in, dict):
        raise ValueError("sweep: 'grid' must be a table of key = [values]")
    grid = {k: _grid_values(k, check_key(cfg, k, algos), v) for k, v in flatten(grid_in).items()}
    setters = {k: "grid" for k in grid}  # a --set key that the grid or a variant also sets: theirs would win
    for n, over in (data.get("variants") or {}).items():
        setters.update({k: f"variants.{n}" for k in flatten(over)} if isinstance(over, dict) else {})
    for o in overrides or {}:
        for k, where in setters.items():
            if o == k or k.startswith(f"{o}.") or o.startswith(f"{k}."):
                raise ValueError(f"--set {o}: the sweep's {where} sets {k} too, so --set would be ignored; "
                                 f"change it in the sweep file")
    if grid:  # each point within its config's relations (conv_min <= conv_window, ...)
        keys = list(grid)
        for vals in itertools.product(*(list(grid[k]) for k in keys)):
            hp = dict(zip(keys, vals))
            for vname, c in [(None, cfg), *variants.items()]:
                check_config(apply_hparams(c, hp), f"sweep: grid point {{{', '.join(f'{k} = {_show(v)}' for k, v in hp.items())}}}"
                             + (f" of variant {vname}" if vname else ""))
    nm = data.get("name", name)
    if not isinstance(nm, str) or not nm:
        raise ValueError("sweep: 'name' must be a non-empty string")
    n_points = math.prod(len(v) for v in grid.values())
    check_records_memory(n_points * len(seeds) * sum(len(i.rows) for i in impedances), steps, eval_steps,
                         f"sweep: {n_points} grid point(s) x {len(seeds)} seed(s) x "
                         f"{sum(len(i.rows) for i in impedances)} impedance row(s) x ('steps' {steps} + 'eval_steps' {eval_steps})")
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
    from hpcjax.train import protocol as protocols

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
        out[name] = config_from_dict(protocols.nested(flat), cfg, f"sweep: variants.{name}")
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


def _rows_text(rows) -> str:
    if rows == list(range(rows[0], rows[-1] + 1)) and len(rows) > 1:
        return f"{rows[0]}–{rows[-1]}"
    return ", ".join(map(str, rows))


def for_protocol(path, overrides=None) -> Spec:
    """`hpcjax reproduce`: the benchmark (algorithms on one task) and the reliability study (one
    algorithm on further tasks) of a protocol file, each (algorithm, task) a study in its own
    folder. Relative paths are relative to the protocol file's folder."""
    from hpcjax.learn import registry
    from hpcjax.sim import tasks

    path = Path(path)
    data = _read_table(path, "protocol file")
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
        _count(tr[k], f"{path}: [trials].{k}")
    for k in ("chunk", "seed0", "eval_seeds"):
        if k in tr:
            _count(tr[k], f"{path}: [trials].{k}", minimum=0, maximum=2**32 - 1 if k == "seed0" else INT32_MAX)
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
    if rel is not None:
        registry.get(rel["algorithm"])
        for t in rel["tasks"]:
            tasks.get(t)
            if t == bench["task"] and rel["algorithm"] in algos:
                continue  # the benchmark already has this study
            groups.append(Group(f"{t}_{rel['algorithm']}", rel["algorithm"], t))

    base = path.parent
    imp_path = (base / tr["impedances"]).resolve()
    if not imp_path.is_file():
        raise ValueError(
            f"impedance file not found: {imp_path} (named by [trials].impedances = {tr['impedances']!r} in {path}, "
            f"relative to that file's folder). The paper's ±10 % set is not part of this project; it is read from "
            f"shared/reference beside it. For a run on the project's own set use `hpcjax reproduce --quick`.")
    imp = impedance_set(imp_path, tr.get("rows"), name=tr["impedances"])
    check_records_memory(tr["seeds"] * len(imp.rows), tr["steps"], tr["eval_steps"],
                         f"{path}: [trials].seeds {tr['seeds']} x rows ({len(imp.rows)}) x "
                         f"(steps {tr['steps']} + eval_steps {tr['eval_steps']})")
    cfg = protocol_config(tr.get("protocol", "authors"), tr.get("config"), base, "[trials].config", overrides)
    if cfg.score == "authors" and tr["eval_steps"] < 10:
        raise ValueError(f"{path}: the protocol reads success from the evaluation pass (score = 'authors'); "
                         f"[trials].eval_steps must be >= 10, got {tr['eval_steps']}")
    from hpcjax.run.store import config_dict

    seeds = list(range(tr.get("seed0", 0), tr.get("seed0", 0) + tr["seeds"]))
    chunk = (_chunk(tr["chunk"], tr["steps"], f"{path}: [trials].chunk", "[trials].steps") if "chunk" in tr
             else default_chunk(tr["steps"]))
    cfg = cfg.replace(steps=tr["steps"])
    benchmark = {"task": bench["task"], "algorithms": algos, "reference": reference}
    reliability = None if rel is None else {"algorithm": rel["algorithm"], "tasks": rel["tasks"]}
    fingerprint = json.loads(json.dumps({
        "trials": {
            "impedances": tr["impedances"],
            "impedances_sha256": hashlib.sha256(np.ascontiguousarray(imp.table).tobytes()).hexdigest(),
            "rows": imp.rows, "seeds": seeds, "steps": tr["steps"], "chunk_steps": chunk,
            "eval_steps": tr["eval_steps"], "eval_seeds": eval_seeds,
        },
        "training": config_dict(cfg),
        "benchmark": benchmark,
        "reliability": reliability,
        "studies": [g.id for g in groups],
    }))
    paper = {"path": path, "benchmark": benchmark, "reliability": reliability, "eval_seeds": eval_seeds,
             "impedances_name": Path(tr["impedances"]).name, "rows_text": _rows_text(imp.rows)}
    # the task traced: the reliability studies (cmarl on ramp and fast) run the level study's
    # compiled programs, a third of the cold compile time of the full reproduction
    return Spec(name=path.stem, layout="studies", groups=groups, seeds=seeds, impedances=[imp], steps=tr["steps"],
                chunk=chunk, checkpoint_every=1, eval_steps=tr["eval_steps"], cfg=cfg, paper=paper,
                fingerprint=fingerprint, task_input="traced")
