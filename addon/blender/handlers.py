"""App handlers: the knee colours follow the current frame's knee error (``frame_change_post``);
undo / redo / file load drop the cached knee-error series (rebuilt from the curves on demand).

All persistent across file loads, all removed on unregister.
Touches only the knee colours (pose bones, preview-mesh materials) of SparsePose estimates in the scene.
"""
from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import armature, body_mesh, preferences, state


def update_knee_colors(obj: bpy.types.Object, frame: float) -> bool:
    """Colour ``obj``'s knee bones by their error at ``frame``; False when it has no knee error."""
    from .overlay import error_colors

    s = state.series(obj)
    if s is None:
        return False
    colors = error_colors(s.at(frame), preferences.get().overlay_threshold)
    armature.set_knee_colors(obj, colors)
    body_mesh.set_knee_colors(obj, colors)
    return True


@persistent
def on_frame_change(scene, depsgraph=None) -> None:
    for obj in scene.objects:
        if obj.type == "ARMATURE" and obj.sparsepose.role == armature.ROLE_ESTIMATE:
            update_knee_colors(obj, scene.frame_current)


@persistent
def on_data_replaced(*_args) -> None:
    """After undo, redo or loading a file the curves may differ from the cached series: drop it."""
    state.clear_series()


_HANDLERS = (("frame_change_post", on_frame_change), ("undo_post", on_data_replaced),
             ("redo_post", on_data_replaced), ("load_post", on_data_replaced))


def register() -> None:
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if fn not in handlers:
            handlers.append(fn)


def unregister() -> None:
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        for h in list(handlers):
            if getattr(h, "__name__", "") == fn.__name__ and getattr(h, "__module__", "") == fn.__module__:
                handlers.remove(h)
