import jax, jax.numpy as jnp, torch, psmc
from policies.binned import tokens_to_actions
from policies.torch_bridge import TorchChunkPolicy
from worldmodels.toy import make_world
vla = torch.nn.Sequential(torch.nn.Linear(52, 256), torch.nn.GELU(), torch.nn.Linear(256, 24 * 256),
                          torch.nn.Unflatten(1, (24, 256)))      # your module: obs[n, 52] -> logits[n, J=24, B=256]
decode = lambda tokens: tokens_to_actions(tokens, -jnp.ones(3), jnp.ones(3), 256)    # int32[24] -> float[K=8, 3]
policy, world = TorchChunkPolicy(vla, slots=24, bins=256, decode=decode), make_world("training")
out = jax.jit(psmc.power_smc)(jax.random.key(0), policy, world, world.reset(jax.random.key(1)), psmc.PowerSMCConfig())
print(psmc.select_plan(jax.random.key(2), out).shape)           # (10, 24): one torch forward of batch 64 per chunk
