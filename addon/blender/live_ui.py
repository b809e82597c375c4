"""Live mode in Blender: serial ports, Connect / Disconnect, Calibrate, Record / Stop, and the newest pose.

Everything threaded is in ``addon.live`` (:class:`~..live.session.LiveSession`); this module only
runs on Blender's main thread. A persistent ``bpy.app.timers`` callback (:func:`tick`) calls
``session.drain()`` and writes the newest pose to the live armature's pose bones in one
``foreach_set``, and to the chosen character rig (*Character Rig*) with Apply to Rig's mapping and maths
(:class:`.apply_rig.LiveRig`: planned once on Connect or when the rig changes, then per frame the basis
product and a ``foreach_set`` per rotation property; given back as it was on Disconnect). Stop turns the recording into a Take (resampled to the scene's frame rate from
device time), runs the pipeline (RTS by default) and bakes it as a new armature through
``importer.build`` → ``importer.bake_estimate`` → ``bake``, the one bake path; with a Character Rig set, the
rig is given back and the take applied to it as Apply to Rig does (:func:`apply_take_to_rig`); *Drive Rig*
drives it live again.

``register()`` / ``unregister()`` add / remove :data:`CLASSES`, ``Scene.sparsepose_live`` and the timer.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from ..core import body
from ..core.take import TakeError
from . import armature, modes, preferences, state

LIVE_NAME = "SparsePose_Live"
TIMER_S = 1.0 / 60.0
REDRAW_S = 0.25
SEGMENT_ITEMS = [(s, s, f"This port's MTi is on the {s}") for s in body.SENSORS] + [
    ("NONE", "(unused)", "Do not open this port")]
PROTOCOL_ITEMS = (
    ("xbus", "Xsens Xbus", "One Xsens MTi per port (MTData2 with Quaternion); give each port its segment"),
    ("line", "SparsePose line", "One port carrying every sensor (docs/line_protocol.md: ESP32 + BNO08x)"),
)

#: The running session and what the timer writes to (module state: a session is not a Blender datum);
#: ``rig``: the character rig driven beside the live armature (:class:`.apply_rig.LiveRig`), or None.
#: ``plain``: the live armature's per-frame constants (:func:`plain_pose`); ``knee``: the newest predicted knee
#: error ``[2]`` (m) or None (:func:`knee_row`).
_state: dict = {"session": None, "target": "", "journal": None, "note": "", "rig": None, "plain": None,
                "knee": None}


# ----------------------------------------------------------------------------- properties

class SPARSEPOSE_PG_live_port(bpy.types.PropertyGroup):
    device: StringProperty(name="Port", description="Device path (e.g. /dev/ttyUSB0, COM3; loop:// for tests)")
    segment: EnumProperty(name="Segment", items=SEGMENT_ITEMS, default="NONE")
    description: StringProperty(name="Description")


def _is_rig(self, obj) -> bool:
    return armature.is_sparsepose_armature(obj)


def _is_character(self, obj) -> bool:
    return obj.type == "ARMATURE" and not armature.is_sparsepose_armature(obj)


def _on_rig_changed(self, context) -> None:
    """A new character rig while connected: the old one given back, the new one planned once."""
    if _state["session"] is not None:
        start_rig(context)


class SPARSEPOSE_PG_live(bpy.types.PropertyGroup):
    ports: CollectionProperty(type=SPARSEPOSE_PG_live_port)
    port_index: IntProperty(default=0)
    protocol: EnumProperty(name="Protocol", items=PROTOCOL_ITEMS, default="xbus")
    baud: IntProperty(name="Baud rate", min=9600, max=4_000_000, default=921600)
    rate_hz: IntProperty(name="Rate", min=1, max=1000, default=100, description="Sensor sample rate (Hz)")
    pose: EnumProperty(name="Pose", items=(("npose", "N-pose", "Arms down by the sides"),
                                           ("tpose", "T-pose", "Arms straight out sideways")), default="npose")
    calibrate_seconds: FloatProperty(name="Hold", min=0.5, max=10.0, default=2.0, unit="TIME_ABSOLUTE")
    live_smoothing: EnumProperty(name="Live Smoothing", items=modes.ITEMS_LIVE, default="kalman")
    live_root: EnumProperty(name="Live Root", items=modes.LIVE_ROOT_ITEMS, default="contacts",
                            description="Root travel from the planted feet, or in place (applied on Connect)")
    take_smoothing: EnumProperty(name="Take Smoothing", items=modes.ITEMS_TAKE, default="rts")
    take_folder: StringProperty(name="Takes", subtype="DIR_PATH", default="//sparsepose_takes",
                                description="Where recordings are journaled (CSV + calibration JSON)")
    target: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_rig,
                            description="Armature driven live (empty: a SparsePose_Live armature is created)")
    rig: PointerProperty(name="Character Rig", type=bpy.types.Object, poll=_is_character, update=_on_rig_changed,
                         description="A character rig driven live too, with Apply to Rig's bone mapping (empty: none); "
                                     "its action, switches and pose are given back on Disconnect")
    show_details: BoolProperty(name="Details", default=False)


# ----------------------------------------------------------------------------- pose writing

def session():
    """The running LiveSession, or None."""
    return _state["session"]


@dataclass
class _PlainPose:
    """The live armature's per-frame constants, from its rest pose read once (:func:`plain_pose`).

    ``kernel`` gives the 23 bases in one op (``B_i = R_i⁻¹ · G_p⁻¹ · G_i · R_i``, as :func:`.bake.to_basis`);
    ``write`` the bulk ``rotation_quaternion`` write; ``pelvis`` the Pelvis pose bone's name with its location
    ``loc @ root + off``; ``rest`` the ``matrix_local`` values they came from (a changed rest pose is re-read).
    """

    key: tuple
    rest: np.ndarray
    kernel: object
    write: object
    x: np.ndarray
    loc: np.ndarray
    off: np.ndarray
    pelvis: str = "Pelvis"


def _matrix_local(obj: bpy.types.Object, out: np.ndarray | None = None) -> np.ndarray:
    bones = obj.data.bones
    out = np.empty(len(bones) * 16, dtype=np.float32) if out is None or out.size != len(bones) * 16 else out
    bones.foreach_get("matrix_local", out)
    return out


def plain_pose(obj: bpy.types.Object) -> _PlainPose:
    """``obj``'s :class:`_PlainPose`: the one kept in the module state while ``obj`` and its rest pose are the
    same (one bulk read of the 23 ``matrix_local`` per frame checks it), else built afresh."""
    from ..core import rig_map
    from ..core import rotations as rot
    from . import apply_rig

    key = (obj.as_pointer(), obj.data.as_pointer(), len(obj.pose.bones))
    cached = _state.get("plain")
    if cached is not None and cached.key == key and np.array_equal(_matrix_local(obj, _state["plain_buf"]),
                                                                     cached.rest):
        return cached
    rest, heads = armature.rest_pose(obj)
    parents = np.array(body.PARENTS)
    kernel = rig_map.QuatKernel.build(rot.conjugate(rest), np.where(parents >= 0, parents, body.N_SEGMENTS),
                                      np.arange(body.N_SEGMENTS), rest)
    write = apply_rig.pose_writes(obj, list(armature.BONE_NAMES), [("rotation_quaternion", 4, np.arange(body.N_SEGMENTS))])
    loc = rot.to_matrix(rot.conjugate(rest[0]))
    built = _PlainPose(key, _matrix_local(obj), kernel, write, rot.identity((body.N_SEGMENTS + 1,)), loc,
                       -loc @ heads[0], armature.BONE_NAMES[0])
    _state.update(plain=built, plain_buf=built.rest.copy())
    return built


def apply_pose(obj: bpy.types.Object, quats: np.ndarray, root_m: np.ndarray | None = None,
               contacts: np.ndarray | None = None) -> None:
    """Write global segment orientations ``quats [23, 4]`` (core frame) to ``obj``'s pose bones, in bulk;
    ``root_m [3]`` to the Pelvis bone's location and ``contacts [2]`` to ``contact_left/right``.

    The constants come from :func:`plain_pose` (kept between frames); a frame is one kernel op, one
    ``foreach_set`` and the Pelvis location (an RNA write, which tags the pose; ``update_tag`` without a root).
    """
    from . import apply_rig

    p = plain_pose(obj)
    p.x[:body.N_SEGMENTS] = quats
    bones = obj.pose.bones
    apply_rig.write_rotations(bones, p.write, [p.kernel(p.x)])
    if contacts is not None:
        obj[state.PROP_CONTACT_LEFT], obj[state.PROP_CONTACT_RIGHT] = float(contacts[0]), float(contacts[1])
    if root_m is not None:
        bones[p.pelvis].location = p.loc @ root_m + p.off
    else:
        obj.update_tag(refresh={"DATA"})


def tick():
    """Timer callback: the newest result onto the live armature. Returns the next interval (None: stop)."""
    s = _state["session"]
    if s is None:
        return None
    try:
        r = s.drain()
        if r is not None:
            _state["knee"] = r.knee_predicted
        obj = bpy.data.objects.get(_state["target"])
        if r is not None and obj is not None and armature.is_sparsepose_armature(obj):
            apply_pose(obj, r.quats, r.root_m, r.contacts)
        if r is not None and _state["rig"] is not None:
            try:
                _state["rig"].write(r.quats, r.root_m)
            except ReferenceError:  # the rig was deleted: stop driving it
                _state.update(rig=None, note="the live character rig was deleted")
        _redraw_panels()
    except Exception as exc:  # noqa: BLE001 - a timer that raises is dropped by Blender for good
        _state["note"] = f"live update failed: {type(exc).__name__}: {exc}"
    return TIMER_S


def _redraw_panels() -> None:
    """Tag the sidebars for a redraw (status rows), at most every :data:`REDRAW_S`."""
    now = time.monotonic()
    if now - _state.get("redrawn", 0.0) < REDRAW_S:
        return
    _state["redrawn"] = now
    wm = getattr(bpy.context, "window_manager", None)
    for win in getattr(wm, "windows", []):
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()


def _start_timer() -> None:
    if not bpy.app.timers.is_registered(tick):
        bpy.app.timers.register(tick, first_interval=TIMER_S, persistent=True)


def _stop_timer() -> None:
    if bpy.app.timers.is_registered(tick):
        bpy.app.timers.unregister(tick)


# ----------------------------------------------------------------------------- helpers

def detected_ports() -> list[tuple[str, str]]:
    """``(device, description)`` of the serial ports pyserial sees (empty when pyserial is missing)."""
    try:
        from serial.tools import list_ports
    except ImportError:
        return []
    return [(p.device, p.description or "") for p in sorted(list_ports.comports(), key=lambda p: p.device)]


def port_configs(settings) -> list:
    """The ``PortConfig`` list for the current settings (ValueError with a message when unusable)."""
    from ..live.worker import PortConfig

    used = [p for p in settings.ports if p.device.strip()]
    if settings.protocol == "line":
        chosen = [p for p in used if p.segment != "NONE"] or used
        if not chosen:
            raise ValueError("add the line-protocol port (one port carries every sensor)")
        return [PortConfig(chosen[0].device.strip(), None, "line", settings.baud, float(settings.rate_hz))]
    chosen = [p for p in used if p.segment != "NONE"]
    if not chosen:
        raise ValueError("give at least one port a segment (Pelvis, LeftLowerLeg, ...)")
    return [PortConfig(p.device.strip(), p.segment, "xbus", settings.baud, float(settings.rate_hz)) for p in chosen]


def live_target(context) -> bpy.types.Object:
    """The armature to drive: the chosen one, else ``SparsePose_Live`` (created in the T-pose when missing)."""
    s = context.scene.sparsepose_live
    if armature.is_sparsepose_armature(s.target):
        return s.target
    obj = bpy.data.objects.get(LIVE_NAME)
    if not armature.is_sparsepose_armature(obj):
        obj = armature.create(LIVE_NAME, body.default_offsets(), armature.ROLE_ESTIMATE, context.collection)
    s.target = obj
    return obj


def start_rig(context) -> None:
    """Drive the settings' character rig from now on (the plan computed once here); the previous one given back.

    A rig that cannot be mapped is said in the panel's note; the live armature keeps running.
    """
    from . import apply_rig

    stop_rig()
    rig = context.scene.sparsepose_live.rig
    if rig is None:
        return
    try:
        _state["rig"] = apply_rig.LiveRig(rig, body.default_offsets(), apply_rig.mapping_for(context.scene, rig))
    except TakeError as exc:
        _state["note"] = f"cannot drive {rig.name}: {exc}"


def stop_rig() -> None:
    """Give the live character rig back as it was (its action, switches and pose)."""
    live, _state["rig"] = _state["rig"], None
    if live is not None:
        try:
            live.stop()
        except ReferenceError:  # the rig was deleted meanwhile
            pass


def apply_take_to_rig(context, source: bpy.types.Object) -> tuple[str, str] | None:
    """Put the baked take ``source`` on the live settings' Character Rig with Apply to Rig's code (offline path).

    Live driving of the rig is given back first (:func:`stop_rig`: its action, switches and pose as they were)
    so :func:`.apply_rig.apply` keeps that action (fake user) and the rig shows the new one. Driving does not
    resume by itself: its live pose would hide the take (*Drive Rig* resumes it). Returns ``(report level,
    text)``, None without a rig. A rig that cannot take it is said, never raised: the take is already baked
    on the SparsePose armature and journaled.
    """
    from . import apply_rig

    rig = context.scene.sparsepose_live.rig
    if rig is None:
        return None
    stop_rig()
    name = rig.name
    try:
        res = apply_rig.apply(context, source, rig, mapping=apply_rig.mapping_for(context.scene, rig))
    except Exception as exc:  # noqa: BLE001 - TakeError (a rig it cannot map) or worse: said, the take stays baked
        why = str(exc) if isinstance(exc, TakeError) else f"{type(exc).__name__}: {exc}"
        _state["note"] = f"{name} was not animated: {why}"
        return "WARNING", f"the take is baked on {source.name}, but {name} was not animated: {why}"
    act = res.action.name
    _state["note"] = f"recording applied to {name} as {act}; press Drive Rig to drive it live again"
    said = "".join(f"; {n}" for n in res.notes)
    return "INFO", (f"recording applied to {name} as action {act!r} ({len(res.mapping.bones)} bones, {res.frames} "
                    f"frames{said}); live driving of {name} stopped to show it: press Drive Rig (SparsePose Live) "
                    "to drive it live again")


def _model(context):
    from . import importer

    return importer.load_model(preferences.get(context).model_path or None)


def connect(context, opener=None):
    """Start a LiveSession for the scene's settings and the timer (returns the session)."""
    from ..live.estimator import SensorOnlyEstimator, make_estimator
    from ..live.session import LiveSession

    settings = context.scene.sparsepose_live
    cfg = port_configs(settings)
    try:
        est, note = make_estimator(_model(context), settings.live_smoothing)
    except Exception as exc:  # noqa: BLE001 - no model file: show the sensors, say why
        est, note = SensorOnlyEstimator(), f"no network model ({exc}): showing the sensor segments only"
    sess = LiveSession(cfg, estimator=est, opener=opener, root=settings.live_root)
    sess.start()
    obj = live_target(context)
    _state.update(session=sess, target=obj.name, journal=None, note=note)
    start_rig(context)
    _start_timer()
    return sess


def disconnect() -> None:
    """Stop the session's threads and the timer (a running recording's journal stays on disk)."""
    sess = _state["session"]
    _state.update(session=None, knee=None)
    _stop_timer()
    stop_rig()
    if sess is not None:
        if sess.recording:
            sess.stop_recording()
        sess.stop()


def take_folder(context) -> Path:
    """The journal folder: the setting (``//`` = beside the .blend); ``~/sparsepose_takes`` for an unsaved file."""
    text = context.scene.sparsepose_live.take_folder or "//sparsepose_takes"
    if text.startswith("//") and not bpy.data.filepath:
        return Path.home() / (text[2:] or "sparsepose_takes")
    return Path(bpy.path.abspath(text))


def start_recording(context) -> Path:
    """Journal to the next free ``take_NNN.csv`` in the settings' folder."""
    from ..live.recording import next_take_path

    folder = take_folder(context)
    folder.mkdir(parents=True, exist_ok=True)
    path = next_take_path(folder)
    _state["session"].start_recording(path)
    _state["journal"] = path
    return path


def stop_recording(context):
    """End the recording: ``(take, journal path)``, the take resampled to the scene's frame rate."""
    from . import importer

    take = _state["session"].stop_recording(importer.scene_fps(context.scene), name=_journal_stem())
    return take, _state["journal"]


def _journal_stem() -> str:
    j = _state["journal"]
    return Path(j).stem if j else "live"


def bake_take(context, take, journal: Path | None, mode: str = "rts"):
    """Estimate ``take`` (the pipeline, smoothing ``mode``) and bake it as a new armature; returns the build result."""
    from ..core import pipeline
    from . import importer

    model = _model(context)
    mode = modes.usable(mode, model.has_variance)
    est = pipeline.estimate(take, model, mode, None)
    opts = importer.ImportOptions(mode=mode, name=take.name)
    return importer.build(context, est, opts, source=str(journal or ""))


# ----------------------------------------------------------------------------- operators

class SPARSEPOSE_OT_live_refresh_ports(bpy.types.Operator):
    """List the serial ports of this computer (keeps the segments already chosen)"""

    bl_idname = "sparsepose.live_refresh_ports"
    bl_label = "Refresh Ports"

    def execute(self, context):
        s = context.scene.sparsepose_live
        known = {p.device: p.segment for p in s.ports}
        found = detected_ports()
        manual = [(p.device, p.segment, p.description) for p in s.ports if p.device not in dict(found)]
        default = preferences.get(context).serial_port
        if default and default not in dict(found) and default not in [m[0] for m in manual]:
            manual.append((default, "NONE", "from the preferences"))
        s.ports.clear()
        free = [seg for seg in body.SENSORS if seg not in known.values()]
        for dev, desc in found:
            item = s.ports.add()
            item.device, item.description = dev, desc
            item.segment = known.get(dev) or (free.pop(0) if free and s.protocol == "xbus" else "NONE")
        for dev, seg, desc in manual:
            item = s.ports.add()
            item.device, item.segment, item.description = dev, seg, desc
        self.report({"INFO"}, f"{len(found)} serial port(s) found")
        return {"FINISHED"}


class SPARSEPOSE_OT_live_add_port(bpy.types.Operator):
    """Add a port by hand (a device path such as /dev/pts/3 from the simulator, or COM3)"""

    bl_idname = "sparsepose.live_add_port"
    bl_label = "Add Port"

    device: StringProperty(name="Port")
    segment: EnumProperty(name="Segment", items=SEGMENT_ITEMS, default="NONE")

    def execute(self, context):
        from ..live.worker import check_port

        try:
            device = check_port(self.device) if self.device.strip() else ""
        except ValueError as exc:  # a URL: spy://, socket://, rfc2217:// are not serial ports
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        item = context.scene.sparsepose_live.ports.add()
        item.device, item.segment = device, self.segment
        return {"FINISHED"}


class SPARSEPOSE_OT_live_remove_port(bpy.types.Operator):
    """Remove the selected port from the list"""

    bl_idname = "sparsepose.live_remove_port"
    bl_label = "Remove Port"

    def execute(self, context):
        s = context.scene.sparsepose_live
        if 0 <= s.port_index < len(s.ports):
            s.ports.remove(s.port_index)
            s.port_index = max(0, s.port_index - 1)
        return {"FINISHED"}


class SPARSEPOSE_OT_live_connect(bpy.types.Operator):
    """Open the ports and show the sensors live on the armature"""

    bl_idname = "sparsepose.live_connect"
    bl_label = "Connect"

    @classmethod
    def poll(cls, context):
        return _state["session"] is None

    def execute(self, context):
        try:
            sess = connect(context)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        failed = sess.wait_open(1.0)
        for st in sess.status().ports:
            if st.baud_warning:
                self.report({"WARNING"}, f"{st.port}: {st.baud_warning}")
        if failed:
            self.report({"WARNING"}, f"cannot open {', '.join(failed)} yet (retrying every second)")
        else:
            self.report({"INFO"}, f"connected: {len(sess.ports)} port(s)")
        return {"FINISHED"}


class SPARSEPOSE_OT_live_disconnect(bpy.types.Operator):
    """Close the ports (a recording in progress keeps its journal on disk)"""

    bl_idname = "sparsepose.live_disconnect"
    bl_label = "Disconnect"

    @classmethod
    def poll(cls, context):
        return _state["session"] is not None

    def execute(self, context):
        was_recording = _state["session"].recording
        disconnect()
        if was_recording and _state["journal"]:
            self.report({"WARNING"}, f"recording ended unbaked; its journal is {_state['journal']}")
        return {"FINISHED"}


class SPARSEPOSE_OT_live_calibrate(bpy.types.Operator):
    """Hold the chosen pose still: sensor-to-segment offsets and the heading (the body faces −Y)"""

    bl_idname = "sparsepose.live_calibrate"
    bl_label = "Calibrate"

    @classmethod
    def poll(cls, context):
        s = _state["session"]
        return s is not None and not s.calibrating

    def execute(self, context):
        st = context.scene.sparsepose_live
        _state["session"].calibrate(st.pose, st.calibrate_seconds)
        self.report({"INFO"}, f"hold the {st.pose.replace('pose', '-pose').upper()} for {st.calibrate_seconds:g} s")
        return {"FINISHED"}


class SPARSEPOSE_OT_live_reset_heading(bpy.types.Operator):
    """Turn the live body so that it faces −Y now"""

    bl_idname = "sparsepose.live_reset_heading"
    bl_label = "Reset Heading"

    @classmethod
    def poll(cls, context):
        return _state["session"] is not None

    def execute(self, context):
        _state["session"].reset_heading()
        return {"FINISHED"}


class SPARSEPOSE_OT_live_record(bpy.types.Operator):
    """Record every frame (journaled to disk as it arrives)"""

    bl_idname = "sparsepose.live_record"
    bl_label = "Record"

    @classmethod
    def poll(cls, context):
        s = _state["session"]
        return s is not None and not s.recording

    def execute(self, context):
        path = start_recording(context)
        self.report({"INFO"}, f"recording → {path}")
        return {"FINISHED"}


class SPARSEPOSE_OT_live_stop(bpy.types.Operator):
    """Stop recording and bake the take (network + smoother) as a new armature"""

    bl_idname = "sparsepose.live_stop"
    bl_label = "Stop"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        s = _state["session"]
        return s is not None and s.recording

    def execute(self, context):
        take, journal = stop_recording(context)
        if take is None or take.n_frames < 2:
            self.report({"WARNING"}, "nothing was recorded")
            return {"CANCELLED"}
        try:
            res = bake_take(context, take, journal, context.scene.sparsepose_live.take_smoothing)
        except Exception as exc:  # noqa: BLE001 - the journal is safe; say where it is
            self.report({"ERROR"}, f"could not bake the take ({exc}); it is saved as {journal}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"{res.summary()} (journal {journal})")
        on_rig = apply_take_to_rig(context, res.obj)
        if on_rig is not None:
            self.report({on_rig[0]}, on_rig[1])
        return {"FINISHED"}


class SPARSEPOSE_OT_live_drive_rig(bpy.types.Operator):
    """Drive the Character Rig live again (its action is detached while driven and given back on Disconnect)"""

    bl_idname = "sparsepose.live_drive_rig"
    bl_label = "Drive Rig"

    @classmethod
    def poll(cls, context):
        return _state["session"] is not None and context.scene.sparsepose_live.rig is not None \
            and _state["rig"] is None

    def execute(self, context):
        start_rig(context)
        rig = context.scene.sparsepose_live.rig
        if _state["rig"] is None:
            self.report({"ERROR"}, _state["note"] or f"cannot drive {rig.name}")
            return {"CANCELLED"}
        _state["note"] = f"driving {rig.name} live (its action is given back on Disconnect)"
        self.report({"INFO"}, _state["note"])
        return {"FINISHED"}


# ----------------------------------------------------------------------------- panel

class SPARSEPOSE_UL_live_ports(bpy.types.UIList):
    bl_idname = "SPARSEPOSE_UL_live_ports"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.prop(item, "device", text="", emboss=False)
        if data.protocol == "xbus":
            row.prop(item, "segment", text="")


class SPARSEPOSE_PT_live(bpy.types.Panel):
    bl_label = "SparsePose Live"
    bl_idname = "SPARSEPOSE_PT_live"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "SparsePose"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context) -> None:
        layout = self.layout
        s = context.scene.sparsepose_live
        sess = _state["session"]
        col = layout.column(align=True)
        col.enabled = sess is None
        col.prop(s, "protocol", text="")
        row = col.row(align=True)
        row.prop(s, "baud")
        row.prop(s, "rate_hz")
        row = layout.row()
        row.enabled = sess is None
        row.template_list(SPARSEPOSE_UL_live_ports.bl_idname, "", s, "ports", s, "port_index", rows=3)
        side = row.column(align=True)
        side.operator(SPARSEPOSE_OT_live_refresh_ports.bl_idname, text="", icon="FILE_REFRESH")
        side.operator(SPARSEPOSE_OT_live_add_port.bl_idname, text="", icon="ADD")
        side.operator(SPARSEPOSE_OT_live_remove_port.bl_idname, text="", icon="REMOVE")
        layout.prop(s, "target")
        layout.prop(s, "rig")
        if sess is not None and s.rig is not None and _state["rig"] is None:
            layout.operator(SPARSEPOSE_OT_live_drive_rig.bl_idname, icon="OUTLINER_OB_ARMATURE")
        row = layout.row(align=True)
        if sess is None:
            row.prop(s, "live_smoothing", text="")
            row.prop(s, "live_root", text="")
            row.operator(SPARSEPOSE_OT_live_connect.bl_idname, icon="PLAY")
            return
        row.operator(SPARSEPOSE_OT_live_disconnect.bl_idname, icon="CANCEL")
        st = sess.status()
        box = layout.box()
        row = box.row(align=True)
        row.prop(s, "pose", text="")
        row.prop(s, "calibrate_seconds")
        row = box.row(align=True)
        row.operator(SPARSEPOSE_OT_live_calibrate.bl_idname, icon="ARMATURE_DATA")
        row.operator(SPARSEPOSE_OT_live_reset_heading.bl_idname, icon="ORIENTATION_GIMBAL")
        box.label(text=st.calibration)
        box = layout.box()
        box.prop(s, "take_folder")
        row = box.row(align=True)
        row.prop(s, "take_smoothing", text="")
        if st.recording:
            row.operator(SPARSEPOSE_OT_live_stop.bl_idname, icon="SNAP_FACE")
            box.label(text=f"● {st.recorded_frames} frames → {Path(st.journal).name}", icon="REC")
        else:
            row.operator(SPARSEPOSE_OT_live_record.bl_idname, icon="REC")
        lat = "–" if st.latency_ms is None else f"{st.latency_ms:.0f} ms"
        layout.label(text=f"{st.frames_per_s:.0f} frames/s, latency {lat}, {st.estimator}")
        knee_row(layout, context.scene, _state.get("knee"), getattr(sess.estimator, "knee_note", None))
        for p in st.ports:
            box = layout.box()
            icon = {"streaming": "CHECKMARK", "disconnected": "ERROR", "no-data": "QUESTION"}.get(p.state, "TIME")
            box.label(text=f"{p.segment or 'all sensors'}: {p.port}", icon=icon)
            box.label(text=f"{p.state} · {p.packets_per_s:.0f} pkt/s · {p.frames_per_s:.0f} fr/s · "
                           f"damaged {p.damaged} · dropped {p.dropped}")
            for text in (p.message, p.last_error if p.state != "streaming" else "", p.baud_warning):
                if text:
                    box.label(text=text[:120])
        for text in (_state["note"], st.note):
            if text:
                layout.label(text=text[:120], icon="INFO")


def knee_row(layout, scene, knee: np.ndarray | None, note: str | None) -> bool:
    """The live panel's predicted knee error row (red above the scene's *Check Above* threshold, the one the
    offline markers use); returns whether it warns. Without a prediction, the reason."""
    from . import markers

    if knee is None:
        if note:
            layout.label(text=f"Predicted knee error: {note}"[:120], icon="INFO")
        return False
    threshold = getattr(scene, "sparsepose_check_threshold", None)  # the calibration file only if unregistered
    threshold = float(markers.default_threshold() if threshold is None else threshold)
    warn = bool(np.max(knee) > threshold)
    row = layout.row()
    row.alert = warn
    row.label(text=f"Predicted knee error: left {knee[0] * 100:.0f} cm, right {knee[1] * 100:.0f} cm"
                   + (f" (above {threshold * 100:.0f} cm: check)" if warn else ""), icon="ERROR" if warn else "NONE")
    return warn


CLASSES = (
    SPARSEPOSE_PG_live_port, SPARSEPOSE_PG_live,
    SPARSEPOSE_OT_live_refresh_ports, SPARSEPOSE_OT_live_add_port, SPARSEPOSE_OT_live_remove_port,
    SPARSEPOSE_OT_live_connect, SPARSEPOSE_OT_live_disconnect, SPARSEPOSE_OT_live_calibrate,
    SPARSEPOSE_OT_live_reset_heading, SPARSEPOSE_OT_live_record, SPARSEPOSE_OT_live_stop,
    SPARSEPOSE_OT_live_drive_rig, SPARSEPOSE_UL_live_ports, SPARSEPOSE_PT_live,
)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.sparsepose_live = PointerProperty(type=SPARSEPOSE_PG_live)


def unregister() -> None:
    disconnect()
    _stop_timer()
    if hasattr(bpy.types.Scene, "sparsepose_live"):
        del bpy.types.Scene.sparsepose_live
    for cls in reversed(CLASSES):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
    _state.update(session=None, target="", journal=None, note="", rig=None, plain=None, knee=None)
