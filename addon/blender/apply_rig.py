"""Apply an estimated take to any rig: ``sparsepose.apply_to_rig(source=ESTIMATE, target=RIG)``.

The maths is :mod:`..core.rig_map` (numpy); this module reads the target rig, finds which mapped bone
each mapped bone follows, and writes the keys through the one bake (:mod:`.bake`) into a **new action
named after the take**. The target's rest pose, bone rolls, constraints and bind are read, never
written; its previous action keeps a fake user (said in the report); its pose bones' rotation modes
are honoured (quaternion, any Euler order, axis-angle).

Which bone a bone follows (through parents or constraints, e.g. Rigify's MCH parents) is found on the
rig itself: with the take's action detached and the mapped bones at identity, each mapped bone is
turned once and the depsgraph tells which mapped bones moved (``len(mapped)`` evaluations; every
value touched is restored).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from bpy.props import CollectionProperty, EnumProperty, IntProperty, PointerProperty, StringProperty

from ..core import body, rig_map
from ..core import rotations as rot
from ..core.take import SampleMap, TakeError
from . import armature, bake, cleanup, compat, importer

_TURN = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(60.0))


def _IDENTITY():
    from mathutils import Matrix

    return Matrix.Identity(4)


@dataclass
class ApplyResult:
    target: bpy.types.Object
    action: bpy.types.Action
    mapping: rig_map.RigMapping
    frames: int
    seconds: float
    notes: list
    mover: str | None = None

    def summary(self) -> str:
        said = "".join(f"; {n}" for n in self.notes)
        return (f"Applied to {self.target.name}: {len(self.mapping.bones)} bones ({self.mapping.label}), "
                f"{self.frames} frames into action {self.action.name!r} in {self.seconds * 1000:.0f} ms{said}")


def _topological(obj: bpy.types.Object) -> tuple[list[str], list[int]]:
    bones = obj.data.bones
    order: list[str] = []
    todo = [b for b in bones if b.parent is None]
    while todo:
        b = todo.pop(0)
        order.append(b.name)
        todo.extend(b.children)
    index = {n: i for i, n in enumerate(order)}
    return order, [index[bones[n].parent.name] if bones[n].parent else -1 for n in order]


def rig_mapping(obj: bpy.types.Object, mapping=None) -> rig_map.RigMapping:
    """The segment → bone mapping of ``obj`` (a dict or JSON/TOML file overrides the auto-mapper)."""
    if obj is None or obj.type != "ARMATURE":
        raise TakeError("the target is not an armature")
    names, parents = _topological(obj)
    heads = np.array([obj.data.bones[n].head_local for n in names], dtype=float)
    if isinstance(mapping, str) and mapping:
        mapping = Path(bpy.path.abspath(mapping))
    out = rig_map.map_rig(names, parents, heads, mapping or None)
    rig_map.check_mapping(out.bones, names)
    return out


def save_mapping(path: str | Path, mapping: rig_map.RigMapping) -> None:
    """Write the mapping as the import's joint-mapping file (JSON or TOML by the suffix)."""
    from ..core.writers.atomic import write_text_atomic

    path = Path(path)
    table = mapping.as_file_table()
    if path.suffix.lower() == ".toml":
        text = "".join(f'{seg} = {json.dumps(bone)}\n' for seg, bone in table.items())
    else:
        text = json.dumps(table, indent=2) + "\n"
    write_text_atomic(path, text)


class _Probe:
    """The rig with its action detached, every pose bone at identity and ``props`` set; restored on exit.

    ``matrices()`` reads the mapped ``bones``.
    """

    def __init__(self, obj, bones: list[str], props: dict):
        self.obj, self.bones, self.props = obj, bones, props

    def __enter__(self):
        obj = self.obj
        ad = obj.animation_data
        self.action = (ad.action, getattr(ad, "action_slot", None)) if ad is not None else None
        if ad is not None and ad.action is not None:
            ad.action = None
        self.basis = {pb.name: pb.matrix_basis.copy() for pb in obj.pose.bones}
        self.old_props = {}
        for (bone, prop), value in self.props.items():
            pb = obj.pose.bones[bone]
            self.old_props[(bone, prop)] = pb.get(prop)
            pb[prop] = type(pb[prop])(value) if prop in pb else value
        for pb in obj.pose.bones:
            pb.matrix_basis = _IDENTITY()
        return self

    def matrices(self) -> np.ndarray:
        """Armature-space pose matrices ``[B, 4, 4]`` of the mapped bones, evaluated now."""
        bpy.context.view_layer.update()
        return np.array([np.array(self.obj.pose.bones[n].matrix) for n in self.bones])

    def __exit__(self, *exc):
        obj = self.obj
        for n, m in self.basis.items():
            obj.pose.bones[n].matrix_basis = m
        for (bone, prop), value in self.old_props.items():
            if value is None:
                del obj.pose.bones[bone][prop]
            else:
                obj.pose.bones[bone][prop] = value
        if self.action is not None and self.action[0] is not None:
            obj.animation_data.action = self.action[0]
            if self.action[1] is not None and obj.animation_data.action_slot != self.action[1]:
                obj.animation_data.action_slot = self.action[1]
        bpy.context.view_layer.update()


def rest_and_follows(obj, bones: list[str], props: dict) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(rest matrices ``[B, 4, 4]``, rest heads ``[B, 3]``, the mapped bone each bone follows or −1)."""
    from mathutils import Quaternion

    with _Probe(obj, bones, props) as probe:
        rest = probe.matrices()
        moved = np.zeros((len(bones), len(bones)), bool)  # moved[d, b]: turning d turns b
        for d, name in enumerate(bones):
            probe.obj.pose.bones[name].matrix_basis = Quaternion(_TURN).to_matrix().to_4x4()
            m = probe.matrices()
            moved[d] = np.abs(m[:, :3, :3] - rest[:, :3, :3]).max(axis=(1, 2)) > 1e-4
            moved[d, d] = False
            probe.obj.pose.bones[name].matrix_basis = _IDENTITY()
    depth = moved.sum(axis=0)  # how many mapped bones move each bone
    follows = []
    for b in range(len(bones)):
        cands = np.flatnonzero(moved[:, b])
        follows.append(int(cands[np.argmax(depth[cands])]) if len(cands) else -1)
    return rest, rest[:, :3, 3].copy(), follows


@dataclass
class RigPlan:
    """Everything constant about driving ``target`` with a body of T-pose ``offsets_m`` (computed once).

    ``bones`` mapped, followed bones first, with their rotation ``modes``; ``solver`` the per-bone constants
    of the maths; ``between`` the unmapped bones between mapped ones (held at rest); ``mover`` the bone taking
    the root motion (None: none), its location ``frame`` and the leg-length ``scale``.
    """

    target: bpy.types.Object
    mapping: rig_map.RigMapping
    bones: list[str]
    modes: list[str]
    solver: rig_map.RigSolver
    between: list[str]
    mover: str | None
    frame: np.ndarray
    scale: float
    m: np.ndarray
    offsets_m: np.ndarray

    def basis(self, quats: np.ndarray) -> np.ndarray:
        """Pose-bone basis rotations ``[..., B, 4]`` of :attr:`bones` from core orientations ``[..., 23, 4]``."""
        return self.solver.basis(quats)

    def root_location(self, root_m: np.ndarray) -> np.ndarray:
        """The mover's ``location [..., 3]`` for root positions ``root_m [..., 3]`` (core frame, metres)."""
        return rig_map.root_location(root_m, self.offsets_m, self.m, self.scale, self.frame)

    def root_affine(self) -> tuple[np.ndarray, np.ndarray]:
        """``(L [3, 3], c [3])`` with ``location = L @ root_m + c``: :meth:`root_location` is affine in the root
        (live evaluates it per frame without the standing-body solve)."""
        pts = self.root_location(np.vstack((np.zeros(3), np.eye(3))))
        return (pts[1:] - pts[0]).T, pts[0]


def plan(target: bpy.types.Object, offsets_m: np.ndarray, mapping=None) -> RigPlan:
    """The :class:`RigPlan` of ``target`` (mapping: a dict, a JSON/TOML file, or None for the auto-mapper).

    Reads the rig (its rest pose, and which mapped bone follows which, by turning each once); writes nothing.
    """
    rm = rig_mapping(target, mapping)
    segs_by_bone = {bone: body.INDEX[seg] for seg, bone in rm.bones.items()}
    rest, heads, follows = rest_and_follows(target, list(segs_by_bone), rm.props)
    order = np.argsort([sum(1 for _ in _chain(follows, b)) for b in range(len(follows))], kind="stable")
    bones = [list(segs_by_bone)[k] for k in order]
    inv = {int(k): i for i, k in enumerate(order)}
    follows = [inv[follows[k]] if follows[k] >= 0 else -1 for k in order]
    rest, heads = rest[order], heads[order]
    segs = [segs_by_bone[b] for b in bones]
    head_by_seg = {body.SEGMENTS[sg]: heads[i] for i, sg in enumerate(segs)}
    m = rig_map.body_frame(head_by_seg)
    m_inv = rot.conjugate(m)
    rest_q = rot.from_matrix(rest[:, :3, :3])
    mapped = set(segs)
    dirs = np.empty((len(segs), 3))
    for i, sg in enumerate(segs):
        child = rig_map._child(sg, mapped)
        d = heads[segs.index(child)] - heads[i] if child is not None else rest[i, :3, 1]
        dirs[i] = rot.rotate(m_inv, d)
    offsets_m = np.asarray(offsets_m, float)
    align = rig_map.tpose_alignment(segs, dirs, offsets_m)
    solver = rig_map.RigSolver.build(segs, m, align, rest_q, follows, rest_q)
    # the mover: the pelvis bone, or the nearest unconnected bone above every mapped bone that follows no other
    mover = _root_mover(target, rm.bones.get("Pelvis"), [b for b, d in zip(bones, follows) if d < 0])
    # the location is in the mover's rest frame: the pelvis bone's evaluated rest rotation, or (an unmapped
    # ancestor, held at rest) its own rest rotation
    frame = rest_q[bones.index(mover)] if mover in bones else rot.from_matrix(
        np.array(target.data.bones[mover].matrix_local)[:3, :3]) if mover else rot.identity()
    scale = rig_map.leg_length(head_by_seg) / rig_map.estimate_leg_length(offsets_m)
    return RigPlan(target, rm, bones, [target.pose.bones[b].rotation_mode for b in bones], solver,
                   rest_chain(target, bones), mover, frame, scale, m, offsets_m)


def stored_as_samples(obj: bpy.types.Object) -> bool:
    """``obj``'s action holds its pose as F-curve samples (a long take's import, :data:`.bake.STORE_AUTO`)."""
    ch = compat.channels(obj)
    return ch is not None and any(bake.is_sampled(fc) for fc in ch.fcurves)


def apply(context, source: bpy.types.Object, target: bpy.types.Object, mapping=None,
          action_name: str | None = None, samples: bool | None = None) -> ApplyResult:
    """Bake ``source``'s estimate (a SparsePose estimate armature) onto ``target``; see the module docstring.

    ``samples``: the rig's curves as F-curve samples (None: as the source stores its own, so an hour-long
    take stays as small on the rig as on the estimate)."""
    t0 = time.perf_counter()
    if source is None or source.sparsepose.role != armature.ROLE_ESTIMATE:
        raise TakeError("the source is not a SparsePose estimate armature")
    if target == source or armature.is_sparsepose_armature(target):
        raise TakeError("the target is a SparsePose armature: choose the character rig")
    est = cleanup.estimate_of(source)
    p = plan(target, est.offsets_m, mapping)
    rm, bones, between, mover = p.mapping, p.bones, p.between, p.mover
    s = source.sparsepose
    fps = s.scene_fps or est.fps
    same = abs(est.fps - fps) < 1e-9
    sample = SampleMap.uniform(est.fps, fps, est.n_frames)
    quats = est.quats if same else sample.quats(est.quats)
    root = est.root_pos_m if same else sample.linear(est.root_pos_m)
    basis = rot.make_continuous(p.basis(quats), axis=0)

    channels = bake.rotation_channels(bones, p.modes, basis)
    # the unmapped bones between the mapped ones (CC_Base_Pelvis, a root bone, Rigify's MCH parents) at rest,
    # as the maths assumes: keyed so the rig's previous action cannot leave them posed
    n = basis.shape[0]
    notes = []
    if between:
        channels = channels + bake.rotation_channels(
            between, [target.pose.bones[b].rotation_mode for b in between], rot.identity((n, len(between))))
        for b in between:
            if not target.data.bones[b].use_connect and b != mover:
                channels = channels + bake.location_channels(b, np.zeros((n, 3)))
    if root is not None and mover is not None:
        channels = channels + bake.location_channels(mover, p.root_location(root))
        take_leg = rig_map.estimate_leg_length(est.offsets_m)
        rig_leg = p.scale * take_leg * float(np.mean(target.matrix_world.to_scale()))  # in the scene, metres
        notes.append(f"root motion on {mover}, scaled to the rig's leg length ({rig_leg:.2f} m in the scene "
                     f"against the take's {take_leg:.2f} m)")
    if rm.props:
        channels = channels + bake.constant_channels(
            {f'pose.bones["{b}"]["{p}"]': v for (b, p), v in rm.props.items()}, channels.values.shape[1])
        notes.append("IK/FK switches and follow options keyed to FK in the new action")
    kept = importer.keep_previous_action(target)
    if kept:
        notes.append(kept)
    frames = float(s.frame_start) + np.arange(channels.values.shape[1], dtype=float)
    name = action_name or est.take.name or source.name
    samples = stored_as_samples(source) if samples is None else samples
    action = bake.write(target, frames, channels, new_action=True, action_name=name, samples=samples)
    if samples:
        notes.append(bake.SAMPLES_NOTE)
    if rm.note:
        notes.append(rm.note)
    # The record goes on the action SparsePose just made, never on the user's rig.
    action["sparsepose_mapping"] = json.dumps(rm.as_file_table())
    action["sparsepose_source"] = source.name
    return ApplyResult(target, action, rm, len(frames), time.perf_counter() - t0, notes, mover)


def _root_mover(obj: bpy.types.Object, pelvis: str | None, leads: list[str] = ()) -> str | None:
    """The bone whose location carries the root motion: the pelvis bone, else its nearest ancestor that is
    not connected to its parent (a connected bone ignores its location) and is above every one of ``leads``
    (the mapped bones that follow no other: Genesis' spine hangs off ``hip``, beside ``pelvis``)."""
    b = obj.data.bones.get(pelvis) if pelvis else None
    lead = [obj.data.bones[n] for n in leads if n != pelvis]
    while b is not None and (b.use_connect or any(b != x and b not in x.parent_recursive for x in lead)):
        b = b.parent
    return None if b is None else b.name


def rest_chain(obj: bpy.types.Object, bones: list[str]) -> list[str]:
    """The unmapped ancestors of the mapped ``bones`` (by parenting), root first."""
    mapped, out = set(bones), []
    for name in bones:
        b = obj.data.bones[name].parent
        while b is not None:
            if b.name not in mapped and b.name not in out:
                out.append(b.name)
            b = b.parent
    depth = {n: len(obj.data.bones[n].parent_recursive) for n in out}
    return sorted(out, key=depth.get)


def _chain(follows: list[int], b: int):
    while follows[b] >= 0:
        b = follows[b]
        yield b


class LiveRig:
    """``target`` driven one pose at a time (live mode) with the same plan and maths as :func:`apply`.

    The plan and every per-bone constant are computed once (here): a frame is then the basis as one bilinear
    kernel (:meth:`.rig_map.RigSolver.kernel`), each rotation mode's values in a few array ops for all its
    bones (:class:`.rig_map.RotationModes`), one ``foreach_set`` per rotation property in
    use (the unmapped bones' values as the probe left them, read once; a property few bones of a large rig use
    is set bone by bone, :data:`HELD_BULK_RATIO`) and the root mover's location (whose write tags the pose for the depsgraph). While it runs the rig is held as the maths assumes (:class:`_Probe`: its action
    detached, Rigify's switches at FK, every pose bone at rest except the driven ones); :meth:`stop` restores
    its action, switches and pose. Rest pose, rolls, constraints and bind are never written.
    """

    def __init__(self, target: bpy.types.Object, offsets_m: np.ndarray, mapping=None):
        if target is None or target.type != "ARMATURE" or armature.is_sparsepose_armature(target):
            raise TakeError("the live rig must be a character armature SparsePose did not create")
        self.plan = plan(target, offsets_m, mapping)
        self._kernel = self.plan.solver.kernel()
        self._modes = rig_map.RotationModes(self.plan.modes)
        self._x = rot.identity((body.N_SEGMENTS + 1,))  # the frame's orientations, then the identity
        self._mover = self.plan.mover
        self._root = self.plan.root_affine()
        self._held = _Probe(target, self.plan.bones, self.plan.mapping.props).__enter__()
        self._writes = pose_writes(target, self.plan.bones, self._modes.props, held=True)  # after the probe: at rest

    @property
    def target(self) -> bpy.types.Object:
        return self.plan.target

    def write(self, quats: np.ndarray, root_m: np.ndarray | None = None) -> None:
        """Pose the rig from core segment orientations ``quats [23, 4]`` and the root ``root_m [3]`` (metres)."""
        self._x[:body.N_SEGMENTS] = quats
        target = self.plan.target
        write_rotations(target.pose.bones, self._writes, self._modes(self._kernel(self._x)))
        if root_m is not None and self._mover is not None:
            loc, off = self._root
            target.pose.bones[self._mover].location = loc @ root_m + off  # an RNA write: tags the pose
        else:
            target.update_tag(refresh={"DATA"})

    def stop(self) -> None:
        """Give the rig back as it was (action, switches, pose)."""
        if self._held is not None:
            held, self._held = self._held, None
            held.__exit__(None, None, None)


#: A property used by ``rows`` bones of a rig of ``n`` pose bones is written bone by bone when ``rows ·
#: BULK_RATIO < n``. Measured on a generated Rigify rig (706 pose bones) between depsgraph evaluations, as
#: live runs: one RNA write ~10 µs (the first of a frame ~50 µs: it tags the pose), a ``foreach_get`` +
#: ``foreach_set`` over every pose bone ~0.3 ms (~0.4 µs a bone); its 18 quaternion bones bone by bone
#: took the rig's whole write from p50 0.74 to 0.48 ms.
BULK_RATIO = 25
#: The same for a held rig (:class:`LiveRig`: its other bones stay as they were when the write was planned),
#: whose bulk write is a ``foreach_set`` alone: ~0.1 ms over Rigify's 706 bones (~0.15 µs a bone), against
#: ~0.19 ms for its 18 quaternion bones one by one; its 2 Euler bones stay one by one (0.02 against 0.1 ms).
HELD_BULK_RATIO = 60


@dataclass
class PoseWrite:
    """One rotation property written: in bulk, its ``foreach`` buffer ``flat`` (float32, every pose bone), the
    ``view [bones, width]`` of it, the pose-bone rows ``at`` it sets and ``read_back`` when the other bones'
    values must be read first (not when ``at`` is every bone, nor on a held rig); else (``flat`` None) bone by
    bone, the pose bones ``names``."""

    prop: str
    flat: np.ndarray | None
    view: np.ndarray | None
    at: np.ndarray
    read_back: bool
    names: list


def pose_writes(obj: bpy.types.Object, bones: list[str], props, held: bool = False) -> list[PoseWrite]:
    """The :class:`PoseWrite` of each ``(property, width, rows)`` of :attr:`.rig_map.RotationModes.props`;
    ``rows`` index ``bones`` (pose-bone names of ``obj``). Bulk unless few of the rig's bones use it
    (:data:`BULK_RATIO`). ``held``: nothing but these writes poses ``obj`` while they are used (a live rig
    held by :class:`_Probe`), so the other bones' values are read once, here, not before every write
    (:data:`HELD_BULK_RATIO`)."""
    names = obj.pose.bones.keys()
    index = np.array([names.index(b) for b in bones], dtype=int)
    ratio = HELD_BULK_RATIO if held else BULK_RATIO
    out = []
    for prop, width, rows in props:
        at = index[rows]
        sub = [bones[r] for r in rows]
        if len(rows) * ratio < len(names):
            out.append(PoseWrite(prop, None, None, at, False, sub))
            continue
        flat = np.zeros(len(names) * width, dtype=np.float32)
        whole = len(set(at.tolist())) == len(names)
        if held and not whole:
            obj.pose.bones.foreach_get(prop, flat)
        out.append(PoseWrite(prop, flat, flat.reshape(-1, width), at, not (whole or held), sub))
    return out


def write_rotations(pose_bones, writes: list[PoseWrite], values: list[np.ndarray]) -> None:
    """Set each :class:`PoseWrite`'s bones to ``values`` (one array per write), keeping every other bone's value.

    A bulk write does not tag the depsgraph: the caller tags (an RNA write such as the root's location, or
    ``update_tag``).
    """
    for w, vals in zip(writes, values):
        if w.flat is None:
            for name, v in zip(w.names, vals.tolist()):
                setattr(pose_bones[name], w.prop, v)
            continue
        if w.read_back:
            pose_bones.foreach_get(w.prop, w.flat)
        w.view[w.at] = vals
        pose_bones.foreach_set(w.prop, w.flat)


# ----------------------------------------------------------------------------- the editable mapping

class SPARSEPOSE_PG_rig_bone(bpy.types.PropertyGroup):
    segment: StringProperty(name="Segment", description="The estimate's segment")
    bone: StringProperty(name="Bone", description="The rig's bone this segment drives (empty: not driven)")


class SPARSEPOSE_PG_rig_mapping(bpy.types.PropertyGroup):
    """The segment → bone table the panel shows and edits (SparsePose's own scene data, never the rig's)."""

    rig: PointerProperty(name="Mapped Rig", type=bpy.types.Object,
                         description="The rig these rows were filled for (another rig maps afresh)")
    bones: CollectionProperty(name="Bones", type=SPARSEPOSE_PG_rig_bone)
    index: IntProperty(name="Row", default=0)


def set_rows(scene: bpy.types.Scene, rig: bpy.types.Object, bones: dict[str, str]) -> None:
    """Fill the scene's mapping table for ``rig``: one row per segment, "" where it drives no bone."""
    table = scene.sparsepose_rig_bones
    table.rig = rig
    table.bones.clear()
    for seg in body.SEGMENTS:
        row = table.bones.add()
        row.segment, row.bone = seg, bones.get(seg, "")
    table.index = min(table.index, len(table.bones) - 1)


def edited_mapping(scene: bpy.types.Scene, rig: bpy.types.Object | None) -> dict[str, str] | None:
    """The table's mapping (segment → bone) when it was filled for ``rig``, else None."""
    table = scene.sparsepose_rig_bones
    if rig is None or table.rig != rig or not len(table.bones):
        return None
    return {row.segment: row.bone for row in table.bones if row.bone}


def mapping_for(scene: bpy.types.Scene, rig: bpy.types.Object | None):
    """The mapping Apply and Live use for ``rig``: the edited table, else the scene's file, else None (guess)."""
    return edited_mapping(scene, rig) or scene.sparsepose_rig_mapping or None


def _armatures(self, context):
    return [(o.name, o.name, "") for o in context.scene.objects if o.type == "ARMATURE"] or [("", "(none)", "")]


class SPARSEPOSE_OT_apply_to_rig(bpy.types.Operator):
    """Bake the active SparsePose estimate onto a character rig (new action named after the take)"""

    bl_idname = "sparsepose.apply_to_rig"
    bl_label = "Apply to Rig"
    bl_options = {"REGISTER", "UNDO"}

    source: StringProperty(name="Source", description="The SparsePose estimate armature (empty: the active one)")
    target: StringProperty(name="Target", description="The character rig to animate (empty: the scene's Rig)")
    mapping_path: StringProperty(name="Bone Mapping", subtype="FILE_PATH",
                                 description="JSON/TOML bone mapping (the import's joint-mapping format); empty: "
                                             "mapped from the rig's bone names and hierarchy")

    def execute(self, context):
        from . import overlay

        src = bpy.data.objects.get(self.source) if self.source else overlay.target(context)
        tgt = bpy.data.objects.get(self.target) if self.target else context.scene.sparsepose_rig
        if context.active_object is not None and context.active_object.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        try:
            res = apply(context, src, tgt, self.mapping_path or mapping_for(context.scene, tgt))
        except TakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        set_rows(context.scene, tgt, res.mapping.bones)  # the panel shows (and edits) what was applied
        self.report({"INFO"}, res.summary())
        return {"FINISHED"}


class SPARSEPOSE_OT_save_rig_mapping(bpy.types.Operator):
    """Save the rig's bone mapping as a JSON/TOML file (the import's joint-mapping format)"""

    bl_idname = "sparsepose.save_rig_mapping"
    bl_label = "Save Bone Mapping"

    filepath: StringProperty(subtype="FILE_PATH")
    target: StringProperty(name="Target")
    fmt: EnumProperty(name="Format", items=(("JSON", "JSON", ""), ("TOML", "TOML", "")), default="JSON")

    def execute(self, context):
        tgt = bpy.data.objects.get(self.target) if self.target else context.scene.sparsepose_rig
        try:
            rm = rig_mapping(tgt, mapping_for(context.scene, tgt))
        except TakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        path = Path(bpy.path.abspath(self.filepath))
        if path.suffix.lower() not in (".json", ".toml"):
            path = path.with_suffix("." + self.fmt.lower())
        save_mapping(path, rm)
        self.report({"INFO"}, f"Saved the bone mapping of {tgt.name} to {path}")
        return {"FINISHED"}

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


class SPARSEPOSE_OT_load_rig_mapping(bpy.types.Operator):
    """Load a JSON/TOML bone mapping (the import's joint-mapping format) into the rig's mapping table"""

    bl_idname = "sparsepose.load_rig_mapping"
    bl_label = "Load Bone Mapping"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(subtype="FILE_PATH")
    filter_glob: StringProperty(default="*.json;*.toml", options={"HIDDEN"})
    target: StringProperty(name="Target")

    def execute(self, context):
        tgt = bpy.data.objects.get(self.target) if self.target else context.scene.sparsepose_rig
        try:
            rm = rig_mapping(tgt, Path(bpy.path.abspath(self.filepath)))  # checked against the rig's bones
        except TakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        set_rows(context.scene, tgt, rm.bones)
        self.report({"INFO"}, f"Loaded the bone mapping of {tgt.name} from {self.filepath} ({len(rm.bones)} bones)")
        return {"FINISHED"}

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


class SPARSEPOSE_OT_map_rig(bpy.types.Operator):
    """Fill the rig's mapping table from its bone names and hierarchy (or the Bone Mapping file)"""

    bl_idname = "sparsepose.map_rig"
    bl_label = "Map From Rig"
    bl_options = {"REGISTER", "UNDO"}

    target: StringProperty(name="Target")

    def execute(self, context):
        tgt = bpy.data.objects.get(self.target) if self.target else context.scene.sparsepose_rig
        try:
            rm = rig_mapping(tgt, context.scene.sparsepose_rig_mapping or None)
        except TakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        set_rows(context.scene, tgt, rm.bones)
        self.report({"INFO"}, f"{tgt.name}: {len(rm.bones)} bones ({rm.label})")
        return {"FINISHED"}


CLASSES = (SPARSEPOSE_PG_rig_bone, SPARSEPOSE_PG_rig_mapping, SPARSEPOSE_OT_apply_to_rig,
           SPARSEPOSE_OT_save_rig_mapping, SPARSEPOSE_OT_load_rig_mapping, SPARSEPOSE_OT_map_rig)


def register_props() -> None:
    """``Scene.sparsepose_rig_bones``: the editable mapping table (after :data:`CLASSES` are registered)."""
    bpy.types.Scene.sparsepose_rig_bones = PointerProperty(type=SPARSEPOSE_PG_rig_mapping)


def unregister_props() -> None:
    if hasattr(bpy.types.Scene, "sparsepose_rig_bones"):
        del bpy.types.Scene.sparsepose_rig_bones
