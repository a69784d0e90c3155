"""psmc.sharding: Power-SMC with its particle axis sharded over a 2-device mesh gives the same plans
as one device for the same keys, resampling included (resampling at every chunk, kappa = 1). Runs in
a subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=2 (the flag must be set before
JAX starts), on a tabular world; also checked there: the outputs stay sharded (N / 2 particles per
device), the compiled chunk loop works on N / 2 particles per device (the layout propagated into
the loop, not only the outputs), a new alpha / kappa / key does not recompile, and bad input is named."""
import json
import os
import subprocess
import sys

import pytest

from tests.helpers.paths import ROOT

pytestmark = pytest.mark.xdist_group("sharding")  # the module's one subprocess report: one xdist worker

SCRIPT = r"""
import json, re
import jax, jax.numpy as jnp, numpy as np
import psmc
from psmc.sharding import _sharded, particle_mesh, sharded_power_smc
from jax.sharding import NamedSharding, PartitionSpec
from policies.tabular import TabularPolicy
from worldmodels.discrete import TabularWorld

report = {"devices": len(jax.devices())}
rng = np.random.default_rng(0)
S, N = 6, 24
t = rng.dirichlet(np.ones(S) * 0.7, size=(S, 4))
world = TabularWorld.from_probs(t, success_states=np.arange(S) == S - 1, num_bins=2)
policy = TabularPolicy(jnp.asarray(rng.normal(size=(S, 2, 2)) * 1.5, jnp.float32))
mesh = particle_mesh(2)
single = jax.jit(psmc.power_smc)
cases = []
for i, (alpha, kappa, scheme) in enumerate([(2.5, 1.0, "systematic"), (4.0, 0.7, "systematic"),
                                           (1.0, 0.5, "systematic"), (2.5, 1.0, "multinomial")]):
    # (alpha = 1 with kappa = 1 would be a float tie: all weights equal, ESS == N exactly in exact
    # arithmetic, so "ESS < N" is decided by the last bit of a sum, on one device as on two)
    cfg = psmc.PowerSMCConfig(num_particles=N, horizon=6, alpha=alpha, ess_threshold=kappa, ramp_chunks=3,
                              resample_every=1, resampling=scheme)
    for k in range(3):
        key = jax.random.PRNGKey(10 * i + k)
        state0 = world.reset(jax.random.PRNGKey(100 + k))
        one = single(key, policy, world, state0, cfg)
        two = sharded_power_smc(key, policy, world, state0, cfg, mesh)
        plan1 = psmc.select_plan(jax.random.PRNGKey(7), one)
        plan2 = psmc.select_plan(jax.random.PRNGKey(7), two)
        cases.append({
            "tokens": bool(np.array_equal(one.tokens, two.tokens)),
            "ancestors": bool(np.array_equal(one.ancestors, two.ancestors)),
            "resampled": bool(np.array_equal(one.resampled, two.resampled)),
            "n_resampled": int(np.sum(one.resampled)),
            "plan": bool(np.array_equal(plan1, plan2)),
            "final_states": all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(one.final_states),
                                                                     jax.tree.leaves(two.final_states))),
            "log_weights_err": float(np.max(np.abs(np.asarray(one.log_weights) - np.asarray(two.log_weights)))),
            "ess_err": float(np.max(np.abs(np.asarray(one.ess) - np.asarray(two.ess)))),
            "evidence_err": float(abs(float(one.log_evidence) - float(two.log_evidence))),
        })
report["cases"] = cases
report["tokens_spec"] = str(two.tokens.sharding.spec)
report["shard_shapes"] = [list(s.data.shape) for s in two.tokens.addressable_shards]
report["ancestor_shards"] = [list(s.data.shape) for s in two.ancestors.addressable_shards]
report["compiles_per_scheme"] = _sharded(mesh)._cache_size()
args = jax.device_put((key, policy, world, state0, cfg), NamedSharding(mesh, PartitionSpec()))
hlo = _sharded(mesh).lower(*args).compile().as_text()
body = [l for l in hlo.splitlines() if "while/body" in l]
report["body_half"] = sum(bool(re.search(r"= (f32|s32|u32|pred)\[%d[,\]]" % (N // 2), l)) for l in body)
report["body_full"] = sum(bool(re.search(r"= (f32|pred)\[%d[,\]]" % N, l)) for l in body)
errors = {}
for name, call in {
    "odd": lambda: sharded_power_smc(key, policy, world, state0, psmc.PowerSMCConfig(num_particles=5), mesh),
    "mesh": lambda: particle_mesh(3),
    "config": lambda: sharded_power_smc(key, policy, world, state0, {"num_particles": 4}, mesh),
}.items():
    try:
        call()
        errors[name] = None
    except ValueError as err:
        errors[name] = str(err)
report["errors"] = errors
print("REPORT" + json.dumps(report))
"""


@pytest.fixture(scope="module")
def report():
    # two host devices, and the suite's compiler flags (tests/conftest.py) kept
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    root = str(ROOT)
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, cwd=root, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("REPORT"))
    return json.loads(line[len("REPORT"):])


def test_same_plans_as_one_device_with_resampling(report):
    assert report["devices"] == 2
    cases = report["cases"]
    assert len(cases) == 12 and sum(c["n_resampled"] > 0 for c in cases) >= 9  # resampling really happens
    for c in cases:
        assert c["tokens"] and c["ancestors"] and c["resampled"] and c["plan"] and c["final_states"], c
        # float32 reductions over the sharded axis may sum in another order: last bits only
        assert c["log_weights_err"] < 1e-5 and c["ess_err"] < 1e-3 and c["evidence_err"] < 1e-4, c


def test_particles_stay_sharded_and_the_loop_is_partitioned(report):
    assert report["tokens_spec"] in ("P('particles',)", "PartitionSpec('particles',)")
    assert report["shard_shapes"] == [[12, 6, 2], [12, 6, 2]]  # N = 24 over 2 devices
    assert report["ancestor_shards"] == [[6, 12], [6, 12]]
    assert report["body_half"] > 20  # the chunk loop computes on 12 particles per device
    # one compile per resampling scheme (a static field): alpha, kappa and the key are traced
    assert report["compiles_per_scheme"] == 2


def test_bad_input_is_named(report):
    errs = report["errors"]
    assert "num_particles (5) must be a multiple" in errs["odd"]
    assert "num_devices=3 exceeds the 2 devices" in errs["mesh"]
    assert "config must be a psmc.PowerSMCConfig" in errs["config"]
