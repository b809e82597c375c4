#!/usr/bin/env python
"""Convert takes (four-sensor CSV, BVH, ASF/AMC, MVNX; files or folders) to .blend files in batch.

    .venv/bin/python scripts/convert.py TAKES... --out DIR [options]
    blender --background --python scripts/convert.py -- TAKES... --out DIR [options]

Per take: DIR/<take>.blend (estimated armature with its action and knee-error curves, the
reference armature when there is one, the scene's frame range); --format bvh adds <take>.bvh,
--plots <take>_knee_error.png, --report DIR/report.json and report.csv. A CSV take's reference
is found beside it by name (walk.csv + walk.bvh or walk_reference.bvh; docs/batch.md).

Exit codes: 0 all converted, 1 some failed (listed on stderr and in the report), 2 bad arguments,
130 interrupted (Ctrl-C: the workers stop; the report lists what was converted).
"""
from __future__ import annotations

import os
import sys

# Inside the Blender executable bpy is loaded before this script runs; under a plain Python it is not yet.
INSIDE_BLENDER = "bpy" in sys.modules

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, replace  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from addon import batch  # noqa: E402
from addon.core import modes  # noqa: E402
from addon.core.grounding import ROOT_MODES  # noqa: E402

WORKER_MODULE = "addon.blender.batch_convert"
#: ``--curves`` (``addon.blender.bake.STORE_*`` in lower case; a test checks they match)
CURVES = ("auto", "keyframes", "samples")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="convert.py", description=__doc__.split("\n\n")[0],
        epilog="Inside Blender put the script's arguments after '--'. See docs/batch.md.",
    )
    p.add_argument("inputs", nargs="+", metavar="TAKE", help="take files or folders (searched recursively)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if needed)")
    p.add_argument("--reference", metavar="FILE", help="full-body reference for the one CSV take given")
    p.add_argument("--model", metavar="FILE", help="network .onnx (with its .json beside it); default: the shipped one")
    p.add_argument("--smoothing", default="rts", choices=modes.NAMES, help="smoothing mode (default rts)")
    p.add_argument("--root", default="contacts", choices=tuple(ROOT_MODES),
                   help="root travel: contacts (from the planted feet, default), reference (the reference's own "
                        "root path), in_place")
    p.add_argument("--strength", type=float, metavar="S", help="smoothing strength 0…1 (default: the model's tuned one)")
    p.add_argument("--fps", type=float, metavar="HZ", help="frame rate of the scene and the BVH (default: the model's)")
    p.add_argument("--format", action="append", choices=("blend", "bvh", "fbx"), default=[],
                   help="bvh: also write <take>.bvh; fbx: <take>.fbx through Blender's own FBX exporter (the --rig "
                        "character when given, else the estimate); a .blend is always written")
    p.add_argument("--rig", metavar="FILE.blend",
                   help="a studio's character: each take's .blend holds this rig (and the meshes it deforms) "
                        "animated with the take (Apply to Rig)")
    p.add_argument("--rig-object", metavar="NAME", help="the armature object in --rig (default: its only armature)")
    p.add_argument("--bvh-units", metavar="U",
                   help="length units of the written BVH: m (default: Blender's BVH importer opens it at the right "
                        "size at its default Scale 1.0), cm (MotionBuilder, Maya, CMU-style tools), mm, in or "
                        "metres per unit; a --bone-names file's units are used when this is not given")
    p.add_argument("--bone-names", metavar="FILE",
                   help="JSON/TOML MVN segment = BVH joint name (and optional units) for the BVH; implies --format bvh")
    p.add_argument("--mapping", metavar="FILE",
                   help="JSON/TOML joint mapping (MVN segment = joint) for BVH rigs neither known nor recognised by name")
    p.add_argument("--units", metavar="U", help="source length units of BVH/AMC takes: m, cm, mm, in, cmu or metres "
                                                "per unit (default: from the rig, else guessed from the leg length)")
    p.add_argument("--curves", default="auto", choices=CURVES,
                   help="how the .blend stores the pose curves: auto (keyframes; F-curve samples, 12 bytes a frame "
                        "instead of ~70, for takes over 10 minutes: an hour fits in memory), keyframes, samples")
    p.add_argument("--report", action="store_true", help="write report.json and report.csv")
    p.add_argument("--plots", action="store_true", help="write <take>_knee_error.png (paper Figure 2 style)")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="convert N takes at a time (processes)")
    p.add_argument("--quiet", action="store_true", help="no progress lines (failures still go to stderr)")
    p.add_argument("--_worker", nargs=2, metavar=("JOB", "RESULT"), help=argparse.SUPPRESS)
    return p


def parse(argv: list[str]) -> tuple[argparse.Namespace, batch.Options, list[batch.Job]]:
    """Arguments → (args, options, jobs). Bad arguments exit 2 with the usage message."""
    parser = build_parser()
    if "--_worker" in argv:  # one take for a parent running inside the Blender executable
        i = argv.index("--_worker")
        ns = argparse.Namespace(_worker=argv[i + 1:i + 3], quiet=True)
        return ns, None, []  # type: ignore[return-value]
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.strength is not None and not 0.0 <= args.strength <= 1.0:
        parser.error(f"--strength must be between 0 and 1, got {args.strength:g}")
    if args.fps is not None and not args.fps > 0:
        parser.error(f"--fps must be positive, got {args.fps:g}")
    names, bvh_units = None, batch.BVH_UNITS
    if args.bone_names:
        from addon.core.writers.bvh import bone_names

        try:
            names, units = bone_names(args.bone_names)
        except ValueError as exc:  # TakeError names the file
            parser.error(f"--bone-names: {exc}")
        bvh_units = units if units is not None else bvh_units
    if args.bvh_units:
        from addon.core.readers.units import parse_units
        from addon.core.take import TakeError

        try:
            parse_units(args.bvh_units)
        except TakeError as exc:
            parser.error(f"--bvh-units: {exc}")
        bvh_units = args.bvh_units
    import importlib.util

    if importlib.util.find_spec("onnxruntime") is None:
        parser.error("onnxruntime is not installed in this Python (inside Blender: install the SparsePose "
                     "extension, whose wheels provide it; or run with the project's .venv/bin/python)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out}: exists and is not a folder")
    duplicates: list[tuple[Path, Path]] = []
    try:
        jobs = batch.plan_jobs(args.inputs, batch.Options(out_dir=str(out)), args.reference, duplicates)
    except (FileNotFoundError, ValueError) as exc:
        parser.error(str(exc))
    for skipped, kept in duplicates:  # never dropped without a word
        print(f"convert.py: {skipped} is the same file as {kept}: converted once, as {kept.name}", file=sys.stderr)
    if args.rig and not (Path(args.rig).is_file() and Path(args.rig).suffix.lower() == ".blend"):
        parser.error(f"--rig {args.rig}: not a .blend file")
    if args.rig_object and not args.rig:
        parser.error("--rig-object needs --rig FILE.blend")
    if args.mapping and not Path(args.mapping).is_file():
        parser.error(f"--mapping {args.mapping}: file not found (expected a JSON or TOML joint mapping)")
    if args.units:
        from addon.core.readers.units import parse_units
        from addon.core.take import TakeError

        try:
            parse_units(args.units)
        except TakeError as exc:
            parser.error(f"--units: {exc}")
    model = Path(args.model) if args.model else None
    if model is not None and not model.is_file():
        parser.error(f"--model {model}: file not found (expected an .onnx file with its .json beside it)")
    if model is not None and not model.with_suffix(".json").is_file():
        parser.error(f"--model {model}: its metadata {model.with_suffix('.json').name} is not beside it")
    if model is None:
        from addon.core.network import DEFAULT_MODEL

        if not DEFAULT_MODEL.is_file():
            parser.error(f"no model: {DEFAULT_MODEL} not found (train one with scripts/train.py or pass --model)")
        model = DEFAULT_MODEL
    try:  # last, so no other usage error leaves a folder behind
        batch.prepare_out_dir(out)
    except ValueError as exc:
        parser.error(f"--out {out}: {exc}")
    options = batch.Options(
        out_dir=str(out), model=str(model.resolve()) if model else None, mode=args.smoothing, root=args.root,
        strength=args.strength, fps=args.fps, bvh="bvh" in args.format or bool(args.bone_names), bone_names=names,
        bvh_units=bvh_units, plots=args.plots,
        mapping=str(Path(args.mapping).resolve()) if args.mapping else None, units=args.units or None,
        rig=str(Path(args.rig).resolve()) if args.rig else None, rig_object=args.rig_object or None,
        fbx="fbx" in args.format, curves=args.curves.upper(),
    )
    return args, options, [replace(j, options=options) for j in jobs]


def _worker_once(job_file: str, result_file: str) -> int:
    """Convert the one job in ``job_file`` and write its result (the Blender-executable pool's worker)."""
    batch.die_with_parent()
    from addon.blender import batch_convert

    data = json.loads(Path(job_file).read_text())
    job = batch.Job(**{**data, "options": batch.Options(**data["options"])})
    result = batch_convert.convert(job)
    Path(result_file).write_text(json.dumps(asdict(result)))
    return 0


def main(argv: list[str]) -> int:
    args, options, jobs = parse(argv)
    if getattr(args, "_worker", None):
        return _worker_once(*args._worker)
    t0 = time.perf_counter()
    if options.plots:
        from addon.core.report import plots_available

        if not plots_available():
            print("convert.py: --plots: matplotlib is not installed in this Python, so no plots are written "
                  "(everything else is)", file=sys.stderr)
            options = replace(options, plots=False)
            jobs = [replace(j, options=options) for j in jobs]
    def on_result(r: batch.Result, done: int, total: int) -> None:
        if not r.ok:
            print(batch.progress_line(r, done, total), file=sys.stderr, flush=True)
        elif not args.quiet:
            print(batch.progress_line(r, done, total), flush=True)

    try:
        if INSIDE_BLENDER and args.jobs > 1 and len(jobs) > 1:
            import bpy

            cmd = [bpy.app.binary_path, "--background", "--factory-startup", "--python",
                   str(Path(__file__).resolve()), "--"]
            results = batch.run_jobs(jobs, functools.partial(batch.subprocess_worker, cmd), args.jobs, threads=True,
                                     on_result=on_result)
        else:
            worker = functools.partial(batch.call_in, WORKER_MODULE, "convert")
            init = functools.partial(batch.call_in, WORKER_MODULE, "init_worker")
            results = batch.run_jobs(jobs, worker, args.jobs, initializer=init, on_result=on_result)
    except batch.Interrupted as stop:  # the workers are stopped: report what finished
        results = stop.results
        print(f"convert.py: interrupted: {sum(r.ok for r in results)} of {len(results)} takes converted, "
              "the rest not started or stopped", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - t0
    if args.report:
        try:
            batch.write_reports(options.out_dir, results, options, seconds)
        except OSError as exc:  # the folder was checked up front: it filled up or went away since
            print(f"convert.py: cannot write the reports into {options.out_dir}: {exc.strerror or exc}",
                  file=sys.stderr)
            return max(batch.exit_code(results), batch.EXIT_SOME_FAILED)
    failed = [r for r in results if r.status == "failed"]
    if failed and len(results) > 1:
        print(f"convert.py: {len(failed)} of {len(results)} takes failed:", file=sys.stderr)
        for r in failed:
            print(f"  {r.error}" if r.error and r.source in r.error else f"  {r.source}: {r.error}", file=sys.stderr)
    if not args.quiet:
        print(batch.summary_line(results, seconds, options.out_dir), flush=True)
    return batch.exit_code(results)


def _exit(code: int) -> None:
    """Leave with ``code``. With bpy loaded: flush and ``os._exit`` (bpy exit pitfalls, blender-facts §1)."""
    sys.stdout.flush()
    sys.stderr.flush()
    if "bpy" in sys.modules:
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    for _stream in (sys.stdout, sys.stderr):  # a file name that is not UTF-8 must not stop the progress lines
        try:
            _stream.reconfigure(errors="backslashreplace")
        except (AttributeError, ValueError):  # pragma: no cover - Blender's own stream objects
            pass
    try:
        rc = main(batch.script_args(sys.argv, INSIDE_BLENDER))
    except SystemExit as exc:  # argparse: usage message already printed
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else batch.EXIT_USAGE)
    except KeyboardInterrupt:
        print("convert.py: interrupted", file=sys.stderr)
        rc = 130
    _exit(rc)
