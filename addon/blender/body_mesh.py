"""A simple body for previews: one tapered box per bone, skinned rigidly to its bone.

One mesh object per armature (parented to it, an Armature modifier, one vertex group per
bone with weight 1), so the pose shows in renders (armatures do not render). The two
lower-leg boxes have their own materials; their colour follows the knee error
(:func:`set_knee_colors`, called by the frame-change handler). Object mode; creates a mesh,
an object and up to three materials.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..core import body
from . import armature

#: Box width (fraction of body height) per segment; depth is 0.7 × width for the torso.
WIDTH = {
    "Pelvis": 0.17, "L5": 0.16, "L3": 0.15, "T12": 0.16, "T8": 0.18, "Neck": 0.05, "Head": 0.10,
    "RightShoulder": 0.05, "LeftShoulder": 0.05, "RightUpperArm": 0.055, "LeftUpperArm": 0.055,
    "RightForeArm": 0.045, "LeftForeArm": 0.045, "RightHand": 0.04, "LeftHand": 0.04,
    "RightUpperLeg": 0.08, "LeftUpperLeg": 0.08, "RightLowerLeg": 0.06, "LeftLowerLeg": 0.06,
    "RightFoot": 0.055, "LeftFoot": 0.055, "RightToe": 0.05, "LeftToe": 0.05,
}
TORSO = {"Pelvis", "L5", "L3", "T12", "T8"}
KNEE_MATERIALS = ("SP_KneeLeft", "SP_KneeRight")
BODY_COLOR = {armature.ROLE_ESTIMATE: (0.78, 0.78, 0.76, 1.0), armature.ROLE_REFERENCE: (0.45, 0.62, 0.95, 0.35)}

_BOX_FACES = np.array([(0, 1, 2, 3), (7, 6, 5, 4), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)])


def box_vertices(length: float, width: float, depth: float, taper: float = 0.85) -> np.ndarray:
    """8 vertices of a box along the bone's +Y (bone-local), ``[8, 3]``."""
    w0, d0, w1, d1 = width / 2, depth / 2, taper * width / 2, taper * depth / 2
    return np.array([(-w0, 0, -d0), (w0, 0, -d0), (w0, 0, d0), (-w0, 0, d0),
                     (-w1, length, -d1), (w1, length, -d1), (w1, length, d1), (-w1, length, d1)])


def _material(name: str, color) -> bpy.types.Material:
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = color
    if color[3] < 1.0 and hasattr(mat, "blend_method"):
        mat.blend_method = "BLEND"
    return mat


def create(arm_obj: bpy.types.Object, role: str = armature.ROLE_ESTIMATE) -> bpy.types.Object:
    """A body mesh for ``arm_obj`` in its rest pose, deformed by it. Returns the mesh object."""
    height = body.body_height(_offsets_from_rest(arm_obj))
    bones = arm_obj.data.bones
    verts, faces, mat_index = [], [], []
    for i, name in enumerate(armature.BONE_NAMES):
        b = bones[name]
        w = WIDTH[name] * height
        d = w * (0.7 if name in TORSO else 1.0)
        local = box_vertices(b.length, w, d)
        m = np.array(b.matrix_local)
        verts.append(local @ m[:3, :3].T + m[:3, 3])
        faces.append(_BOX_FACES + 8 * i)
        mat_index.append(1 + armature.KNEE_BONES.index(name) if name in armature.KNEE_BONES else 0)
    name = arm_obj.name + "_body"
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.concatenate(verts).tolist(), [], np.concatenate(faces).tolist())
    mesh.materials.append(_material(f"SP_Body_{role.title()}", BODY_COLOR[role]))
    for mname in KNEE_MATERIALS:
        mesh.materials.append(_material(f"{mname}_{arm_obj.name}", BODY_COLOR[role]))
    mesh.polygons.foreach_set("material_index", np.repeat(mat_index, 6).astype(np.int32))
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    for coll in arm_obj.users_collection:
        coll.objects.link(obj)
    obj.parent = arm_obj
    for i, bname in enumerate(armature.BONE_NAMES):
        obj.vertex_groups.new(name=bname).add(list(range(8 * i, 8 * i + 8)), 1.0, "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    return obj


def _offsets_from_rest(arm_obj: bpy.types.Object) -> np.ndarray:
    _, heads = armature.rest_pose(arm_obj)
    parents = np.maximum(np.array(body.PARENTS), 0)
    off = heads - heads[parents]
    off[0] = 0.0
    return off


def meshes_of(arm_obj: bpy.types.Object) -> list[bpy.types.Object]:
    return [c for c in arm_obj.children if c.type == "MESH" and c.name.startswith(arm_obj.name + "_body")]


def set_knee_colors(arm_obj: bpy.types.Object, colors: np.ndarray) -> None:
    """Colour the knee materials of ``arm_obj``'s body meshes, ``colors [2, 3]`` RGB."""
    for mesh_obj in meshes_of(arm_obj):
        for slot, rgb in zip(mesh_obj.material_slots[1:3], colors):
            if slot.material is not None:
                slot.material.diffuse_color = (*map(float, rgb), 1.0)
