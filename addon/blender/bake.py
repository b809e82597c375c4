"""The one bake: whole-take numpy arrays → F-curves on a SparsePose armature.

Used by every path (file import, re-smoothing, live recording, batch conversion). Steps:

1. ``take.SampleMap`` numpy only: arrays at the estimate's rate → the scene's frame grid (slerp / linear).
2. ``pose_channels`` numpy only: core global quaternions → pose-bone ``rotation_quaternion``
                     (``B_i = R_i⁻¹ · G_parent⁻¹ · G_i · R_i`` with ``R_i`` the bone's rest rotation),
                     pelvis ``location`` from ``root_pos_m``, sign-continuous in time.
3. ``write``         the only step touching Blender data: the object's action (created or
                     reused, assigned with an explicit slot through :mod:`.compat`) and its
                     F-curves, filled with ``keyframe_points.add`` + ``foreach_set``.

Every step runs in background mode too; nothing loops over frames in Python.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import body
from ..core import rotations as rot
from ..core.parallel import thread_map
from . import armature, compat

GROUP_PROPS = "SparsePose"
Progress = Callable[[float], None] | None

#: How the pose curves are stored. A keyframe costs Blender ~70 bytes and the depsgraph keeps a copy of
#: every action it evaluates; an F-curve *sample* (``FCurve.convert_to_samples``) costs 12. An hour at
#: 60 fps is 41 M keys on the estimate and its reference: 5.8 GB as keyframes, 1 GB as samples.
STORE_AUTO, STORE_KEYFRAMES, STORE_SAMPLES = "AUTO", "KEYFRAMES", "SAMPLES"
STORE_ITEMS = [
    (STORE_AUTO, "Auto", "Keyframes, or samples for takes longer than 10 minutes at 60 fps"),
    (STORE_KEYFRAMES, "Keyframes", "One editable keyframe per frame (about 70 bytes each in Blender)"),
    (STORE_SAMPLES, "Samples", "Baked F-curve samples (12 bytes a frame; Graph Editor > Channel > "
                               "Samples to Keys makes a curve editable)"),
]
#: Frames from which ``STORE_AUTO`` stores samples (10 minutes at 60 fps).
SAMPLE_FRAMES = 36_000
#: What the import report says when the pose curves are samples.
SAMPLES_NOTE = ("pose curves stored as samples (12 bytes a frame instead of ~70 for a keyframe; "
                "Graph Editor > Channel > Samples to Keys makes them editable)")


def use_samples(storage: str, n_frames: int) -> bool:
    """Whether ``storage`` (``STORE_*``) stores a take of ``n_frames`` as F-curve samples."""
    if storage == STORE_SAMPLES:
        return True
    return storage == STORE_AUTO and n_frames >= SAMPLE_FRAMES


def is_sampled(fc) -> bool:
    """The F-curve holds samples (``convert_to_samples``) rather than keyframes."""
    return len(fc.sampled_points) > 0


@dataclass
class ChannelSet:
    """F-curve addresses ``(data_path, index, group)`` and their values ``[C, F]``."""

    paths: list[tuple[str, int, str]]
    values: np.ndarray

    def __add__(self, other: "ChannelSet") -> "ChannelSet":
        return ChannelSet(self.paths + other.paths, np.concatenate((self.values, other.values), axis=0))


def to_basis(rest_quats: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """Pose-bone ``rotation_quaternion`` ``[F, 23, 4]`` from core global orientations ``[F, 23, 4]``.

    Pose-bone armature-space rotation must be ``G_i · R_i``; Blender composes
    ``G_p R_p · (R_p⁻¹ R_i) · B_i``, hence ``B_i = R_i⁻¹ · (G_p⁻¹ G_i) · R_i`` (root: ``G_p = I``).
    Conjugating by ``R_i`` keeps ``w`` and rotates the vector part by ``R_iᵀ`` (one batched matmul).
    """
    quats = np.asarray(quats, dtype=float)
    parents = np.array(body.PARENTS)
    g_parent = quats[:, np.maximum(parents, 0)]
    g_parent[:, parents < 0] = rot.identity()
    local = rot.multiply(rot.conjugate(g_parent), quats)
    r = rot.to_matrix(np.asarray(rest_quats, dtype=float))  # [23, 3, 3]
    out = np.empty_like(local)
    out[..., 0] = local[..., 0]
    out[..., 1:] = (np.swapaxes(r, 1, 2)[None] @ local[..., 1:, None])[..., 0]
    return out


def root_location(rest_quats: np.ndarray, rest_heads: np.ndarray, root_pos_m: np.ndarray) -> np.ndarray:
    """Pelvis pose-bone ``location`` ``[F, 3]``: ``R_0⁻¹ (root − head_0)`` (bone-local rest space)."""
    r0 = np.asarray(rest_quats, dtype=float)[0]
    return rot.rotate(rot.conjugate(r0), np.asarray(root_pos_m, dtype=float) - rest_heads[0])


#: Frames per step of :func:`pose_channels`.
CHANNEL_CHUNK = 8192


def pose_channels(
    rest_quats: np.ndarray, rest_heads: np.ndarray, quats: np.ndarray, root_pos_m: np.ndarray | None
) -> ChannelSet:
    """Bone rotations (sign-continuous) and pelvis location as channels, ``[23·4 (+3), F]`` float32 (what the
    curves store). Computed :data:`CHANNEL_CHUNK` frames at a time into the output, each chunk's signs carried
    on from the frame before it: the numbers of the whole-take form without its full-size temporaries."""
    quats = np.asarray(quats)
    n, n_rot = quats.shape[0], quats.shape[1] * 4
    values = np.empty((n_rot + (0 if root_pos_m is None else 3), n), dtype=np.float32)
    rows = values[:n_rot].reshape(quats.shape[1], 4, n)
    before, sign = None, None  # the previous chunk's last basis (as computed) and the sign it was given
    for s in range(0, n, CHANNEL_CHUNK):
        basis = to_basis(rest_quats, quats[s:s + CHANNEL_CHUNK])  # [f, 23, 4]
        if before is None:
            cont = rot.make_continuous(basis, axis=0)
        else:
            cont = rot.make_continuous(np.concatenate((before[None], basis)), axis=0)[1:] * sign[:, None]
        rows[:, :, s:s + len(basis)] = cont.transpose(1, 2, 0)
        before, sign = basis[-1], np.sign(np.einsum("si,si->s", cont[-1], basis[-1]))
    paths = [(f'pose.bones["{name}"].rotation_quaternion', k, name)
             for name in armature.BONE_NAMES for k in range(4)]
    if root_pos_m is not None:
        values[n_rot:] = root_location(rest_quats, rest_heads, root_pos_m).T
        name = armature.BONE_NAMES[0]
        paths += [(f'pose.bones["{name}"].location', k, name) for k in range(3)]
    return ChannelSet(paths, values)


def rotation_channels(bones: Sequence[str], modes: Sequence[str], basis: np.ndarray) -> ChannelSet:
    """Pose-bone rotations ``basis [F, B, 4]`` (quaternions) as channels in each bone's own rotation mode.

    ``QUATERNION`` → ``rotation_quaternion`` (4), ``AXIS_ANGLE`` → ``rotation_axis_angle`` (angle, axis),
    an Euler order → ``rotation_euler`` (3, continuous in time: no flips, no wraps).
    """
    from ..core.action_smoothing import euler_sequence
    from ..core.rig_map import axis_angle

    basis = np.asarray(basis, dtype=float)
    paths, rows = [], []
    for b, (name, mode) in enumerate(zip(bones, modes)):
        q = basis[:, b]
        if mode == "QUATERNION":
            prop, vals = "rotation_quaternion", q.T
        elif mode == "AXIS_ANGLE":
            prop, vals = "rotation_axis_angle", axis_angle(q).T
        else:
            prop, vals = "rotation_euler", euler_sequence(q, mode).T
        paths += [(f'pose.bones["{name}"].{prop}', k, name) for k in range(len(vals))]
        rows.append(vals)
    return ChannelSet(paths, np.concatenate(rows, axis=0) if rows else np.zeros((0, basis.shape[0])))


def location_channels(bone: str, location: np.ndarray) -> ChannelSet:
    """One pose bone's ``location [F, 3]`` as channels."""
    return ChannelSet([(f'pose.bones["{bone}"].location', k, bone) for k in range(3)],
                      np.asarray(location, dtype=float).T)


def constant_channels(values: dict[str, float], n: int, group: str = GROUP_PROPS) -> ChannelSet:
    """Data paths held at one value over ``n`` frames (e.g. a rig's IK/FK switch keyed to FK)."""
    return ChannelSet([(path, 0, group) for path in values],
                      np.repeat(np.asarray(list(values.values()), dtype=float)[:, None], n, axis=1).reshape(-1, n))


def property_channels(obj: bpy.types.Object, props: dict[str, np.ndarray]) -> ChannelSet:
    """Animated custom properties ``obj[name]`` (created when missing) as channels ``[P, F]``."""
    paths, rows = [], []
    for name, values in props.items():
        values = np.asarray(values, dtype=float)
        if name not in obj.keys():
            obj[name] = float(values[0]) if len(values) else 0.0
        paths.append((f'["{name}"]', 0, GROUP_PROPS))
        rows.append(values)
    return ChannelSet(paths, np.asarray(rows, dtype=float).reshape(len(rows), -1))


def _consecutive_integers(frames: np.ndarray) -> bool:
    f = np.asarray(frames, dtype=float)
    return bool(np.all(f == np.round(f)) and np.all(np.diff(f) == 1.0))


def _write_samples(fc, co: np.ndarray) -> None:
    """Fill ``fc`` with the samples ``co [n, 2]`` (consecutive integer frames). Blender makes samples only
    from keys (``convert_to_samples``): two keys at the ends give the n samples, then overwritten in bulk, so
    no curve ever holds n keyframes. A curve that already has these frames as samples is refilled in place."""
    n = co.shape[0]
    sp = fc.sampled_points
    if len(sp) == n and len(fc.keyframe_points) == 0 and sp[0].co[0] == co[0, 0]:
        sp.foreach_set("co", co.ravel())
        return
    kp = fc.keyframe_points
    kp.clear()
    ends = co[[0, -1]] if n > 1 else co[:1]
    kp.add(len(ends))
    kp.foreach_set("co", ends.ravel())
    # what the ends interpolate is overwritten below; constant keys sample ~4× faster than Bézier ones
    kp.foreach_set("interpolation", np.full(len(ends), compat.INTERPOLATION_CONSTANT, dtype=np.int32))
    fc.convert_to_samples(int(co[0, 0]), int(co[-1, 0]) + 1)  # the end frame is excluded
    fc.sampled_points.foreach_set("co", co.ravel())


def _action_for(obj: bpy.types.Object, new_action: bool, name: str | None) -> bpy.types.Action:
    ad = obj.animation_data
    if not new_action and ad is not None and ad.action is not None:
        return ad.action
    return bpy.data.actions.new(name or f"{obj.name}_SparsePose")


def write(
    obj: bpy.types.Object, frames: np.ndarray, channels: ChannelSet, *, new_action: bool = False,
    action_name: str | None = None, remove_others: bool = False, handles: bool = False, samples: bool = False,
    progress: Progress = None,
) -> bpy.types.Action:
    """Write ``channels`` as F-curves with one key per frame at ``frames`` (linear interpolation).

    Reuses the assigned action (refilling existing curves in place) unless ``new_action``.
    ``remove_others`` drops the slot's other F-curves. ``handles`` also writes flat Bézier
    handles (linear keys ignore them; ~1.5× the cost). ``samples``: the curves hold F-curve samples
    instead of keys (:func:`_write_samples`; consecutive integer ``frames``, else keys). Touches the object's animation data and that action only. Returns the action.
    """
    action = _action_for(obj, new_action, action_name)
    ch = compat.assign(obj, action)
    n = int(len(frames))
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0] = frames
    interp = np.full(n, compat.INTERPOLATION_LINEAR, dtype=np.int32)
    if handles:
        third = np.float32((frames[1] - frames[0]) / 3.0 if n > 1 else 1.0 / 3.0)
        h_left, h_right = co.copy(), co.copy()
        h_left[:, 0] -= third
        h_right[:, 0] += third
    values = channels.values.astype(np.float32, copy=False)
    samples = samples and n > 0 and _consecutive_integers(frames)
    wanted = set()
    total = len(channels.paths)
    for c, (path, index, group) in enumerate(channels.paths):
        wanted.add((path, index))
        fc = ch.ensure(path, index, group)
        co[:, 1] = values[c]
        if samples:
            _write_samples(fc, co)
        else:
            if is_sampled(fc):  # keys added to a sampled curve would sit beside its samples: start afresh
                ch.remove(fc)
                fc = ch.new(path, index, group)
            kp = fc.keyframe_points
            if len(kp) != n:
                kp.clear()
                kp.add(n)
            kp.foreach_set("co", co.ravel())
            kp.foreach_set("interpolation", interp)
            if handles:
                h_left[:, 1] = h_right[:, 1] = co[:, 1]
                kp.foreach_set("handle_left", h_left.ravel())
                kp.foreach_set("handle_right", h_right.ravel())
        if progress is not None and (c % 16 == 15 or c == total - 1):
            progress((c + 1) / total)
    if remove_others:
        for fc in [fc for fc in ch.fcurves if (fc.data_path, fc.array_index) not in wanted]:
            ch.remove(fc)
    obj.update_tag()
    if samples:  # a bulk write of samples sends no update: the evaluated copy of the action must be refreshed
        action.update_tag()
    return action


def armature_channels(takes: Sequence[tuple[bpy.types.Object, np.ndarray, np.ndarray | None]]) -> list[ChannelSet]:
    """:func:`pose_channels` of each ``(obj, quats, root_pos_m)`` against its own rest pose: numpy only after
    the rest poses are read, so a long take's armatures (the estimate and its reference) are computed side by
    side on threads (:func:`..core.parallel.thread_map`)."""
    rests = [armature.rest_pose(obj) for obj, _, _ in takes]
    frames = max((len(q) for _, q, _ in takes), default=0)
    return thread_map(lambda k: pose_channels(*rests[k], takes[k][1], takes[k][2]), range(len(takes)),
                      frames=frames)


def bake_pose(
    obj: bpy.types.Object, quats: np.ndarray, root_pos_m: np.ndarray | None, *, frame_start: float = 1.0,
    props: dict[str, np.ndarray] | None = None, new_action: bool = False, action_name: str | None = None,
    samples: bool = False, progress: Progress = None, channels: ChannelSet | None = None,
) -> bpy.types.Action:
    """Bake a whole take onto ``obj``: ``quats [F, 23, 4]`` core global orientations,
    ``root_pos_m [F, 3]`` (or None), optional animated custom properties ``props`` (name → ``[F]``).

    One key per frame per channel at ``frame_start + k``; with ``samples`` the pose curves are F-curve
    samples (the property curves stay keyframes: the overlay reads them back). ``channels``: this take's
    :func:`armature_channels` when already computed. Object mode; touches the object's pose-bone rotation
    modes, custom properties named in ``props`` and its action.
    """
    if channels is None:
        channels = armature_channels([(obj, quats, root_pos_m)])[0]
    for pb in obj.pose.bones:
        if pb.rotation_mode != "QUATERNION":
            pb.rotation_mode = "QUATERNION"
    frames = float(frame_start) + np.arange(channels.values.shape[1], dtype=float)
    if not (samples and props):
        if props:
            channels = channels + property_channels(obj, props)
        return write(obj, frames, channels, new_action=new_action, action_name=action_name, samples=samples,
                     progress=progress)
    share = len(channels.paths) / (len(channels.paths) + len(props))
    action = write(obj, frames, channels, new_action=new_action, action_name=action_name, samples=True,
                   progress=None if progress is None else (lambda f: progress(share * f)))
    write(obj, frames, property_channels(obj, props),
          progress=None if progress is None else (lambda f: progress(share + (1.0 - share) * f)))
    return action


def frame_range(frames: Sequence[float] | np.ndarray) -> tuple[int, int]:
    """Integer scene range covering ``frames``."""
    return int(np.floor(frames[0])), int(np.ceil(frames[-1]))
