"""Live mode UI through the bpy module: registration, the timer writing the newest pose, a pty session end to end."""
from __future__ import annotations

import json
import sys
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import armature, bake, live_ui  # noqa: E402
from addon.core import body  # noqa: E402
from scripts.devkit import synthetic  # noqa: E402
from addon.core import rotations as rot  # noqa: E402
from addon.live.session import LiveResult  # noqa: E402

from .test_apply_rig import rigify_rig  # noqa: E402,F401  (the fixture)


def _rig(name="Rig"):
    return armature.create(name, body.default_offsets(), armature.ROLE_ESTIMATE, bpy.context.collection)


def _result(quats, index=1):
    return LiveResult(0.0, quats, quats[body.SENSOR_SEGMENTS], np.ones(5, bool), True, 0.001, index)


class _FakeSession:
    """Hands out queued results the way LiveSession.drain does (newest, then None)."""

    def __init__(self, results):
        self.results = list(results)
        self.recording = False
        self.stopped = False

    def drain(self):
        if not self.results:
            return None
        r = self.results[-1]
        self.results.clear()
        return r

    def stop(self):
        self.stopped = True


def _random_pose(seed):
    rng = np.random.default_rng(seed)
    return rot.exp(rng.normal(scale=0.5, size=(body.N_SEGMENTS, 3)))


@pytest.fixture
def live_unregistered():
    """live_ui unregistered for the test (the session's add-on fixture may have registered it); restored after."""
    was = live_ui.SPARSEPOSE_PT_live.is_registered
    if was:
        live_ui.unregister()
    yield
    if was:
        live_ui.register()


def test_register_unregister_leaves_no_trace(live_unregistered):
    names = [c.__name__ for c in live_ui.CLASSES]
    live_ui.register()
    try:
        assert all(c.is_registered for c in live_ui.CLASSES)
        assert all(getattr(bpy.types, n, None) is not None for n in names if "_PG_" not in n)
        assert hasattr(bpy.types.Scene, "sparsepose_live")
        assert hasattr(bpy.ops.sparsepose, "live_connect")
        assert bpy.types.SPARSEPOSE_PT_live.bl_category == "SparsePose"
        live_ui._start_timer()
        assert bpy.app.timers.is_registered(live_ui.tick)
    finally:
        live_ui.unregister()
    assert not hasattr(bpy.types.Scene, "sparsepose_live")
    assert not any(getattr(c, "is_registered", False) for c in live_ui.CLASSES)
    assert not bpy.app.timers.is_registered(live_ui.tick)
    assert live_ui.session() is None


def test_tick_applies_only_the_newest_pose(scene):
    obj = _rig()
    older, newest = _random_pose(1), _random_pose(2)
    fake = _FakeSession([_result(older, 1), _result(newest, 2)])
    live_ui._state.update(session=fake, target=obj.name)
    try:
        assert live_ui.tick() == pytest.approx(live_ui.TIMER_S)
    finally:
        live_ui._state.update(session=None, target="")
    rest, _ = armature.rest_pose(obj)
    want = bake.to_basis(rest, newest[None])[0]
    got = np.array([obj.pose.bones[n].rotation_quaternion[:] for n in armature.BONE_NAMES])
    np.testing.assert_allclose(got, want, atol=1e-6)
    # the evaluated pose: every bone's armature-space rotation is G_i · R_i
    bpy.context.view_layer.update()
    mats = np.array([np.array(obj.pose.bones[n].matrix)[:3, :3] for n in armature.BONE_NAMES])
    np.testing.assert_allclose(rot.canonical(rot.from_matrix(mats)),
                               rot.canonical(rot.multiply(newest, rest)), atol=1e-5)
    # nothing new: the pose stays; no session: the timer ends
    live_ui._state.update(session=fake, target=obj.name)
    try:
        live_ui.tick()
    finally:
        live_ui._state.update(session=None, target="")
    np.testing.assert_allclose(np.array([obj.pose.bones[n].rotation_quaternion[:] for n in armature.BONE_NAMES]),
                               want, atol=1e-6)
    assert live_ui.tick() is None


def test_port_configs_from_settings(scene):
    s = scene.sparsepose_live
    s.ports.clear()
    with pytest.raises(ValueError):
        live_ui.port_configs(s)
    for dev, seg in (("/dev/a", "Pelvis"), ("/dev/b", "NONE"), ("/dev/c", "RightForeArm")):
        item = s.ports.add()
        item.device, item.segment = dev, seg
    s.protocol, s.baud, s.rate_hz = "xbus", 460800, 120
    cfg = live_ui.port_configs(s)
    assert [(c.port, c.segment, c.baud, c.rate_hz) for c in cfg] == [
        ("/dev/a", "Pelvis", 460800, 120.0), ("/dev/c", "RightForeArm", 460800, 120.0)]
    s.protocol = "line"
    (c,) = live_ui.port_configs(s)
    assert c.protocol == "line" and c.segment is None


def test_url_ports_are_refused_when_added_and_when_connecting(scene, tmp_path):
    """Issue 17.8: a port saved in a .blend as ``spy://…?file=PATH`` overwrote the file on Connect."""
    s = scene.sparsepose_live
    s.ports.clear()
    with pytest.raises(RuntimeError, match="device path"):
        bpy.ops.sparsepose.live_add_port(device="socket://127.0.0.1:9", segment="Pelvis")
    assert len(s.ports) == 0
    assert bpy.ops.sparsepose.live_add_port(device="/dev/ttyUSB0", segment="Pelvis") == {"FINISHED"}
    target = tmp_path / "victim.txt"
    target.write_text("precious")
    s.ports[0].device = f"spy://loop://?file={target}"  # as read from a shared .blend
    s.protocol = "xbus"
    with pytest.raises(RuntimeError, match="device path"):
        bpy.ops.sparsepose.live_connect()
    assert live_ui.session() is None and target.read_text() == "precious"


@pytest.mark.skipif(sys.platform == "win32", reason="pseudo-terminals need POSIX")
def test_connect_stream_record_stop_over_ptys(scene, tmp_path, model_path):
    """Connect → live pose through the network and causal filter → Record → Stop bakes a new armature (RTS)."""
    from scripts.devkit.simulator import PtySimulator

    q, _ = synthetic.walking_take(seconds=1.5, fps=100.0).sensors()
    sim = PtySimulator(q, 100.0, "line", link_dir=tmp_path / "pty")
    s = scene.sparsepose_live
    s.ports.clear()
    item = s.ports.add()
    item.device = sim.paths[0]
    s.protocol, s.take_folder = "line", str(tmp_path / "takes")
    assert bpy.ops.sparsepose.live_connect() == {"FINISHED"}
    try:
        sess = live_ui.session()
        assert sess is not None and bpy.app.timers.is_registered(live_ui.tick)
        assert sess.estimator.kind == "network", live_ui._state["note"]
        obj = bpy.data.objects[live_ui._state["target"]]
        assert armature.is_sparsepose_armature(obj)
        assert bpy.ops.sparsepose.live_record() == {"FINISHED"}
        sim.start()
        while not sim.done:  # timers never run in background mode: call the callback like Blender would
            live_ui.tick()
            time.sleep(live_ui.TIMER_S)
        time.sleep(0.3)
        live_ui.tick()
        shown = np.array([obj.pose.bones[n].rotation_quaternion[:] for n in armature.BONE_NAMES])
        assert np.abs(shown - np.array([1.0, 0, 0, 0])).max() > 0.05  # the live pose moved
        st = sess.status()
        assert st.recorded_frames == 150 and st.ports[0].damaged == 0
        take, journal = live_ui.stop_recording(bpy.context)
        assert take.n_frames == 90 and take.fps == 60.0  # 1.49 s of device time at the scene's 60 fps
        assert journal.is_file() and journal.parent == tmp_path / "takes"
        res = live_ui.bake_take(bpy.context, take, journal)
        assert res.obj.animation_data.action is not None and res.frames == take.n_frames
        assert res.estimate.mode == "rts" and res.obj is not obj and res.obj.sparsepose.source_path == str(journal)
    finally:
        bpy.ops.sparsepose.live_disconnect()
        sim.close()
    assert live_ui.session() is None and not bpy.app.timers.is_registered(live_ui.tick)


DEF_BONES = {"LeftUpperLeg": "DEF-thigh.L", "LeftLowerLeg": "DEF-shin.L", "LeftFoot": "DEF-foot.L",
             "LeftUpperArm": "DEF-upper_arm.L", "LeftForeArm": "DEF-forearm.L", "LeftHand": "DEF-hand.L"}
DEF_BONES.update({k.replace("Left", "Right"): v.replace(".L", ".R") for k, v in DEF_BONES.items()})


@pytest.mark.parametrize("kind", ["daz", "rigify"])
def test_live_frames_drive_a_character_rig_and_give_it_back(scene, kind, request):
    """Live onto the user's rig (Apply to Rig's mapping and maths, planned once): each frame from the fake
    session puts the rig's thigh, shin, upper-arm and forearm along the estimate's directions (Rigify: its DEF
    bones, through the FK controls); rest pose never written; clearing the Character Rig while connected gives
    back its action, switches and pose."""
    from addon.blender import apply_rig
    from addon.core import rig_map

    from .test_apply_rig import assert_rest_unchanged, daz_rig, limb_errors, record_figure, rest_state, rolls

    rig = daz_rig("g8") if kind == "daz" else request.getfixturevalue("rigify_rig")
    before_rolls, before = rolls(rig), rest_state(rig)
    idle = bpy.data.actions.new("Idle")
    rig.animation_data_create().action = idle
    posed = "lShin" if kind == "daz" else "thigh_fk.L"
    rig.pose.bones[posed].rotation_mode = "QUATERNION"
    rig.pose.bones[posed].rotation_quaternion = (0.9, 0.3, 0.2, 0.1)
    kept = np.array(rig.pose.bones[posed].matrix_basis)
    driven = set(apply_rig.plan(rig, body.default_offsets()).bones)
    others = [pb for pb in rig.pose.bones if pb.name not in driven and pb.rotation_mode == "QUATERNION"][:5]
    assert others
    for pb in others:  # the user's pose of bones not driven: held at rest while live, given back after
        pb.rotation_quaternion = (0.8, 0.0, 0.6, 0.0)
    switch = ("thigh_parent.L", "IK_FK")
    if kind == "rigify":
        rig.pose.bones[switch[0]][switch[1]] = 0.0  # the rig's own setting: IK
    obj = _rig()
    poses = [_random_pose(seed) for seed in (3, 4, 5)]
    fake = _FakeSession([])
    live_ui._state.update(session=fake, target=obj.name)
    s = scene.sparsepose_live
    try:
        s.rig = rig  # while connected: planned once now
        live = live_ui._state["rig"]
        assert isinstance(live, apply_rig.LiveRig) and live.target == rig, live_ui._state["note"]
        mapping = live.plan.mapping.bones
        bones_for = {**mapping, **(DEF_BONES if kind == "rigify" else {})}
        heads_rest = {seg: np.array(rig.data.bones[b].head_local) for seg, b in mapping.items()}
        m = rig_map.body_frame(heads_rest)
        errs = []
        for q in poses:
            fake.results = [_result(q)]
            live_ui.tick()
            bpy.context.view_layer.update()
            errs.append(limb_errors(rig, body.forward_kinematics(q[None], body.default_offsets())[0], bones_for, m))
        errs = np.array(errs)
        record_figure(f"live {kind} rig: limb direction error vs the estimate: max {errs.max():.4f}° over "
                      f"{len(poses)} frames")
        assert errs.max() < 2.0, errs
        assert rig.animation_data.action is None  # held: the live pose shows over no action
        assert not set(pb.name for pb in others) & set(live.plan.bones)
        for pb in others:
            np.testing.assert_allclose(pb.rotation_quaternion[:], (1.0, 0.0, 0.0, 0.0), atol=1e-6)
        s.rig = None  # cleared while connected: given back
    finally:
        live_ui._state.update(session=None, target="")
        live_ui.stop_rig()
    assert live_ui._state["rig"] is None and rig.animation_data.action == idle
    np.testing.assert_allclose(np.array(rig.pose.bones[posed].matrix_basis), kept, atol=1e-6)
    for pb in others:
        np.testing.assert_allclose(pb.rotation_quaternion[:], (0.8, 0.0, 0.6, 0.0), atol=1e-6)
    if kind == "rigify":
        assert rig.pose.bones[switch[0]][switch[1]] == pytest.approx(0.0)
    assert_rest_unchanged(rig, before, before_rolls)


# ----------------------------------------------------------------------------- Stop onto the character rig

def _recording_session(scene, tmp_path):
    """A LiveSession fed frame by frame (no ports, no threads) as the panel's own, journaling to ``tmp_path``;
    returns it with the live armature it streams onto."""
    from addon.live.estimator import SensorOnlyEstimator
    from addon.live.session import LiveSession
    from addon.live.worker import PortConfig

    sess = LiveSession([PortConfig("loop://", None, "line", 921600, 100.0)], estimator=SensorOnlyEstimator())
    scene.sparsepose_live.take_folder = str(tmp_path / "takes")
    obj = live_ui.live_target(bpy.context)
    live_ui._state.update(session=sess, target=obj.name, journal=None, note="")
    return sess, obj


def _stream(sess, q, start: int = 0) -> None:
    """Feed ``q [frames, 5, 4]`` at 100 Hz of device time, the timer callback run after each (as Blender would)."""
    from addon.live.assembler import Frame

    for k in range(len(q)):
        sess.feed(Frame((start + k) / 100.0, q[k], np.ones(5, bool), 0.0, 0.0))
        live_ui.tick()


def _baked(journal):
    """The estimate armature Stop baked from ``journal``."""
    (obj,) = [o for o in bpy.data.objects if o.type == "ARMATURE" and o.sparsepose.role == armature.ROLE_ESTIMATE
              and o.sparsepose.source_path == str(journal)]
    return obj


def _live_quats(obj) -> np.ndarray:
    return np.array([obj.pose.bones[n].rotation_quaternion[:] for n in armature.BONE_NAMES])


@pytest.mark.parametrize("kind", ["mixamo", "rigify"])
def test_stop_applies_the_take_to_the_live_character_rig(scene, tmp_path, kind, request, capfd):
    """Record while the Character Rig is driven live, Stop: the take is baked on a SparsePose armature and applied
    to the rig as Apply to Rig does (a new action named after the take, the previous action kept, the rest pose
    untouched, the limbs along the estimate's); the rig is given back by the live driving (not resumed: it would
    hide the take) while the live armature keeps streaming; Drive Rig resumes it."""
    from addon.blender import apply_rig, compat, state

    from .test_apply_rig import assert_rest_unchanged, direction_errors, mixamo_rig, rest_state, rolls
    from .test_ui_draw import draw

    if kind == "mixamo":
        rig = mixamo_rig(request.getfixturevalue("shared_data"))  # with its own action, from the BVH
        previous = rig.animation_data.action
    else:
        rig = request.getfixturevalue("rigify_rig")
        previous = bpy.data.actions.new("Idle")
        rig.animation_data_create().action = previous
        rig.pose.bones["thigh_parent.L"]["IK_FK"] = 0.0  # the rig's own setting: IK
    assert previous is not None
    before_rolls = rolls(rig)  # first: leaving edit mode rewrites matrix_local by float round-off
    before = rest_state(rig)
    sess, live_obj = _recording_session(scene, tmp_path)
    s = scene.sparsepose_live
    q, _ = synthetic.walking_take(seconds=1.2, fps=100.0).sensors()
    try:
        s.rig = rig
        assert isinstance(live_ui._state["rig"], apply_rig.LiveRig), live_ui._state["note"]
        assert bpy.ops.sparsepose.live_record() == {"FINISHED"}
        journal = live_ui._state["journal"]
        _stream(sess, q[:100])
        assert rig.animation_data.action is None  # held while driven
        capfd.readouterr()
        assert bpy.ops.sparsepose.live_stop() == {"FINISHED"}
        out = capfd.readouterr().out
        assert journal.is_file()
        source = _baked(journal)
        n = state.get(source).n_frames
        assert n > 50 and source.animation_data.action is not None

        # the rig: no longer held, a new action named after the take with a key per frame of the take
        assert live_ui._state["rig"] is None
        act = rig.animation_data.action
        assert act is not None and act != previous and act.name.startswith(journal.stem)
        assert act["sparsepose_source"] == source.name
        f0 = source.sparsepose.frame_start
        ch = compat.channels(rig)
        assert len(ch.fcurves) > 20
        assert {(len(fc.keyframe_points), fc.keyframe_points[0].co[0], fc.keyframe_points[-1].co[0])
                for fc in ch.fcurves} == {(n, f0, f0 + n - 1)}
        assert previous.name in bpy.data.actions and previous.users >= 1 and previous.use_fake_user
        assert_rest_unchanged(rig, before, before_rolls)
        mapping = json.loads(act["sparsepose_mapping"])
        errs = direction_errors(rig, source, DEF_BONES if kind == "rigify" else mapping, range(0, n, 10), mapping)
        assert errs.max() < 2.0, errs.max(axis=0)
        if kind == "rigify":  # given back at IK, then keyed to FK in the take's action (so the motion shows)
            fc = ch.find('pose.bones["thigh_parent.L"]["IK_FK"]')
            assert fc is not None and fc.evaluate(f0 + 1) == pytest.approx(1.0)
        assert f"recording applied to {rig.name} as action {act.name!r}" in out and "Drive Rig" in out, out
        assert "kept with a fake user" in out
        assert live_ui._state["note"].startswith(f"recording applied to {rig.name} as {act.name}")
        assert "sparsepose.live_drive_rig" in draw(live_ui.SPARSEPOSE_PT_live, bpy.context)

        # the live session keeps streaming onto the live armature; the rig keeps the take
        shown = _live_quats(live_obj)
        _stream(sess, q[100:], start=100)
        assert np.abs(_live_quats(live_obj) - shown).max() > 1e-3
        assert rig.animation_data.action == act and live_ui._state["rig"] is None

        # Drive Rig resumes the live driving (the take's action detached meanwhile), Disconnect gives it back
        assert bpy.ops.sparsepose.live_drive_rig() == {"FINISHED"}
        assert isinstance(live_ui._state["rig"], apply_rig.LiveRig) and rig.animation_data.action is None
        assert "sparsepose.live_drive_rig" not in draw(live_ui.SPARSEPOSE_PT_live, bpy.context)
    finally:
        live_ui.disconnect()
        s.rig = None
    assert rig.animation_data.action == act
    assert_rest_unchanged(rig, before, before_rolls)


def test_stop_with_a_rig_it_cannot_map_still_bakes_the_take_and_says_why(scene, tmp_path, capfd):
    """A Character Rig Apply to Rig cannot map: Stop still bakes the take on a SparsePose armature (the journal
    kept), finishes without an error, and the report and the panel say why the rig was not animated."""
    blob = bpy.data.objects.new("Blob", bpy.data.armatures.new("Blob"))
    bpy.context.collection.objects.link(blob)
    with armature.edit_mode(blob) as data:
        data.edit_bones.new("Bone").tail = (0, 0, 1)
    sess, _ = _recording_session(scene, tmp_path)
    s = scene.sparsepose_live
    q, _ = synthetic.walking_take(seconds=0.6, fps=100.0).sensors()
    try:
        s.rig = blob
        assert live_ui._state["rig"] is None and "cannot drive Blob" in live_ui._state["note"]
        assert bpy.ops.sparsepose.live_record() == {"FINISHED"}
        journal = live_ui._state["journal"]
        _stream(sess, q)
        capfd.readouterr()
        assert bpy.ops.sparsepose.live_stop() == {"FINISHED"}
        out = capfd.readouterr().out
        source = _baked(journal)
        assert source.animation_data.action is not None and journal.is_file()
        assert f"the take is baked on {source.name}, but Blob was not animated" in out, out
        assert "unknown skeleton" in out
        assert live_ui._state["note"].startswith("Blob was not animated: ")
        assert blob.animation_data is None and live_ui._state["rig"] is None
        assert not sess.recording and live_ui.session() is sess  # still connected
    finally:
        live_ui.disconnect()
        s.rig = None


def test_the_live_panel_shows_the_newest_predicted_knee_error_and_warns_above_the_threshold(scene):
    """Issue 18: the timer keeps the newest result's predicted knee error; the panel row says it, in red with
    'check' above the scene's Check Above threshold (the markers' one), and says why when there is none."""
    from .test_ui_draw import Layout

    pose = _random_pose(3)
    r = _result(pose)
    r.knee_predicted = np.array([0.04, 0.31])
    live_ui._state.update(session=_FakeSession([r]), target="")
    try:
        live_ui.tick()
        knee = live_ui._state["knee"]
    finally:
        live_ui._state.update(session=None, knee=None)
    np.testing.assert_array_equal(knee, [0.04, 0.31])
    scene.sparsepose_check_threshold = 0.2
    log: list = []
    assert live_ui.knee_row(Layout(log), scene, knee, None) is True
    assert any("left 4 cm, right 31 cm" in s and "check" in s for s in log)
    log.clear()
    assert live_ui.knee_row(Layout(log), scene, np.array([0.04, 0.05]), None) is False
    assert any("right 5 cm" in s and "check" not in s for s in log)
    log.clear()
    assert live_ui.knee_row(Layout(log), scene, None, "no knee-error calibration") is False
    assert any("no knee-error calibration" in s for s in log)
