"""The suite compiles with tests/conftest.py's FAST_COMPILE_XLA_FLAGS (XLA:CPU without its fusion emitters,
backend optimisation level 1: ~2.4x faster compiles). Tests of bit-for-bit claims are only worth as much as
the claim that these flags compute the same bits as XLA's defaults, which users run: a Power-SMC plan of the
bench's shapes (toy world with its scheduled reposition, N = 64, P = 10, its MLP policy), compiled here and in a
subprocess at XLA's defaults (no persistent cache there: its entries were compiled with the suite's flags),
agrees in every bit of every output (tokens, weights, ancestors, evidence, final states)."""
import os
import subprocess
import sys

import numpy as np

from tests.conftest import FAST_COMPILE_XLA_FLAGS
from tests.helpers.paths import ROOT

PROGRAMS = '''
import jax, jax.numpy as jnp, numpy as np, psmc
from policies import mlp
from policies.binned import BinnedChunkPolicy
from worldmodels import toy

def outputs():
    policy = BinnedChunkPolicy(mlp.init(jax.random.PRNGKey(3), mlp.MLPConfig()), -jnp.ones(3), jnp.ones(3))
    world = toy.make_world("mid_episode_reposition")
    state0 = world.reset(jax.random.PRNGKey(1))
    smc = jax.jit(psmc.power_smc)(jax.random.PRNGKey(2), policy, world, state0, psmc.PowerSMCConfig())
    return {f"smc{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(smc))}
'''


def test_the_suites_compiler_flags_compute_the_bits_of_xlas_defaults(tmp_path):
    flags = os.environ["XLA_FLAGS"].split()
    assert all(f in flags for f in FAST_COMPILE_XLA_FLAGS), flags  # conftest set them before JAX started
    namespace = {}
    exec(PROGRAMS, namespace)
    here = namespace["outputs"]()
    default_flags = " ".join(f for f in flags if f not in FAST_COMPILE_XLA_FLAGS)
    env = {**os.environ, "XLA_FLAGS": default_flags, "JAX_ENABLE_COMPILATION_CACHE": "false"}
    script = PROGRAMS + f"\nnp.savez({str(tmp_path / 'default.npz')!r}, **outputs())\n"
    subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, check=True, timeout=300)
    with np.load(tmp_path / "default.npz") as default:
        assert sorted(default.files) == sorted(here)
        differ = [k for k in here if not np.array_equal(here[k], default[k], equal_nan=True)]
    assert not differ, differ
