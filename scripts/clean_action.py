#!/usr/bin/env python
"""Smooth the actions of BVH/FBX files or .blend objects headless, without the network.

    .venv/bin/python scripts/clean_action.py TAKES... --out DIR [--mode rts] [--strength 0.5] [options]
    blender --background --python scripts/clean_action.py -- TAKES... --out DIR [options]

Per input: .bvh and .fbx are imported with Blender's own importers, a .blend is opened and every
armature with an action is smoothed (``--object NAME`` for one). The tool is
``addon.blender.action_cleanup.smooth_object`` (the operator ``sparsepose.smooth_action``): bone
rotations on SO(3), optionally the root location, into a copy ``<action>.smoothed`` (the original
stays in the file). Outputs DIR/<stem>.blend, with --format bvh/fbx also <stem>.bvh / <stem>.fbx
(the smoothed action), --report DIR/report.json and report.csv.

Exit codes (as scripts/convert.py): 0 all smoothed, 1 some failed (listed on stderr and in the
report), 2 bad arguments.
"""
from __future__ import annotations

import sys

INSIDE_BLENDER = "bpy" in sys.modules

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from addon import batch  # noqa: E402
from addon.core import action_smoothing as acs  # noqa: E402

INPUTS = (".bvh", ".fbx", ".blend")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="clean_action.py", description=__doc__.split("\n\n")[0],
                                epilog="Inside Blender put the script's arguments after '--'. See docs/blender.md.")
    p.add_argument("inputs", nargs="+", metavar="FILE", help=".bvh, .fbx or .blend files, or folders (recursively)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if needed)")
    p.add_argument("--mode", default=acs.DEFAULT_MODE, choices=acs.MODES, help="smoothing mode (default rts)")
    p.add_argument("--strength", type=float, default=acs.DEFAULT_STRENGTH, metavar="S", help="0…1 (default 0.5)")
    p.add_argument("--keys", default="keep", choices=("keep", "bake"), help="keep the keys (default) or bake every frame")
    p.add_argument("--range", default="action", choices=("action", "scene"), dest="frame_range",
                   help="frame range: the action's (default) or the scene's")
    p.add_argument("--root-location", action="store_true", help="also smooth the root bones' location")
    p.add_argument("--no-despike", action="store_true", help="do not bridge one-frame spikes")
    p.add_argument("--one-strength", action="store_true",
                   help="one strength for every bone (default: each bone's own, chosen from its curves, "
                        "--strength shifting them; 0.5 keeps the choice)")
    p.add_argument("--foot-lock", action="store_true",
                   help="pin planted feet by moving the root (rigs whose legs map to the body model)")
    p.add_argument("--rotate-mode", default="NATIVE", choices=("NATIVE", "QUATERNION"),
                   help="BVH import: the file's own Euler orders (default) or quaternions")
    p.add_argument("--object", metavar="NAME", help=".blend inputs: only this armature")
    p.add_argument("--format", action="append", choices=("blend", "bvh", "fbx"), default=[],
                   help="also write <stem>.bvh / <stem>.fbx (a .blend is always written)")
    p.add_argument("--report", action="store_true", help="write report.json and report.csv")
    p.add_argument("--quiet", action="store_true", help="no progress lines (failures still go to stderr)")
    return p


def find_inputs(paths: list[str]) -> list[Path]:
    out: list[Path] = []
    for s in paths:
        p = Path(s)
        if p.is_dir():
            out += sorted(f for f in p.rglob("*") if f.suffix.lower() in INPUTS and not f.name.startswith("."))
        elif p.is_file():
            if p.suffix.lower() not in INPUTS:
                raise ValueError(f"{p}: not a .bvh, .fbx or .blend file")
            out.append(p)
        else:
            raise FileNotFoundError(f"{p}: not found")
    if not out:
        raise ValueError("no .bvh, .fbx or .blend files found in " + ", ".join(paths))
    return out


def _load(path: Path, rotate_mode: str):
    """Reset Blender and load ``path``; returns the armatures to smooth (with an action)."""
    import bpy

    quiet = contextlib.redirect_stdout(io.StringIO())
    ext = path.suffix.lower()
    with quiet:
        if ext == ".blend":
            bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
        else:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            if ext == ".bvh":
                bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode=rotate_mode, update_scene_fps=True,
                                        update_scene_duration=True)
            else:
                bpy.ops.import_scene.fbx(filepath=str(path))
    return [o for o in bpy.data.objects if o.type == "ARMATURE" and o.animation_data and o.animation_data.action]


def clean_one(path: Path, name: str, args) -> batch.Result:
    import bpy

    from addon.blender import action_cleanup as ac

    t0 = time.perf_counter()
    res = batch.Result(name, str(path), None, False, mode=args.mode, strength=args.strength)
    rigs = _load(path, args.rotate_mode)
    if args.object:
        rigs = [o for o in rigs if o.name == args.object]
    if not rigs:
        res.error = f"{path}: no armature with an action" + (f" named {args.object!r}" if args.object else "")
        return res
    smoothed, skipped, frames = 0, 0, 0
    for obj in rigs:
        out = ac.smooth_object(obj, mode=args.mode, strength=args.strength, only_selected=False,
                               keys=args.keys.upper(), frame_range=args.frame_range.upper(),
                               root_location=args.root_location, despike=not args.no_despike,
                               foot_lock=args.foot_lock, per_bone=not args.one_strength)
        res.notes += [f"{obj.name}: {n}" for n in out.notes + out.skipped_lines()]
        if not out.ok:
            res.notes.append(f"{obj.name}: {out.summary()}")
            continue
        smoothed += len(out.smoothed)
        skipped += sum(len(v) for v in out.skipped.values())
        frames = max(frames, out.frames[1] - out.frames[0] + 1)
        res.fps = out.fps
    if smoothed == 0:
        res.error = f"{path}: nothing smoothed ({'; '.join(res.notes) or 'no rotation curves'})"
        return res
    out_dir = Path(args.out)
    blend = out_dir / f"{name}.blend"
    with contextlib.redirect_stdout(io.StringIO()):
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
        res.outputs["blend"] = str(blend)
        for fmt in set(args.format) - {"blend"}:
            target = out_dir / f"{name}.{fmt}"
            for o in bpy.context.view_layer.objects:
                o.select_set(o == rigs[0])
            bpy.context.view_layer.objects.active = rigs[0]
            if fmt == "bvh":
                lo, hi = (int(v) for v in rigs[0].animation_data.action.frame_range)
                bpy.ops.export_anim.bvh(filepath=str(target), frame_start=lo, frame_end=hi)
            else:
                bpy.ops.export_scene.fbx(filepath=str(target), use_selection=True, object_types={"ARMATURE"},
                                         bake_anim=True)
            res.outputs[fmt] = str(target)
    res.ok, res.frames = True, frames
    res.duration_s = frames / res.fps if res.fps else 0.0
    res.metrics = {"bones_smoothed": smoothed, "bones_skipped": skipped, "armatures": len(rigs)}
    res.seconds = time.perf_counter() - t0
    return res


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 0.0 <= args.strength <= 1.0:
        parser.error(f"--strength must be between 0 and 1, got {args.strength:g}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out}: exists and is not a folder")
    try:
        files = [f for f in find_inputs(args.inputs) if out.resolve() not in f.resolve().parents]
    except (FileNotFoundError, ValueError) as exc:
        parser.error(str(exc))
    out.mkdir(parents=True, exist_ok=True)
    names = batch._unique_names(files)
    t0 = time.perf_counter()
    results = []
    for i, (f, name) in enumerate(zip(files, names)):
        try:
            r = clean_one(f, name, args)
        except Exception as exc:  # noqa: BLE001 - one bad file never stops the batch
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
            why = lines[-1] if isinstance(exc, RuntimeError) and lines else batch.describe_error(exc)  # bpy.ops: the traceback's last line
            r = batch.Result(name, str(f), None, False, error=f"{f}: {why}")
        results.append(r)
        line = (f"[{i + 1}/{len(files)}] {name}: FAILED: {r.error}" if not r.ok else
                f"[{i + 1}/{len(files)}] {name}: {r.metrics['bones_smoothed']} bones smoothed, "
                f"{r.metrics['bones_skipped']} skipped, {r.frames} frames, {r.seconds:.1f} s")
        if not r.ok:
            print(line, file=sys.stderr, flush=True)
        elif not args.quiet:
            print(line, flush=True)
    seconds = time.perf_counter() - t0
    if args.report:
        opts = batch.Options(out_dir=str(out), mode=args.mode, strength=args.strength, root="none")
        batch.write_reports(out, results, opts, seconds)
    ok = sum(r.ok for r in results)
    if not args.quiet:
        print(f"smoothed {ok} of {len(results)} files in {seconds:.1f} s; outputs in {out}", flush=True)
    return batch.exit_code(results)


if __name__ == "__main__":
    from scripts.convert import _exit  # flush, then os._exit under bpy (blender-facts §1)

    try:
        rc = main(batch.script_args(sys.argv, INSIDE_BLENDER))
    except SystemExit as exc:  # argparse: usage message already printed
        rc = exc.code if isinstance(exc.code, int) else batch.EXIT_USAGE
    except KeyboardInterrupt:
        rc = 130
    _exit(rc)
