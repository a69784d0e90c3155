"""The samplers' outputs for fixed keys, pinned: a refactoring of psmc (the init / step split, the MH block loop,
the shared proposal and pytree helpers) must give the same tokens, ancestors, resampling decisions and
acceptances bit for bit and the same weights and evidence to float32 rounding (1e-6 relative: a reordered
sum may move the last bit; a changed formula moves them by far more).

The pins (tests/psmc/data/pinned_outputs.json) were written by this test with ``PSMC_PIN_UPDATE=1``; rewrite
them only for a change that is meant to change what the samplers compute, and say so in the commit.
"""
import json
import os
from pathlib import Path

import jax
import numpy as np

import psmc
from tests.helpers.tabular_problems import random_problem

PINS = Path(__file__).parent / "data" / "pinned_outputs.json"
PROBLEM = random_problem(11, 4, 2, 3)
CASES = {
    "psmc_ramp": psmc.PowerSMCConfig(num_particles=16, horizon=5, ramp_chunks=3, resample_every=1, ess_threshold=0.8),
    "psmc_adaptive_full_topk": psmc.PowerSMCConfig(num_particles=16, horizon=5, schedule="adaptive", target="full",
                                                   top_k=2, resample_every=2),
    "mh_blocks": psmc.MHConfig(horizon=5, block_size=2, num_steps=6),
}
INTS = ("tokens", "ancestors", "resampled")
FLOATS = ("log_weights", "log_evidence", "ess", "acceptance_rate", "log_q")


def _outputs(name, config) -> dict:
    run = psmc.mh_plan if isinstance(config, psmc.MHConfig) else psmc.power_smc
    out = jax.jit(run)(jax.random.key(5), PROBLEM.policy, PROBLEM.world, PROBLEM.state0, config)
    fields = out._asdict()
    return {k: np.asarray(fields[k]).tolist() for k in INTS + FLOATS if k in fields}


def test_the_samplers_give_the_pinned_outputs():
    got = {name: _outputs(name, config) for name, config in CASES.items()}
    if os.environ.get("PSMC_PIN_UPDATE") == "1":
        PINS.write_text("{\n" + ",\n".join(  # one line per output field: readable diffs
            f" {json.dumps(name)}: {{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in fields.items())
            + "\n }" for name, fields in got.items()) + "\n}\n")
    pins = json.loads(PINS.read_text())
    assert set(pins) == set(CASES)
    for name, fields in pins.items():
        assert set(fields) == set(got[name]), name
        for k, want in fields.items():
            if k in INTS:
                np.testing.assert_array_equal(np.asarray(got[name][k]), np.asarray(want), err_msg=f"{name}.{k}")
            else:
                np.testing.assert_allclose(np.asarray(got[name][k], np.float64), np.asarray(want, np.float64),
                                           rtol=1e-6, atol=1e-6, err_msg=f"{name}.{k}")
