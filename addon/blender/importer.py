"""Take file → Estimate → armatures in the scene. Shared by the operator, drag-and-drop and scripts.

Two halves, so bad input never touches the scene:

* ``estimate_for(path, options)``: core only (reader, model, pipeline). Raises ``TakeError``.
* ``build(context, estimate, options)``: creates (or reuses) the estimated armature and the
  ghosted reference, bakes both through :mod:`.bake`, stores the knee error, sets the scene
  range (and frame rate when asked). Objects it created are removed again if it fails.

``bake_estimate`` is the one place an Estimate becomes curves: import, re-smoothing,
live recording and batch conversion call it.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import bpy
import numpy as np

from ..core.take import SampleMap, Take, TakeError, notes, readable
from . import armature, bake, handlers, markers, modes, preferences, state

FPS_RESAMPLE = "RESAMPLE"  # keep the scene's frame rate, resample the take onto it (drops samples below the rate)
FPS_SCENE = "SCENE"        # set the scene's frame rate to the estimate's (the model's rate): every sample kept
RANGE_EXTEND = "EXTEND"    # the scene's frame range grows to cover the take, never shrinks
RANGE_SET = "SET"          # the scene's frame range becomes the take's

_models: dict = {}


@dataclass
class ImportOptions:
    """What the import operator asks. ``strength=None``: the model's tuned strength for ``mode``."""

    mode: str = "rts"
    strength: float | None = None
    #: ``core.grounding.ROOT_MODES``: contacts (default), reference, in_place
    root: str = "contacts"
    #: the default keeps every sample (the scene takes the estimate's rate when they differ)
    fps_mode: str = FPS_SCENE
    frame_range: str = RANGE_EXTEND
    frame_start: int = 1
    #: ``bake.STORE_*``: keyframes, or F-curve samples (auto: for takes over 10 minutes)
    curves: str = bake.STORE_AUTO
    height_m: float | None = None
    asf_path: str = ""
    reference_path: str = ""
    #: a JSON/TOML joint mapping for BVH rigs neither known nor recognised by name ("" = none)
    mapping_path: str = ""
    #: source length units for BVH/AMC ("" = from the rig, else guessed)
    units: str = ""
    use_take_reference: bool = True
    model_path: str = ""
    reuse: bpy.types.Object | None = None
    name: str = ""


@dataclass
class ImportResult:
    obj: bpy.types.Object
    reference: bpy.types.Object | None
    estimate: object
    frames: int
    duration_s: float
    fps: float
    mean_knee_error_m: float | None
    created: list = field(default_factory=list)
    #: what the import did to the scene beyond adding the armatures (rate, range, kept actions, no reuse)
    scene_notes: list = field(default_factory=list)

    def _predicted_summary(self) -> str:
        """No reference: the predicted knee error, or why there is none."""
        pred = self.estimate.knee_error_predicted
        if pred is None:
            return "no reference (no knee error)"
        return f"no reference; predicted knee error {float(np.mean(pred)) * 100:.1f} cm (an estimate, see the panel)"

    def summary(self) -> str:
        err = f"mean knee error {self.mean_knee_error_m * 100:.1f} cm" if self.mean_knee_error_m is not None else \
            self._predicted_summary()
        guessed = ""
        meta = self.estimate.take.meta or {}
        if meta.get("convention") == "auto":  # say so: the user should check the limbs landed right
            guessed = "; skeleton mapped from its joint names (check the limbs; the panel shows the mapping)"
            if meta.get("auto_mapping_note"):
                guessed += "; " + meta["auto_mapping_note"]
        if self.estimate.reference_note:
            err += f" ({self.estimate.reference_note})"
        said = "".join(f"; {n}" for n in notes(meta) + list(self.scene_notes))
        return (f"Imported {self.obj.name}: {self.frames} frames, {self.duration_s:.1f} s at "
                f"{self.fps:g} fps, {self.estimate.mode} smoothing, {err}{guessed}{said}")


def skeleton_mapping_text(meta: dict | None) -> str:
    """What the reader did with the source skeleton: its convention, or the guessed joint-by-joint mapping."""
    meta = meta or {}
    if meta.get("convention") == "auto":
        note = f" ({meta['auto_mapping_note']})" if meta.get("auto_mapping_note") else ""
        return "guessed from joint names" + note + ": " + meta.get("auto_mapping", "")
    return meta.get("convention_label", meta.get("format", ""))


def load_model(path: str | Path | None = None):
    """The ``core.network.Model`` at ``path`` (default: the shipped one), loaded once per session."""
    from ..core.network import Model

    key = str(Path(bpy.path.abspath(str(path))).resolve()) if path else ""
    model = _models.get(key)
    if model is None:
        model = _models[key] = Model.load(key or None)
    return model


def read(path: str | Path, asf: str | Path | None = None, mapping: str | Path | None = None,
         units: str | None = None) -> Take:
    """Read a take (any supported format; an ``.amc`` finds its ``.asf`` by the reader's rule when none is given).

    ``mapping`` (a JSON/TOML joint-mapping file) and ``units`` apply to BVH and ASF/AMC takes.
    """
    from ..core.readers import read_take

    path = Path(bpy.path.abspath(str(path)))
    asf = Path(bpy.path.abspath(str(asf))) if asf else None
    mapping = Path(bpy.path.abspath(str(mapping))) if mapping else None
    return read_take(path, asf=asf or None, mapping=mapping, units=units or None)


def without_reference(take: Take) -> Take:
    """The take's sensors only (virtual sensors computed first), its full-body data dropped."""
    if take.segment_quats is None:
        return take
    q, valid = take.sensors()
    return replace(take, sensor_quats=q, sensor_valid=valid, segment_quats=None)


def estimate_for(path: str | Path, options: ImportOptions, progress=None):
    """Read ``path`` and run the pipeline → ``core.pipeline.Estimate`` (core only; the scene is not touched).

    The core is imported here, not at registration, so enabling the add-on stays fast.
    """
    from ..core import pipeline

    step = progress or (lambda f: None)
    take = read(path, options.asf_path, options.mapping_path, options.units)
    step(0.2)
    reference = None
    if options.reference_path:
        reference = read(options.reference_path)
        if reference.segment_quats is None:
            raise TakeError("the reference has no full-body data (expected BVH, ASF/AMC or MVNX)",
                            options.reference_path)
    elif not options.use_take_reference:
        take = without_reference(take)
    model = load_model(options.model_path or preferences.get().model_path or None)
    step(0.3)
    mode = modes.usable(options.mode, model.has_variance)
    est = pipeline.estimate(take, model, mode, options.strength, height_m=options.height_m or None,
                            reference=reference, root=options.root)
    if reference is not None and notes(reference.meta):  # the reference's reader notes, beside the take's own
        est.take.meta = dict(est.take.meta, notes=notes(est.take.meta)
                             + [f"reference: {n}" for n in notes(reference.meta)])
    step(0.7)
    return est


def scene_fps(scene: bpy.types.Scene) -> float:
    return scene.render.fps / scene.render.fps_base


def set_scene_fps(scene: bpy.types.Scene, fps: float) -> None:
    """Scene rate = ``fps`` exactly (integer fps with a base when it is fractional)."""
    whole = max(1, int(round(fps)))
    scene.render.fps = whole
    scene.render.fps_base = whole / float(fps)


def knee_summary(errors: np.ndarray | None, metrics: dict | None) -> tuple[float | None, float | None]:
    """(mean, max) knee error in metres over frames and both knees, the core's numbers when given."""
    if errors is None or len(errors) == 0:
        return None, None
    mean = float(metrics["knee_error_m"]) if metrics and "knee_error_m" in metrics else float(np.mean(errors))
    return mean, float(np.max(errors))


def _drop_props(obj: bpy.types.Object, keys) -> None:
    for key in keys:
        if key in obj.keys():
            del obj[key]


def bake_estimate(
    obj: bpy.types.Object, est, *, frame_start: float, fps: float, new_action: bool = False,
    with_reference: bool = True, progress=None,
) -> np.ndarray:
    """Bake ``est`` onto ``obj`` (and its reference armature when ``with_reference``) at ``fps``.

    Stores ``knee_error_left/right`` and ``contact_left/right`` (animated), ``knee_error_mean/max``
    on ``obj`` and the overlay series. The root travel is the Pelvis bone's location (the armature
    object stays where the user put it, and exporters carry the root bone's motion). Returns the scene frames keyed. Object mode; touches ``obj``, its
    reference, their actions and custom properties.
    """
    same = abs(est.fps - fps) < 1e-9
    sample = SampleMap.uniform(est.fps, fps, est.n_frames)
    quats = est.quats if same else sample.quats(est.quats)
    root = est.root_pos_m if same else sample.linear(est.root_pos_m)
    # knee_error_left/right: measured where a reference exists, else predicted (knee_error_source says which)
    props, errors = markers.knee_props(obj, est, None if same else sample)
    if est.contacts is not None:  # foot contacts, animated beside the knee error
        contacts = est.contacts if same else sample.linear(est.contacts)
        props.update({state.PROP_CONTACT_LEFT: contacts[:, 0], state.PROP_CONTACT_RIGHT: contacts[:, 1]})
    else:
        _drop_props(obj, (state.PROP_CONTACT_LEFT, state.PROP_CONTACT_RIGHT))
    valid = np.asarray(est.network.valid, bool)
    if not valid.all():  # frames the filter predicted (a sensor missing, a gap): shown as a 0/1 curve
        props[state.PROP_VALID] = (valid if same else sample.valid(valid)).astype(float)
    elif state.PROP_VALID in obj.keys():
        del obj[state.PROP_VALID]
    samples = bake.use_samples(obj.sparsepose.curve_storage, len(quats))
    takes = [(obj, quats, root)]
    ref = obj.sparsepose.reference
    if with_reference and ref is not None and est.reference_quats is not None:
        ref_root = est.root_pos_m if est.source_root_m is None else est.source_root_m  # where the reference was
        takes.append((ref, est.reference_quats if same else sample.quats(est.reference_quats),
                      ref_root if same else sample.linear(ref_root)))
    channels = bake.armature_channels(takes)  # both armatures' curves side by side
    bake.bake_pose(obj, quats, root, frame_start=frame_start, props=props, new_action=new_action,
                   samples=samples, progress=progress, channels=channels[0])
    frames = float(frame_start) + np.arange(len(quats), dtype=float)
    mean, peak = knee_summary(est.knee_error, est.metrics)
    if mean is not None:
        obj[state.PROP_MEAN] = mean
        obj[state.PROP_MAX] = peak
        state.put_series(obj, state.KneeSeries(frames, np.asarray(errors, dtype=float)))
    else:
        state.put_series(obj, None)
    markers.after_bake(obj, frames, props)  # the predicted series and the "check" markers (when on)
    if len(takes) > 1:
        _, rq, rr = takes[1]
        bake.bake_pose(ref, rq, rr, frame_start=frame_start, new_action=new_action, samples=samples,
                       channels=channels[1])
    handlers.update_knee_colors(obj, bpy.context.scene.frame_current)
    return frames


def _remove(objs: list) -> None:
    for o in objs:
        if o is None or o.name not in bpy.data.objects:
            continue
        data = o.data
        act = o.animation_data.action if o.animation_data else None
        bpy.data.objects.remove(o)
        if data is not None and data.users == 0:
            bpy.data.armatures.remove(data)
        if act is not None and act.users == 0:
            bpy.data.actions.remove(act)


def keep_previous_action(obj: bpy.types.Object) -> str:
    """Give ``obj``'s assigned action a fake user before a new one replaces it; "" when there is none.

    Returns the note for the report (the action would otherwise be left with no user and lost on save).
    """
    act = obj.animation_data.action if obj.animation_data else None
    if act is None:
        return ""
    act.use_fake_user = True
    return f"{obj.name}'s previous action {act.name!r} kept with a fake user"


def apply_frame_rate(scene: bpy.types.Scene, fps_mode: str, est_fps: float, n_samples: int) -> str:
    """Set the scene's rate for ``fps_mode`` and say what happened to the take's samples ("" when nothing did)."""
    before = scene_fps(scene)
    if abs(before - est_fps) < 1e-6:
        return ""
    if fps_mode == FPS_SCENE:
        set_scene_fps(scene, est_fps)
        return f"scene frame rate set from {before:g} to {est_fps:g} fps (every sample of the estimate kept)"
    n = SampleMap.uniform(est_fps, before, n_samples).n
    return (f"{n_samples} samples at {est_fps:g} Hz resampled onto {n} frames at the scene's {before:g} fps"
            + (f" ({n_samples - n} samples dropped)" if n < n_samples else ""))


def apply_frame_range(scene: bpy.types.Scene, first: int, last: int, mode: str) -> str:
    """Cover ``first``…``last``: the range only grows (``RANGE_EXTEND``) or becomes it (``RANGE_SET``)."""
    before = (scene.frame_start, scene.frame_end)
    if mode == RANGE_SET:
        lo, hi = first, last
    else:
        lo, hi = min(before[0], first), max(before[1], last)
    if (lo, hi) == before:
        return ""
    scene.frame_start, scene.frame_end = lo, hi
    return f"scene frame range {before[0]}–{before[1]} → {lo}–{hi}"


def build(context, est, options: ImportOptions, source: str = "", progress=None) -> ImportResult:
    """Put ``est`` into the scene (see module docstring). Returns what was made."""
    scene = context.scene
    step = progress or (lambda f: None)
    created: list = []
    said: list[str] = []
    name = options.name or est.take.name or Path(source).stem or "SparsePose"
    reuse = None
    if options.reuse is not None:
        why = armature.not_own_reason(options.reuse)
        if why:  # never rebuild a rig SparsePose did not create: a new armature instead
            said.append(f"not reused: {why}; a new armature was created")
        else:
            reuse = options.reuse
    try:
        if reuse is not None:
            obj = reuse
            armature.set_rest(obj, est.offsets_m, armature.ROLE_ESTIMATE)
            said.append(keep_previous_action(obj))
        else:
            obj = armature.create(name, est.offsets_m, armature.ROLE_ESTIMATE, context.collection)
            created.append(obj)
        ref = None
        if est.reference_quats is not None:
            ref_offsets = est.reference_offsets_m if est.reference_offsets_m is not None else est.offsets_m
            ref = obj.sparsepose.reference if reuse is not None else None
            if armature.is_sparsepose_armature(ref):
                armature.set_rest(ref, ref_offsets, armature.ROLE_REFERENCE)
                said.append(keep_previous_action(ref))
            else:
                ref = armature.create(obj.name + "_reference", ref_offsets, armature.ROLE_REFERENCE,
                                      context.collection)
                created.append(ref)
            ref.sparsepose.role = armature.ROLE_REFERENCE
            ref.sparsepose.estimate = obj
        step(0.8)
        said.append(apply_frame_rate(scene, options.fps_mode, est.fps, est.n_frames))
        fps = scene_fps(scene)
        s = obj.sparsepose
        with state.suspend_updates():
            s.role = armature.ROLE_ESTIMATE
            s.key = state.new_key()
            s.reference = ref
            # Blender strings are UTF-8: a file name that is not shows with U+FFFD (re-reading it then fails)
            s.source_path = readable(str(source))
            s.asf_path = readable(options.asf_path)
            s.mapping_path = readable(options.mapping_path)
            s.units = options.units
            s.reference_path = readable(options.reference_path)
            s.use_take_reference = options.use_take_reference
            s.model_path = options.model_path
            s.skeleton_mapping = skeleton_mapping_text(est.take.meta)
            s.height_m = options.height_m or 0.0
            s.frame_start = int(options.frame_start)
            s.curve_storage = options.curves
            s.scene_fps = fps
            s.has_confidence = est.network.has_variance
            s.smoothing_mode = est.mode
            s.smoothing_strength = est.strength
            s.root_mode = est.root_mode
        state.put(obj, est)
        frames = bake_estimate(obj, est, frame_start=options.frame_start, fps=fps, new_action=True,
                               progress=lambda f: step(0.8 + 0.2 * f))
        said.append(apply_frame_range(scene, int(frames[0]), int(frames[-1]), options.frame_range))
        if bake.use_samples(options.curves, len(frames)):
            said.append(bake.SAMPLES_NOTE)
        for o in context.view_layer.objects:
            if o.select_get():
                o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
    except Exception:
        _remove(created)
        raise
    mean, _ = knee_summary(est.knee_error, est.metrics)
    return ImportResult(obj, ref, est, len(frames), len(frames) / fps, fps, mean, created,
                        [n for n in said if n])


def import_file(context, path: str | Path, options: ImportOptions | None = None, progress=None) -> ImportResult:
    """Read, estimate and build in one call (batch conversion, scripts)."""
    options = options or ImportOptions()
    est = estimate_for(path, options, progress)
    return build(context, est, options, str(path), progress)


def options_from_object(obj: bpy.types.Object) -> ImportOptions:
    """The options an estimated armature was imported with (to re-read its take after a reload)."""
    s = obj.sparsepose
    return ImportOptions(
        mode=s.smoothing_mode, strength=s.smoothing_strength, root=s.root_mode, frame_start=s.frame_start,
        curves=s.curve_storage,
        height_m=s.height_m or None, asf_path=s.asf_path, reference_path=s.reference_path,
        mapping_path=s.mapping_path, units=s.units,
        use_take_reference=s.use_take_reference, model_path=s.model_path,
    )
