"""Real crashes: a ``python -m bench toy`` process and a JSON writer killed with SIGKILL.

The resume tests elsewhere (tests/bench/test_runner.py, tests/bench/test_toy_e2e.py) stop a run
from inside Python, between two finished writes. Here the operating system kills real processes
at a moment they do not choose:

* ``test_sigkilled_bench_toy_resumes_without_loss_or_repeat``: a real ``python -m bench toy`` run
  (smoke profile: baseline decoding and Power-SMC with N = 8, 2 settings x 30 episodes, an
  untrained head via ``--policy-init random`` so that no training is needed) is SIGKILLed once some episodes are on
  disk and others are not; ``--resume`` then runs exactly the missing ones. Checked: the episode
  files that were on disk at the kill are untouched (same bytes, inode and mtime: not rewritten),
  the final set is complete, the resumed process wrote exactly the missing episodes, and every
  record equals that of an uninterrupted run of the same command (the only fields allowed to
  differ are the per-process ``session`` id and the measured ``wall_s``). With the untrained head
  every episode fails, so the success vectors alone could not tell one episode's keys from
  another's; the psmc records' diagnostics (minimum ESS fraction, resamplings) depend on the keys,
  and the test asserts that they vary, so running an episode with the wrong keys is caught.
* ``test_sigkilled_writer_leaves_a_whole_json_and_no_counted_temporary``: a process calling
  ``bench.store.write_json_atomic`` in a loop with a ~1 MB object is SIGKILLed while a temporary
  file is open (so the kill lands mid-write); the target is always a whole old or new JSON
  (also while it is being rewritten), the temporary is never counted as an episode and is removed
  when the folder is opened again.

Cost: three interpreter starts (killed run, then the resumed and the uninterrupted runs side by
side). They share the suite's JAX persistent compilation cache (the same compiled
programs: only the first process compiles; the psmc episode takes ~20 s to compile under a load
of 10), so the test takes 86-127 s measured under a load of 10-11 on 2 cores (an estimated
15-20 s idle: it is ~35 s of CPU). The writer test takes about a second.
"""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from bench.store import RunStore
from tests.helpers.paths import ROOT

SETTINGS = ("training", "unseen_position")
METHODS = ("baseline", "psmc")
EPISODES = 30  # 10-20 ms per episode: 1-3 s of episodes after the compilation
KILL_AT = 12  # episodes on disk before the kill (of 120): the kill lands in the first setting
VOLATILE = ("session", "wall_s")  # per process / measured; everything else is fixed by the keys


def _toy_cmd(out, *extra):
    return [sys.executable, "-m", "bench", "toy", "--profile", "smoke", "--settings", *SETTINGS,
            "--episodes", str(EPISODES), "--methods", *METHODS, "--policy-init", "random",
            "--out", str(out), "--no-progress", "--no-plot", "--bootstrap", "20", *extra]


def _episode_files(out):
    """{relative path: (bytes, inode, mtime_ns)} of the finished episode files (no temporaries)."""
    found = {}
    root = os.path.join(out, "episodes")
    for dirpath, _, names in os.walk(root):
        for name in names:
            if name.endswith(".json") and not name.startswith("."):
                path = os.path.join(dirpath, name)
                st = os.stat(path)
                with open(path, "rb") as f:
                    found[os.path.relpath(path, root)] = (f.read(), st.st_ino, st.st_mtime_ns)
    return found


def _count_episodes(out):
    n = 0
    for dirpath, _, names in os.walk(os.path.join(out, "episodes")):
        n += sum(1 for name in names if name.endswith(".json") and not name.startswith("."))
    return n


def _stable(raw: bytes) -> dict:
    rec = json.loads(raw)
    return {k: v for k, v in rec.items() if k not in VOLATILE}


def _env(tmp_path):
    """The processes share a JAX persistent compilation cache: the suite's (tests/conftest.py), else one here."""
    return {"JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax-cache"), **os.environ}


def _spawn(cmd, log, env):
    return subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)


@pytest.mark.slow
def test_sigkilled_bench_toy_resumes_without_loss_or_repeat(tmp_path):
    killed, reference = tmp_path / "killed", tmp_path / "reference"
    env = _env(tmp_path)
    total = len(SETTINGS) * len(METHODS) * EPISODES
    with open(tmp_path / "killed.log", "wb") as log_a, open(tmp_path / "reference.log", "wb") as log_b:
        proc = _spawn(_toy_cmd(killed), log_a, env)
        try:
            deadline = time.monotonic() + 240
            while _count_episodes(killed) < KILL_AT:
                assert proc.poll() is None, (tmp_path / "killed.log").read_text()[-3000:]
                assert time.monotonic() < deadline, "no episodes appeared in 240 s"
                time.sleep(0.002)
            os.kill(proc.pid, signal.SIGKILL)
            assert proc.wait(timeout=30) == -signal.SIGKILL
        finally:
            if proc.poll() is None:
                proc.kill()
        at_kill = _episode_files(killed)
        assert KILL_AT <= len(at_kill) < total, "the kill must land mid-run"
        assert os.path.exists(killed / ".lock")  # SIGKILL runs no clean-up: the resume takes the stale lock over

        ref = _spawn(_toy_cmd(reference), log_b, env)  # the uninterrupted run, beside the resume
        try:
            res = subprocess.run(_toy_cmd(killed, "--resume"), cwd=ROOT, capture_output=True, text=True,
                                 timeout=300, env=env)
            assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
            assert ref.wait(timeout=300) == 0, (tmp_path / "reference.log").read_text()[-3000:]
        finally:
            if ref.poll() is None:
                ref.kill()
    assert f"resuming: {len(at_kill)} episodes already on disk are kept, {total - len(at_kill)} to run" in res.stderr

    final = _episode_files(killed)
    # nothing lost, nothing rewritten: the kill-time files are byte-identical and never replaced
    for path, (raw, ino, mtime) in at_kill.items():
        assert final[path] == (raw, ino, mtime), f"{path} was rewritten by the resume"
    expected = {os.path.join(s, m, f"{e:05d}.json") for s in SETTINGS for m in METHODS for e in range(EPISODES)}
    assert set(final) == expected
    # nothing rerun: the resumed process wrote exactly the missing episodes, once each
    sessions = [json.loads(line) for line in open(killed / "sessions.jsonl")]
    assert sessions[-1]["written"] == total - len(at_kill)
    new_ids = {json.loads(raw)["session"] for p, (raw, _, _) in final.items() if p not in at_kill}
    assert new_ids == {sessions[-1]["session"]}
    # the same records as the uninterrupted run (episode keys fix everything but the volatile fields)
    uninterrupted = _episode_files(reference)
    assert set(uninterrupted) == expected
    for path in sorted(expected):
        assert _stable(final[path][0]) == _stable(uninterrupted[path][0]), path
    # power: the records depend on the episode keys (else equal records would prove nothing)
    ess = {json.loads(raw)["diagnostics"]["ess_min_frac"] for p, (raw, _, _) in final.items() if "psmc" in p}
    assert len(ess) > EPISODES
    assert not os.path.exists(killed / ".lock")


WRITER = r"""
import os, sys
from bench.store import write_json_atomic
path = sys.argv[1]
i = 0
while True:
    write_json_atomic(path, {"version": i, "payload": [i] * 150_000})
    print(i, flush=True)
    i += 1
"""


def _check_whole(path):
    """The target parses and is one consistent version (never a mix or a prefix)."""
    with open(path) as f:
        obj = json.load(f)
    assert set(obj) == {"version", "payload"} and len(obj["payload"]) == 150_000
    assert set(obj["payload"]) == {obj["version"]}
    return obj["version"]


@pytest.mark.parametrize("kill_after_versions", [1, 3])
def test_sigkilled_writer_leaves_a_whole_json_and_no_counted_temporary(tmp_path, kill_after_versions):
    out = str(tmp_path / "run")
    config = {"run": "crash", "seed": 0, "methods": {"psmc": {"num_particles": 8}}}
    with RunStore.open(out, config, resume=False) as st:
        st.write({"setting": "training", "method": "psmc", "episode": 0, "success": [1]})
        target = st.episode_path("training", "psmc", 1)
    folder = os.path.dirname(target)
    proc = subprocess.Popen([sys.executable, "-c", WRITER, target], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        for _ in range(kill_after_versions):  # these versions are whole on disk
            assert proc.stdout.readline().strip(), "writer died"
        seen = {_check_whole(target)}
        # kill while a temporary is open, i.e. mid-write (between open(tmp) and os.replace)
        deadline = time.monotonic() + 60
        while not [n for n in os.listdir(folder) if ".tmp" in n]:
            assert time.monotonic() < deadline and proc.poll() is None
            if os.path.exists(target):
                seen.add(_check_whole(target))  # a reader racing the writer sees whole versions only
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    last = _check_whole(target)
    assert last >= kill_after_versions - 1 and last >= max(seen)
    leftovers = [n for n in os.listdir(folder) if n.startswith(".") and ".tmp" in n]
    assert leftovers, "the kill should have left the unfinished temporary"
    reader = RunStore.open_readonly(out)  # reads the folder as the kill left it
    assert reader.finished("training", "psmc") == {0, 1}  # the temporary is not an episode
    assert reader.load("training", "psmc")[0]["episode"] == 0 and _check_whole(target) == last
    with RunStore.open(out, config, resume=True) as st:
        assert st.finished("training", "psmc") == {0, 1}
    assert sorted(os.listdir(folder)) == ["00000.json", "00001.json"]  # temporaries removed on open
