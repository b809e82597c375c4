"""Export (issue 13): Blender's own FBX/BVH/glTF exporters run headless on a rig SparsePose applied a take to,
and SparsePose's own BVH (convert.py's default metres) opens at the right size in Blender's BVH importer at
its default Scale (hip height within 5 %)."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon import batch  # noqa: E402
from addon.blender import compat, export, state  # noqa: E402
from addon.core.writers.bvh import write_estimate_bvh  # noqa: E402

from .test_apply_rig import bvh_rig, record_figure, skin  # noqa: E402
from .test_import import BVH, imported  # noqa: E402

pytestmark = [pytest.mark.usefixtures("model_path")]


def blender_bvh_import(path) -> bpy.types.Object:
    """Blender's own BVH importer with every option at its default (Scale 1.0)."""
    assert bpy.ops.import_anim.bvh(filepath=str(path)) == {"FINISHED"}
    return bpy.context.active_object


def world_head_z(obj, bone: str, frame: int) -> float:
    bpy.context.scene.frame_set(frame)
    return float((obj.matrix_world @ obj.pose.bones[bone].head).z)


def hip_to_foot(obj, frame: int) -> float:
    """World distance hip → left foot (the size, whatever axes the exporter and importer chose)."""
    bpy.context.scene.frame_set(frame)
    mw = obj.matrix_world
    return float((mw @ obj.pose.bones["CC_Base_Hip"].head - mw @ obj.pose.bones["CC_Base_L_Foot"].head).length)


def hip_height_ratio(est, path, units) -> float:
    write_estimate_bvh(path, est, units=units)
    obj = blender_bvh_import(path)
    return world_head_z(obj, "Pelvis", 1) / float(est.root_pos_m[0, 2])


def test_sparsepose_bvh_opens_at_its_size_in_blenders_importer(scene, shared_data, tmp_path):
    est = state.get(imported(shared_data / BVH))
    assert batch.BVH_UNITS == "m"
    ratio = hip_height_ratio(est, tmp_path / "metres.bvh", batch.BVH_UNITS)
    line = f"hip height after Blender's BVH import at Scale 1.0: {ratio:.4f} × the estimate's (metres BVH)"
    record_figure(line)
    assert abs(ratio - 1.0) < 0.05
    assert hip_height_ratio(est, tmp_path / "cm.bvh", "cm") == pytest.approx(100.0, rel=0.05)  # why not cm


def test_sparsepose_reads_its_own_bvh_in_metres_and_centimetres(scene, shared_data, tmp_path):
    from addon.core.readers import read_take

    est = state.get(imported(shared_data / BVH))
    for units in ("m", "cm"):
        take = read_take(write_estimate_bvh(tmp_path / f"{units}.bvh", est, units=units))
        assert take.meta["convention"] == "sparsepose_mvn"
        assert np.allclose(take.offsets_m, est.offsets_m, atol=1e-4)


def reimport(path, fmt: str):
    """Blender's own importer on an exported file: the one new armature, which must carry an action."""
    before = set(bpy.data.objects)
    if fmt == "fbx":
        assert bpy.ops.import_scene.fbx(filepath=str(path)) == {"FINISHED"}
    elif fmt == "bvh":
        blender_bvh_import(path)
    else:
        assert bpy.ops.import_scene.gltf(filepath=str(path)) == {"FINISHED"}
    new = [o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"]
    assert len(new) == 1 and new[0].animation_data and new[0].animation_data.action
    return new[0]


@pytest.mark.parametrize("fmt", export.FORMATS)
def test_blenders_exporters_run_headless_on_the_applied_rig(scene, shared_data, tmp_path, fmt):
    source = imported(shared_data / BVH)
    rig = bvh_rig(shared_data / "cmu_iclone/001/001_01.bvh", "CC_Rig")
    skin(rig)
    assert bpy.ops.sparsepose.apply_to_rig(source=source.name, target=rig.name) == {"FINISHED"}
    first = state.get(source).n_frames
    scene.frame_start, scene.frame_end = 1, first
    hip = hip_to_foot(rig, 20)
    bpy.context.view_layer.objects.active = source
    out = export.export(rig, tmp_path / f"rig.{fmt}")
    assert out.is_file() and out.stat().st_size > 1000
    assert bpy.context.view_layer.objects.active == source  # the active object is restored
    new = reimport(out, fmt)
    if fmt == "bvh":  # Blender's BVH exporter writes Blender units: the re-import has the rig's size
        assert hip_to_foot(new, 20) == pytest.approx(hip, rel=0.05)


@pytest.mark.parametrize("fmt", export.FORMATS)
def test_sampled_import_resmooths_and_exports(scene, shared_data, tmp_path, fmt):
    """Curves stored as samples (what an hour-long take gets): the estimate and its reference hold samples, the
    report says so, re-smoothing keeps samples, and Blender's exporters carry the motion."""
    from addon.blender import bake, cleanup

    source = imported(shared_data / BVH, curve_storage="SAMPLES")
    ref = source.sparsepose.reference
    for obj in (source, ref):
        pose = [fc for fc in compat.channels(obj).fcurves if fc.data_path.startswith("pose.bones")]
        assert pose and all(bake.is_sampled(fc) for fc in pose)
    n = state.get(source).n_frames
    scene.frame_set(40)
    before = np.array(source.pose.bones["LeftLowerLeg"].matrix)
    cleanup.resmooth_object(source, mode="kalman", strength=0.3)
    pose = [fc for fc in compat.channels(source).fcurves if fc.data_path.startswith("pose.bones")]
    assert all(bake.is_sampled(fc) and len(fc.sampled_points) == n for fc in pose)
    scene.frame_set(40)
    assert not np.allclose(np.array(source.pose.bones["LeftLowerLeg"].matrix), before, atol=1e-6)
    scene.frame_start, scene.frame_end = 1, n
    out = export.export(source, tmp_path / f"est.{fmt}")
    new = reimport(out, fmt)
    moved = compat.channels(new).fcurves
    assert any(len(fc.keyframe_points) >= n - 1 and np.ptp([k.co[1] for k in fc.keyframe_points]) > 0.05
               for fc in moved)
