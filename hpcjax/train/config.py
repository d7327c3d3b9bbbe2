"""A trial's settings (`TrialConfig`, over the simulator's, the learners' and the task's) and
the config tree's operations: overrides from a nested table, type- and range-checked against
each field's metadata (hpcjax.fields), and the relations between fields.

The defaults are protocol `authors` (hpcjax.train.protocol, whose table reads each rule
switch's row and source from its field here)."""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from flax import struct

from hpcjax import fields
from hpcjax.env import human as env_human
from hpcjax.env.person import PersonConfig
from hpcjax.env.observe import STATE_FORMS
from hpcjax.env.rollout import SimConfig
from hpcjax.fields import (COUNT, FLAG, GE0, GT0, MAX_DURATION, MAX_LENGTH, MAX_TICKS, MAX_WINDOW, OPEN_UNIT, TEXT,
                           Choice, Range, count, field, upto)
from hpcjax.io import did_you_mean
from hpcjax.learn.config import LearnConfig
from hpcjax.sim.tasks import Task

AUTHORS_V1 = Choice(("authors", "engine-v1"))


@struct.dataclass
class TrialConfig:
    """One trial's settings. The defaults are protocol `authors` (hpcjax.train.protocol, which
    names each rule switch, its source and its engine-v1 value)."""

    sim: SimConfig = field(SimConfig(), doc="the simulator (hpcjax.env.rollout)")
    learn: LearnConfig = field(LearnConfig(), doc="the learners' hyper-parameters (hpcjax.learn.config)")
    task: Task = field(Task(), doc="the walking task (set by the command's task names)")
    steps: int = field(300, doc="learning steps (gait cycles) per trial", check=COUNT, static=True)
    protocol: str = field("authors", doc="learning protocol: the rule switches (hpcjax/train/protocol.py) the config starts from",
                          check=AUTHORS_V1,
                          static=True)
    # "hip_swing": the same walker for every algorithm (single's v is 0)
    human_model: str = field("none", doc="the human's v: enters only the cost (none) or also scales the prosthetic "
                             "hip's swing (hip_swing)", check=Choice(("none", "hip_swing")), static=True, rule=1,
                             source="paper §4 (\"estimated human control\"); MARL_framework.m l.194, l.200")
    # the same in every arm: "authors": the driver's frozen human adjusts the intact impedance by
    # a_h * bounds * 0.3 after every evaluation (MARL_framework.m l.84, l.141, l.173); "adaptive":
    # the same human keeps learning online with its own critic (hpcjax.learn.human)
    # "person": a two-state error-based learner of its own step through the intact hip's swing
    # (hpcjax.env.person), its parameters in `person`
    human: str = field("none", doc="the physical human (hpcjax.env.human): none keeps the intact knee at the target",
                       check=Choice(env_human.MODELS), static=True)
    person: PersonConfig = field(PersonConfig(), doc="the person model's adaptation, noise and channel "
                                 "(hpcjax.env.person; read under human = person)")
    # config.json records the file's sha256
    human_weights: str = field("", doc="the human's pre-trained weights file (\"\": the shipped "
                               "models/human_authors.npz)", check=TEXT, static=True)
    human_range: float = field(0.3, doc="the intact safety box: target -+ human_range |target|, clipped there",
                               check=Range(0.0, 1.0, hi_open=True))
    human_lr: float = field(0.1, doc="adaptive human: its learning rate (critic and actor)", check=GE0)
    human_gamma: float = field(0.9, doc="adaptive human: its discount", check=OPEN_UNIT)
    # "published": prevstate_x = 5*[state 5*[STSI SLSI]], MARL_framework.m l.174-175
    critic_prev_state: str = field("paper", doc="the critic's previous state: x(t-1) as the actor saw it (paper) or "
                                   "its symmetry entries x5 again (published)", check=Choice(("paper", "published")),
                                   static=True, rule=10, source="paper eqs. 8-9 (one state x); MARL_framework.m "
                                   "l.174-175 has prevstate_x = 5·[state 5·[STSI SLSI]]")
    # the cost reads the features unscaled
    state_form: str = field("authors", doc="the state's symmetry entries: the indices (L - R)/(L + R) (authors) or "
                            "the errors over stance_bound, step_bound (engine-v1)", check=Choice(STATE_FORMS),
                            static=True, rule=2, source="MARL_framework.m l.203-204")
    state_scale: float = field(5.0, doc="the networks read this times the normalised features", check=GT0, rule=2)
    in_band_rule: str = field("authors", doc="in-band phases not updated, acting x in_band_scale, unexplored "
                              "(authors), or as any phase (engine-v1)", check=AUTHORS_V1, static=True, rule=4,
                              source="MARL_framework.m l.171, l.214-221, l.246, l.256-260; dHDP.m (actor only when "
                              "status ≠ 1)")
    in_band_scale: float = field(0.2, doc="authors in-band rule: an in-band phase's action, times this", check=GE0)
    step_band: float = field(0.02, doc="authors in-band rule: |lambda_i - lambda_o| above this puts no phase in the "
                             "band", check=upto(MAX_LENGTH, lo_open=False), unit="m")
    # issue 33: a task brings its own lambda_o (hpcjax.sim.tasks.ref_offset); "level" is every run
    # before it: level ground's 0.75 m on every task (level itself is the same bit for bit)
    reference_step: str = field("task", doc="the reference step lambda_o: the task's own (learn.lam_ref + "
                                "task.ref_offset) or level ground's learn.lam_ref on every task (level: runs "
                                "before issue 33)", check=Choice(("task", "level")), static=True)
    update_on_failure: bool = field(False, doc="a failing transition (any status -1) is learned from", check=FLAG,
                                    static=True, rule=5, source="MARL_framework.m l.188 (break before the update)")
    score: str = field("authors", doc="Table 1's cost without the human terms and success from the evaluation pass "
                       "(authors), or the learner's U and training convergence (engine-v1)", check=AUTHORS_V1,
                       static=True, rule=8, source="paper Table 1 caption (U = xᵀR_x x + uᵀR_u u), Fig. 2 "
                       "(success \"during evaluation\")")
    conv_window: int = field(10, doc="learning steps the convergence rule looks back over", check=count(MAX_WINDOW),
                             static=True)
    conv_min: int = field(7, doc="converged: every phase in the success band at least this often in the window",
                          check=count(MAX_WINDOW))
    stop_on_convergence: bool = field(True, doc="a converged trial stops learning and keeps its impedance",
                                      check=FLAG, static=True)
    # Records are the same bit for bit on and off: a trial's bits do not depend on the batch it
    # walks in, its lane or the device count (run.engine.CPU_COMPILER_OPTIONS;
    # tests/test_trial_bits.py: 8 trials alone, in a compacted batch of 160, on 2 devices)
    compact: bool = field(True, doc="a converged trial stops walking, its later records replayed from the gait it "
                          "keeps (hpcjax.run.engine)", check=FLAG, static=True)
    # on the 2-core machine a cold compile, 13-15 s, buys about 15,000 lane-steps
    compact_policy: str = field("cost", doc="move the walking lanes to a smaller batch when that saves "
                                "compact_min_saving lane-steps (cost) or at every smaller size (eager)",
                                check=Choice(("cost", "eager")), static=True)
    compact_min_saving: int = field(20000, doc="cost policy: lane-steps of walking a smaller batch must save",
                                    check=COUNT, static=True)
    diagnostics: bool = field(False, doc="record the critic's and the cost's slopes in v per step (dHDP learners)",
                              check=FLAG, static=True)
    sensor_noise: bool = field(True, doc="sensor noise on the measured gait", check=FLAG, static=True)
    explore: bool = field(True, doc="exploration noise on the actions", check=FLAG, static=True)
    learn_enabled: bool = field(True, doc="the learner updates (off: the evaluation pass)", check=FLAG, static=True)
    hold: bool = field(False, doc="the impedance is held, no action applied (the kept-impedance check)", check=FLAG,
                       static=True)
    stance_bound: float = field(0.05, doc="normalises the stance-time error for the networks",
                                check=upto(MAX_DURATION), unit="s")
    step_bound: float = field(0.05, doc="normalises the step-length error for the networks", check=upto(MAX_LENGTH),
                              unit="m")
    reset_all_after: int = field(3, doc="consecutive failures of a phase (or an invalid gait) before every phase "
                                 "is reset", check=COUNT)
    quick_fail_steps: int = field(5, doc="a reset within this many steps of the previous one is a quick failure",
                                  check=COUNT)
    reinit_after: int = field(3, doc="quick failures before the networks are re-initialised", check=COUNT)
    k_max_factor: float = field(3.0, doc="K and B stay within [0, k_max_factor x target]", check=GT0)


@functools.lru_cache(maxsize=1)
def metadata() -> dict:
    """{dotted key: field metadata} of every leaf of TrialConfig (doc, check, unit, rule, source)."""
    return fields.leaves(TrialConfig())


@functools.lru_cache(maxsize=1)
def defaults() -> dict:
    """{dotted key: default value, JSON-able} of every leaf of TrialConfig (protocol authors)."""
    return fields.flat(TrialConfig())


# relations between fields: (key, must not exceed key)
NOT_ABOVE = (("conv_min", "conv_window"), ("sim.tick", "sim.duration"))


def human_weights(cfg: TrialConfig) -> dict:
    """The physical human's starting networks (NumPy; ValueError naming a bad weights file)."""
    if cfg.human not in env_human.NETWORK_MODELS:
        return env_human.zero_weights()
    return env_human.load_weights(cfg.human_weights or None)


def check_rules(cfg: TrialConfig) -> None:
    """ValueError naming a switch (a string or flag field) with a value not among those its field
    states (checked before compiling)."""
    fields.check_choices(cfg)


def task_learn(cfg: TrialConfig):
    """cfg.learn with lam_ref the task's reference step lambda_o (reference_step "task":
    learn.lam_ref + task.ref_offset; "level": learn.lam_ref on every task). Every reader of
    lambda_o in a trial (the in-band rule, the cost's mu h^2, the human models) reads it here."""
    if cfg.reference_step == "level":
        return cfg.learn
    return cfg.learn.replace(lam_ref=cfg.learn.lam_ref + cfg.task.ref_offset)


def check_config(cfg: TrialConfig, where: str = "config") -> None:
    """Every leaf of a TrialConfig against its field's check, NOT_ABOVE and the walk's size, and
    the human's weights file: ValueError naming the first key out of range."""
    meta, flat = fields.leaves(cfg), fields.flat(cfg)
    for key, v in flat.items():
        fields.check_leaf(key, v, meta[key], where)
    for low, high in NOT_ABOVE:
        if np.any(np.asarray(flat[low]) > np.asarray(flat[high])):
            raise ValueError(f"{where}: {low} = {fields.show(flat[low])} must not exceed {high} = "
                             f"{fields.show(flat[high])}")
    for per_s, what in (("sim.tick", "ticks"), ("sim.feature_rate", "gait samples")):
        d, x = flat["sim.duration"], flat[per_s]
        n = d / x if per_s == "sim.tick" else d * x
        if n > MAX_TICKS:
            raise ValueError(f"{where}: sim.duration = {fields.show(d)} with {per_s} = {fields.show(x)} is {n:.3g} "
                             f"{what} per walk, more than {MAX_TICKS} (the walk's trace is held per trial)")
    try:
        human_weights(cfg)  # a missing or damaged weights file, before anything is written
    except ValueError as e:
        raise ValueError(f"{where}: human_weights: {e}") from None


def not_numeric(v) -> bool:
    if isinstance(v, list):
        return any(not_numeric(x) for x in v)
    return isinstance(v, bool) or not isinstance(v, (int, float))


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
    if not_numeric(v):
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


def override(obj, data: dict, label: str = "config", where: str = ""):
    """`obj` (a config) with the nested table `data` over it, each key known and each value of its
    field's type and shape (ranges: check_config); ValueError messages begin with `label`."""
    known = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    for k, v in data.items():
        if k not in known:
            raise ValueError(f"{label}: unknown key {where}{k!r}{did_you_mean(k, known)}; "
                             f"valid: {', '.join(sorted(known))}")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            if not isinstance(v, dict):
                raise ValueError(f"{label}: {where}{k} must be a table")
            changes[k] = override(cur, v, label, f"{where}{k}.")
            continue
        changes[k] = _value(cur, v, f"{where}{k}", label)
    return obj.replace(**changes)


def config_from_dict(data: dict, base: TrialConfig | None = None, label: str = "config") -> TrialConfig:
    """TrialConfig: `data`'s nested keys over `base` (default TrialConfig(), protocol authors),
    every value checked against its field (check_config); ValueError messages begin with `label`."""
    cfg = override(base or TrialConfig(), data, label)
    check_config(cfg, label)
    return cfg
