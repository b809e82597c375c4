"""Armature rest pose, the bake maths (evaluated pose = FK of the core) and the F-curves it writes."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import armature, bake, compat  # noqa: E402
from addon.core import body  # noqa: E402
from addon.core import rotations as rot  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def random_take(n: int = 120, seed: int = 0):
    rng = np.random.default_rng(seed)
    quats = rot.normalize(rng.normal(size=(n, body.N_SEGMENTS, 4)) * 0.35 + np.array([1.0, 0, 0, 0]))
    quats[rng.random((n, body.N_SEGMENTS)) < 0.3] *= -1.0  # random signs: the bake must make them continuous
    root = np.cumsum(rng.normal(size=(n, 3)) * 0.01, axis=0) + np.array([0.2, -0.1, 0.95])
    return quats, root


def evaluated(obj, frame):
    bpy.context.scene.frame_set(frame)
    dg = bpy.context.evaluated_depsgraph_get()
    return obj.evaluated_get(dg)


def test_bone_names_and_hierarchy(scene):
    obj = armature.create("Rig", body.default_offsets(1.8))
    bones = obj.data.bones
    assert sorted(bones.keys()) == sorted(body.SEGMENTS)
    assert len(bones) == 23
    for i, name in enumerate(body.SEGMENTS):
        parent = bones[name].parent
        assert (parent.name if parent else None) == (body.SEGMENTS[body.PARENTS[i]] if body.PARENTS[i] >= 0 else None)
        assert not bones[name].use_connect


def test_rest_pose_matches_core_tpose(scene):
    off = body.default_offsets(1.7)
    obj = armature.create("Rig", off)
    heads = np.array([tuple(obj.data.bones[n].head_local) for n in body.SEGMENTS])
    tails = np.array([tuple(obj.data.bones[n].tail_local) for n in body.SEGMENTS])
    fk = body.forward_kinematics(rot.identity((23,)), off, body.standing_root(off))
    assert np.allclose(heads, fk, atol=1e-5)
    dirs = (tails - heads) / np.linalg.norm(tails - heads, axis=1, keepdims=True)
    assert np.allclose(dirs, body.TPOSE_DIRECTIONS, atol=1e-5)
    rest_q, rest_h = armature.rest_pose(obj)
    assert np.allclose(rest_h, heads, atol=1e-5)
    mats = np.array([np.array(obj.data.bones[n].matrix_local)[:3, :3] for n in body.SEGMENTS])
    assert np.allclose(rot.to_matrix(rest_q), mats, atol=1e-5)
    # Roll: bone Z forward (−Y), up for the bones that point forward (feet, toes).
    z = mats[:, :, 2]
    along_y = np.abs(body.TPOSE_DIRECTIONS[:, 1]) > 0.9
    assert np.allclose(z[~along_y], body.FORWARD, atol=1e-5)
    assert np.allclose(z[along_y], body.UP, atol=1e-5)


def test_rest_armature_stands_on_the_floor(scene):
    """The bones' rest heads are the body standing on z = 0: the lowest bone point is at the floor."""
    off = body.default_offsets(1.64)
    obj = armature.create("Est", off, armature.ROLE_ESTIMATE)
    tails = np.array([np.array(obj.data.bones[n].tail_local) for n in body.SEGMENTS])
    heads = np.array([np.array(obj.data.bones[n].head_local) for n in body.SEGMENTS])
    lowest = min(tails[:, 2].min(), heads[:, 2].min())
    assert abs(lowest) < 0.03 and heads[body.INDEX["Pelvis"], 2] > 0.8
    np.testing.assert_allclose(heads[body.INDEX["Pelvis"], :2], 0.0, atol=1e-6)


def test_display_and_colours(scene):
    est = armature.create("Est", body.default_offsets(), armature.ROLE_ESTIMATE)
    ref = armature.create("Ref", body.default_offsets(), armature.ROLE_REFERENCE)
    assert est.data.display_type == "OCTAHEDRAL" and ref.data.display_type == "STICK"
    ce = tuple(est.data.bones["Pelvis"].color.custom.normal)
    cr = tuple(ref.data.bones["Pelvis"].color.custom.normal)
    assert est.data.bones["Pelvis"].color.palette == "CUSTOM" and ce != cr


@pytest.mark.parametrize("frame", [1, 37, 120])
def test_evaluated_pose_matches_forward_kinematics(scene, frame):
    off = body.default_offsets(1.8)
    obj = armature.create("Rig", off)
    quats, root = random_take(120)
    bake.bake_pose(obj, quats, root, frame_start=1)
    ev = evaluated(obj, frame)
    mw = np.array(ev.matrix_world)
    heads = np.array([tuple(ev.pose.bones[n].head) for n in body.SEGMENTS]) @ mw[:3, :3].T + mw[:3, 3]
    k = frame - 1
    assert np.allclose(heads, body.forward_kinematics(quats[k], off, root[k]), atol=1e-5)
    rest_q, _ = armature.rest_pose(obj)
    world = np.array([np.array(ev.pose.bones[n].matrix)[:3, :3] for n in body.SEGMENTS])
    assert np.allclose(world, rot.to_matrix(rot.multiply(quats[k], rest_q)), atol=1e-5)


def test_one_key_per_frame_per_channel_and_continuity(scene):
    obj = armature.create("Rig", body.default_offsets())
    quats, root = random_take(90, seed=3)
    bake.bake_pose(obj, quats, root, frame_start=11, props={"knee_error_left": np.linspace(0, 1, 90)})
    ch = compat.channels(obj)
    paths = {(fc.data_path, fc.array_index) for fc in ch.fcurves}
    assert len(ch.fcurves) == 23 * 4 + 3 + 1 == len(paths)
    for fc in ch.fcurves:
        assert len(fc.keyframe_points) == 90
        co = np.empty(180, np.float32)
        fc.keyframe_points.foreach_get("co", co)
        assert np.array_equal(co[0::2], np.arange(11, 101, dtype=np.float32))
        interp = np.empty(90, np.int32)
        fc.keyframe_points.foreach_get("interpolation", interp)
        assert (interp == compat.INTERPOLATION_LINEAR).all()
    q = np.stack([[ch.find(f'pose.bones["{n}"].rotation_quaternion', i).keyframe_points[j].co[1]
                   for i in range(4)] for n in body.SEGMENTS for j in range(90)]).reshape(23, 90, 4)
    assert (np.sum(q[:, 1:] * q[:, :-1], axis=-1) >= 0).all()
    assert ch.find('["knee_error_left"]', 0).group.name == bake.GROUP_PROPS
    assert ch.find('pose.bones["LeftFoot"].rotation_quaternion', 2).group.name == "LeftFoot"


def test_rebake_in_place_and_slot(scene):
    obj = armature.create("Rig", body.default_offsets())
    quats, root = random_take(50)
    act = bake.bake_pose(obj, quats, root, new_action=True)
    if compat.HAS_SLOTS:
        assert obj.animation_data.action_slot is not None
        assert obj.animation_data.action_slot.identifier == "OB" + obj.name
    quats2, root2 = random_take(50, seed=9)
    act2 = bake.bake_pose(obj, quats2, root2)
    assert act2 == act and compat.fcurve_count(obj) == 23 * 4 + 3
    ev = evaluated(obj, 20)
    pos = np.array(ev.pose.bones["LeftHand"].head)
    assert np.allclose(pos, body.forward_kinematics(quats2[19], body.default_offsets(), root2[19])[14], atol=1e-5)
    # A shorter take refills the curves with the new key count.
    bake.bake_pose(obj, quats[:20], root[:20])
    assert all(len(fc.keyframe_points) == 20 for fc in compat.channels(obj).fcurves)


def test_no_keyframe_insert_in_addon():
    word = "keyframe" + "_insert"
    hits = [str(p.relative_to(ROOT)) for p in (ROOT / "addon").rglob("*.py") if re.search(word, p.read_text())]
    assert not hits, f"{word} found in {hits}: bake through addon/blender/bake.py"


def test_samples_pose_the_same_and_back_to_keys(scene):
    """``samples``: the pose curves become F-curve samples (no keyframes left), the armature poses exactly as
    with keys at every frame, the property curves stay keyframes, and a keyframe re-bake leaves no sample behind."""
    off = body.default_offsets(1.8)
    obj = armature.create("Rig", off)
    quats, root = random_take(40, seed=5)
    bake.bake_pose(obj, quats, root, frame_start=3, props={"knee_error_left": np.linspace(0, 1, 40)}, samples=True)
    ch = compat.channels(obj)
    pose = [fc for fc in ch.fcurves if fc.data_path.startswith("pose.bones")]
    assert len(pose) == 23 * 4 + 3
    assert all(bake.is_sampled(fc) and len(fc.keyframe_points) == 0 and len(fc.sampled_points) == 40 for fc in pose)
    prop = ch.find('["knee_error_left"]', 0)
    assert not bake.is_sampled(prop) and len(prop.keyframe_points) == 40
    for k in (0, 17, 39):
        ev = evaluated(obj, 3 + k)
        mw = np.array(ev.matrix_world)
        heads = np.array([tuple(ev.pose.bones[n].head) for n in body.SEGMENTS]) @ mw[:3, :3].T + mw[:3, 3]
        assert np.allclose(heads, body.forward_kinematics(quats[k], off, root[k]), atol=1e-5)
    quats2, root2 = random_take(40, seed=6)  # re-smoothing refills the samples in place: the pose follows
    bake.bake_pose(obj, quats2, root2, frame_start=3, samples=True)
    ev = evaluated(obj, 3 + 21)
    mw = np.array(ev.matrix_world)
    heads = np.array([tuple(ev.pose.bones[n].head) for n in body.SEGMENTS]) @ mw[:3, :3].T + mw[:3, 3]
    assert np.allclose(heads, body.forward_kinematics(quats2[21], off, root2[21]), atol=1e-5)
    bake.bake_pose(obj, quats, root, frame_start=3)
    assert not any(bake.is_sampled(fc) for fc in compat.channels(obj).fcurves)
    assert all(len(fc.keyframe_points) == 40 for fc in compat.channels(obj).fcurves)


@pytest.mark.parametrize("storage, n, want", [("AUTO", bake.SAMPLE_FRAMES - 1, False), ("AUTO", bake.SAMPLE_FRAMES, True),
                                              ("KEYFRAMES", 10**6, False), ("SAMPLES", 2, True)])
def test_storage_rule(storage, n, want):
    assert bake.use_samples(storage, n) is want


def test_convert_curves_choices_match_the_storage_items():
    import scripts.convert as convert

    assert tuple(c.upper() for c in convert.CURVES) == tuple(i[0] for i in bake.STORE_ITEMS)
