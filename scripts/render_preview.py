#!/usr/bin/env python3
"""Render a headless Workbench picture of a baked take: body boxes on the estimate, the reference
as a translucent ghost, knees coloured by their error.

    python scripts/render_preview.py TAKE [--asf SKELETON.asf] [--reference REF.bvh]
                                     [--frame N | --time SECONDS] [--mode rts] [--model M.onnx]
                                     [--out preview.png] [--size 960x540]

Imports through the add-on (``importer.import_file``: the same path as File > Import), adds a
body mesh per armature (``addon/blender/body_mesh.py``), a floor, a sun and a camera aimed at
the pelvis, and writes a PNG. Needs the bpy module (any supported version) and a model.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("take", type=Path)
    ap.add_argument("--asf", default="", help="skeleton for an .amc take")
    ap.add_argument("--reference", default="", help="full-body reference for a sensor CSV")
    ap.add_argument("--frame", type=int, default=None, help="scene frame (default: the take's middle)")
    ap.add_argument("--time", type=float, default=None, help="time in seconds instead of --frame")
    ap.add_argument("--mode", default="rts", help="smoothing mode (default rts)")
    ap.add_argument("--model", default="", help="ONNX model (default: the shipped one)")
    ap.add_argument("--out", type=Path, default=Path("preview.png"))
    ap.add_argument("--size", default="960x540", help="WIDTHxHEIGHT")
    return ap.parse_args(argv)


def setup_render(scene, size: tuple[int, int], out: Path) -> None:
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.filepath = str(out)
    scene.render.image_settings.file_format = "PNG"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "MATERIAL"
    shading.show_shadows = True
    shading.show_cavity = False
    if hasattr(scene.display, "shadow_focus"):
        scene.display.shadow_focus = 0.2
    world = scene.world or __import__("bpy").data.worlds.new("World")
    scene.world = world
    world.color = (0.05, 0.05, 0.06)


def add_stage(scene, target, height: float) -> None:
    """Floor, sun, and a camera looking at ``target`` (x, y, z) from the front-left."""
    import bpy
    from mathutils import Vector

    floor = bpy.data.meshes.new("Floor")
    s = 6.0 * height
    floor.from_pydata([(-s, -s, 0), (s, -s, 0), (s, s, 0), (-s, s, 0)], [], [(0, 1, 2, 3)])
    mat = bpy.data.materials.new("SP_Floor")
    mat.diffuse_color = (0.34, 0.34, 0.36, 1.0)
    floor.materials.append(mat)
    fo = bpy.data.objects.new("Floor", floor)
    fo.location = (target[0], target[1], 0.0)
    scene.collection.objects.link(fo)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.rotation_euler = (math.radians(40), 0.0, math.radians(30))
    scene.collection.objects.link(sun)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = 40
    aim = Vector((target[0], target[1], 0.47 * height))
    cam.location = aim + Vector((0.9, -2.2, 0.3)) * height  # the body faces −Y: in front, to its left
    cam.rotation_euler = (aim - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(cam)
    scene.camera = cam


def render(args: argparse.Namespace) -> Path:
    import bpy

    sys.path.insert(0, str(ROOT))
    import addon
    from addon.blender import body_mesh, handlers, importer
    from addon.core import body

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    try:
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = 60, 1.0
        opts = importer.ImportOptions(mode=args.mode, asf_path=args.asf, reference_path=args.reference,
                                      model_path=args.model)
        res = importer.import_file(bpy.context, args.take, opts)
        print(res.summary())
        body_mesh.create(res.obj, "ESTIMATE")
        if res.reference is not None:
            body_mesh.create(res.reference, "REFERENCE")
        if args.time is not None:
            frame = scene.frame_start + int(round(args.time * importer.scene_fps(scene)))
        else:
            frame = args.frame if args.frame is not None else (scene.frame_start + scene.frame_end) // 2
        scene.frame_set(frame)
        handlers.update_knee_colors(res.obj, frame)
        dg = bpy.context.evaluated_depsgraph_get()
        pelvis = res.obj.evaluated_get(dg).pose.bones["Pelvis"].head
        height = body.body_height(res.estimate.offsets_m)
        add_stage(scene, tuple(pelvis), height)
        w, h = (int(v) for v in args.size.lower().split("x"))
        args.out.parent.mkdir(parents=True, exist_ok=True)
        setup_render(scene, (w, h), args.out.resolve())
        bpy.ops.render.render(write_still=True)
        if res.estimate.knee_error is not None:
            e = res.estimate.knee_error[min(frame - scene.frame_start, res.estimate.n_frames - 1)]
            print(f"frame {frame}: knee error left {e[0] * 100:.1f} cm, right {e[1] * 100:.1f} cm")
        print(f"wrote {args.out}")
        return args.out
    finally:
        addon.unregister()


def main(argv: list[str] | None = None) -> int:
    render(parse(argv))
    return 0


if __name__ == "__main__":
    try:
        code = main()
    except Exception:
        import traceback

        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # bpy 4.2/4.5 exit pitfalls (blender-facts §1)
