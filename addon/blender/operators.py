"""Operators: import a take (File > Import, drag-and-drop, panel button) and re-smooth.

``SPARSEPOSE_OT_import_take`` has undo, reports what it did, shows progress, and on bad input
reports the core's ``TakeError`` and cancels before anything in the scene changed.
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..core.take import TakeError
from . import apply_rig, armature, bake, cleanup, importer, modes, preferences

FILTER_GLOB = "*.csv;*.mvnx;*.bvh;*.amc"
EXTENSIONS = ".csv;.mvnx;.bvh;.amc"


def _default_model_items(self, context):
    """Smoothing modes the default model can do (the confidence modes need its variance output)."""
    try:
        has_var = importer.load_model(preferences.get(context).model_path or None).has_variance
    except Exception:  # no model yet: offer the plain modes
        has_var = False
    return modes.items(has_var)


class SPARSEPOSE_OT_import_take(bpy.types.Operator, ImportHelper):
    """Import a take (four-sensor CSV, MVNX, BVH or ASF/AMC) as a SparsePose armature"""

    bl_idname = "sparsepose.import_take"
    bl_label = "Import SparsePose Take"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".csv"
    filter_glob: StringProperty(default=FILTER_GLOB, options={"HIDDEN"})

    smoothing_mode: EnumProperty(name="Smoothing", items=_default_model_items, default=modes.default_number("rts"),
                                 description="Filter applied to the network output")
    use_tuned_strength: BoolProperty(name="Tuned Strength", default=True,
                                     description="Use the strength the model was tuned with for this mode")
    smoothing_strength: FloatProperty(name="Strength", min=0.0, max=1.0, default=0.5, subtype="FACTOR")
    root_mode: EnumProperty(name="Root", items=modes.ROOT_ITEMS, default="contacts",
                            description="Where the body's root travel and height come from")
    fps_mode: EnumProperty(
        name="Frame Rate",
        items=((importer.FPS_SCENE, "Set Scene to Estimate's Rate",
                "Keep every sample: when the scene's frame rate differs, set it to the estimate's (the model's "
                "rate, 60 Hz for the shipped model, which the take is resampled to before the network runs)"),
               (importer.FPS_RESAMPLE, "Resample to Scene",
                "Keep the scene's frame rate and resample the estimate onto it (a slower scene drops samples)")),
        default=importer.FPS_SCENE,
        description="What to do when the scene's frame rate differs from the estimate's (the report says which)",
    )
    frame_range: EnumProperty(
        name="Frame Range",
        items=((importer.RANGE_EXTEND, "Extend Scene Range", "Grow the scene's frame range to cover the take, "
                                                               "never shorten it"),
               (importer.RANGE_SET, "Set to Take", "Set the scene's frame range to the take's frames")),
        default=importer.RANGE_EXTEND,
    )
    frame_start: IntProperty(name="Start Frame", default=1)
    curve_storage: EnumProperty(name="Curves", items=bake.STORE_ITEMS, default=bake.STORE_AUTO,
                                description="How the pose curves are stored: keyframes, or F-curve samples (12 bytes "
                                            "a frame instead of ~70: an hour-long take fits in memory)")
    body: EnumProperty(
        name="Body",
        items=(("TAKE", "Take's Segments", "The take's own segment lengths (default body when it has none)"),
               ("HEIGHT", "Body Height", "Default proportions scaled to a body height")),
        default="TAKE",
    )
    height_m: FloatProperty(name="Height", min=0.5, max=2.5, default=1.75, unit="LENGTH")
    use_take_reference: BoolProperty(
        name="Take's Own Reference", default=True,
        description="Use the take's full-body data (BVH, ASF/AMC, MVNX) as reference: ghost armature and knee error",
    )
    reference_path: StringProperty(
        name="Reference File", subtype="FILE_PATH",
        description="Full-body reference for a sensor recording (BVH, ASF/AMC, MVNX); optional",
    )
    asf_path: StringProperty(name="Skeleton (.asf)", subtype="FILE_PATH",
                             description="ASF skeleton of an AMC take (default: the .asf beside it)")
    mapping_path: StringProperty(
        name="Joint Mapping", subtype="FILE_PATH",
        description="JSON/TOML file: MVN segment = BVH joint, for rigs that are neither known nor recognised by "
                    "their joint names (optional)",
    )
    units: StringProperty(
        name="Units", description="Source length units for BVH/AMC: m, cm, mm, in, cmu or metres per unit "
                                  "(empty: from the rig, else guessed from the leg length)",
    )
    target: EnumProperty(
        name="Armature",
        items=(("NEW", "New Armature", "Create a new armature"),
               ("REUSE", "Reuse Selected", "Re-bake onto the selected armature if SparsePose created it (its "
                                           "previous action is kept with a fake user); any other rig is never "
                                           "changed: a new armature is created and the report says why")),
        default="NEW",
    )

    def draw(self, context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column(heading="Smoothing")
        col.prop(self, "smoothing_mode", text="Mode")
        col.prop(self, "use_tuned_strength")
        sub = col.row()
        sub.enabled = not self.use_tuned_strength
        sub.prop(self, "smoothing_strength")
        layout.prop(self, "root_mode")
        col = layout.column(heading="Time")
        col.prop(self, "fps_mode")
        col.prop(self, "frame_range")
        col.prop(self, "frame_start")
        col.prop(self, "curve_storage")
        col = layout.column(heading="Body")
        col.prop(self, "body", text="Lengths")
        if self.body == "HEIGHT":
            col.prop(self, "height_m")
        col = layout.column(heading="Reference")
        col.prop(self, "use_take_reference")
        col.prop(self, "reference_path")
        col.prop(self, "asf_path")
        col = layout.column(heading="Skeleton")
        col.prop(self, "mapping_path")
        col.prop(self, "units")
        layout.prop(self, "target")

    def invoke(self, context, event):
        prefs = preferences.get(context)
        if not self.properties.is_property_set("smoothing_mode"):
            try:
                self.smoothing_mode = modes.usable(prefs.smoothing_mode, "rts_conf" in
                                                   [i[0] for i in _default_model_items(self, context)])
            except TypeError:
                pass
        if not self.properties.is_property_set("use_tuned_strength"):
            self.use_tuned_strength = prefs.use_tuned_strength
        if not self.properties.is_property_set("smoothing_strength"):
            self.smoothing_strength = prefs.smoothing_strength
        if not self.properties.is_property_set("frame_start"):
            self.frame_start = context.scene.frame_start
        if self.filepath and hasattr(self, "invoke_popup"):  # dropped file (4.2+): options popup
            return self.invoke_popup(context)
        return ImportHelper.invoke(self, context, event)

    def import_options(self, context) -> importer.ImportOptions:
        reuse = context.active_object if self.target == "REUSE" else None
        if reuse is not None and reuse.sparsepose.role == armature.ROLE_REFERENCE:
            reuse = reuse.sparsepose.estimate
        return importer.ImportOptions(
            mode=self.smoothing_mode, strength=None if self.use_tuned_strength else self.smoothing_strength,
            root=self.root_mode, fps_mode=self.fps_mode, frame_range=self.frame_range, frame_start=self.frame_start,
            curves=self.curve_storage,
            height_m=self.height_m if self.body == "HEIGHT" else None,
            asf_path=self.asf_path, reference_path=self.reference_path,
            mapping_path=self.mapping_path, units=self.units,
            use_take_reference=self.use_take_reference, model_path=preferences.get(context).model_path,
            reuse=reuse,
        )

    def execute(self, context):
        if not self.filepath:
            self.report({"ERROR"}, "No file given")
            return {"CANCELLED"}
        opts = self.import_options(context)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        progress = lambda f: wm.progress_update(int(100 * f))  # noqa: E731
        try:
            est = importer.estimate_for(self.filepath, opts, progress)
            if context.active_object is not None and context.active_object.mode != "OBJECT":
                bpy.ops.object.mode_set(mode="OBJECT")
            result = importer.build(context, est, opts, self.filepath, progress)
        except TakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        if self.target == "REUSE" and opts.reuse is None:
            result.scene_notes.insert(0, "not reused: no active object; a new armature was created")
        self.report({"INFO"}, result.summary())
        return {"FINISHED"}


class SPARSEPOSE_OT_resmooth(bpy.types.Operator):
    """Re-run the smoothing on the stored network output and re-bake the active SparsePose armature"""

    bl_idname = "sparsepose.resmooth"
    bl_label = "Re-smooth"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and obj.sparsepose.role == armature.ROLE_ESTIMATE

    def execute(self, context):
        obj = context.active_object
        try:
            est, seconds = cleanup.resmooth_object(obj, context)
        except TakeError as exc:
            self.report({"ERROR"}, f"Cannot re-read the take: {exc}")
            return {"CANCELLED"}
        err = "" if est.knee_error is None else f", mean knee error {obj['knee_error_mean'] * 100:.1f} cm"
        self.report({"INFO"}, f"Re-smoothed {obj.name} ({est.mode}, {est.strength:.2f}) in {seconds * 1000:.0f} ms{err}")
        return {"FINISHED"}


def menu_import(self, context) -> None:
    self.layout.operator(SPARSEPOSE_OT_import_take.bl_idname, text="SparsePose Take (.csv, .mvnx, .bvh, .amc)")


CLASSES = (SPARSEPOSE_OT_import_take, SPARSEPOSE_OT_resmooth) + apply_rig.CLASSES
