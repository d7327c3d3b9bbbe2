"""Pre-training the `authors` human (hpcjax.env.human), whose trained weights the authors did not
publish (MARL_framework.m l.78 loads `your_own_training_Data.mat`). `hpcjax pretrain-human`
runs this and writes models/human_authors.npz; a test checks that it gives the shipped file.

The procedure (every number a field of Pretrain): one human learns alone, walk after walk, by
its own dHDP (hpcjax.learn.human) on its own cost 25 (state_h / 2 cm)^2, with the prosthesis
held at an initial impedance (nobody tunes it). `episodes` episodes of `steps` walks each on
level ground; episode e puts the prosthesis at row e mod n of experiments/quick_impedances.csv
and starts the intact impedance at target x (1 + U(-spread, spread)) per entry, so the human
meets step lengths on both sides of lambda_o. At each walk the human acts with exploration,
a = clip(pi(s) + noise N(0, 1), -1, 1), moves its impedance by a * bounds * 0.3 inside the
intact box and learns on the transition it saw (not across an episode's start or an invalid
gait). The networks at the end are frozen: they are the `authors` human of every trial.

`assess` measures what the frozen human does (written beside the weights and in docs/human_study.md):
from `starts` perturbed intact impedances it walks `steps` times, against a human that keeps
its starting impedance.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hpcjax import io
from hpcjax.control import fsic
from hpcjax.env import human as env_human
from hpcjax.env import rollout
from hpcjax.learn import human as human_learner
from hpcjax.sim import model, tasks

PROSTHESIS_CSV = Path(__file__).resolve().parents[2] / "experiments" / "quick_impedances.csv"
# the simulator the shipped weights were pretrained on (the closed form in XLA, before the
# native walk became the default): regenerating them byte for byte walks the same walks
SIM = rollout.SimConfig(backend="analytic")


@dataclasses.dataclass(frozen=True)
class Pretrain:
    seed: int = 0
    episodes: int = 40
    steps: int = 15  # walks per episode
    spread: float = 0.1  # the intact impedance starts at target x (1 + U(-spread, spread))
    noise: float = 0.2  # exploration, std in network units
    lr: float = 0.1
    gamma: float = 0.9
    human_range: float = 0.3  # the intact box (TrialConfig.human_range)
    lam_ref: float = 0.75


def _walk(w, sim, task, prosthesis, intact):
    g = rollout.clean_features(sim, rollout.simulate(w, sim, task, prosthesis, 0.0, intact))
    return g


def _starts(key, n: int, spread: float):
    t = np.asarray(fsic.TARGET)
    return t * (1.0 + jax.random.uniform(key, (n, 12), minval=-spread, maxval=spread))


def pretrain(p: Pretrain = Pretrain(), prosthesis=None) -> tuple[dict, dict]:
    """-> (weights {'actor', 'critic'} as NumPy float64, history {'s', 'valid'} per walk)."""
    w, sim, task = model.load(), SIM, tasks.get("level")
    pros = np.asarray(io.read_impedance_csv(PROSTHESIS_CSV) if prosthesis is None else prosthesis, np.float64)
    key = jax.random.PRNGKey(p.seed)
    k_net, k_start, k_noise = jax.random.split(key, 3)
    starts = _starts(k_start, p.episodes, p.spread)
    pros_ep = jnp.asarray(pros[np.arange(p.episodes) % len(pros)])

    def walk_step(carry, k):
        nets, imp, s, a, have_prev, prosthesis = carry
        g = _walk(w, sim, task, prosthesis, imp)
        ok = g.valid & jnp.isfinite(g.intact.step)
        sh = jnp.where(ok, env_human.state(g.intact.step, p.lam_ref), 0.0)
        nets = human_learner.update(nets, s, a, env_human.own_cost(sh), sh, have_prev & ok, p.lr, p.gamma)
        a_new = env_human.policy(nets["actor"], sh) + p.noise * jax.random.normal(k, (4, 3))
        a_new = jnp.where(ok, jnp.clip(a_new, -1.0, 1.0), 0.0)
        imp_new, _ = env_human.next_impedance(imp, a_new, p.human_range)
        return (nets, jnp.where(ok, imp_new, imp), sh, a_new, ok, prosthesis), (sh, ok)

    def episode(nets, xs):
        start, prosthesis, k = xs
        carry = (nets, start, jnp.zeros(()), jnp.zeros((4, 3)), jnp.zeros((), bool), prosthesis)
        carry, hist = jax.lax.scan(walk_step, carry, jax.random.split(k, p.steps))
        return carry[0], hist

    run = jax.jit(lambda nets, xs: jax.lax.scan(episode, nets, xs))
    nets, (s_hist, ok_hist) = run(human_learner.fresh(k_net), (starts, pros_ep, jax.random.split(k_noise, p.episodes)))
    weights = jax.tree.map(lambda a: np.asarray(a, np.float64), nets)
    return weights, {"s": np.asarray(s_hist), "valid": np.asarray(ok_hist)}


def assess(weights: dict, starts: int = 16, steps: int = 20, seed: int = 1, spread: float = 0.1,
           human_range: float = 0.3, lam_ref: float = 0.75) -> dict:
    """What the frozen human does, prosthesis at the target: from `starts` intact impedances
    (target x (1 + U(-spread, spread))) it walks `steps` times acting noise-free, beside a
    human that keeps its starting impedance. Means over starts of |lambda_i - lambda_o| (m)
    at the first and over the last 5 walks, of |a_h| and of the entries held at the box."""
    w, sim, task = model.load(), SIM, tasks.get("level")
    imp0 = _starts(jax.random.PRNGKey(seed), starts, spread)
    actor = jax.tree.map(jnp.asarray, weights["actor"])
    pros = jnp.asarray(fsic.TARGET)

    def one(imp_start, acting: bool):
        def step(imp, _):
            g = _walk(w, sim, task, pros, imp)
            ok = g.valid & jnp.isfinite(g.intact.step)
            sh = jnp.where(ok, env_human.state(g.intact.step, lam_ref), 0.0)
            a = jnp.where(ok & acting, env_human.policy(actor, sh), 0.0)
            new, held = env_human.next_impedance(imp, a, human_range)
            return jnp.where(ok, new, imp), (jnp.abs(g.intact.step - lam_ref), jnp.mean(jnp.abs(a)), jnp.sum(held), ok)

        return jax.lax.scan(step, imp_start, None, length=steps)[1]

    out = {}
    for name, acting in (("acting", True), ("still", False)):
        err, amag, held, ok = jax.jit(jax.vmap(lambda s: one(s, acting)))(imp0)
        err = np.where(np.asarray(ok), np.asarray(err), np.nan)
        out[name] = {"step_error_first_m": float(np.nanmean(err[:, 0])),
                     "step_error_last5_m": float(np.nanmean(err[:, -5:])),
                     "mean_abs_action": float(np.mean(np.asarray(amag))),
                     "held_entries_per_walk": float(np.mean(np.asarray(held))),
                     "valid_fraction": float(np.mean(np.asarray(ok)))}
    out["settings"] = {"starts": starts, "steps": steps, "seed": seed, "spread": spread}
    return out


def write(path, p: Pretrain = Pretrain()) -> tuple[dict, dict]:
    """Pre-train, assess and write the weights (npz, atomically) and the assessment (JSON beside it)."""
    weights, hist = pretrain(p)
    quality = assess(weights, human_range=p.human_range, lam_ref=p.lam_ref)
    path = Path(path)
    env_human.save_weights(path, weights, procedure="hpcjax.train.human_pretrain", **dataclasses.asdict(p))
    io.atomic_write_json(path.with_suffix(".json"), {
        "procedure": "hpcjax.train.human_pretrain.Pretrain", "settings": dataclasses.asdict(p),
        "weights_sha256": env_human.weights_sha256(path),
        "weights_abs_max": {f"{net}/{k}": float(np.abs(a).max()) for net in weights for k, a in weights[net].items()},
        "pretraining": {"walks": int(hist["valid"].size), "valid_walks": int(hist["valid"].sum()),
                        "mean_abs_state_first_episode": float(np.mean(np.abs(hist["s"][0]))),
                        "mean_abs_state_last_episode": float(np.mean(np.abs(hist["s"][-1])))},
        "assessment": quality})
    return weights, quality
