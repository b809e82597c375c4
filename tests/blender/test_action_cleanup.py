"""sparsepose.smooth_action on real BVH imports and hand-made rigs: preview copy, keys, Euler, skips, bad input."""
from __future__ import annotations

import contextlib
import io
import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import mathutils  # noqa: E402

from addon.blender import action_cleanup as ac  # noqa: E402
from addon.blender import compat  # noqa: E402
from addon.core import action_smoothing as acs  # noqa: E402
from addon.core import rotations as rot  # noqa: E402

BVH = "cmu_bvh/3dsmax_friendly/131_03.bvh"


def import_bvh(path, rotate_mode="QUATERNION"):
    with contextlib.redirect_stdout(io.StringIO()):
        bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode=rotate_mode, update_scene_fps=True)
    obj = bpy.context.view_layer.objects.active
    lo, hi = obj.animation_data.action.frame_range
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = int(lo), int(hi)
    return obj


def curves_of(obj):
    return {(fc.data_path, fc.array_index): ac.read_keys(fc) for fc in compat.channels(obj).fcurves}


def make_rig(n_bones=3, frames=60, mode="QUATERNION", key_step=1, seed=0, name="Rig"):
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(n_bones):
        eb = arm.edit_bones.new(f"b{i}")
        eb.head, eb.tail = (0, 0, i * 0.2), (0, 0, i * 0.2 + 0.2)
        eb.parent = parent
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    rng = np.random.default_rng(seed)
    fr = np.arange(1, frames + 1, key_step, dtype=float)
    act = bpy.data.actions.new(name + "Action")
    ch = compat.assign(obj, act)
    q = rot.multiply(rot.exp(np.stack([np.sin(fr / 9)[:, None] * np.ones(n_bones), 0.3 * np.cos(fr / 7)[:, None]
                                       * np.ones(n_bones), np.zeros((len(fr), n_bones))], -1)),
                     rot.exp(rng.normal(scale=math.radians(3), size=(len(fr), n_bones, 3))))
    for b, pb in enumerate(obj.pose.bones):
        pb.rotation_mode = mode
        if mode == "QUATERNION":
            vals, prop = q[:, b], "rotation_quaternion"
        else:
            vals, prop = acs.quat_to_euler(q[:, b], mode), "rotation_euler"
        for k in range(vals.shape[1]):
            fc = ch.new(ac._path(pb.name, prop), k, pb.name)
            fc.keyframe_points.add(len(fr))
            co = np.stack([fr, vals[:, k]], -1).astype(np.float32)
            fc.keyframe_points.foreach_set("co", co.ravel())
            fc.update()
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, frames
    return obj


def test_smooth_action_on_blenders_bvh_import_preview_toggle_apply(scene, shared_data):
    obj = import_bvh(shared_data / BVH)
    orig = obj.animation_data.action
    before = curves_of(obj)
    assert bpy.ops.sparsepose.smooth_action(mode="rts", strength=0.5, only_selected=True) == {"FINISHED"}
    smoothed = obj.animation_data.action
    assert smoothed is not orig and smoothed.name == orig.name + ac.SUFFIX
    assert ac.preview_state(obj) == "smoothed" and orig.use_fake_user
    got = curves_of(obj)
    ac.toggle(obj)
    assert obj.animation_data.action is orig
    assert all(np.array_equal(before[k], v) for k, v in curves_of(obj).items())  # the original never written
    ac.toggle(obj)
    assert set(got) == set(before)
    changed = [k for k in before if "rotation_quaternion" in k[0] and not np.array_equal(got[k], before[k])]
    assert changed and all(np.array_equal(got[k], before[k]) for k in before if "location" in k[0])  # root untouched
    assert all(np.array_equal(got[k][:, 0], before[k][:, 0]) for k in before)  # the same key frames
    names = sorted({k[0] for k in got if "rotation_quaternion" in k[0]})
    q = np.stack([np.stack([got[(p, i)][:, 1] for i in range(4)], -1) for p in names], 1)
    assert np.max(np.abs(np.linalg.norm(q, axis=-1) - 1)) < 1e-6
    # toggle / discard / smooth again / apply
    assert bpy.ops.sparsepose.smooth_action_toggle() == {"FINISHED"} and obj.animation_data.action is orig
    assert ac.preview_state(obj) == "original"
    assert bpy.ops.sparsepose.smooth_action(mode="kalman", strength=0.2) == {"FINISHED"}
    assert len([a for a in bpy.data.actions if a.name.startswith(orig.name)]) == 2  # re-smoothing replaced the copy
    assert bpy.ops.sparsepose.smooth_action_discard() == {"FINISHED"}
    assert obj.animation_data.action is orig and ac.preview_state(obj) == "none" and len(bpy.data.actions) == 1
    assert bpy.ops.sparsepose.smooth_action() == {"FINISHED"}
    assert bpy.ops.sparsepose.smooth_action_apply() == {"FINISHED"}
    assert obj.animation_data.action.name == orig.name + ac.SUFFIX and ac.preview_state(obj) == "none"
    assert orig.name in bpy.data.actions  # the original stays available


def test_euler_bvh_import_keeps_order_and_introduces_no_flip(scene, shared_data):
    obj = import_bvh(shared_data / BVH, "NATIVE")
    orders = {pb.rotation_mode for pb in obj.pose.bones}
    assert orders <= set(acs.EULER_ORDERS)
    before = curves_of(obj)
    out = ac.smooth_object(obj, mode="rts", strength=0.5, only_selected=False)
    assert out.ok and len(out.smoothed) == len(obj.pose.bones)
    assert {pb.rotation_mode for pb in obj.pose.bones} == orders
    got = curves_of(obj)
    order = {ac._path(pb.name, "rotation_euler"): pb.rotation_mode for pb in obj.pose.bones}
    flips_before = flips_after = 0
    errs = []
    for path in {k[0] for k in got if "rotation_euler" in k[0]}:
        e0 = np.stack([before[(path, i)][:, 1] for i in range(3)], -1)
        e1 = np.stack([got[(path, i)][:, 1] for i in range(3)], -1)
        flips_before += acs.euler_flips(e0)
        flips_after += acs.euler_flips(e1)
        assert acs.euler_flips(e1) <= acs.euler_flips(e0), path
        assert np.allclose(e1[0], e0[0], atol=math.radians(20))  # starts on the bone's own branch and turn
        err = acs.angle_error_deg(acs.euler_to_quat(e1, order[path])[:, None], acs.euler_to_quat(e0, order[path])[:, None])
        errs.append(err[0])
    assert np.median(errs) < 3.0  # the same motion, smoothed (CMU's spinning thumbs lose most)
    assert flips_before > 0 and flips_after == 0  # the file's own gimbal-lock jumps are gone, none added


def test_euler_matches_mathutils_and_keep_keys_on_sparse_subframe_keys(scene):
    obj = make_rig(n_bones=2, frames=120, mode="YZX", key_step=4)
    ch = compat.channels(obj)
    fc = ch.find(ac._path("b0", "rotation_euler"), 0)
    kp = fc.keyframe_points
    kp[3].co.x = 13.5  # a subframe key
    kp[5].handle_left_type = kp[5].handle_right_type = "FREE"
    kp[5].handle_left.y += 0.3
    fc.update()
    e = np.stack([ac.read_keys(ch.find(ac._path("b0", "rotation_euler"), i))[:, 1] for i in range(3)], -1)
    q = acs.euler_to_quat(e, "YZX")
    qm = np.array([list(mathutils.Euler(v, "YZX").to_quaternion()) for v in e])
    assert np.allclose(np.abs(np.sum(q * qm, -1)), 1, atol=1e-6)
    hl_before = (kp[5].handle_left.y, kp[5].co.y)
    grid_vals = ac._grid_values(fc, ac.read_keys(fc), np.arange(1.0, 121.0))
    assert grid_vals[12] == pytest.approx(fc.evaluate(13.0), abs=1e-5)  # the numpy evaluation is Blender's
    assert np.allclose(grid_vals, [fc.evaluate(float(f)) for f in range(1, 121)], atol=2e-5)
    frames_before = {k: v[:, 0].copy() for k, v in curves_of(obj).items()}
    out = ac.smooth_object(obj, keys="KEEP", only_selected=False)
    assert out.ok
    fc2 = compat.channels(obj).find(ac._path("b0", "rotation_euler"), 0)
    assert all(np.array_equal(curves_of(obj)[k][:, 0], frames_before[k]) for k in frames_before)
    k5 = fc2.keyframe_points[5]
    assert k5.handle_left.y - k5.co.y == pytest.approx(hl_before[0] - hl_before[1], abs=1e-5)  # free handle moved with its key


def test_bake_every_frame_keeps_keys_outside_the_range(scene):
    obj = make_rig(n_bones=2, frames=100, key_step=5)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 20, 60
    out = ac.smooth_object(obj, keys="BAKE", only_selected=False)
    assert out.ok
    co = ac.read_keys(compat.channels(obj).find(ac._path("b1", "rotation_quaternion"), 2))
    inside = co[(co[:, 0] >= 20) & (co[:, 0] <= 60), 0]
    assert np.array_equal(inside, np.arange(20.0, 61.0))
    assert np.array_equal(co[co[:, 0] < 20, 0], [1.0, 6.0, 11.0, 16.0]) and np.array_equal(co[co[:, 0] > 60, 0][:2], [61.0, 66.0])


def test_root_location_is_smoothed_on_request_only(scene, shared_data):
    obj = import_bvh(shared_data / BVH)
    root = next(pb for pb in obj.pose.bones if pb.parent is None)
    key = (ac._path(root.name, "location"), 0)
    before = curves_of(obj)[key]
    ac.smooth_object(obj, only_selected=False)
    assert np.array_equal(curves_of(obj)[key], before)
    ac.smooth_object(obj, only_selected=False, root_location=True)
    after = curves_of(obj)[key]
    assert not np.array_equal(after, before) and np.max(np.abs(after[:, 1] - before[:, 1])) < 0.05 * np.ptp(before[:, 1])


def test_only_selected_bones(scene):
    obj = make_rig(n_bones=3)
    for pb in obj.pose.bones:
        ac_sel = "select" if hasattr(pb, "select") else None
        if ac_sel:
            pb.select = pb.name == "b1"
        else:
            pb.bone.select = pb.name == "b1"
    out = ac.smooth_object(obj, only_selected=True)
    assert out.ok and out.smoothed == ["b1"]


def test_skips_are_reported_and_nothing_half_written(scene):
    obj = make_rig(n_bones=7)
    ch = compat.channels(obj)
    pbs = obj.pose.bones
    ch.find(ac._path("b0", "rotation_quaternion"), 1).lock = True
    ch.remove(ch.find(ac._path("b1", "rotation_quaternion"), 3))  # incomplete
    pbs["b2"].rotation_mode = "XYZ"  # mixed: quaternion curves on an Euler bone
    c = pbs["b3"].constraints.new("COPY_ROTATION")
    c.target = obj
    for k in range(4):
        ch.remove(ch.find(ac._path("b4", "rotation_quaternion"), k))  # no rotation curves
    ch.find(ac._path("b5", "rotation_quaternion"), 0).modifiers.new("NOISE")
    ch.find(ac._path("b6", "rotation_quaternion"), 2).convert_to_samples(1, 61)  # baked samples, not keys
    out = ac.smooth_object(obj, only_selected=False)
    assert not out.ok and "Nothing smoothed" in out.error and len(bpy.data.actions) == 1
    reasons = " | ".join(out.skipped)
    for words in ("locked", "only 3 of its 4", "another rotation mode", "constraint (COPY_ROTATION)",
                  "no rotation curves", "modifiers", "Samples to Keys"):
        assert words in reasons, words
    assert sum(len(v) for v in out.skipped.values()) == 7
    assert bpy.ops.sparsepose.smooth_action() == {"CANCELLED"}


def test_bad_objects_never_raise(scene):
    arm = bpy.data.armatures.new("Bare")
    obj = bpy.data.objects.new("Bare", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    out = ac.smooth_object(obj)
    assert not out.ok and "no active action" in out.error
    assert bpy.ops.sparsepose.smooth_action() == {"CANCELLED"}
    obj.animation_data_create().nla_tracks.new()
    assert "NLA" in ac.smooth_object(obj).error
    assert "not an armature" in ac.smooth_object(None).error
    rig = make_rig(name="Short", frames=3)
    assert "too short" in ac.smooth_object(rig).error
    assert "confidence" in ac.smooth_object(rig, mode="rts_conf").error


def test_nla_strips_are_said_to_be_untouched(scene):
    obj = make_rig()
    track = obj.animation_data.nla_tracks.new()
    track.strips.new("s", 1, bpy.data.actions.new("Other"))
    out = ac.smooth_object(obj, only_selected=False)
    assert out.ok and any("NLA" in n for n in out.notes)


def test_in_place_writes_the_action_itself(scene):
    obj = make_rig()
    act = obj.animation_data.action
    out = ac.smooth_object(obj, in_place=True, only_selected=False)
    assert out.ok and obj.animation_data.action is act and len(bpy.data.actions) == 1 and "in place" in out.summary()


def test_scene_property_and_panels_registered(registered):
    assert hasattr(bpy.types.Scene, "sparsepose_cleanup")
    assert bpy.types.SPARSEPOSE_PT_action_cleanup.bl_space_type == "VIEW_3D"
    assert bpy.types.SPARSEPOSE_PT_action_cleanup_graph.bl_space_type == "GRAPH_EDITOR"
    props = bpy.ops.sparsepose.smooth_action.get_rna_type().properties
    assert props["mode"].default == "rts" and props["strength"].default == pytest.approx(0.5)
    assert props["only_selected"].default and props["keys"].default == "KEEP"


def test_clean_action_script_outputs_and_exit_codes(tmp_path, shared_data):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "clean_action.py"
    out = tmp_path / "out"
    bad = tmp_path / "bad.bvh"
    bad.write_text("not a bvh")
    run = [sys.executable, str(script), "--out", str(out), "--report", "--format", "bvh"]
    p = subprocess.run(run + [str(shared_data / BVH)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (out / "131_03.blend").is_file() and (out / "131_03.bvh").is_file() and (out / "report.csv").is_file()
    assert "31 bones smoothed" in p.stdout
    p = subprocess.run(run + [str(shared_data / BVH), str(bad)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 1 and "bad: FAILED" in p.stderr
    p = subprocess.run(run + [str(tmp_path / "missing.bvh")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    p = subprocess.run(run + ["--foot-lock", str(shared_data / BVH)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    import json

    notes = json.loads((out / "report.json").read_text())["takes"][0]["notes"]
    assert any("foot lock: 'Hips' location keyed on every frame" in n for n in notes), notes


def test_per_bone_strengths_are_chosen_and_reported(scene, shared_data):
    from scripts.bench import cleanup_bench as cb

    obj = import_bvh(shared_data / BVH)
    clean = ac.smooth_object(obj, mode="rts", strength=0.5, only_selected=False, in_place=True)
    assert max(clean.strengths.values()) < 0.2  # clean mocap: next to nothing to take out
    kinds, vals = cb.read_values(obj)
    noisy = cb.add_noise(vals, np.random.default_rng(1))
    cb.write_values(obj, np.where(np.sum(noisy * vals, axis=-1, keepdims=True) < 0, -noisy, noisy))
    out = ac.smooth_object(obj, mode="rts", strength=0.5, only_selected=False)
    assert out.ok and set(out.strengths) == set(out.smoothed)
    s = np.array(list(out.strengths.values()))
    assert s.max() - s.min() > 0.3  # CMU's bones differ: still ones smoothed more than fast ones
    assert any(n.startswith("per-bone strengths") for n in out.notes)
    lighter = ac.smooth_object(obj, mode="rts", strength=0.3, only_selected=False)
    np.testing.assert_allclose([lighter.strengths[b] for b in out.strengths], np.clip(s - 0.2, 0, 1), atol=1e-9)
    causal = ac.smooth_object(obj, mode="kalman", strength=0.2, only_selected=False)
    assert causal.ok and not causal.strengths
    assert any("one strength for every bone" in n for n in causal.notes)
