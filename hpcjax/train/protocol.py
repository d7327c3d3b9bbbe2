"""Learning protocols: named sets of rule switches that say how a trial learns.

`authors` (the default) follows the paper and, where it is silent, the authors' MATLAB code
(`Scripts/MARL_framework.m`, `Agent/dHDP.m`, `actor_critic/ANN.m`, `CNN.m`,
`multilayerperceptron/mlp_*.m`); `engine-v1` is what this engine did before, kept so old
results can be reproduced. Each rule below is one or more config keys; a protocol is the
values of all of them, applied over `TrialConfig()` before a config file's own keys, so a file
can still change any single switch. The rule table in docs/learning.md is this table.

A rule's keys, its `authors` values and its source are its fields' (hpcjax.train.config: the
field metadata `rule` and `source`, the defaults ARE protocol authors); what is stated here is
what the fields do not hold: the rule's summary, its engine-v1 values and a note.
"""
from __future__ import annotations

import dataclasses

from hpcjax import fields
from hpcjax.train.config import TrialConfig, config_from_dict, defaults, metadata


@dataclasses.dataclass(frozen=True)
class Rule:
    row: int  # the row of the comparison table (issue #10); the fields with metadata rule = row
    name: str
    engine_v1: dict  # dotted config key -> value under `engine-v1` (the rule's keys, in table order)
    note: str = ""

    @property
    def authors(self) -> dict:
        """The same keys under `authors`: their fields' defaults."""
        return {k: defaults()[k] for k in self.engine_v1}

    @property
    def source(self) -> str:
        """Where the rule comes from: its fields' sources, in table order."""
        meta = metadata()
        return "; ".join(dict.fromkeys(meta[k]["source"] for k in self.engine_v1 if meta[k]["source"]))


RULES = (
    Rule(1, "human action is an estimated input: v enters only the cost", {"human_model": "hip_swing"},
         "hip_swing: v also scales the prosthetic hip's swing (identical for every algorithm)"),
    Rule(2, "states: x = 5·[SI_stance, SI_step, ΔP/bound, ΔD/bound], z = 5·[SI_stance, SI_step]",
         {"state_form": "engine-v1", "state_scale": 1.0},
         "engine-v1: [Δτ/0.05 s, Δλ/0.05 m, ΔP/bound, ΔD/bound], not scaled"),
    Rule(3, "cost: 25·(ΔP² + ΔD² + ¼SI_τ² + ¼SI_λ² + 0.01Σu² + 0.1v² + μ²), μ = λ_i − 0.15 v − λ_o (m)",
         {"learn.cost_form": "engine-v1", "learn.human_bound": 0.05},
         "engine-v1: h = v − clip((λ_i − λ_o)/0.05) in action units, v bound 0.05 m"),
    Rule(4, "in-band phases (status +1) are not updated, act ×0.2, get no actuator noise; "
            "an intact step length more than 2 cm from λ_o forces every status to 0",
         {"in_band_rule": "engine-v1"},
         "engine-v1: every phase updated and acting at full size; noise off in band"),
    Rule(5, "a failing transition (any status −1) ends without a learning update", {"update_on_failure": True}),
    Rule(6, "actor trained at the new state; the critic's previous action is the current policy's",
         {"learn.actor_state": "previous", "learn.critic_action": "applied"},
         "engine-v1: actor at the previous state; critic on the applied (explored) action. Open choice "
         "(the authors' cMARL class is unpublished): the critic's human action is also the policy's"),
    Rule(7, "networks: tansig = 2/(1+e^(−s/2)) − 1 = tanh(s/4), no biases; γ = 0.90",
         {"learn.activation": "tanh", "learn.gamma": 0.95},
         "gradients stay the chain rule (learn.gradients = 'exact'); 'authors' reproduces mlp_backward.m's "
         "arithmetic (derivative 1 − f², input gradient through a linear hidden layer)"),
    Rule(8, "Table 1 scores U without the human terms; success is measured in the evaluation pass",
         {"score": "engine-v1"}, "engine-v1: scored on the learner's own U; success = converged during training"),
    Rule(9, "actors learn by the paper's rule (eq. 10, ½Q² → 0)", {"learn.actor_rule": "paper"},
         "learn.actor_rule = 'published' reproduces the published code (critic learns, actors frozen)"),
    Rule(10, "the critic's previous state is x(t−1) as the actor saw it (5·SI)", {"critic_prev_state": "paper"},
         "critic_prev_state = 'published': the driver's previous state, its symmetry entries ×25 "
         "(the critic and its policy action at x(t−1) read them; the paper wins by default)"),
)

PROTOCOLS = metadata()["protocol"]["check"].values  # ("authors", "engine-v1"), stated at the field


def overrides(name: str) -> dict:
    """The dotted config keys that protocol `name` sets (its own name included)."""
    if name not in PROTOCOLS:
        raise ValueError(f"unknown protocol {name!r}; valid: {', '.join(PROTOCOLS)}")
    out = {"protocol": name}
    for r in RULES:
        out.update(r.authors if name == "authors" else r.engine_v1)
    return out


def config(name: str = "authors", base: TrialConfig | None = None) -> TrialConfig:
    """TrialConfig under protocol `name`."""
    return config_from_dict(fields.nested(overrides(name)), base or TrialConfig())


def _fmt(d: dict) -> str:
    return ", ".join(f"`{k} = {v!r}`".replace("'", '"') for k, v in d.items())


def table_markdown() -> str:
    """The protocol table of docs/learning.md: each rule, its source, the default and the switch."""
    lines = ["| # | rule (default: protocol `authors`) | source | default | engine-v1 / other setting |",
             "|---|---|---|---|---|"]
    for r in RULES:
        other = _fmt(r.engine_v1) if r.engine_v1 != r.authors else "same"
        if r.note:
            other += f"; {r.note}"
        lines.append(f"| {r.row} | {r.name} | {r.source} | {_fmt(r.authors)} | {other} |")
    return "\n".join(lines)
