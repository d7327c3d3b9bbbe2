"""One dHDP critic update and one actor update against the authors' own network classes run in
GNU Octave (`tools/octave/dhdp_reference.m` made `tests/data/authors_dhdp_updates.json`): the
port of the update order (rule 6) and of the networks' arithmetic (rule 7,
`learn.gradients = "authors"`) is checked against their numbers, not our reading of them."""
import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from hpcjax import learn
from hpcjax.learn import dhdp

DATA = json.loads((Path(__file__).parent / "data" / "authors_dhdp_updates.json").read_text())
CASES = DATA["cases"]
V_COLUMN = 4  # our critic reads [x (4); v; u (3)]; the authors' single-agent critic [x; u]


def ours(before: dict) -> dict:
    """The authors' weights (MATLAB layout: rows = inputs) as our per-phase pytree, on 4 phases."""
    w1c = np.asarray(before["critic_W1"]).T  # (6, 7)
    w1c = np.insert(w1c, V_COLUMN, 0.0, axis=1)  # the v input is 0 without the human
    tile = lambda a: jnp.asarray(np.broadcast_to(a, (4,) + a.shape).copy())
    return {
        "critic": {"W1": tile(w1c), "W2": tile(np.asarray(before["critic_W2"]).T)},
        "robot": {"W1": tile(np.asarray(before["actor_W1"]).T), "W2": tile(np.asarray(before["actor_W2"]).T)},
        "human": {"W1": jnp.zeros((4, 6, 2)), "W2": jnp.zeros((4, 1, 6))},
    }


def run(case, actor_rule):
    cfg = learn.LearnConfig(gamma=DATA["gamma"], lr_critic=DATA["lr"], lr_robot=DATA["lr"], activation="tansig",
                            gradients="authors", critic_action="policy", actor_state="new", actor_rule=actor_rule)
    p = ours(case["before"])
    state = dhdp.DHDPState(critic=p["critic"], robot=p["robot"], human=p["human"], activation="tansig",
                           gradients="authors")
    x_prev = jnp.broadcast_to(jnp.asarray(case["prev_state"]), (4, 4))
    x = jnp.broadcast_to(jnp.asarray(case["state"]), (4, 4))
    U = jnp.full(4, case["reinforcement"])
    z = jnp.zeros(2)
    new, info = dhdp.update(state, cfg, x_prev, z, jnp.zeros((4, 3)), jnp.zeros(4), U, x, z, use_human=False)
    return state, new, info


def test_reference_data_is_the_authors():
    assert "Octave" in DATA["source"] and len(CASES) >= 3
    assert DATA["gamma"] == 0.9 and DATA["lr"] == 0.1


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_critic_update_and_published_actor_match_octave(case):
    state, new, _ = run(case, "published")
    u_prev = dhdp.act(state, jnp.broadcast_to(jnp.asarray(case["prev_state"]), (4, 4)), jnp.zeros(2), False)[0]
    np.testing.assert_allclose(u_prev[0], case["prev_action"], rtol=0, atol=1e-12)
    after = case["after_update"]
    np.testing.assert_allclose(np.delete(new.critic["W1"][0], V_COLUMN, axis=1).T, after["critic_W1"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(new.critic["W2"][0].T, after["critic_W2"], rtol=0, atol=1e-10)
    # the published actor update has an empty target and stops at its first epoch
    np.testing.assert_array_equal(new.robot["W1"][0].T, after["actor_W1"])
    np.testing.assert_array_equal(new.robot["W2"][0].T, after["actor_W2"])
    np.testing.assert_array_equal(new.robot["W1"], state.robot["W1"])


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_paper_actor_update_matches_octave(case):
    """The actor with the paper's target (Q -> 0), through the updated critic, at the new state."""
    _, new, info = run(case, "paper")
    after = case["after_paper_actor"]
    np.testing.assert_allclose(new.robot["W1"][0].T, after["actor_W1"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(new.robot["W2"][0].T, after["actor_W2"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(new.critic["W2"][0].T, case["after_update"]["critic_W2"], rtol=0, atol=1e-10)
