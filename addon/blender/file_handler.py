"""Drag-and-drop of take files into the 3D viewport (FileHandler API, Blender 4.1+)."""
from __future__ import annotations

import bpy

from .operators import EXTENSIONS, SPARSEPOSE_OT_import_take


class SPARSEPOSE_FH_import_take(bpy.types.FileHandler):
    bl_idname = "SPARSEPOSE_FH_import_take"
    bl_label = "SparsePose take"
    bl_import_operator = SPARSEPOSE_OT_import_take.bl_idname
    bl_file_extensions = EXTENSIONS

    @classmethod
    def poll_drop(cls, context) -> bool:
        area = getattr(context, "area", None)
        return area is not None and area.type == "VIEW_3D"


CLASSES = (SPARSEPOSE_FH_import_take,)
