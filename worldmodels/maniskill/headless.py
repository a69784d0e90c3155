"""Headless physics-only mode for ManiSkill 3.0.1 on machines without a usable Vulkan device.

Why this exists: ManiSkill's scene builders call ``sapien.render.RenderMaterial(...)`` eagerly
(e.g. ``mani_skill.utils.building.actors.common.build_cube``), even when the env is made with
``render_backend="none"``. On a machine where SAPIEN finds no rendering device that constructor
raises ``RuntimeError: failed to find a rendering device``, so not even a state-only env can be
built. With ``render_backend="none"`` no visual body is ever created, so the material object is
built and then never used. (Robots loaded from URDF with coloured visuals, e.g. StackCube's
``panda_wristcam``, hit the same constructor inside ``sapien.wrapper.urdf_loader``.)

The fix is a STUB, named as such: while (and only while) an env is being built or reset inside
:func:`physics_only_render_stub`, the name ``RenderMaterial`` in each module of
:data:`PATCHED_MODULES` (the modules that call it or bind it at import) is replaced by
:class:`PhysicsOnlyRenderMaterialStub`,
a plain Python object that records its keyword arguments and renders nothing. It is applied only if

* rendering is off (``render_backend`` is ``"none"``/``None`` and ``render_mode`` is ``None``),
* observations are state-based (``obs_mode`` in :data:`STATE_OBS_MODES`), and
* the real ``RenderMaterial`` cannot be constructed on this machine (probed once).

Otherwise the context manager does nothing and ManiSkill raises its own error. On exit the original
class is put back, so nothing outside the context sees the stub.
"""
from __future__ import annotations

import contextlib
import functools
import importlib
from typing import Iterator

STATE_OBS_MODES = ("state", "state_dict", "none")
PATCHED_MODULES = (
    "sapien.render",                            # ``sapien.render.RenderMaterial(...)`` in ManiSkill builders
    "sapien.pysapien.render",                   # the extension module itself
    "sapien.wrapper.urdf_loader",               # ``from ..pysapien.render import RenderMaterial``
    "mani_skill.utils.building._mjcf_loader",   # ``from sapien.render import RenderMaterial``
)
NO_RENDER_BACKENDS = ("none", None)


class PhysicsOnlyRenderMaterialStub:
    """STUB for ``sapien.render.RenderMaterial`` in physics-only mode: stores kwargs, renders nothing."""

    def __init__(self, *args, **kwargs):
        self.args = args
        self.kwargs = dict(kwargs)

    def __repr__(self) -> str:
        return f"PhysicsOnlyRenderMaterialStub({self.kwargs})"


@functools.lru_cache(maxsize=1)
def rendering_device_available() -> bool:
    """True when SAPIEN can build a real ``RenderMaterial`` (i.e. a rendering device exists)."""
    import sapien.render

    try:
        sapien.render.RenderMaterial()
    except RuntimeError:
        return False
    return True


def stub_applies(obs_mode: str, render_backend: str | None, render_mode: str | None) -> bool:
    """Whether the stub may be applied for an env built with these settings (see module doc)."""
    physics_only = (render_backend in NO_RENDER_BACKENDS and render_mode is None
                    and obs_mode in STATE_OBS_MODES)
    return physics_only and not rendering_device_available()


@contextlib.contextmanager
def physics_only_render_stub(obs_mode: str, render_backend: str | None,
                             render_mode: str | None = None) -> Iterator[bool]:
    """Context manager: stub ``RenderMaterial`` while building/resetting a physics-only env.

    Yields True when the stub is in place, False when it was not applied (rendering requested,
    image observations, or a real rendering device exists).
    """
    if not stub_applies(obs_mode, render_backend, render_mode):
        yield False
        return
    modules = [importlib.import_module(name) for name in PATCHED_MODULES]
    saved = [(m, m.RenderMaterial) for m in modules]
    for m in modules:
        m.RenderMaterial = PhysicsOnlyRenderMaterialStub
    try:
        yield True
    finally:
        for m, original in saved:
            m.RenderMaterial = original
