"""Clean up any armature's action: the SO(3) filter / RTS smoother on its bone rotation curves.

``bpy.ops.sparsepose.smooth_action(mode='rts', strength=0.5, only_selected=True, keys='KEEP',
frame_range='SCENE', root_location=False, despike=True, foot_lock=False)`` on the active armature (headless
too):

1. read (never write) the assigned action's rotation curves of the chosen bones, sampled on the
   frame grid of the range (:func:`addon.core.action_smoothing.evaluate_curve`, bulk ``foreach_get``);
2. smooth them on SO(3) (quaternion bones as they are, Euler bones of any order converted, smoothed
   and written back in their own order, continuous in time from their own first frame: no flip, no wrap);
   optionally the root bones' location with the linear filter on the same slider;
3. write the result into a **copy** of the action (``<name>.smoothed``), assigned to the armature:
   the original stays untouched (kept with a fake user). *Toggle* shows one or the other, *Apply*
   keeps the smoothed one (the original stays available), *Discard* goes back and deletes the copy.
   Smoothing again while a preview is shown starts from the original, so slider changes never add up.
4. optionally (``foot_lock``) pin the planted feet of a rig whose legs map to the body model by moving
   its root bone (:mod:`.foot_lock`; the root's location is then keyed on every frame of the range).

Keys: ``KEEP`` re-evaluates the smoothed rotation at each existing key (subframe keys by slerp; the
handles of free/aligned/vector keys move with their key, automatic ones are recomputed);
``BAKE`` puts one linear key on every frame of the range (keys outside the range stay). Scale,
other bones, custom properties and every other curve are copied untouched. Skipped, with the
reason in the report: bones without rotation curves, an incomplete set, curves of the other rotation
mode (mixed modes), axis-angle, locked or muted curves, curves with modifiers or drivers, bones whose
rotation a constraint drives. NLA: the active action only (said so); not in NLA tweak mode.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core import action_smoothing as acs
from ..core import modes as core_modes
from . import compat

LINK_ORIGINAL = "sparsepose_original"  # on the smoothed copy: its original action
LINK_SMOOTHED = "sparsepose_smoothed"  # on the original: its smoothed copy
SUFFIX = ".smoothed"
#: Constraints that set a bone's rotation, so that its curves are not what is seen.
ROTATION_CONSTRAINTS = frozenset({
    "COPY_ROTATION", "COPY_TRANSFORMS", "TRACK_TO", "DAMPED_TRACK", "LOCKED_TRACK", "IK", "SPLINE_IK",
    "CHILD_OF", "TRANSFORMATION", "ARMATURE", "STRETCH_TO", "ACTION", "PIVOT", "TRANSFORM_CACHE",
})
_KP = bpy.types.Keyframe.bl_rna.properties
_HANDLE = {i.identifier: i.value for i in _KP["handle_left_type"].enum_items}
_AUTO_HANDLES = (_HANDLE["AUTO"], _HANDLE["AUTO_CLAMPED"])
_KEY_FLOAT2 = ("co", "handle_left", "handle_right")
_KEY_INT = ("interpolation", "handle_left_type", "handle_right_type", "easing", "type")
_KEY_FLOAT = ("back", "amplitude", "period")

MODE_ITEMS = [(m.name, m.label, m.description) for m in core_modes.TABLE if m.name in acs.MODES]
KEYS_ITEMS = [("KEEP", "Keep Keys", "Re-evaluate the smoothed rotation at each existing key"),
              ("BAKE", "Bake Every Frame", "One key on every frame of the range (keys outside it stay)")]
RANGE_ITEMS = [("SCENE", "Scene", "The scene's frame range"), ("ACTION", "Action", "The action's frame range")]


@dataclass
class Outcome:
    """What one smoothing did: bones smoothed, bones skipped (reason → names), notes, the result action."""

    ok: bool = False
    smoothed: list[str] = field(default_factory=list)
    skipped: dict[str, list[str]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    error: str | None = None
    action: str | None = None
    original: str | None = None
    frames: tuple[int, int] = (0, 0)
    fps: float = 0.0
    keys_written: int = 0
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)  # read, smooth, write (s)
    strengths: dict[str, float] = field(default_factory=dict)  # per bone, when chosen per bone

    def skip(self, reason: str, name: str) -> None:
        self.skipped.setdefault(reason, []).append(name)

    def skipped_lines(self, limit: int = 6) -> list[str]:
        out = []
        for reason, names in self.skipped.items():
            shown = ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")
            out.append(f"{len(names)} skipped, {reason}: {shown}")
        return out

    def summary(self) -> str:
        if not self.ok:
            return self.error or "nothing smoothed"
        where = (f"in place in '{self.action}'" if self.action == self.original else
                 f"into '{self.action}' (original '{self.original}' kept)")
        return (f"Smoothed {len(self.smoothed)} bone{'s' if len(self.smoothed) != 1 else ''} over frames "
                f"{self.frames[0]}–{self.frames[1]} {where}: {self.keys_written:,} keys, {self.seconds:.2f} s")


@dataclass
class _Curve:
    fc: object
    co: np.ndarray  # [N, 2] float64 (frame, value)
    grid: np.ndarray | None = None  # [F] values on the frame grid


@dataclass
class _Bone:
    name: str
    kind: str  # "QUATERNION" or an Euler order
    curves: list[_Curve]
    root_loc: list[_Curve] | None = None


# --------------------------------------------------------------------------- reading


def _select_state(pb) -> bool:
    return bool(pb.select) if hasattr(pb, "select") else bool(pb.bone.select)  # 5.x | 4.x


def _path(name: str, prop: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(name)}"].{prop}'


def read_keys(fc) -> np.ndarray:
    """``[N, 2]`` (frame, value) of an F-curve's keys, one bulk read."""
    n = len(fc.keyframe_points)
    co = np.empty(2 * n, dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(n, 2).astype(float)


def _grid_values(fc, co: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The curve's values on ``grid``: its keys when they sit on it, else evaluated (bulk; easing: per frame)."""
    if co.shape[0] == grid.shape[0] and np.array_equal(co[:, 0], grid):
        return co[:, 1].copy()
    n = co.shape[0]
    kp = fc.keyframe_points
    interp = np.empty(n, dtype=np.int32)
    kp.foreach_get("interpolation", interp)
    hl = np.empty(2 * n, dtype=np.float32)
    hr = np.empty(2 * n, dtype=np.float32)
    kp.foreach_get("handle_left", hl)
    kp.foreach_get("handle_right", hr)
    try:
        return acs.evaluate_curve(co, grid, interp, hl.reshape(n, 2), hr.reshape(n, 2), fc.extrapolation)
    except acs.Unsupported:  # eased segments: Blender's own evaluation, one frame at a time
        return np.array([fc.evaluate(float(f)) for f in grid])


def _curve_problem(fc, ad) -> str | None:
    if fc.lock:
        return "its F-curves are locked"
    if fc.mute:
        return "its F-curves are muted"
    if any(not m.mute for m in fc.modifiers):
        return "its F-curves have modifiers (they would apply on top of the smoothed keys)"
    if len(fc.keyframe_points) == 0:
        if len(fc.sampled_points):
            return ("its rotation curves are baked samples, not keys (Graph Editor > Channel > Samples to Keys "
                    "first; a SparsePose take re-smooths from its panel)")
        return "its rotation curves have no keys"
    if ad.drivers.find(fc.data_path, index=fc.array_index) is not None:
        return "its rotation is driven by a driver"
    return None


def _constraint_driven(obj) -> dict[str, str]:
    """``{bone: constraint type}`` for bones whose rotation an enabled constraint sets (IK: its chain too)."""
    out: dict[str, str] = {}
    for pb in obj.pose.bones:
        for c in pb.constraints:
            if c.mute or c.influence <= 0.0 or c.type not in ROTATION_CONSTRAINTS:
                continue
            out.setdefault(pb.name, c.type)
            if c.type in {"IK", "SPLINE_IK"}:
                n = getattr(c, "chain_count", 0)
                p, k = pb.parent, 1
                while p is not None and (n == 0 or k < n):
                    out.setdefault(p.name, c.type)
                    p, k = p.parent, k + 1
    return out


def _plan(obj, by_path: dict, only_selected: bool, root_location: bool, out: Outcome) -> list[_Bone]:
    ad = obj.animation_data
    driven = _constraint_driven(obj)
    bones = list(obj.pose.bones)
    if only_selected:
        chosen = [pb for pb in bones if _select_state(pb)]
        if not chosen:
            out.notes.append("no bones selected: all bones smoothed")
            chosen = bones
    else:
        chosen = bones
    jobs = []
    for pb in chosen:
        mode = pb.rotation_mode
        quat = [by_path.get((_path(pb.name, "rotation_quaternion"), i)) for i in range(4)]
        eul = [by_path.get((_path(pb.name, "rotation_euler"), i)) for i in range(3)]
        aa = [by_path.get((_path(pb.name, "rotation_axis_angle"), i)) for i in range(4)]
        want, other = (quat, eul) if mode == "QUATERNION" else (eul, quat) if mode != "AXIS_ANGLE" else (aa, quat)
        if mode == "AXIS_ANGLE":
            out.skip("axis-angle rotation is not supported (switch the bone to quaternion or Euler)", pb.name)
            continue
        n_have = sum(fc is not None for fc in want)
        if n_have == 0:
            if any(fc is not None for fc in other + aa):
                out.skip(f"its curves are of another rotation mode than the bone's ({mode})", pb.name)
            else:
                out.skip("no rotation curves", pb.name)
            continue
        if n_have < len(want):
            out.skip(f"only {n_have} of its {len(want)} rotation curves are animated", pb.name)
            continue
        if pb.name in driven:
            out.skip(f"its rotation is set by a constraint ({driven[pb.name]})", pb.name)
            continue
        problem = next((p for p in (_curve_problem(fc, ad) for fc in want) if p), None)
        if problem:
            out.skip(problem, pb.name)
            continue
        job = _Bone(pb.name, "QUATERNION" if mode == "QUATERNION" else mode, [_Curve(fc, read_keys(fc)) for fc in want])
        if root_location and pb.parent is None:
            loc = [by_path.get((_path(pb.name, "location"), i)) for i in range(3)]
            if all(fc is not None for fc in loc) and not any(_curve_problem(fc, ad) for fc in loc):
                job.root_loc = [_Curve(fc, read_keys(fc)) for fc in loc]
            elif any(fc is not None for fc in loc):
                out.notes.append(f"root location of {pb.name} not smoothed (incomplete, locked or driven curves)")
        jobs.append(job)
    return jobs


# --------------------------------------------------------------------------- the action copy


def _slot_identifier(obj) -> str | None:
    ad = obj.animation_data
    return ad.action_slot.identifier if compat.HAS_SLOTS and ad.action_slot is not None else None


def _assign(obj, action, ident: str | None) -> None:
    ad = obj.animation_data
    ad.action = action
    if compat.HAS_SLOTS and ident is not None:
        slot = next((s for s in action.slots if s.identifier == ident), None)
        if slot is not None and ad.action_slot != slot:
            ad.action_slot = slot


def original_of(action):
    """The original action of a smoothed preview copy, or None."""
    if action is None:
        return None
    ref = action.get(LINK_ORIGINAL)
    return ref if isinstance(ref, bpy.types.Action) else None


def smoothed_of(action):
    """The smoothed preview copy of an original action, or None."""
    if action is None:
        return None
    ref = action.get(LINK_SMOOTHED)
    return ref if isinstance(ref, bpy.types.Action) else None


def preview_state(obj) -> str:
    """``'none'``, ``'smoothed'`` (the copy is shown) or ``'original'`` (a copy exists, the original is shown)."""
    ad = getattr(obj, "animation_data", None)
    act = ad.action if ad is not None else None
    if original_of(act) is not None:
        return "smoothed"
    if smoothed_of(act) is not None:
        return "original"
    return "none"


def toggle(obj) -> str:
    """Show the other of original / smoothed copy; returns the new state ('none' when there is no preview)."""
    ad = obj.animation_data
    act = ad.action if ad is not None else None
    other = original_of(act) or smoothed_of(act)
    if other is None:
        return "none"
    _assign(obj, other, _slot_identifier(obj))
    return preview_state(obj)


def _unlink(orig, copy) -> None:
    if orig is not None and LINK_SMOOTHED in orig:
        del orig[LINK_SMOOTHED]
    if copy is not None and LINK_ORIGINAL in copy:
        del copy[LINK_ORIGINAL]


def apply(obj) -> str | None:
    """Keep the smoothed copy on ``obj`` (the original stays, with a fake user). Returns its name, or None."""
    ad = obj.animation_data
    act = ad.action if ad is not None else None
    orig, copy = (original_of(act), act) if original_of(act) else (act, smoothed_of(act))
    if copy is None:
        return None
    _assign(obj, copy, _slot_identifier(obj))
    _unlink(orig, copy)
    return copy.name


def discard(obj) -> str | None:
    """Back to the original action; the smoothed copy is deleted. Returns the original's name, or None."""
    ad = obj.animation_data
    act = ad.action if ad is not None else None
    orig, copy = (original_of(act), act) if original_of(act) else (act, smoothed_of(act))
    if copy is None or orig is None:
        return None
    _assign(obj, orig, _slot_identifier(obj))
    _unlink(orig, copy)
    bpy.data.actions.remove(copy)
    return orig.name


# --------------------------------------------------------------------------- writing


def _write_keep(c: _Curve, lo: float, hi: float, values_at) -> int:
    """Set the keys inside [lo, hi] to ``values_at(frames)``. Where Bézier segments use them, the
    handles of free/aligned/vector keys move with their key and automatic ones are recomputed
    (linear and constant keys do not read their handles: nothing more is written for them)."""
    fc = c.fc
    kp = fc.keyframe_points
    frames = c.co[:, 0]
    n = frames.shape[0]
    if n == 0:
        return 0
    if frames.min() >= lo and frames.max() <= hi:  # the usual case: no mask to index with
        inside, count = slice(None), n
    else:
        inside = (frames >= lo) & (frames <= hi)
        count = int(np.count_nonzero(inside))
        if count == 0:
            return 0
    new = values_at(frames[inside])
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0] = frames
    co[:, 1] = c.co[:, 1]
    co[inside, 1] = new
    kp.foreach_set("co", co.ravel())
    interp = np.empty(n, dtype=np.int32)
    kp.foreach_get("interpolation", interp)
    if not np.any(interp == acs.INTERP_BEZIER):
        return count
    types = np.empty(n, dtype=np.int32)
    for side in ("handle_left", "handle_right"):
        kp.foreach_get(side + "_type", types)
        if np.all(np.isin(types[inside], _AUTO_HANDLES)):
            continue  # recomputed by update()
        h = np.empty(2 * n, dtype=np.float32)
        kp.foreach_get(side, h)
        h = h.reshape(n, 2).astype(float)
        h[inside, 1] += new - c.co[inside, 1]
        kp.foreach_set(side, h.astype(np.float32).ravel())
    fc.update()
    return count


def _write_bake(c: _Curve, grid: np.ndarray, values: np.ndarray) -> int:
    """Keys outside the grid's range as they were (every attribute), one linear key per grid frame inside."""
    fc = c.fc
    kp = fc.keyframe_points
    n = c.co.shape[0]
    keep = (c.co[:, 0] < grid[0]) | (c.co[:, 0] > grid[-1])
    old: dict[str, np.ndarray] = {}
    if np.any(keep):
        for a in _KEY_FLOAT2:
            buf = np.empty(2 * n, dtype=np.float32)
            kp.foreach_get(a, buf)
            old[a] = buf.reshape(n, 2)[keep]
        for a in _KEY_INT:
            buf = np.empty(n, dtype=np.int32)
            kp.foreach_get(a, buf)
            old[a] = buf[keep]
        for a in _KEY_FLOAT:
            buf = np.empty(n, dtype=np.float32)
            kp.foreach_get(a, buf)
            old[a] = buf[keep]
    left = int(np.count_nonzero(c.co[keep, 0] < grid[0])) if np.any(keep) else 0
    m = grid.shape[0]
    total = m + int(np.count_nonzero(keep))
    new_co = np.empty((m, 2), dtype=np.float32)
    new_co[:, 0], new_co[:, 1] = grid, values

    def merged(key: str, fill: np.ndarray) -> np.ndarray:
        if key not in old:
            return fill
        o = old[key]
        return np.concatenate((o[:left], fill, o[left:]))

    kp.clear()
    kp.add(total)
    for a in _KEY_FLOAT2:
        kp.foreach_set(a, merged(a, new_co).ravel())
    fills = {"interpolation": compat.INTERPOLATION_LINEAR, "handle_left_type": _HANDLE["AUTO_CLAMPED"],
             "handle_right_type": _HANDLE["AUTO_CLAMPED"], "easing": 0, "type": 0}
    for a in _KEY_INT:
        kp.foreach_set(a, merged(a, np.full(m, fills[a], dtype=np.int32)))
    if old:
        defaults = {"back": 1.70158, "amplitude": 0.8, "period": 4.1}
        for a in _KEY_FLOAT:
            kp.foreach_set(a, merged(a, np.full(m, defaults[a], dtype=np.float32)))
        if np.any(old["interpolation"] == acs.INTERP_BEZIER):
            fc.update()  # automatic handles next to the new keys
    return m


def _frame_range(obj, action, frame_range: str, scene) -> tuple[int, int]:
    if frame_range == "ACTION":
        lo, hi = action.frame_range
        return int(math.floor(lo)), int(math.ceil(hi))
    return int(scene.frame_start), int(scene.frame_end)


def _check_object(obj) -> str | None:
    if obj is None or obj.type != "ARMATURE":
        return "the active object is not an armature"
    if obj.library is not None and obj.override_library is None:
        return f"'{obj.name}' is linked from a library: make a library override to smooth its action"
    ad = obj.animation_data
    if ad is None or ad.action is None:
        n = len(getattr(ad, "nla_tracks", ()) or ())
        tail = f" (its {n} NLA tracks are not smoothed: enter tweak mode on a strip to pick its action)" if n else ""
        return f"'{obj.name}' has no active action{tail}"
    if ad.use_tweak_mode:
        return "leave NLA tweak mode first (the tool smooths the active action)"
    return None


def smooth_object(obj, *, mode: str = acs.DEFAULT_MODE, strength: float = acs.DEFAULT_STRENGTH,
                  only_selected: bool = True, keys: str = "KEEP", frame_range: str = "SCENE",
                  root_location: bool = False, despike: bool = True, in_place: bool = False,
                  foot_lock: bool = False, per_bone: bool = True, scene=None) -> Outcome:
    """Smooth ``obj``'s action into a preview copy (module docstring), or with ``in_place`` into the
    action itself (no copy: faster on long takes; Undo restores it). ``foot_lock``: then pin the planted
    feet of a rig that maps to the body model by moving its root (:mod:`.foot_lock`; a rig it cannot lock
    is said in the notes, the smoothing still applies). ``per_bone``: each bone's strength chosen from its
    own curves (:func:`..core.action_smoothing.bone_strengths`), ``strength`` shifting them all. Never raises for bad input: the reason is in
    ``Outcome.error``; on failure nothing is left changed."""
    t0 = time.perf_counter()
    out = Outcome()
    scene = scene or bpy.context.scene
    problem = _check_object(obj)
    if problem:
        out.error = f"Nothing smoothed: {problem}"
        return out
    try:
        mode = acs.check_mode(mode)
    except ValueError as exc:
        out.error = str(exc)
        return out
    ad = obj.animation_data
    ident = _slot_identifier(obj)
    shown = ad.action
    source = original_of(shown) or shown
    old_copy = shown if source is not shown else smoothed_of(shown)
    if source is not shown:
        _assign(obj, source, ident)  # read the original (a re-smooth never builds on the preview)
    try:
        out.original = source.name
        if source.library is not None:
            out.notes.append(f"'{source.name}' is linked: smoothed into a local copy")
        n_strips = sum(len(t.strips) for t in ad.nla_tracks)
        if n_strips:
            out.notes.append(f"the active action only: {n_strips} NLA strip(s) not smoothed")
        ch = compat.channels(obj)
        if ch is None:
            raise _Nothing(f"'{source.name}' has no curves for '{obj.name}'")
        by_path = {(fc.data_path, fc.array_index): fc for fc in ch.fcurves}
        lo, hi = _frame_range(obj, source, frame_range, scene)
        if hi - lo < 3:
            raise _Nothing(f"the frame range {lo}–{hi} is too short to smooth (at least 4 frames)")
        grid = np.arange(lo, hi + 1, dtype=float)
        fps = scene.render.fps / scene.render.fps_base
        out.frames, out.fps = (lo, hi), fps
        jobs = _plan(obj, by_path, only_selected, root_location, out)
        if not jobs:
            raise _Nothing("no bone with rotation curves to smooth")
        out.timings["read"] = time.perf_counter() - t0
        results = _compute(jobs, grid, fps, mode, strength, despike, per_bone, out)
        locked = _foot_lock(obj, by_path, results, grid, fps, out) if foot_lock else None
        out.timings["smooth"] = time.perf_counter() - t0 - out.timings["read"]
    except _Nothing as exc:
        if source is not shown:
            _assign(obj, shown, ident)
        out.error = f"Nothing smoothed: {exc}"
        return out
    # everything is computed: now write, into a fresh copy of the original
    copy = None
    try:
        if old_copy is not None:
            _unlink(source, old_copy)
            bpy.data.actions.remove(old_copy)
        if in_place:
            if source.library is not None:
                raise RuntimeError(f"'{source.name}' is linked from a library and cannot be written in place")
            target = source
        else:
            copy = target = source.copy()
            copy.name = source.name + SUFFIX
            copy.use_fake_user = False
            source.use_fake_user = True  # the original stays available
            _assign(obj, copy, ident)
        ch = compat.channels(obj)
        written = 0
        for job, curves in zip(jobs, results):
            for r in curves:
                fc = ch.find(r.curve.fc.data_path, r.curve.fc.array_index)
                cc = _Curve(fc, r.curve.co)
                if keys == "BAKE":
                    written += _write_bake(cc, grid, r.grid)
                else:
                    written += _write_keep(cc, lo, hi, lambda f, r=r: r.values(f, lo))
            out.smoothed.append(job.name)
        if locked is not None:
            lk, base = locked
            for k in range(3):
                fc = ch.ensure(_path(lk.mover, "location"), k, lk.mover)
                written += _write_bake(_Curve(fc, read_keys(fc)), grid, base[:, k] + lk.delta[:, k])
            out.notes.append(lk.note())
        if copy is not None:
            copy[LINK_ORIGINAL] = source
            source[LINK_SMOOTHED] = copy
        obj.update_tag()
        out.ok, out.action, out.keys_written = True, target.name, written
    except Exception as exc:  # noqa: BLE001 - reported; the original is put back, the half copy removed
        try:
            _assign(obj, source, ident)
            if copy is not None:
                bpy.data.actions.remove(copy)
        except Exception:  # noqa: BLE001
            pass
        out.smoothed = []
        out.error = f"Smoothing failed, the original action is back: {type(exc).__name__}: {exc}"
    out.seconds = time.perf_counter() - t0
    if out.ok:
        out.timings["write"] = out.seconds - out.timings["read"] - out.timings["smooth"]
    return out


def _foot_lock(obj, by_path: dict, results: list[list["_Smoothed"]], grid: np.ndarray, fps: float, out: Outcome):
    """``(Locked, the mover's location on the grid [F, 3])`` over the smoothed result, or None (said in the notes)."""
    from ..core.take import TakeError
    from . import foot_lock

    ad = obj.animation_data
    done = {(r.curve.fc.data_path, r.curve.fc.array_index): r.grid for res in results for r in res}

    def value_of(path: str, index: int, default: float) -> np.ndarray:
        if (path, index) in done:
            return done[(path, index)]
        fc = by_path.get((path, index))
        if fc is None or len(fc.keyframe_points) == 0 or fc.mute:
            return np.full(grid.shape, float(default))
        return _grid_values(fc, read_keys(fc), grid)

    try:
        lk = foot_lock.lock(obj, value_of, grid.shape[0], fps)
        path = _path(lk.mover, "location")
        for k in range(3):
            fc = by_path.get((path, k))
            problem = _curve_problem(fc, ad) if fc is not None and len(fc.keyframe_points) else None
            if problem:
                raise TakeError(f"foot lock: the location of '{lk.mover}': {problem}")
        pb = obj.pose.bones[lk.mover]
        base = np.stack([value_of(path, k, pb.location[k]) for k in range(3)], axis=-1)
    except TakeError as exc:
        out.notes.append(f"{exc}: feet not locked")
        return None
    return lk, base


class _Nothing(Exception):
    """Nothing to do (reported, not an error)."""


@dataclass
class _Smoothed:
    """One curve's smoothed values: on the frame grid, and ``at(frames)`` for keys between grid frames."""

    curve: _Curve
    grid: np.ndarray  # [F]
    at: object  # frames [N] -> values [N]

    def values(self, frames: np.ndarray, lo: float) -> np.ndarray:
        f = np.asarray(frames, dtype=float)
        n = self.grid.shape[0]
        if f.shape[0] == n and f[0] == lo and f[-1] == lo + n - 1 and np.array_equal(f, lo + np.arange(n)):
            return self.grid  # a key on every frame of the range: the grid itself
        idx = f - lo
        on = (idx == np.round(idx)) & (idx >= 0) & (idx < self.grid.shape[0])
        if np.all(on):
            return self.grid[idx.astype(np.intp)]
        out = np.empty(f.shape)
        out[on] = self.grid[idx[on].astype(np.intp)]
        out[~on] = self.at(f[~on])
        return out


def _compute(jobs: list[_Bone], grid: np.ndarray, fps: float, mode: str, strength: float,
             despike: bool, per_bone: bool = False, out: Outcome | None = None) -> list[list[_Smoothed]]:
    """Per bone, the smoothed values of each curve to write (numpy only, nothing written)."""
    F, lo = grid.shape[0], float(grid[0])
    q_all = np.empty((F, len(jobs), 4))
    euler_grid: dict[int, np.ndarray] = {}
    for b, j in enumerate(jobs):
        vals = np.stack([_grid_values(c.fc, c.co, grid) for c in j.curves], axis=-1)
        if j.kind == "QUATERNION":
            q_all[:, b] = vals
        else:
            euler_grid[b] = vals
            q_all[:, b] = acs.euler_to_quat(vals, j.kind)
    chosen = None
    if per_bone and jobs and core_modes.get(mode).smoother:
        chosen = acs.bone_strengths(q_all, mode, strength, fps, despike=despike)
        if out is not None:
            out.strengths = {j.name: float(x) for j, x in zip(jobs, chosen)}
            out.notes.append(f"per-bone strengths {chosen.min():.2f}–{chosen.max():.2f} (median {np.median(chosen):.2f}; "
                             f"slider {strength:.2f} shifts them by {strength - acs.DEFAULT_STRENGTH:+.2f})")
    elif per_bone and jobs and out is not None:
        out.notes.append("one strength for every bone (per-bone strengths are for the smoother modes)")
    smooth = acs.smooth_rotations(q_all, mode, strength if chosen is None else chosen, fps, despike=despike)
    res_all = []
    for b, j in enumerate(jobs):
        qb = smooth[:, b]
        res = []
        if j.kind == "QUATERNION":
            for k, c in enumerate(j.curves):
                res.append(_Smoothed(c, qb[:, k], lambda f, qb=qb, k=k: acs.at_frames(qb, lo, f)[:, k]))
        else:
            eg = euler_grid[b]
            e_s = acs.euler_sequence(qb, j.kind, start=eg[0])  # continuous, starting on the bone's own branch

            def at(f, qb=qb, e_s=e_s, order=j.kind):
                return acs.quat_to_euler(acs.at_frames(qb, lo, f), order, near=acs.values_at(e_s, lo, f))

            for k, c in enumerate(j.curves):
                res.append(_Smoothed(c, e_s[:, k], lambda f, at=at, k=k: at(f)[:, k]))
        if j.root_loc:
            loc = np.stack([_grid_values(c.fc, c.co, grid) for c in j.root_loc], axis=-1)
            sl = acs.smooth_linear(loc, mode, strength, fps, per_channel=chosen is not None)
            for k, c in enumerate(j.root_loc):
                res.append(_Smoothed(c, sl[:, k], lambda f, sl=sl, k=k: acs.values_at(sl[:, k], lo, f)))
        res_all.append(res)
    return res_all


# --------------------------------------------------------------------------- operators and panel


def _active_armature(context):
    obj = getattr(context, "active_object", None) or getattr(context, "object", None)
    return obj if obj is not None and obj.type == "ARMATURE" else None


class SPARSEPOSE_OT_smooth_action(bpy.types.Operator):
    """Smooth the active armature's bone rotations with SparsePose's quaternion filter or smoother
    (into a copy of the action: toggle, apply or discard it)"""

    bl_idname = "sparsepose.smooth_action"
    bl_label = "Smooth Action"
    bl_options = {"REGISTER", "UNDO"}

    mode: bpy.props.EnumProperty(name="Mode", items=MODE_ITEMS, default="rts")
    strength: bpy.props.FloatProperty(name="Strength", min=0.0, max=1.0, default=acs.DEFAULT_STRENGTH,
                                      subtype="FACTOR", description="0 barely smooths, 1 smooths heavily")
    only_selected: bpy.props.BoolProperty(name="Only Selected Bones", default=True,
                                          description="Smooth the selected bones only (all when none is selected)")
    keys: bpy.props.EnumProperty(name="Keys", items=KEYS_ITEMS, default="KEEP")
    frame_range: bpy.props.EnumProperty(name="Range", items=RANGE_ITEMS, default="SCENE")
    root_location: bpy.props.BoolProperty(name="Root Location", default=False,
                                          description="Also smooth the root bones' location (linear filter, same strength)")
    despike: bpy.props.BoolProperty(name="Remove Spikes", default=True,
                                    description="Bridge one-frame spikes instead of smoothing them in")
    in_place: bpy.props.BoolProperty(name="In Place", default=False,
                                     description="Write into the action itself instead of a preview copy "
                                                 "(faster on long takes; Undo restores it)")
    foot_lock: bpy.props.BoolProperty(name="Foot Lock", default=False,
                                      description="Pin planted feet by moving the root (rigs whose legs map to the "
                                                  "body model; the root's location is keyed on every frame)")
    per_bone: bpy.props.BoolProperty(name="Per-Bone Strength", default=True,
                                     description="Each bone's strength from its own curves (how well its motion "
                                                 "predicts its held-out frames); the slider shifts them all")

    @classmethod
    def poll(cls, context):
        return _active_armature(context) is not None

    def execute(self, context):
        obj = _active_armature(context)
        out = smooth_object(obj, mode=self.mode, strength=self.strength, only_selected=self.only_selected,
                            keys=self.keys, frame_range=self.frame_range, root_location=self.root_location,
                            despike=self.despike, in_place=self.in_place, foot_lock=self.foot_lock,
                            per_bone=self.per_bone, scene=context.scene)
        for line in out.notes:
            self.report({"INFO"}, line)
        for line in out.skipped_lines():
            self.report({"WARNING"}, line)
        if not out.ok:
            self.report({"WARNING"}, out.summary())
            return {"CANCELLED"}
        self.report({"INFO"}, out.summary())
        return {"FINISHED"}


class _OnPreview:
    """Mixin: the operators that act on a smoothing preview (enabled while there is one)."""

    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = _active_armature(context)
        return obj is not None and preview_state(obj) != "none"


class SPARSEPOSE_OT_smooth_action_toggle(_OnPreview, bpy.types.Operator):
    """Show the original action or its smoothed copy"""

    bl_idname = "sparsepose.smooth_action_toggle"
    bl_label = "Toggle Original / Smoothed"

    def execute(self, context):
        state = toggle(_active_armature(context))
        self.report({"INFO"}, f"Showing the {state} action")
        return {"FINISHED"}


class SPARSEPOSE_OT_smooth_action_apply(_OnPreview, bpy.types.Operator):
    """Keep the smoothed action on the armature (the original stays in the file)"""

    bl_idname = "sparsepose.smooth_action_apply"
    bl_label = "Apply Smoothing"

    def execute(self, context):
        name = apply(_active_armature(context))
        self.report({"INFO"}, f"Kept '{name}'; the original action stays available")
        return {"FINISHED"}


class SPARSEPOSE_OT_smooth_action_discard(_OnPreview, bpy.types.Operator):
    """Go back to the original action and delete the smoothed copy"""

    bl_idname = "sparsepose.smooth_action_discard"
    bl_label = "Discard Smoothing"

    def execute(self, context):
        name = discard(_active_armature(context))
        self.report({"INFO"}, f"Back to '{name}'")
        return {"FINISHED"}


class SPARSEPOSE_PG_action_cleanup(bpy.types.PropertyGroup):
    """The panel's settings (per scene), handed to the operator."""

    mode: bpy.props.EnumProperty(name="Mode", items=MODE_ITEMS, default="rts")
    strength: bpy.props.FloatProperty(name="Strength", min=0.0, max=1.0, default=acs.DEFAULT_STRENGTH, subtype="FACTOR")
    only_selected: bpy.props.BoolProperty(name="Only Selected Bones", default=True)
    keys: bpy.props.EnumProperty(name="Keys", items=KEYS_ITEMS, default="KEEP")
    frame_range: bpy.props.EnumProperty(name="Range", items=RANGE_ITEMS, default="SCENE")
    root_location: bpy.props.BoolProperty(name="Root Location", default=False)
    despike: bpy.props.BoolProperty(name="Remove Spikes", default=True)
    foot_lock: bpy.props.BoolProperty(name="Foot Lock", default=False,
                                      description="Pin planted feet by moving the root (rigs whose legs map to the body model)")
    per_bone: bpy.props.BoolProperty(name="Per-Bone Strength", default=True,
                                     description="Each bone's strength from its own curves; the slider shifts them all")


_SETTINGS = ("mode", "strength", "only_selected", "keys", "frame_range", "root_location", "despike", "foot_lock",
             "per_bone")


def draw_cleanup(layout, context) -> None:
    """The Clean Up Action section: settings, Smooth, and the preview's Toggle / Apply / Discard."""
    obj = _active_armature(context)
    s = getattr(context.scene, "sparsepose_cleanup", None)
    if obj is None or s is None:
        layout.label(text="Select an armature with an action", icon="INFO")
        return
    col = layout.column(align=True)
    col.prop(s, "mode", text="")
    col.prop(s, "strength", slider=True)
    col.prop(s, "per_bone")
    col = layout.column(align=True)
    col.prop(s, "keys", text="")
    col.prop(s, "frame_range", text="Range")
    row = layout.row(align=True)
    row.prop(s, "only_selected", text="Selected", toggle=True)
    row.prop(s, "root_location", text="Root", toggle=True)
    row.prop(s, "despike", text="Spikes", toggle=True)
    row.prop(s, "foot_lock", text="Feet", toggle=True)
    state = preview_state(obj)
    op = layout.operator(SPARSEPOSE_OT_smooth_action.bl_idname, icon="MOD_SMOOTH",
                         text="Update Preview" if state != "none" else "Smooth Action")
    for name in _SETTINGS:
        setattr(op, name, getattr(s, name))
    if state != "none":
        row = layout.row(align=True)
        row.operator(SPARSEPOSE_OT_smooth_action_toggle.bl_idname, icon="HIDE_OFF",
                     text="Show Original" if state == "smoothed" else "Show Smoothed")
        row.operator(SPARSEPOSE_OT_smooth_action_apply.bl_idname, icon="CHECKMARK", text="Apply")
        row.operator(SPARSEPOSE_OT_smooth_action_discard.bl_idname, icon="X", text="Discard")
    if obj.animation_data and obj.animation_data.nla_tracks:
        layout.label(text="Active action only (not NLA strips)", icon="NLA")


class SPARSEPOSE_PT_action_cleanup(bpy.types.Panel):
    bl_label = "Clean Up Action"
    bl_idname = "SPARSEPOSE_PT_action_cleanup"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "SparsePose"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context) -> None:
        draw_cleanup(self.layout, context)


class SPARSEPOSE_PT_action_cleanup_graph(bpy.types.Panel):
    bl_label = "Clean Up Action"
    bl_idname = "SPARSEPOSE_PT_action_cleanup_graph"
    bl_space_type = "GRAPH_EDITOR"
    bl_region_type = "UI"
    bl_category = "SparsePose"

    def draw(self, context) -> None:
        draw_cleanup(self.layout, context)


CLASSES = (SPARSEPOSE_PG_action_cleanup, SPARSEPOSE_OT_smooth_action, SPARSEPOSE_OT_smooth_action_toggle,
           SPARSEPOSE_OT_smooth_action_apply, SPARSEPOSE_OT_smooth_action_discard, SPARSEPOSE_PT_action_cleanup,
           SPARSEPOSE_PT_action_cleanup_graph)


def register_props() -> None:
    bpy.types.Scene.sparsepose_cleanup = bpy.props.PointerProperty(type=SPARSEPOSE_PG_action_cleanup)


def unregister_props() -> None:
    if hasattr(bpy.types.Scene, "sparsepose_cleanup"):
        del bpy.types.Scene.sparsepose_cleanup
