"""The resumable run folder: atomic episode files, config check on --resume, lock, leftovers."""
import json
import os
import re
import socket
import subprocess
import sys

import pytest

from bench.store import ConfigMismatchError, RunFolderError, RunStore, write_json_atomic

CONFIG = {"run": "t", "seed": 0, "methods": {"psmc": {"num_particles": 64}}}


def rec(e, method="psmc", setting="training"):
    return {"setting": setting, "method": method, "episode": e, "success": [0, 1], "wall_s": 0.1}


def test_write_then_resume_keeps_episodes(tmp_path):
    out = str(tmp_path / "run")
    with RunStore.open(out, CONFIG, resume=False) as st:
        st.write(rec(0))
        st.write(rec(3))
        with pytest.raises(RunFolderError, match="refusing to repeat"):
            st.write(rec(3))
    with RunStore.open(out, CONFIG, resume=True) as st:
        assert st.finished("training", "psmc") == {0, 3}
        assert [r["episode"] for r in st.load("training", "psmc")] == [0, 3]
        assert [r["episode"] for r in st.load("training", "psmc", range(2))] == [0]
    assert json.load(open(os.path.join(out, "config.json"))) == CONFIG


def test_existing_run_without_resume_is_refused(tmp_path):
    out = str(tmp_path / "run")
    RunStore.open(out, CONFIG, resume=False).close()
    with pytest.raises(RunFolderError, match="--resume"):
        RunStore.open(out, CONFIG, resume=False)


def test_resume_with_other_config_names_the_difference(tmp_path):
    out = str(tmp_path / "run")
    RunStore.open(out, CONFIG, resume=False).close()
    other = {**CONFIG, "methods": {"psmc": {"num_particles": 16}}}
    with pytest.raises(ConfigMismatchError, match=r"methods\.psmc\.num_particles: 64 in the folder != 16 now"):
        RunStore.open(out, other, resume=True)


def test_a_resume_whose_fingerprints_alone_differ_says_the_options_cannot_help_and_which_cache_can(tmp_path):
    # The same options retrain a policy to other bits on another CPU or core count (docs/benchmark.md): "use the
    # same options" would send the user in a circle, so the refusal names the caches that made the folder.
    out = str(tmp_path / "run")
    made = {**CONFIG, "policy": {"fingerprint": "aaaa", "data_hash": "cccc", "seed": 0},
            "world": {"fingerprint": "wwww", "learned_model": {"fingerprint": "llll"}}}
    RunStore.open(out, made, resume=False).close()
    policy = {**made, "policy": {"fingerprint": "bbbb", "data_hash": "dddd", "seed": 0}}  # Meta-World's: data too
    with pytest.raises(ConfigMismatchError, match=r"another CPU or core count.*the code and the --policy-cache that "
                                                  r"made the folder.*\n  policy\.data_hash: 'cccc'.*\n  policy\.fingerprint: 'aaaa'") as err:
        RunStore.open(out, policy, resume=True)
    assert "--learned-cache" not in str(err.value) and "or the same options" not in str(err.value)
    both = {**policy, "world": {"fingerprint": "wwww", "learned_model": {"fingerprint": "mmmm"}}}
    with pytest.raises(ConfigMismatchError, match="the code and the --policy-cache and the --learned-cache that made"):
        RunStore.open(out, both, resume=True)
    world = {**made, "world": {"fingerprint": "xxxx", "learned_model": {"fingerprint": "llll"}}}
    with pytest.raises(ConfigMismatchError, match="resume with the code that made the folder"):
        RunStore.open(out, world, resume=True)
    # an option that differs as well: the ordinary advice
    seed = {**policy, "seed": 1}
    with pytest.raises(ConfigMismatchError, match="use another --out or the same options") as err:
        RunStore.open(out, seed, resume=True)
    assert "core count" not in str(err.value)


def test_killed_writer_leaves_no_episode_and_temporaries_are_cleaned(tmp_path):
    out = str(tmp_path / "run")
    with RunStore.open(out, CONFIG, resume=False) as st:
        st.write(rec(0))
        folder = os.path.dirname(st.episode_path("training", "psmc", 1))
    # what a kill during json.dump leaves behind: a partial temporary file, never the episode name
    with open(os.path.join(folder, ".00001.json.tmp999"), "w") as f:
        f.write('{"episode": 1, "succ')
    with RunStore.open(out, CONFIG, resume=True) as st:
        assert st.finished("training", "psmc") == {0}
        assert not [n for n in os.listdir(folder) if n.startswith(".")]


def test_lock_refuses_a_live_writer_and_takes_over_a_dead_one(tmp_path):
    out = str(tmp_path / "run")
    lock = os.path.join(out, ".lock")
    RunStore.open(out, CONFIG, resume=False).close()
    # a writer in another process: refused, naming it, while it lives; taken over once it is killed
    writer = subprocess.Popen([sys.executable, "-c", "import time; from bench.store import RunStore; "
                               f"s = RunStore.open({out!r}, {CONFIG!r}, resume=True); print('ready', flush=True); "
                               "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline() == "ready\n"
        with pytest.raises(RunFolderError, match=rf"being written by another process \(pid {writer.pid} on host "
                                                 rf"'{re.escape(socket.gethostname())}', which holds .*\.lock\); wait"):
            RunStore.open(out, CONFIG, resume=True)
    finally:
        writer.kill()
        writer.wait()
    assert os.path.exists(lock)  # SIGKILL removed nothing, but the kernel released the lock
    second = RunStore.open(out, CONFIG, resume=True)
    with pytest.raises(RunFolderError, match=f"pid {os.getpid()} on host"):  # one process, two writers: refused
        RunStore.open(out, CONFIG, resume=True)
    second.close()
    assert not os.path.exists(lock)
    # a lock file nobody holds, written on another host or container (a pid that means nothing here, or a
    # garbled file): taken over (a pid-file lock refused the first and left it to be removed by hand)
    for left in ('{"pid": 1, "host": "another-host"}', "garbage"):
        with open(lock, "w") as f:
            f.write(left)
        RunStore.open(out, CONFIG, resume=True).close()
        assert not os.path.exists(lock)


def test_unsafe_names_and_readonly_open(tmp_path):
    out = str(tmp_path / "run")
    with pytest.raises(RunFolderError, match="holds no run"):
        RunStore.open_readonly(out)
    with RunStore.open(out, CONFIG, resume=False) as st:
        with pytest.raises(ValueError, match="setting name"):
            st.write(rec(0, setting="../evil"))
    assert RunStore.open_readonly(out).config == CONFIG


class Unserialisable:
    """json.dump raises TypeError on reaching it, after writing the keys sorted before it."""


def test_write_json_atomic_replaces_whole_file(tmp_path):
    path = str(tmp_path / "x.json")
    write_json_atomic(path, {"a": 1})
    write_json_atomic(path, {"b": [1, 2]})
    assert json.load(open(path)) == {"b": [1, 2]}
    assert os.listdir(tmp_path) == ["x.json"]
    # a crash inside json.dump (here: a value it cannot encode, met after "c" is written) must leave
    # the old file whole; a plain open(path, "w") + json.dump would leave it truncated or half-written
    with pytest.raises(TypeError):
        write_json_atomic(path, {"c": list(range(1000)), "z": Unserialisable()})
    assert json.load(open(path)) == {"b": [1, 2]}
    assert [n for n in os.listdir(tmp_path) if ".tmp" not in n] == ["x.json"]  # leftovers: temporaries only
    write_json_atomic(path, {"d": 3})  # and the next write still replaces it
    assert json.load(open(path)) == {"d": 3}


def test_methods_are_compared_by_name_and_new_ones_added(tmp_path):
    out = str(tmp_path / "run")
    RunStore.open(out, CONFIG, resume=False).close()
    grown = {**CONFIG, "methods": {"psmc": {"num_particles": 64}, "mh": {"num_steps": 64}}}
    RunStore.open(out, grown, resume=True).close()
    assert json.load(open(os.path.join(out, "config.json")))["methods"] == grown["methods"]
    # a later run with fewer methods keeps the folder's record of all of them
    RunStore.open(out, CONFIG, resume=True).close()
    assert set(json.load(open(os.path.join(out, "config.json")))["methods"]) == {"psmc", "mh"}
    with pytest.raises(ConfigMismatchError, match=r"methods\.mh\.num_steps"):
        RunStore.open(out, {**CONFIG, "methods": {"mh": {"num_steps": 8}}}, resume=True)


def test_a_corrupt_episode_file_is_set_aside_and_counts_as_pending(tmp_path):
    """A truncated episode file (a disk fault, not a kill: kills leave only temporaries) is never
    returned by ``load``, no longer counts as finished (so a resume runs it again: the pending set is
    range(3) minus what ``finished`` reports, computed here by hand), and is kept aside as .corrupt."""
    out = str(tmp_path / "run")
    with RunStore.open(out, CONFIG, resume=False) as st:
        for e in range(3):
            st.write(rec(e))
        path = st.episode_path("training", "psmc", 1)
    with open(path, "w") as f:
        f.write('{"episode": 1, "succ')
    with RunStore.open(out, CONFIG, resume=True) as st:
        assert [r["episode"] for r in st.load("training", "psmc")] == [0, 2]
        assert st.finished("training", "psmc") == {0, 2}
        assert [e for e in range(3) if e not in st.finished("training", "psmc")] == [1]
        assert os.path.exists(path + ".corrupt") and not os.path.exists(path)
        st.write(rec(1))  # the rerun episode is written, not refused as a repeat
        assert [r["episode"] for r in st.load("training", "psmc")] == [0, 1, 2]
