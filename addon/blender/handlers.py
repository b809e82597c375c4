"""Frame-change handler: the knee bones' colour follows the current frame's knee error.

Registered on ``frame_change_post`` (persistent across file loads), removed on unregister.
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


def register() -> None:
    if on_frame_change not in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.append(on_frame_change)


def unregister() -> None:
    for h in list(bpy.app.handlers.frame_change_post):
        if getattr(h, "__name__", "") == on_frame_change.__name__ and \
                getattr(h, "__module__", "") == on_frame_change.__module__:
            bpy.app.handlers.frame_change_post.remove(h)
