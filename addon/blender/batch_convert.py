"""Batch conversion worker (needs ``bpy``): one take → ``<take>.blend`` (+ ``.bvh``, knee-error plot).

Everything Blender-side goes through the add-on's own code: :func:`.importer.estimate_for` (reader,
model, pipeline), :func:`.importer.build` (armatures, the one bake with its knee-error curves, the
scene's frame range). This module only resets the scene between takes, saves, and stages every
output under a temporary name that is renamed once the whole take has succeeded.

``setup()`` registers the add-on once per process and unregisters it at exit (bpy 4.2 segfaults
and 4.5 hangs at exit with classes left registered: ``blender-facts.md`` §1).
"""
from __future__ import annotations

import atexit
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import bpy
import numpy as np

from .. import batch
from ..core import report
from ..core.take import notes as take_notes
from ..batch import Job, Result
from ..core.writers import temp_name, write_estimate_bvh
from . import bake, importer, markers, state

_state = {"ready": False}


def setup() -> None:
    """Register the add-on in this process (once) so saved files carry its settings; unregister at exit."""
    if _state["ready"]:
        return
    from .. import register, unregister

    register()
    atexit.register(unregister)
    bpy.context.preferences.filepaths.save_version = 0  # no .blend1 backups beside the outputs
    _state["ready"] = True


def init_worker() -> None:
    """Pool initializer: one ``bpy`` per worker process, the add-on registered once."""
    setup()


def reset_scene() -> None:
    """An empty file (one scene, no objects or data), the add-on's registration kept."""
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)


@contextmanager
def _silence_stdout():
    """Blender's own C-level messages (``Info: Saved ...``) kept off the progress output."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def save_blend(path: Path) -> None:
    """Save the current file to ``path`` as a copy (the session's own file path is not changed)."""
    with _silence_stdout():
        result = bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False, copy=True)
    if "FINISHED" not in result or not Path(path).is_file():
        raise OSError(f"{path}: Blender could not save the file")


def load_rig(path: str, name: str | None) -> bpy.types.Object:
    """Append the armature ``name`` (default: the only armature) of the .blend ``path``, with the objects
    parented to it or deformed by it, into the current scene. Raises ValueError naming what is missing."""
    with bpy.data.libraries.load(path, link=False) as (data_from, data_to):
        data_to.objects = list(data_from.objects)
    loaded = [o for o in data_to.objects if o is not None]
    arms = [o for o in loaded if o.type == "ARMATURE"]
    if name:
        rig = next((o for o in arms if o.name == name), None)
        if rig is None:
            raise ValueError(f"--rig {path}: no armature named {name!r} (armatures: "
                             f"{', '.join(o.name for o in arms) or 'none'})")
    elif len(arms) == 1:
        rig = arms[0]
    else:
        raise ValueError(f"--rig {path}: {len(arms)} armatures ({', '.join(sorted(o.name for o in arms))}): "
                         "give --rig-object NAME")
    keep = [o for o in loaded if o == rig or o.parent == rig or any(
        m.type == "ARMATURE" and m.object == rig for m in getattr(o, "modifiers", ()))]
    for o in loaded:
        if o in keep:
            bpy.context.scene.collection.objects.link(o)
        else:
            bpy.data.objects.remove(o)
    return rig


def _plain(value):
    """Metrics as plain JSON values (floats, lists)."""
    a = np.asarray(value)
    if a.ndim == 0:
        v = float(a)
        return v if np.isfinite(v) else None
    return a.tolist()


def knee_series(est) -> dict[str, np.ndarray]:
    """The Figure-2 series: raw network and the chosen smoothing, mean of both knees, metres per frame."""
    from ..core import pipeline

    raw = pipeline.resmooth(est, "none")
    series = {"network": raw.knee_error.mean(axis=1)}
    if est.mode != "none":
        series[est.mode] = est.knee_error.mean(axis=1)
    return series


def convert(job: Job) -> Result:
    """Convert one take (see the module docstring). Never raises: a failure is a failed :class:`Result`."""
    t0 = time.perf_counter()
    o = job.options
    out = Path(o.out_dir)
    staged: dict[Path, Path] = {}
    try:
        setup()
        reset_scene()
        scene = bpy.context.scene
        opts = importer.ImportOptions(
            mode=o.mode, strength=o.strength, root=o.root, model_path=o.model or "", reference_path=job.reference or "",
            name=job.name, fps_mode=importer.FPS_RESAMPLE if o.fps else importer.FPS_SCENE,
            frame_range=importer.RANGE_SET,  # a fresh scene: its range is the take's
            mapping_path=o.mapping or "", units=o.units or "", curves=o.curves,
        )
        est = importer.estimate_for(job.path, opts)
        if o.fps:
            importer.set_scene_fps(scene, o.fps)
        built = importer.build(bpy.context, est, opts, source=job.path)
        fps = importer.scene_fps(scene)
        scene.frame_set(scene.frame_start)

        outputs: dict[str, str] = {}
        notes: list[str] = []
        if est.reference_note:
            notes.append(est.reference_note)
        notes += take_notes(est.take.meta)  # what the reader and the resampling found (gaps, fixed input)
        if bake.SAMPLES_NOTE in built.scene_notes:
            notes.append(bake.SAMPLES_NOTE)
        knee_note = markers.report_note(est)  # the predicted knee error's mean and the ranges to check
        if knee_note:
            notes.append(knee_note)
        animated = built.obj
        if o.rig:  # the studio's character, animated with the take (the estimate armature stays beside it)
            from . import apply_rig

            animated = load_rig(o.rig, o.rig_object)
            notes += apply_rig.apply(bpy.context, built.obj, animated).notes
        blend = out / f"{job.name}.blend"
        staged[blend] = temp_name(blend)
        save_blend(staged[blend])
        outputs["blend"] = blend.name
        if o.fbx:
            from . import export

            fbx = out / f"{job.name}.fbx"
            staged[fbx] = temp_name(fbx)
            with _silence_stdout():
                export.export(animated, staged[fbx], "fbx")
            outputs["fbx"] = fbx.name
        if o.bvh:
            bvh = out / f"{job.name}.bvh"
            staged[bvh] = temp_name(bvh)
            write_estimate_bvh(staged[bvh], est, fps=fps, names=o.bone_names, units=o.bvh_units)
            outputs["bvh"] = bvh.name
        if o.plots:
            if est.knee_error is None:
                notes.append("no plot: no reference")
            else:
                png = out / f"{job.name}_knee_error.png"
                staged[png] = temp_name(png)
                title = f"{job.name}: knee error, {est.model_name} network vs {est.mode} (strength {est.strength:.2f})"
                report.knee_error_plot(staged[png], est.fps, knee_series(est), title)
                outputs["plot"] = png.name
        batch.begin_commit()  # from here a stop waits for this take's result (its outputs are in place)
        for final, tmp in staged.items():
            os.replace(tmp, final)
        staged.clear()
        metrics = None if est.metrics is None else {k: _plain(v) for k, v in est.metrics.items()}
        if metrics is not None and est.knee_error_predicted is not None:
            metrics["knee_error_predicted_m"] = float(est.knee_error_predicted.mean())
        return Result(
            name=job.name, source=job.path, ok=True,
            reference=job.reference or (job.path if est.reference_quats is not None else None), frames=built.frames,
            duration_s=float(built.duration_s), fps=float(fps), mode=est.mode, strength=float(est.strength),
            metrics=metrics, outputs=outputs, seconds=time.perf_counter() - t0, notes=notes,
        )
    except Exception as exc:  # noqa: BLE001 - reported per take, the batch goes on
        return Result.failed(job, batch.describe_error(exc), time.perf_counter() - t0)
    finally:
        for tmp in staged.values():
            if tmp.exists():
                tmp.unlink()
        state.clear()
