"""The ManiSkill3 bridge (one component, several files): a ManiSkill task behind the WorldModel
protocol, so ``psmc.power_smc`` plans with imagined rollouts in the real simulator (docs/maniskill.md).

- ``world``: :class:`ManiSkillWorld`, :class:`ManiSkillState`, :func:`make_world` (host callbacks);
- ``env``: one simulator env, its state records, restore / step / refresh;
- ``pool``: the local worker-process pool (physx_cpu allows one env per process);
- ``ray_actors``: one simulator per Ray actor, for simulators on other machines;
- ``gpu``: the GPU PhysX executor (one env with N rows; GPU path, not run on CPU machines);
- ``headless``: the physics-only stub of ``sapien.render.RenderMaterial`` (a stub, named as such:
  this machine has no Vulkan device);
- ``task_state``: task hooks, the episode's script (reposition, cube physics) in the particle state;
- ``settings``: the benchmark settings (execution and dynamics axes) from physical descriptions;
- ``perf``: the bridge's numbers for ``python -m bench perf``.
"""

__all__ = ["ManiSkillState", "ManiSkillWorld", "make_world", "register_executor", "release_executor"]


def __getattr__(name):
    """The bridge's names, imported on first use (PEP 562): a pool worker or Ray actor unpickles its
    factory from ``worldmodels.maniskill.pool`` and needs neither JAX nor ``world`` (~3 s less per
    worker start and restart)."""
    if name in __all__:
        from worldmodels.maniskill import world

        return getattr(world, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
