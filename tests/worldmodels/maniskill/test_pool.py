"""The CPU worker pool against the real ManiSkill simulator: the same results as one process, for even,
uneven and one-particle batches. The pool's fault handling (a crashed or hung worker restarted and its
slice retried, repeated failure a clear error, a worker's exception re-raised) belongs to the shared
executor class and is planted on a simulator whose workers start faster: tests/worldmodels/test_executors.py."""
from __future__ import annotations

import jax
import pytest


from worldmodels.maniskill import settings as ms
from tests.helpers.executor_batches import leaves_equal

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]

N = 6


@pytest.fixture(scope="module")
def worlds(fixed_schedule_pool):
    """(one process, the pool of 2 workers): the same base world, chunks of one step."""
    local = ms.make_base_world(backend="local", chunk_len=1)
    yield local, fixed_schedule_pool
    local.close()



def test_pool_gives_the_same_results_as_one_process(worlds, batch, reference):
    _, pool = worlds
    assert pool.executor.num_workers == 2 and len(set(pool.executor.pids)) == 2
    got = jax.jit(jax.vmap(pool.step))(*batch)
    assert leaves_equal(got, reference)
    # uneven and tiny batches split correctly too (3 particles over 2 workers, 1 particle)
    for n in (3, 1):
        sub = jax.tree.map(lambda x: x[:n], batch)
        ref = jax.tree.map(lambda x: x[:n], reference)
        assert leaves_equal(jax.vmap(pool.step)(*sub), ref)
