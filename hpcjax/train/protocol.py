"""Learning protocols: named sets of rule switches that say how a trial learns.

`authors` (the default) follows the paper and, where it is silent, the authors' MATLAB code
(`Scripts/MARL_framework.m`, `Agent/dHDP.m`, `actor_critic/ANN.m`, `CNN.m`,
`multilayerperceptron/mlp_*.m`); `engine-v1` is what this engine did before, kept so old
results can be reproduced. Each rule below is one or more config keys; a protocol is the
values of all of them, applied over `TrialConfig()` before a config file's own keys, so a file
can still change any single switch. The rule table in the README is this table.
"""
from __future__ import annotations

import dataclasses

from hpcjax.train.trial import TrialConfig


@dataclasses.dataclass(frozen=True)
class Rule:
    row: int  # the row of the comparison table (issue #10)
    name: str
    source: str
    authors: dict  # dotted config key -> value under `authors`
    engine_v1: dict  # the same keys under `engine-v1`
    note: str = ""


RULES = (
    Rule(1, "human action is an estimated input: v enters only the cost",
         "paper §4 (\"estimated human control\"); MARL_framework.m l.194, l.200",
         {"human_model": "none"}, {"human_model": "hip_swing"},
         "hip_swing: v also scales the prosthetic hip's swing (identical for every algorithm)"),
    Rule(2, "states: x = 5·[SI_stance, SI_step, ΔP/bound, ΔD/bound], z = 5·[SI_stance, SI_step]",
         "MARL_framework.m l.203-204",
         {"state_form": "authors", "state_scale": 5.0}, {"state_form": "engine-v1", "state_scale": 1.0},
         "engine-v1: [Δτ/0.05 s, Δλ/0.05 m, ΔP/bound, ΔD/bound], not scaled"),
    Rule(3, "cost: 25·(ΔP² + ΔD² + ¼SI_τ² + ¼SI_λ² + 0.01Σu² + 0.1v² + μ²), μ = λ_i − 0.15 v − λ_o (m)",
         "paper eq. 7; MARL_framework.m l.194-201 (GameActionBound 0.15 m)",
         {"learn.cost_form": "authors", "learn.human_bound": 0.15},
         {"learn.cost_form": "engine-v1", "learn.human_bound": 0.05},
         "engine-v1: h = v − clip((λ_i − λ_o)/0.05) in action units, v bound 0.05 m"),
    Rule(4, "in-band phases (status +1) are not updated, act ×0.2, get no actuator noise; "
            "an intact step length more than 2 cm from λ_o forces every status to 0",
         "MARL_framework.m l.171, l.214-221, l.246, l.256-260; dHDP.m (actor only when status ≠ 1)",
         {"in_band_rule": "authors"}, {"in_band_rule": "engine-v1"},
         "engine-v1: every phase updated and acting at full size; noise off in band"),
    Rule(5, "a failing transition (any status −1) ends without a learning update",
         "MARL_framework.m l.188 (break before the update)",
         {"update_on_failure": False}, {"update_on_failure": True}),
    Rule(6, "actor trained at the new state; the critic's previous action is the current policy's",
         "dHDP.m update(): prevAction = ann.getAction(prevState); ann.bpUpdateQLearning(cnn, state, …)",
         {"learn.actor_state": "new", "learn.critic_action": "policy"},
         {"learn.actor_state": "previous", "learn.critic_action": "applied"},
         "engine-v1: actor at the previous state; critic on the applied (explored) action. Open choice "
         "(the authors' cMARL class is unpublished): the critic's human action is also the policy's"),
    Rule(7, "networks: tansig = 2/(1+e^(−s/2)) − 1 = tanh(s/4), no biases; γ = 0.90",
         "mlp_forward.m; dHDP.m (gamma = 0.90); ANN.m/CNN.m (100 epochs, lr 0.1, tolerances)",
         {"learn.activation": "tansig", "learn.gamma": 0.90}, {"learn.activation": "tanh", "learn.gamma": 0.95},
         "gradients stay the chain rule (learn.gradients = 'exact'); 'authors' reproduces mlp_backward.m's "
         "arithmetic (derivative 1 − f², input gradient through a linear hidden layer)"),
    Rule(8, "Table 1 scores U without the human terms; success is measured in the evaluation pass",
         "paper Table 1 caption (U = xᵀR_x x + uᵀR_u u), Fig. 2 (success \"during evaluation\")",
         {"score": "authors"}, {"score": "engine-v1"},
         "engine-v1: scored on the learner's own U; success = converged during training"),
    Rule(9, "actors learn by the paper's rule (eq. 10, ½Q² → 0)",
         "paper eq. 10; the published dHDP.m passes an empty target, so its actors never move",
         {"learn.actor_rule": "paper"}, {"learn.actor_rule": "paper"},
         "learn.actor_rule = 'published' reproduces the published code (critic learns, actors frozen)"),
    Rule(10, "the critic's previous state is x(t−1) as the actor saw it (5·SI)",
         "paper eqs. 8-9 (one state x); MARL_framework.m l.174-175 has prevstate_x = 5·[state 5·[STSI SLSI]]",
         {"critic_prev_state": "paper"}, {"critic_prev_state": "paper"},
         "critic_prev_state = 'published': the driver's previous state, its symmetry entries ×25 "
         "(the critic and its policy action at x(t−1) read them; the paper wins by default)"),
)

PROTOCOLS = ("authors", "engine-v1")


def overrides(name: str) -> dict:
    """The dotted config keys that protocol `name` sets (its own name included)."""
    if name not in PROTOCOLS:
        raise ValueError(f"unknown protocol {name!r}; valid: {', '.join(PROTOCOLS)}")
    out = {"protocol": name}
    for r in RULES:
        out.update(r.authors if name == "authors" else r.engine_v1)
    return out


def nested(flat: dict) -> dict:
    """{'learn.gamma': 0.9} -> {'learn': {'gamma': 0.9}}."""
    out: dict = {}
    for k, v in flat.items():
        *head, last = k.split(".")
        d = out
        for h in head:
            d = d.setdefault(h, {})
        d[last] = v
    return out


def config(name: str = "authors", base: TrialConfig | None = None) -> TrialConfig:
    """TrialConfig under protocol `name`."""
    from hpcjax.run.spec import config_from_dict

    return config_from_dict(nested(overrides(name)), base or TrialConfig())


def _fmt(d: dict) -> str:
    return ", ".join(f"`{k} = {v!r}`".replace("'", '"') for k, v in d.items())


def table_markdown() -> str:
    """The README's protocol table: each rule, its source, the default and the switch."""
    lines = ["| # | rule (default: protocol `authors`) | source | default | engine-v1 / other setting |",
             "|---|---|---|---|---|"]
    for r in RULES:
        other = _fmt(r.engine_v1) if r.engine_v1 != r.authors else "same"
        if r.note:
            other += f"; {r.note}"
        lines.append(f"| {r.row} | {r.name} | {r.source} | {_fmt(r.authors)} | {other} |")
    return "\n".join(lines)
