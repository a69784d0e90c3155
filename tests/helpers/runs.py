"""Running an Experiment into a run folder and reading its episode files back (bench's tests)."""
import json
import os

from bench.experiment import run_config, run_experiment
from bench.store import RunStore


def run(exp, out, resume=False, **kw):
    """``run_experiment(exp)`` into the run folder ``out`` (quietly); returns its result."""
    with RunStore.open(str(out), run_config(exp), resume=resume) as store:
        return run_experiment(exp, store, progress=False, log=lambda s: None, **kw)


def load(out) -> dict:
    """{(setting, method, episode): the episode's record} of every episode file under ``out``."""
    found = {}
    for root, _, names in os.walk(os.path.join(out, "episodes")):
        for n in names:
            with open(os.path.join(root, n)) as f:
                r = json.load(f)
            found[(r["setting"], r["method"], r["episode"])] = r
    return found
