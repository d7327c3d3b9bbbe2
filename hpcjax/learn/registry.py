"""Learning algorithms by name, each a bundle of pure functions with one interface, so a
trainer can swap them: dHDP with and without the human, the COMA and MADDPG baselines
(hpcjax.learn.coma, hpcjax.learn.maddpg), and the black-box tuners CMA-ES, random search,
coordinate descent, the (1+1)-ES and Bayesian optimisation (hpcjax.learn.tuner: `Tuner`, `tuner=True`); more can be added with
`register`.

A policy learner's functions (state: any pytree of learner state; x (4, 4), z (2,); actions
in network units [-1, 1]):
  init(key, cfg) -> state
  act(state, x, z) -> (u (4, 3), v (4,))
  update(state, cfg, x, z, u, v, U, x_next, z_next, valid=True, terminal=False) -> (state, info)
  cost(cfg, x, u, v, lam_intact) -> U (4,), or a dict of cost parts (e.g. one per agent)
      holding the shared stage cost under "total"; update receives it as returned, and the
      trainer records and reports "total", so every algorithm is scored on the same cost.
      The cost is the environment's (hpcjax.env.cost): an algorithm names which form of it
      it learns (the shared U, U without the human, or the split).
A tuner's own functions are in hpcjax.learn.tuner.

The trial (hpcjax.train.trial) calls every algorithm through one interface, the methods of
Algorithm (a policy learner's, here) and of Tuner (tuner.Interface's):
  start(key, cfg, impedance) -> state         fresh state; impedance: the trial's initial (12,)
  choose(state, cfg, x, z, impedance, learning, in_band, in_band_scale) -> (u, v, u_imp):
      the next increment u_imp (4, 3) in impedance units before the trial's exploration; u the
      action the learner learns from (None: the increment applied), v the human's (None: none)
  learn(state, cfg, walk: Walk) -> (state, learned)   after each walk
  kept(state, cfg, impedance) -> (12,)        the impedance a clinic keeps at the end
cfg is the one LearnConfig (hpcjax.learn.config) for every algorithm; each reads its fields,
named in `reads` (a sweep refuses a grid key the algorithm does not read).
State may hold anything (replay buffers, target networks, a PRNG key); the trainer checks all
its floating leaves for finiteness and re-initialises it with start on NaN or repeated failure.
"""
from __future__ import annotations

import dataclasses
from functools import partial
from typing import Callable, NamedTuple

import jax.numpy as jnp

from hpcjax.env import cost as env_cost
from hpcjax.learn import bayes_opt, cmaes, coma, coordinate, dhdp, maddpg, one_plus_one, predictive, random_search, tuner


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """Hashable (usable as a jit static argument); the functions are pure and jittable."""

    name: str
    init: Callable
    act: Callable
    update: Callable
    cost: Callable
    uses_human: bool
    description: str = ""
    # the LearnConfig fields this algorithm's trials read (a grid on any other changes nothing
    # and is refused); tests/test_algorithm_reads.py checks them against the traced program
    reads: frozenset = frozenset()
    # a black-box tuner (a Tuner: hpcjax.learn.tuner): init(key, cfg, impedance), act(state, cfg) the
    # next impedance to walk, update(state, cfg, walked, cost, valid), recommend(state, cfg) what it keeps
    tuner: bool = False
    recommend: Callable | None = None
    # act, update and cost take use_human= (the trial passes its traced Mode.human): the
    # algorithms that differ only in it (dHDP w/ and wout/human) compile to one program
    human_switch: bool = False
    # the trial hands act and update z (4,) = [5 STSI, 5 SLSI, e_k, e_k-1], the last two walks'
    # intact-step errors (lambda_i - lambda_o) / 2 cm: a learner whose model of the human reads them
    human_input: bool = False
    # critic_slope_v(state, cfg, x, z, u, v) -> (dQ/dv (4,), the v it is read at): the critic's
    # slope in v (TrialConfig.diagnostics records it), for the learners whose critic reads v
    critic_slope_v: Callable | None = None

    @property
    def z_size(self) -> int:
        return 4 if self.human_input else 2

    # ---- the trial's interface (the module docstring), here a policy learner's
    def start(self, key, cfg, impedance):
        return self.init(key, cfg)

    def choose(self, state, cfg, x, z, impedance, learning=None, in_band=None, in_band_scale=None, **human):
        """The greedy actions at (x, z), x in_band_scale on the phases in_band (None: at full
        size); the increment u * action_bounds (rule 6: critic_action "applied" learns from it
        as applied, noise included)."""
        u, v = self.act(state, x, z, **human)
        if in_band_scale is not None:  # a smaller action where the phase is in the band
            u = jnp.where(in_band[:, None], in_band_scale * u, u)
        return None if cfg.critic_action == "applied" else u, v, u * cfg.action_bounds

    def learn(self, state, cfg, walk: Walk, **human):
        """The transition the walk ended, on the phases walk.valid allows."""
        new, _ = self.update(state, cfg, walk.x, walk.z, walk.u, walk.v, walk.cost, walk.x_next, walk.z_next,
                             valid=walk.valid, **human)
        return new, walk.valid

    def kept(self, state, cfg, impedance):
        """Where its actions left the impedance."""
        return impedance


class Walk(NamedTuple):
    """What the trial hands a learner after each walk (Algorithm.learn)."""

    x: jnp.ndarray  # (4, 4) the state before, as the critic reads it
    z: jnp.ndarray  # the human state before
    u: jnp.ndarray  # (4, 3) the actions taken, network units
    v: jnp.ndarray  # (4,)
    cost: object  # the learner's cost of the walk, as Algorithm.cost gave it
    x_next: jnp.ndarray  # (4, 4) the state the walk gave
    z_next: jnp.ndarray
    impedance: jnp.ndarray  # (12,) the impedance walked
    valid: jnp.ndarray  # (4,) or () bool: the phases the protocol lets a policy learner learn on
    scored: jnp.ndarray  # bool: the walk counts (the trial active and learning), failing or not


@dataclasses.dataclass(frozen=True)
class Tuner(tuner.Interface, Algorithm):
    """A black-box tuner (hpcjax.learn.tuner) as an Algorithm: its own functions (init, act,
    update, recommend) behind the trial's interface (tuner.Interface's start, choose, learn, kept)."""

    tuner: bool = True


# what every trial reads whatever the learner: the cost weights on the robot's terms, the
# action bounds and exploration noise, and the reference step length
_TRIAL_READS = {"R_x", "R_u", "action_bounds", "actuator_noise", "human_noise", "lam_ref", "gamma"}
_HUMAN_COST = {"R_v", "mu", "human_bound"}  # the human's terms of the shared cost
_DHDP_READS = _TRIAL_READS | {"lr_critic", "lr_robot", "lr_human", "critic_tol", "actor_tol"}
_BASELINE_READS = _TRIAL_READS | _HUMAN_COST | {"cost_mix", "value_scale", "target_tau"}
READS = {
    "cmarl": frozenset(_DHDP_READS | _HUMAN_COST),
    # no h-term; human_bound only under engine-v1's cost form
    "single": frozenset(_DHDP_READS | {"human_bound"}),
    # its model of the human learns by least squares (pred_forget), not by lr_human
    "cmarl_pred": frozenset((_DHDP_READS - {"lr_human"}) | _HUMAN_COST | {"pred_forget"}),
    "coma": frozenset(_BASELINE_READS | {"coma_lr_critic", "coma_lr_robot", "coma_lr_human", "coma_sigma"}),
    "maddpg": frozenset(_BASELINE_READS | {"maddpg_lr_critic", "maddpg_lr_robot", "maddpg_lr_human"}),
}
# a tuner reads the gait's cost (R_x; R_u of the recorded robot cost), the bounds its coordinates
# are in, the actuator's noise and the step-length rule of the band, and its own settings
# (human_bound as single does: engine-v1's hip-swing offset is traced, times v = 0)
_TUNER_READS = {"R_x", "R_u", "action_bounds", "actuator_noise", "lam_ref", "human_bound"}
READS.update(cmaes=frozenset(_TUNER_READS | {"cmaes_sigma"}), random=frozenset(_TUNER_READS | {"random_radius"}),
             coord=frozenset(_TUNER_READS | {"coord_step", "coord_shrink"}),
             oneplusone=frozenset(_TUNER_READS | {"es_sigma"}),
             bo=frozenset(_TUNER_READS | {"bo_lengthscale", "bo_kappa", "bo_radius", "bo_noise"}))


def _dhdp(name: str, use_human: bool, description: str) -> Algorithm:
    return Algorithm(
        name=name,
        init=dhdp.init,
        act=partial(dhdp.act, use_human=use_human),
        update=partial(dhdp.update, use_human=use_human),
        cost=partial(env_cost.stage_cost, use_human=use_human),
        uses_human=use_human,
        description=description,
        reads=READS[name],
        human_switch=True,
        critic_slope_v=dhdp.critic_slope_v,
    )


ALGORITHMS: dict[str, Algorithm] = {}


def register(algorithm: Algorithm) -> Algorithm:
    """Add an algorithm under its name (a name may be registered once)."""
    if algorithm.name in ALGORITHMS:
        raise ValueError(f"algorithm {algorithm.name!r} is already registered")
    ALGORITHMS[algorithm.name] = algorithm
    return algorithm


register(_dhdp("cmarl", True, "w/human: dHDP robot and human actors sharing one critic per phase"))
register(_dhdp("single", False, "wout/human: dHDP robot actor only; v = 0 and no h-term in the cost"))
register(Algorithm("cmarl_pred", predictive.init, predictive.act, predictive.update,
                   partial(env_cost.stage_cost, use_human=True), True,
                   "w/human whose model of the human learns (beyond the paper): dHDP robot actor, and v from an "
                   "estimator of the cost's optimum fitted by least squares on the last two walks' intact-step "
                   "errors", READS["cmarl_pred"], human_input=True, critic_slope_v=predictive.critic_slope_v))
register(Algorithm("coma", coma.init, coma.act, coma.update, env_cost.split_cost, True,
                   "COMA: one centralised critic per phase on the shared cost, Gaussian policies "
                   "following counterfactual advantages (the other agent's action fixed)", READS["coma"]))
register(Algorithm("maddpg", maddpg.init, maddpg.act, maddpg.update, env_cost.split_cost, True,
                   "MADDPG: a centralised critic per agent and phase on its part of the split "
                   "cost, deterministic policy gradients, target networks, a replay buffer", READS["maddpg"]))


def _tuner(name: str, module, description: str) -> Algorithm:
    return Tuner(name=name, init=module.init, act=module.act, update=module.update, cost=tuner.walk_cost,
                 uses_human=False, description=description, reads=READS[name], recommend=module.recommend)


register(_tuner("cmaes", cmaes, "CMA-ES (evosax) on the 12 impedances: lambda candidates a generation, one walk "
                "each, minimising the walk cost; keeps the distribution's mean"))
register(_tuner("random", random_search, "random search within one action bound of the best walk so far; "
                "keeps the best walk"))
register(_tuner("coord", coordinate, "coordinate descent, one knob at a time, phase by phase, as a prosthetist "
                "tunes by hand; keeps the kept setting"))
register(_tuner("oneplusone", one_plus_one, "(1+1)-ES with the 1/5th success rule: one Gaussian candidate around "
                "the best walk per walk, its step size adapted; keeps the best walk"))
register(_tuner("bo", bayes_opt, "Bayesian optimisation: a Gaussian process (Matern-5/2) of the log walk cost over "
                "the last walks, each walk at the lowest lower confidence bound among draws around the best walk; "
                "keeps the best walk"))


def get(name: str) -> Algorithm:
    """The registered algorithm called name; ValueError naming it and the valid ones."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        from hpcjax.io import did_you_mean

        raise ValueError(f"unknown algorithm {name!r}{did_you_mean(name, ALGORITHMS)}; "
                         f"valid: {', '.join(sorted(ALGORITHMS))}") from None
