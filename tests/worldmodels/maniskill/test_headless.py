"""The physics-only RenderMaterial stub (worldmodels/maniskill/headless.py) is scoped: inside the
context every module of PATCHED_MODULES sees the stub, after it (normal exit, an exception inside,
nested contexts) every one of them holds its real class again.

The modules are the real SAPIEN / ManiSkill ones. The rendering-device probe is forced to "no
device" (monkeypatched) so that the scope is also checked on machines with a GPU, where the stub
would otherwise never apply; nothing is rendered or simulated here.
"""
from __future__ import annotations

import importlib

import pytest


from worldmodels.maniskill import headless

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::UserWarning")]


@pytest.fixture
def no_device(monkeypatch):
    monkeypatch.setattr(headless, "rendering_device_available", lambda: False)
    modules = [importlib.import_module(name) for name in headless.PATCHED_MODULES]
    originals = [m.RenderMaterial for m in modules]
    assert not any(o is headless.PhysicsOnlyRenderMaterialStub for o in originals)
    yield modules, originals
    # never leave a stub behind for the other tests, whatever happened
    for m, o in zip(modules, originals):
        m.RenderMaterial = o


def _current(modules):
    return [m.RenderMaterial for m in modules]


# a module binding the real class that the stub may leave alone, and why
NOT_PATCHED = {
    # only SapienRenderer.create_material (deprecated) calls it; that renderer needs a device itself
    "sapien.wrapper.renderer",
}


def test_patched_modules_are_the_ones_that_bind_render_material(no_device):
    """Every loaded SAPIEN / ManiSkill module holding the real class as a global (bound at import,
    e.g. ``from ..pysapien.render import RenderMaterial``) is patched, so no builder constructs the
    real one through a name the stub missed (found here by scanning sys.modules after importing the
    ManiSkill envs and builders, not by copying the list)."""
    import sys

    import mani_skill.envs  # noqa: F401  (registers the tasks: imports the scene builders)
    import mani_skill.utils.building.actors.common  # noqa: F401

    modules, originals = no_device
    real = originals[0]
    binders = {name for name, mod in list(sys.modules.items())
               if name.split(".")[0] in ("sapien", "mani_skill") and getattr(mod, "__dict__", {}).get("RenderMaterial") is real}
    assert binders - NOT_PATCHED == set(headless.PATCHED_MODULES), binders
    assert all(o is real for o in originals)


def test_stub_in_every_module_inside_and_real_class_in_every_module_after(no_device):
    modules, originals = no_device
    with headless.physics_only_render_stub("state", "none") as applied:
        assert applied is True
        assert all(c is headless.PhysicsOnlyRenderMaterialStub for c in _current(modules)), _current(modules)
        mat = modules[0].RenderMaterial(base_color=[1.0, 0.0, 0.0, 1.0])
        assert mat.kwargs == {"base_color": [1.0, 0.0, 0.0, 1.0]}
    assert all(c is o for c, o in zip(_current(modules), originals)), _current(modules)


def test_real_class_restored_in_every_module_after_an_exception_inside(no_device):
    modules, originals = no_device

    class Boom(Exception):
        pass

    with pytest.raises(Boom):
        with headless.physics_only_render_stub("state_dict", None):
            assert all(c is headless.PhysicsOnlyRenderMaterialStub for c in _current(modules))
            raise Boom("env construction failed")
    assert all(c is o for c, o in zip(_current(modules), originals)), _current(modules)


def test_nested_contexts_restore_the_real_class(no_device):
    modules, originals = no_device
    with headless.physics_only_render_stub("state", "none"):
        with headless.physics_only_render_stub("state", "none"):
            pass
        assert all(c is headless.PhysicsOnlyRenderMaterialStub for c in _current(modules))  # outer still on
    assert all(c is o for c, o in zip(_current(modules), originals))


@pytest.mark.parametrize("obs_mode,backend,mode", [("rgb", "none", None), ("state", "gpu", None),
                                                   ("state", "none", "human")])
def test_stub_not_applied_when_rendering_is_wanted(no_device, obs_mode, backend, mode):
    modules, originals = no_device
    with pytest.raises(KeyError):
        with headless.physics_only_render_stub(obs_mode, backend, mode) as applied:
            assert applied is False
            assert all(c is o for c, o in zip(_current(modules), originals))
            raise KeyError("inside")
    assert all(c is o for c, o in zip(_current(modules), originals))
