"""Whether a class has a Protocol's methods with the Protocol's parameters (names, kinds, defaults), read
from the signatures: nothing is built or started."""
from __future__ import annotations

import inspect


def parameters(fn) -> list[tuple]:
    # Ray adds a keyword-only ``_ray_trace_ctx=None`` to the methods of a class it has made an actor of
    # (RayActorExecutor's actors are LocalExecutors), in a process where a Ray test ran: not ours
    return [(p.name, p.kind, p.default) for p in inspect.signature(fn).parameters.values()
            if p.name != "_ray_trace_ctx"]


def mismatched_methods(cls, protocol, names) -> list[str]:
    """The methods among ``names`` whose parameters in ``cls`` differ from ``protocol``'s."""
    return [f"{cls.__name__}.{n}" for n in names if parameters(getattr(cls, n)) != parameters(getattr(protocol, n))]
