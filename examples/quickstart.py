import jax, jax.numpy as jnp, psmc
from typing import NamedTuple

class LinearPolicy(NamedTuple):                 # any pytree with logits(obs) -> float[J, B] and decode(tokens)
    w: jax.Array                                # float[obs_dim, J * B]: traced, so new weights never recompile
    def logits(self, obs): return (obs @ self.w).reshape(4, 16)     # J = 4 slots (K=2 steps x 2 dims), B = 16 bins
    def decode(self, tokens): return (tokens / 7.5 - 1.0).reshape(2, 2)    # bin -> action in [-1, 1]

class PointWorld(NamedTuple):                   # stateless: state is an explicit pytree (here float[2])
    def observe(self, state): return jnp.concatenate([state, jnp.ones(1)])
    def step(self, state, actions, key):        # one chunk: K = 2 noisy low-level moves
        noise = 0.05 * jax.random.normal(key, actions.shape)
        return state + jnp.sum(actions + noise, 0), {"success": jnp.linalg.norm(state) < 0.1 * jnp.ones(2)}

policy = LinearPolicy(jax.random.normal(jax.random.PRNGKey(0), (3, 64)))
config = psmc.PowerSMCConfig(num_particles=64, horizon=10, alpha=2.5)      # paper.md Table A1 defaults
out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(1), policy, PointWorld(), jnp.array([0.5, -0.3]), config)
plan = psmc.select_plan(jax.random.PRNGKey(2), out)                         # int32[P=10, J=4]
print(plan.shape, out.ess, out.log_evidence)
