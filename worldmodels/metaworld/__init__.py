"""The Meta-World bridge (MuJoCo, an exact clone): any Meta-World v3 task (MT1, goal visible) behind the
WorldModel protocol, so ``psmc.power_smc`` plans with imagined rollouts in the real simulator restored
bit for bit (docs/metaworld.md).

- ``world``: :class:`MetaWorldWorld`, :class:`MetaWorldState`, :func:`make_world` (host callbacks);
- ``sim``: one Meta-World env, its exact state record (MuJoCo integration state, the episode's model
  fields, Meta-World's Python-side state), restore / step / reset, and the benchmark settings;
- executors (local / pool / ray) are the shared ones of :mod:`worldmodels.executors`.
"""

__all__ = ["MetaWorldState", "MetaWorldWorld", "make_world"]


def __getattr__(name):
    """The bridge's names, imported on first use (PEP 562): a pool worker or Ray actor unpickles its
    factory from ``worldmodels.metaworld.sim`` and needs neither JAX nor ``world`` (a worker starts
    ~3 s sooner, a restart too)."""
    if name in __all__:
        from worldmodels.metaworld import world

        return getattr(world, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
