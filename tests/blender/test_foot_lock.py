"""Foot lock in Smooth Action (issue 16): a real walk imported with Blender's BVH importer, its root made to
slide, then smoothed with ``foot_lock=True``: the planted feet stop sliding, measured on Blender's own
evaluated pose."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import action_cleanup as ac  # noqa: E402
from addon.blender import compat, foot_lock  # noqa: E402
from tests.blender.test_action_cleanup import import_bvh, make_rig  # noqa: E402

WALK = "cmu_bvh/3dsmax_friendly/131_02.bvh"


def _value_of(obj, n, lo):
    by_path = {(fc.data_path, fc.array_index): fc for fc in compat.channels(obj).fcurves}
    grid = np.arange(lo, lo + n, dtype=float)

    def value_of(path, index, default):
        fc = by_path.get((path, index))
        if fc is None:
            return np.full(n, float(default))
        return np.array([fc.evaluate(f) for f in grid])
    return value_of


def _ankles(obj, seg, frames):
    """World ankle positions [F, 2, 3] from Blender's evaluation, frame by frame."""
    sc = bpy.context.scene
    out = []
    for f in frames:
        sc.frame_set(int(f))
        out.append([np.array(obj.matrix_world @ obj.pose.bones[seg[s]].head) for s in ("LeftFoot", "RightFoot")])
    return np.array(out)


def _slide(obj, amplitude):
    """Add a sideways-and-forward slide to the root bone's location keys (armature units)."""
    root = next(pb for pb in obj.pose.bones if pb.parent is None)
    ch = compat.channels(obj)
    for k, (amp, hz) in enumerate(((amplitude, 0.8), (0.6 * amplitude, 1.3))):
        fc = ch.find(ac._path(root.name, "location"), k)
        co = ac.read_keys(fc)
        t = co[:, 0] / 60.0
        co[:, 1] += amp * np.sin(2 * np.pi * hz * t + k)
        fc.keyframe_points.foreach_set("co", co.astype(np.float32).ravel())
        fc.update()


@pytest.fixture()
def walk(scene, shared_data):
    obj = import_bvh(shared_data / WALK)
    seg, _ = foot_lock.legs(obj)
    sc = bpy.context.scene
    frames = np.arange(sc.frame_start, sc.frame_end + 1)
    clean = _ankles(obj, seg, frames)
    rest = {s: np.array(obj.matrix_world @ obj.data.bones[b].head_local) for s, b in seg.items()}
    leg = np.linalg.norm(rest["LeftLowerLeg"] - rest["LeftUpperLeg"]) + np.linalg.norm(rest["LeftFoot"] - rest["LeftLowerLeg"])
    to_m = 0.9 / leg  # the walker seen with a 0.9 m leg, so speeds read in m/s
    speed = np.zeros(clean.shape[:2])
    speed[1:] = np.linalg.norm(np.diff(clean[..., :2], axis=0), axis=-1) * 60.0 * to_m
    height = (clean[..., 2] - clean[..., 2].min()) * to_m
    planted = (speed < 0.3) & (height < 0.05)
    planted[0] = False
    return obj, seg, frames, planted, to_m


def _skate(ankles, planted, to_m):
    speed = np.zeros(ankles.shape[:2])
    speed[1:] = np.linalg.norm(np.diff(ankles[..., :2], axis=0), axis=-1) * 60.0 * to_m
    return float(speed[planted].mean())


def test_foot_lock_stops_a_sliding_walk(walk):
    obj, seg, frames, planted, to_m = walk
    assert planted.mean() > 0.2  # a walk: each foot planted on a good part of the frames
    _slide(obj, 0.1 / to_m)  # about 0.5 m/s of slide at the walker's size
    orig = obj.animation_data.action
    slid = _skate(_ankles(obj, seg, frames), planted, to_m)
    assert slid > 0.3  # about 3x a real walk's own (~0.1 m/s)
    assert bpy.ops.sparsepose.smooth_action(mode="rts", strength=0.3, only_selected=False, foot_lock=True) == {"FINISHED"}
    assert obj.animation_data.action is not orig and orig.use_fake_user  # the preview copy; the original kept
    locked = _skate(_ankles(obj, seg, frames), planted, to_m)
    assert locked < 0.35 * slid
    # the root's location keyed on every frame of the range in the copy, nothing else added
    mover = foot_lock.legs(obj)[1]
    ch = compat.channels(obj)
    for k in range(3):
        co = ac.read_keys(ch.find(ac._path(mover, "location"), k))
        assert np.array_equal(co[:, 0], frames.astype(float))
    # smoothing alone leaves the slide (the lock did the work)
    bpy.ops.sparsepose.smooth_action(mode="rts", strength=0.3, only_selected=False, foot_lock=False)
    assert _skate(_ankles(obj, seg, frames), planted, to_m) > 0.8 * slid


def test_numpy_forward_kinematics_is_blenders_pose(walk):
    obj, seg, frames, _, _ = walk
    n = len(frames)
    pose = foot_lock.pose_matrices(obj, list(seg.values()), _value_of(obj, n, frames[0]), n)
    sc = bpy.context.scene
    for i in (0, n // 3, n - 1):
        sc.frame_set(int(frames[i]))
        for b in seg.values():
            np.testing.assert_allclose(pose[b][i], np.array(obj.pose.bones[b].matrix), atol=1e-4 * max(1.0, abs(pose[b][i]).max()))


def test_a_rig_without_legs_is_smoothed_and_said_not_locked(scene):
    obj = make_rig()
    out = ac.smooth_object(obj, foot_lock=True, only_selected=False)
    assert out.ok and len(out.smoothed) == 3
    assert any("feet not locked" in n for n in out.notes)
    assert compat.channels(obj).find(ac._path("b0", "location"), 0) is None  # nothing keyed for the lock


def test_foot_lock_gives_an_in_place_walk_its_travel(walk):
    """A walk exported in place (the root's horizontal keys flattened): the lock walks it from its contacts."""
    obj, seg, frames, planted, to_m = walk
    root = next(pb for pb in obj.pose.bones if pb.parent is None)
    ch = compat.channels(obj)
    clean = _ankles(obj, seg, frames)
    own = _skate(clean, planted, to_m)
    walked = np.linalg.norm(clean[-1, :, :2].mean(0) - clean[0, :, :2].mean(0)) * to_m
    rest_axes = np.array(obj.data.bones[root.name].matrix_local)[:3, :3]
    world_xy = (np.array(obj.matrix_world)[:3, :3] @ rest_axes)[:2]  # location axis k → world xy
    for k in range(3):
        if np.linalg.norm(world_xy[:, k]) > 0.5:  # a horizontal location channel: flatten it
            fc = ch.find(ac._path(root.name, "location"), k)
            co = ac.read_keys(fc)
            co[:, 1] = co[0, 1]
            fc.keyframe_points.foreach_set("co", co.astype(np.float32).ravel())
            fc.update()
    flat = _skate(_ankles(obj, seg, frames), planted, to_m)
    assert bpy.ops.sparsepose.smooth_action(mode="rts", only_selected=False, foot_lock=True) == {"FINISHED"}
    after = _ankles(obj, seg, frames)
    assert _skate(after, planted, to_m) < min(0.7 * flat, 1.2 * own)
    moved = np.linalg.norm(after[-1, :, :2].mean(0) - after[0, :, :2].mean(0)) * to_m
    assert walked > 1.0 and 0.7 * walked < moved < 1.3 * walked
