"""Foot lock for any rig that maps to the body model: planted feet pinned by moving the root (no IK).

Used by *Smooth Action* (``foot_lock=True``). The rig's legs come from the one auto-mapper
(:func:`.apply_rig.rig_mapping`); their world positions over the frame grid from the action's curves by
forward kinematics in numpy (Blender's own pose rule, ``pose = pose_parent · rest_parent⁻¹ · rest · basis``,
``basis = T(location) · R(rotation) · S(scale)``), so no frame is evaluated through the depsgraph. The contacts
and the corrected horizontal travel are :func:`..core.grounding.lock_steps`; the difference is written to the
location of the bone that carries the root motion (:func:`.apply_rig._root_mover`), keyed on every frame of
the range. The height, every other bone and every other curve are left as they are.

A rig is refused, with the reason, when the chain from its root to the feet holds a constraint, a bone that
does not inherit rotation or scale fully, or when the mover's location curves cannot be written.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import bpy
import numpy as np

from ..core import action_smoothing as acs
from ..core import body, grounding
from ..core import rotations as rot
from ..core.take import TakeError

#: ``value_of(data_path, index, default) -> [F]``: a channel's values on the frame grid (its curve's, the
#: smoothed ones, or ``default`` held).
ValueOf = Callable[[str, int, float], np.ndarray]

_LEGS = (("LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe"), ("RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe"))


@dataclass
class Locked:
    """What the foot lock did: the mover and its location change ``delta [F, 3]`` (its own units), contacts."""

    mover: str
    delta: np.ndarray
    contacts: np.ndarray
    shift_m: float  # the largest horizontal change of the root's path (m)

    def note(self) -> str:
        planted = float((self.contacts.max(axis=1) > 0.5).mean()) * 100.0
        return (f"foot lock: '{self.mover}' location keyed on every frame (a foot planted on {planted:.0f} % of "
                f"frames; the root's path moved by up to {self.shift_m:.2f} m; its height unchanged)")


def _path(name: str, prop: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(name)}"].{prop}'


def legs(obj: bpy.types.Object) -> tuple[dict[str, str], str]:
    """``({segment: bone}, mover)`` of the rig's pelvis and legs; :class:`TakeError` saying why it cannot lock."""
    from . import apply_rig

    bones = apply_rig.rig_mapping(obj).bones
    need = ["Pelvis"] + [s for leg in _LEGS for s in leg[:3]]
    missing = [s for s in need if s not in bones]
    if missing:
        raise TakeError(f"foot lock needs the pelvis and both legs mapped; not found: {', '.join(missing)}")
    seg = {s: bones[s] for s in need + [leg[3] for leg in _LEGS] if s in bones}
    feet = [seg[leg[2]] for leg in _LEGS]
    mover = apply_rig._root_mover(obj, seg["Pelvis"], feet)
    if mover is None:
        raise TakeError("foot lock: no bone above both feet carries the root's location")
    for name in _chain(obj, list(seg.values())):
        b, pb = obj.data.bones[name], obj.pose.bones[name]
        if any(not c.mute and c.influence > 0.0 for c in pb.constraints):
            raise TakeError(f"foot lock: '{name}' has constraints (the feet must follow the root by parenting)")
        if not b.use_inherit_rotation or b.inherit_scale != "FULL":
            raise TakeError(f"foot lock: '{name}' does not inherit its parent's rotation and scale")
    return seg, mover


def _chain(obj: bpy.types.Object, names: list[str]) -> list[str]:
    """``names`` and all their ancestors, parents first."""
    out: list[str] = []
    for n in names:
        b = obj.data.bones[n]
        up = [b] + list(b.parent_recursive)
        for x in reversed(up):
            if x.name not in out:
                out.append(x.name)
    return out


def _basis(obj: bpy.types.Object, name: str, value_of: ValueOf) -> np.ndarray:
    """The pose bone's ``T · R · S`` over the grid ``[F, 4, 4]`` (armature units)."""
    pb = obj.pose.bones[name]
    mode = pb.rotation_mode
    if mode == "QUATERNION":
        q = np.stack([value_of(_path(name, "rotation_quaternion"), k, pb.rotation_quaternion[k]) for k in range(4)], -1)
    elif mode == "AXIS_ANGLE":
        aa = np.stack([value_of(_path(name, "rotation_axis_angle"), k, pb.rotation_axis_angle[k]) for k in range(4)], -1)
        q = rot.from_axis_angle(aa[:, 1:], aa[:, 0])
    else:
        e = np.stack([value_of(_path(name, "rotation_euler"), k, pb.rotation_euler[k]) for k in range(3)], -1)
        q = acs.euler_to_quat(e, mode)
    r = rot.to_matrix(rot.normalize(q))
    loc = np.stack([value_of(_path(name, "location"), k, pb.location[k]) for k in range(3)], -1)
    if obj.data.bones[name].use_connect:
        loc = np.zeros_like(loc)  # a connected bone ignores its location
    scale = np.stack([value_of(_path(name, "scale"), k, pb.scale[k]) for k in range(3)], -1)
    m = np.zeros(r.shape[:-2] + (4, 4))
    m[:, :3, :3] = r * scale[:, None, :]
    m[:, :3, 3] = loc
    m[:, 3, 3] = 1.0
    return m


def pose_matrices(obj: bpy.types.Object, names: list[str], value_of: ValueOf, n: int) -> dict[str, np.ndarray]:
    """Armature-space pose matrices ``[F, 4, 4]`` of ``names`` and their ancestors over the grid."""
    out: dict[str, np.ndarray] = {}
    for name in _chain(obj, names):
        b = obj.data.bones[name]
        rest = np.array(b.matrix_local, dtype=float)
        basis = _basis(obj, name, value_of)
        if basis.shape[0] != n:
            basis = np.broadcast_to(basis, (n, 4, 4))
        if b.parent is None:
            out[name] = rest @ basis
        else:
            rel = np.linalg.inv(np.array(b.parent.matrix_local, dtype=float)) @ rest
            out[name] = out[b.parent.name] @ (rel @ basis)
    return out


def lock(obj: bpy.types.Object, value_of: ValueOf, n: int, fps: float) -> Locked:
    """The foot lock of ``obj``'s animation over ``n`` grid frames (see the module docstring); writes nothing."""
    seg, mover = legs(obj)
    mw = np.array(obj.matrix_world, dtype=float)
    pose = pose_matrices(obj, list(seg.values()) + [mover], value_of, n)

    def world(m: np.ndarray, local=(0.0, 0.0, 0.0)) -> np.ndarray:
        return (mw @ (m @ np.array([*local, 1.0])[:, None]))[..., :3, 0]

    rest_world = {s: (mw @ np.array(obj.data.bones[b].matrix_local, dtype=float))[:3, 3] for s, b in seg.items()}
    leg_units = float(np.mean([np.linalg.norm(rest_world[lo] - rest_world[up]) + np.linalg.norm(rest_world[ft] - rest_world[lo])
                               for up, lo, ft, _ in _LEGS]))
    if leg_units <= 1e-9:
        raise TakeError("foot lock: the rig's legs have no length")
    to_m = grounding.leg_length(body.default_offsets()) / leg_units  # the rig seen at the body model's size
    hips = world(pose[seg["Pelvis"]])
    pts = np.empty((n, 2, 2, 3))
    for f, (_, _, ft, toe) in enumerate(_LEGS):
        foot = obj.data.bones[seg[ft]]
        ankle = world(pose[foot.name])
        ball = world(pose[seg[toe]]) if toe in seg else world(pose[foot.name], (0.0, foot.length, 0.0))
        ball_rest = rest_world[toe] if toe in seg else (mw @ np.array([*foot.tail_local, 1.0]))[:3]
        drop = max(float(rest_world[ft][2] - ball_rest[2]), 0.02 * leg_units)
        # the heel: below the ankle in the foot's rest frame, turned with the foot
        foot_rest = (mw @ np.array(foot.matrix_local, dtype=float))[:3, :3]
        heel_local = np.linalg.solve(foot_rest, np.array([0.0, 0.0, -drop]))
        heel = ankle + ((mw[:3, :3] @ pose[foot.name][:, :3, :3]) @ heel_local)
        pts[:, f, 0], pts[:, f, 1] = heel, ball
    rel = (pts - hips[:, None, None, :]) * to_m
    own = np.zeros((n, 2))
    own[1:] = np.diff(hips[:, :2], axis=0) * to_m
    g = grounding.lock_steps(rel, own, fps, grounding.leg_length(body.default_offsets()))
    shift = np.zeros((n, 3))
    shift[:, :2] = (g.root_m[:, :2] + hips[0, :2] * to_m - hips[:, :2] * to_m) / to_m  # world units
    # the mover's location → world: mw · pose_parent · rest_parent⁻¹ · rest (its location is in that frame)
    b = obj.data.bones[mover]
    rest = np.array(b.matrix_local, dtype=float)
    frame = rest if b.parent is None else pose[b.parent.name] @ (np.linalg.inv(np.array(b.parent.matrix_local)) @ rest)
    lin = mw[:3, :3] @ np.broadcast_to(frame, (n, 4, 4))[:, :3, :3]
    delta = np.linalg.solve(lin, shift[..., None])[..., 0]
    return Locked(mover, delta, g.contacts, float(np.abs(shift[:, :2]).max() * to_m) if n else 0.0)
