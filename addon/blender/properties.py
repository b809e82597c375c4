"""Per-object SparsePose settings (``Object.sparsepose``) and the window-manager overlay toggle.

Changing ``smoothing_mode`` or ``smoothing_strength`` on an estimated armature re-runs the
filter on the stored network output and re-bakes (:mod:`.cleanup`). Stored in the .blend:
the source file and import options, so re-smoothing after a reload can re-read the take.
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import bake, debounce, modes, overlay, state


def _smoothing_items(self, context):
    return modes.items(self.has_confidence)


def resmooth_now(obj) -> None:
    """Re-filter and re-bake ``obj`` with its current settings; the outcome goes to its status line."""
    from ..core.take import TakeError
    from . import cleanup

    s = obj.sparsepose
    try:
        est, seconds = cleanup.resmooth_object(obj, bpy.context)
    except TakeError as exc:  # e.g. the source file moved since the .blend was saved
        s.status = f"Cannot re-read the take: {exc}"
        print("SparsePose:", s.status)
        return
    s.status = f"Re-smoothed ({est.mode}, {est.strength:.2f}) in {seconds * 1000:.0f} ms"


def _on_smoothing_changed(self, context) -> None:
    """Smoothing, Strength or Root changed: re-smooth once the user stops changing them (:mod:`.debounce`)."""
    if state.updates_suspended() or self.role != "ESTIMATE":
        return
    if debounce.request(self.id_data, resmooth_now):
        self.status = "Re-smoothing when the change ends…"


class SparsePoseObjectSettings(bpy.types.PropertyGroup):
    role: EnumProperty(
        name="Role",
        items=(("NONE", "None", "Not a SparsePose armature"),
               ("ESTIMATE", "Estimate", "The armature estimated from the four IMUs"),
               ("REFERENCE", "Reference", "The take's full-body reference (ghost)")),
        default="NONE",
    )
    key: StringProperty(name="Key", description="Identifies the in-memory network output of this take")
    reference: PointerProperty(name="Reference", type=bpy.types.Object,
                               description="The ghosted reference armature of this estimate")
    estimate: PointerProperty(name="Estimate", type=bpy.types.Object,
                              description="The estimated armature this reference belongs to")
    source_path: StringProperty(name="Source", subtype="FILE_PATH", description="The imported take")
    asf_path: StringProperty(name="Skeleton", subtype="FILE_PATH", description="ASF skeleton of an AMC take")
    mapping_path: StringProperty(name="Joint Mapping", subtype="FILE_PATH",
                                 description="JSON/TOML joint mapping the take was read with")
    units: StringProperty(name="Units", description="Source length units the take was read with (empty: guessed)")
    reference_path: StringProperty(name="Reference File", subtype="FILE_PATH")
    use_take_reference: BoolProperty(name="Take's Own Reference", default=True)
    model_path: StringProperty(name="Model", subtype="FILE_PATH")
    skeleton_mapping: StringProperty(name="Skeleton Mapping",
                                     description="How the source skeleton's joints were mapped to the 23 segments")
    height_m: FloatProperty(name="Body Height", default=0.0, unit="LENGTH",
                            description="Body height used (0: the take's own segment lengths)")
    frame_start: IntProperty(name="Start Frame", default=1)
    curve_storage: EnumProperty(name="Curves", items=bake.STORE_ITEMS, default=bake.STORE_AUTO,
                                description="How the pose curves are stored (re-smoothing keeps it)")
    scene_fps: FloatProperty(name="Baked At", default=60.0, description="Frame rate the curves were baked at")
    has_confidence: BoolProperty(name="Model Has Confidence", default=False)
    status: StringProperty(name="Status", description="What the last re-smoothing did")
    smoothing_mode: EnumProperty(name="Smoothing", items=_smoothing_items, update=_on_smoothing_changed,
                                 default=modes.default_number("rts"),
                                 description="Filter applied to the network output")
    smoothing_strength: FloatProperty(
        name="Strength", min=0.0, max=1.0, default=0.5, subtype="FACTOR", update=_on_smoothing_changed,
        description="Smoothing strength (0 = follow the network, 1 = smoothest)",
    )
    root_mode: EnumProperty(name="Root", items=modes.ROOT_ITEMS, default="contacts", update=_on_smoothing_changed,
                            description="Where the root travel and height come from (re-solved on change)")


CLASSES = (SparsePoseObjectSettings,)


def _is_character_rig(self, obj) -> bool:
    return obj.type == "ARMATURE" and obj.sparsepose.role == "NONE"


def register_props() -> None:
    bpy.types.Object.sparsepose = PointerProperty(type=SparsePoseObjectSettings)
    bpy.types.Scene.sparsepose_rig = PointerProperty(
        name="Rig", type=bpy.types.Object, poll=_is_character_rig,
        description="The character rig Apply to Rig animates (any armature SparsePose did not create)",
    )
    bpy.types.Scene.sparsepose_rig_mapping = StringProperty(
        name="Bone Mapping", subtype="FILE_PATH",
        description="JSON/TOML bone mapping (MVN segment = \"bone\", the import's joint-mapping format); "
                    "empty: mapped from the rig's bone names and hierarchy",
    )
    bpy.types.WindowManager.sparsepose_overlay = BoolProperty(
        name="Knee Error Overlay", default=False, update=overlay.on_toggle,
        description="Show the knee-error readout, plot and knee lines in the 3D viewport",
    )


def unregister_props() -> None:
    debounce.cancel()
    for owner, name in ((bpy.types.WindowManager, "sparsepose_overlay"), (bpy.types.Scene, "sparsepose_rig"),
                        (bpy.types.Scene, "sparsepose_rig_mapping"), (bpy.types.Object, "sparsepose")):
        if hasattr(owner, name):
            delattr(owner, name)
