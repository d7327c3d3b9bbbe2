"""One program per learner: `hpcjax train`, a sweep and a reproduction take the task as an
argument of their compiled programs, so a second command of the same algorithm, config and
shapes on another task is served from the persistent compilation cache (issue 36)."""
import pytest

from hpcjax import run
from hpcjax.run import spec

QUICK = "experiments/quick_impedances.csv"


@pytest.mark.slow
def test_train_on_a_second_task_compiles_no_walking_program(tmp_path):
    timing = {}
    for task in ("level", "ramp"):
        s = spec.for_train(algo="cmarl", task=task, impedances=QUICK, rows="0:2", seeds=1, steps=4, chunk=2,
                           eval_steps=2)
        out = run.execute(s, tmp_path / task, progress=False)
        (group,) = out["groups"].values()
        timing[task] = group["cmarl"]["timing"]["compiled"]
    # the learning chunk (the one program that walks; the evaluation pass runs it too) came from
    # the cache; what may compile again are the small programs JAX's cache skips (under 1 s)
    assert timing["ramp"]["chunk"]["from_cache"], timing["ramp"]
    assert {k for k, v in timing["ramp"].items() if not v["from_cache"]} <= {"init", "evaluate", "put"}, timing["ramp"]
