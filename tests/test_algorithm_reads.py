"""Each algorithm names the LearnConfig fields its trials read (`Algorithm.reads`), and a sweep
refuses a grid key the chosen algorithm does not read: it would change nothing (issue #11:
a grid on learn.lr_robot with algos = ["coma"] was accepted, and COMA reads coma_lr_robot)."""
import dataclasses

import jax
import jax.numpy as jnp
import pytest
from jax._src.interpreters import partial_eval as pe

from hpcjax.learn import registry
from hpcjax.run import configs
from hpcjax.run import spec as specs
from hpcjax.train import protocol, trial

from test_sweep import QUICK


def _traced_reads(cfg, algo, walker) -> set[str]:
    """The learn.* traced fields that survive dead-code elimination of one learning step, the
    learner's init and one evaluation step: what the program really reads."""
    keys = [k for k in configs.traced_keys(cfg) if k.startswith("learn.")]

    def f(vals):
        c = configs.apply_hparams(cfg, dict(zip(keys, vals)))
        s = trial.init(c, algo, jax.random.PRNGKey(0), jnp.ones(12))
        s2, rec = trial.make_chunk(c, algo, walker, 1)(s)
        return s2, rec, trial.make_evaluate(c, algo, walker, 1)(s2)

    jaxpr = jax.make_jaxpr(f)([jnp.asarray(configs.check_key(cfg, k), jnp.float64) for k in keys]).jaxpr
    _, used = pe.dce_jaxpr(jaxpr, [True] * len(jaxpr.outvars))
    return {k.removeprefix("learn.") for k, u in zip(keys, used) if u}


@pytest.mark.parametrize("name", sorted(registry.ALGORITHMS))
def test_declared_reads_are_what_the_program_reads(name, walker):
    """Declared = the union over the protocols of what the traced program reads. (dHDP's
    w/human and wout/human share one program whose Mode.human is data, fixed per algorithm at
    init; traced with the algorithm's own static choice, the program reads what its trials do.)"""
    algo = dataclasses.replace(registry.get(name), human_switch=False)
    seen = set()
    for p in protocol.PROTOCOLS:
        seen |= _traced_reads(protocol.config(p).replace(steps=2), algo, walker)
    assert set(algo.reads) == seen


def _sweep(algos, grid):
    return {"algos": algos, "tasks": ["level"], "seeds": [0], "steps": 2, "eval_steps": 0,
            "impedances": {"file": str(QUICK), "rows": "0"}, "grid": grid}


@pytest.mark.parametrize("algos, key", [(["coma"], "learn.lr_robot"), (["cmarl", "maddpg"], "learn.coma_sigma"),
                                        (["single"], "learn.mu"), (["cmarl"], "learn.maddpg_lr_critic"),
                                        (["cmaes"], "learn.lr_robot"), (["coord"], "learn.cmaes_sigma"),
                                        (["random", "cmarl"], "learn.random_radius"), (["cmaes"], "learn.gamma")])
def test_a_grid_key_the_algorithm_does_not_read_is_refused(algos, key):
    with pytest.raises(ValueError, match="is not read by algorithm") as e:
        specs.for_sweep(_sweep(algos, {key: [0.1, 0.2]}))
    assert repr(key) in str(e.value)


def test_keys_the_tuners_read_are_accepted():
    s = specs.for_sweep(_sweep(["cmaes"], {"learn.cmaes_sigma": [0.5, 1.0, 2.0]}))
    assert len(s.points()) == 3
    s = specs.for_sweep(_sweep(["coord", "random"], {"learn.actuator_noise": [0.0, 0.01]}))
    assert len(s.points()) == 2


def test_keys_the_algorithms_read_are_accepted():
    s = specs.for_sweep(_sweep(["coma", "maddpg"], {"learn.cost_mix": [0.0, 0.5], "sim.sensor_noise_deg": [0.1, 0.2]}))
    assert len(s.points()) == 4
