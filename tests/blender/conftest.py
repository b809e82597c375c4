"""Fixtures for tests through the bpy module: the add-on registered once, an empty scene per test."""
from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

import addon  # noqa: E402


@pytest.fixture(scope="session")
def registered():
    """The add-on registered for the session (unregistered at the end: 4.2/4.5 exit pitfalls)."""
    addon.register()
    yield addon
    addon.unregister()


def clear_data() -> None:
    for coll in (bpy.data.objects, bpy.data.armatures, bpy.data.actions, bpy.data.meshes, bpy.data.materials,
                 bpy.data.cameras, bpy.data.lights):
        for item in list(coll):
            coll.remove(item)


@pytest.fixture
def scene(registered):
    """The scene, emptied, at 60 fps, frame 1."""
    if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    clear_data()
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = 60, 1.0
    sc.frame_start, sc.frame_end = 1, 250
    sc.frame_set(1)
    yield sc
    clear_data()


@pytest.fixture(scope="session")
def model_path():
    """The shipped model (tests/core/test_network.py checks that it is committed)."""
    from addon.core import network

    return network.DEFAULT_MODEL
