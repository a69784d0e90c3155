"""Fixtures of the ManiSkill tests."""
import pytest


@pytest.fixture(scope="module")
def base():
    """One PickCube base world in this process (backend local, chunk_len 8) per module; closed after it."""
    from worldmodels.maniskill import settings as ms

    w = ms.make_base_world(backend="local", chunk_len=8)
    yield w
    w.close()
