"""The suite compiles with tests/conftest.py's FAST_COMPILE_XLA_FLAGS (XLA:CPU without its fusion emitters,
backend optimisation level 1: ~2.4x faster compiles). A Power-SMC plan of the bench's shapes (toy world with its
scheduled reposition, N = 64, P = 10, its MLP policy), compiled here and in a subprocess at XLA's defaults (no
persistent cache there: its entries were compiled with the suite's flags), makes the same discrete choices (tokens,
ancestors, resampling decisions, the degenerate flag, the final world states' integers) bit for bit, and its floats
agree to the rounding of float32 sums.

Bit for bit in the floats too on the machines of earlier sessions; on an AMD EPYC with AVX-512 (2026-12-24) each flag
alone moves their last bits: log-weights (normalised, ~ -4) by up to 2.4e-4, ESS (~ 30-64) by up to 5e-3. The
tolerance follows from float32: a log-weight is a sum of P x J = 240 token log-probabilities whose partial sums reach
~ 340 in magnitude (ulp 3e-5), so a reordered sum moves it by ~ sqrt(240) x 3e-5 = 5e-4, and normalisation subtracts a
log-sum-exp of the same size, so the error stays absolute: 1e-3 (nats) absolute, 1e-3 relative (ESS = 1 / sum w^2
moves by at most twice the weights' relative change). A wrong flag moves the tokens (planted fast math: 915 of
15,360 tokens moved).
So the suite's bit-for-bit tests compare two code paths compiled under the same flags, and docs/testing.md records
the run of those tests at XLA's defaults."""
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
    return {jax.tree_util.keystr(path): np.asarray(x) for path, x in jax.tree_util.tree_leaves_with_path(smc)}
'''


def test_the_suites_compiler_flags_make_the_choices_of_xlas_defaults(tmp_path):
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
        for k, got in here.items():
            if np.issubdtype(got.dtype, np.floating):
                np.testing.assert_allclose(got, default[k], rtol=1e-3, atol=1e-3, equal_nan=True, err_msg=k)
            else:
                np.testing.assert_array_equal(got, default[k], err_msg=k)
