"""The OpenSim fidelity tests of tests/test_sim_fidelity.py, run on the native walk
(SimConfig.backend="native")."""
import pytest

from hpcjax.env import rollout
from hpcjax.sim import native
from test_sim_fidelity import (  # noqa: F401 (collected here with this module's fixtures)
    TASK_REFS, check_task_against_opensim, opensim_batch, test_features_match_opensim,
    test_matches_authors_traces, test_sensitivity_signs)

pytestmark = pytest.mark.skipif(not native.available(), reason="no C++ compiler for the native walk")


@pytest.fixture(scope="module")
def sim_cfg():
    return rollout.SimConfig(backend="native")


@pytest.fixture(scope="module")
def simulate_batch(walker, sim_cfg):
    """conftest's simulate_batch on the native walk."""
    import conftest

    return conftest.make_simulate_batch(walker, sim_cfg)


@pytest.mark.parametrize("task,impedance,path", TASK_REFS, ids=[p.stem for _, _, p in TASK_REFS])
def test_native_task_features_match_opensim(task, impedance, path):
    """test_sim_fidelity.test_task_features_match_opensim on the native walk."""
    check_task_against_opensim(task, impedance, path, "native")
