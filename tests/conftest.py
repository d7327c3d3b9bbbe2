import os
import sys

# The suite does not depend on the user's environment: JAX's, XLA's and hpcjax's own variables
# are cleared before JAX starts (here and in every subprocess, which inherits this environment),
# then the ones the tests assume are set. HPCJAX_CACHE_DIR and HPCJAX_KERNEL_CACHE stay: where
# compiled programs and native kernels are kept changes no result (.ci/run points both at empty
# folders).
# A test's own subprocess that imports this file again (tests/test_trial_bits.py's 2 devices)
# inherits the cleaned environment with the test's additions: the marker keeps those.
KEPT = ("HPCJAX_CACHE_DIR", "HPCJAX_KERNEL_CACHE", "HPCJAX_TESTS_ENV")
if os.environ.get("HPCJAX_TESTS_ENV") != "clean":
    for _name in [k for k in os.environ if k.startswith(("JAX_", "HPCJAX_", "XLA_")) and k not in KEPT]:
        del os.environ[_name]
    os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=true"
    os.environ["JAX_PLATFORMS"] = "cpu"  # the device counts and bit-for-bit checks are the CPU's
    # the `hpcjax` command splits the CPU into one device per core by default; the tests' subprocess
    # runs keep one device unless a test asks for more (tests/test_environment.py checks the default)
    os.environ["HPCJAX_HOST_DEVICES"] = "1"
    os.environ["HPCJAX_TESTS_ENV"] = "clean"
sys.path.insert(0, os.path.dirname(__file__))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import hpcjax  # noqa: E402

hpcjax.configure()  # float64 and the compilation cache, as every command does
from hpcjax.env import rollout  # noqa: E402
from hpcjax.sim import model, tasks  # noqa: E402


@pytest.fixture(scope="session")
def walker():
    return model.load()


@pytest.fixture(scope="session")
def sim_cfg():
    return rollout.SimConfig()


@pytest.fixture(scope="session")
def simulate_batch(walker, sim_cfg):
    """jit(vmap(simulate)) on the level task; one compile per batch shape."""
    return make_simulate_batch(walker, sim_cfg)


def make_simulate_batch(walker, sim_cfg):
    """imps (B, 12) -> (traces, gait features) on the level task, as NumPy."""
    f = jax.jit(jax.vmap(lambda imp: rollout.simulate(walker, sim_cfg, tasks.get("level"), imp)))

    def run(imps):
        tr = f(np.asarray(imps, dtype=np.float64))
        g = jax.jit(jax.vmap(lambda t: rollout.gait_features(sim_cfg, t)))(tr)
        return jax.tree.map(np.asarray, tr), jax.tree.map(np.asarray, g)

    return run
