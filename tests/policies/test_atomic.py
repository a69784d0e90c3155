"""policies.atomic.atomic_open: whole files or none, text and binary."""
import os

import numpy as np
import pytest

from policies.atomic import atomic_open


def test_a_block_that_raises_leaves_the_old_file_and_a_finished_one_replaces_it(tmp_path):
    path = tmp_path / "sub" / "a.json"  # the folder is made
    with atomic_open(path) as f:
        f.write("old")
    with pytest.raises(RuntimeError):
        with atomic_open(path) as f:
            f.write("half of the new")
            raise RuntimeError("killed mid-write")
    assert path.read_text() == "old"
    assert sorted(os.listdir(path.parent)) == [f".a.json.tmp{os.getpid()}", "a.json"]  # the raised block's temporary
    with atomic_open(path, "wb") as f:
        np.save(f, np.arange(3))
    assert np.array_equal(np.load(path), np.arange(3))
    assert os.listdir(path.parent) == ["a.json"]


def test_a_mode_other_than_a_whole_write_is_refused(tmp_path):
    for mode in ("a", "r", "w+"):
        with pytest.raises(ValueError, match="mode must be 'w' or 'wb'"):
            with atomic_open(tmp_path / "x", mode):
                pass
    assert not os.listdir(tmp_path)
