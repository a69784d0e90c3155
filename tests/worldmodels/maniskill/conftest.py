"""Fixtures of the ManiSkill tests."""
import pytest


@pytest.fixture(scope="module")
def base():
    """One PickCube base world in this process (backend local, chunk_len 8) per module; closed after it."""
    from worldmodels.maniskill import settings as ms

    w = ms.make_base_world(backend="local", chunk_len=8)
    yield w
    w.close()


@pytest.fixture(scope="package")
def fixed_schedule_pool():
    """The base world (task hook, chunks of one step) on a pool of 2 workers with one static slice each:
    the fixed schedule the base policy's data are collected on. One per run for test_pool.py and
    test_determinism.py (one xdist group, so one worker builds it: a ManiSkill pool costs ~20 s)."""
    from worldmodels.maniskill import settings as ms

    w = ms.make_base_world(backend="pool", num_workers=2, slices_per_worker=1, chunk_len=1)
    yield w
    w.close()
