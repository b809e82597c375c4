"""Retargeting onto the 23 MVN segments: synthetic BVH files with known answers."""
from __future__ import annotations

import numpy as np
import pytest

from addon.core import body
from addon.core import rotations as rot
from addon.core.writers.bvh import write_bvh_joints
from addon.core.readers import bvh as B
from addon.core.take import TakeError

R6 = ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]
R3 = ["Zrotation", "Yrotation", "Xrotation"]
FOOT = np.array([0.0, -0.039, 0.106]) / np.linalg.norm([0.0, -0.039, 0.106]) * 2.3  # 20° below forward (+Z)


def skeleton(kind: str = "mb") -> list[B.BvhJoint]:
    """A small CMU-like rig, Y up, facing +Z, left = +X. ``mb``: T-pose rest (MotionBuilder names);
    ``max``: arms-down rest (3dsMax-friendly names)."""
    J: list[B.BvhJoint] = []

    def add(name, parent, off, ch=R3, end=None):
        J.append(B.BvhJoint(name, parent, np.array(off, float), list(ch), None if end is None else np.array(end, float)))
        return len(J) - 1

    mb = kind == "mb"

    def n(a, b):
        return a if mb else b

    hips = add("Hips", -1, (0, 0, 0), R6)
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        pre = side[0]
        hj = add(f"{pre}HipJoint", hips, (0, 0, 0))
        up = add(n(f"{side}UpLeg", f"{side}Hip"), hj, (1.7 * sx, -1.0, 0))
        lo = add(n(f"{side}Leg", f"{side}Knee"), up, (0, -7.5, 0))
        ft = add(n(f"{side}Foot", f"{side}Ankle"), lo, (0, -7.3, 0))
        add(n(f"{side}ToeBase", f"{side}Toe"), ft, tuple(FOOT), end=(0, 0, 0.8))
    lb = add(n("LowerBack", "lowerback"), hips, (0, 1.0, 0))
    sp = add(n("Spine", "Chest"), lb, (0, 1.9, 0))
    s1 = add(n("Spine1", "Chest2"), sp, (0, 1.9, 0))
    ne = add(n("Neck", "lowerneck"), s1, (0, 1.9, 0))
    n1 = add(n("Neck1", "Neck"), ne, (0, 0.8, 0))
    add("Head", n1, (0, 0.8, 0), end=(0, 1.5, 0))
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        cl = add(n(f"{side}Shoulder", f"{side}Collar"), s1, (0.3 * sx, 1.5, 0))
        if mb:
            ua = add(f"{side}Arm", cl, (2.5 * sx, 0, 0))
            fa = add(f"{side}ForeArm", ua, (5.0 * sx, 0, 0))
            add(f"{side}Hand", fa, (4.5 * sx, 0, 0), end=(1.5 * sx, 0, 0))
        else:
            ua = add(f"{side}Shoulder", cl, (2.5 * sx, 0, 0))
            fa = add(f"{side}Elbow", ua, (0, -5.0, 0))
            add(f"{side}Wrist", fa, (0, -4.5, 0), end=(0, -1.5, 0))
    return J


def channel_index(joints: list[B.BvhJoint], name: str) -> int:
    """First channel column of joint ``name``."""
    col = 0
    for jt in joints:
        if jt.name == name:
            return col
        col += len(jt.channels)
    raise KeyError(name)


def n_channels(joints) -> int:
    return sum(len(j.channels) for j in joints)


def set_rot(data, joints, name, zyx_deg, frames=slice(None)):
    c = channel_index(joints, name) + (3 if joints[[j.name for j in joints].index(name)].parent < 0 else 0)
    data[frames, c:c + 3] = zyx_deg


def write(tmp_path, name, joints, data, ft=1 / 120):
    p = tmp_path / name
    write_bvh_joints(p, joints, data, ft)
    return p


def test_tpose_rest_gives_identity(tmp_path):
    J = skeleton("mb")
    data = np.zeros((4, n_channels(J)))
    data[:, 1] = 17.0  # hips height (position channel replaces the zero OFFSET)
    data[0, 5] = 40.0  # synthetic frame 0 (dropped for MotionBuilder-friendly files)
    t = B.read_bvh(write(tmp_path, "mb.bvh", J, data))
    assert t.meta["convention"] == "cgspeed_motionbuilder" and t.meta["dropped_first_frame"]
    assert t.n_frames == 3 and t.fps == pytest.approx(120.0, rel=1e-4)
    np.testing.assert_allclose(rot.angle_between(t.segment_quats, rot.identity()), 0.0, atol=1e-5)
    np.testing.assert_allclose(t.root_pos_m[:, 2], 17.0 * 0.0254 / 0.45, atol=1e-9)
    # T-pose offsets point where the MVN T-pose says (core: Z up, left +X, facing −Y).
    o = t.offsets_m
    assert o[body.INDEX["LeftUpperLeg"], 0] > 0 and o[body.INDEX["RightUpperLeg"], 0] < 0
    assert o[body.INDEX["LeftLowerLeg"], 2] < -0.4 and o[body.INDEX["LeftForeArm"], 0] > 0.1
    assert o[body.INDEX["LeftToe"], 1] < 0  # toes forward (−Y)
    np.testing.assert_allclose(np.linalg.norm(o[body.INDEX["LeftLowerLeg"]]), 7.5 * 0.0254 / 0.45, rtol=1e-9)


def test_arms_down_rest_gives_identity_at_tpose(tmp_path):
    J = skeleton("max")
    data = np.zeros((3, n_channels(J)))
    set_rot(data, J, "LeftShoulder", (90.0, 0, 0))  # arm down → sideways (about forward, +Z here)
    set_rot(data, J, "RightShoulder", (-90.0, 0, 0))
    t = B.read_bvh(write(tmp_path, "max.bvh", J, data))
    assert t.meta["convention"] == "cgspeed_3dsmax" and not t.meta["dropped_first_frame"]
    np.testing.assert_allclose(rot.angle_between(t.segment_quats, rot.identity()), 0.0, atol=1e-5)
    # ... and the arms-down zero pose itself is 90° from the T-pose at the arms only.
    t0 = B.read_bvh(write(tmp_path, "max0.bvh", J, np.zeros((2, n_channels(J)))))
    ang = np.degrees(rot.angle_between(t0.segment_quats[0], rot.identity()))
    arms = [body.INDEX[s] for s in ("LeftUpperArm", "LeftForeArm", "LeftHand", "RightUpperArm", "RightForeArm")]
    np.testing.assert_allclose(ang[arms], 90.0, atol=1e-4)
    assert np.delete(ang, arms + [body.INDEX["RightHand"]]).max() < 1e-4
    # Left arm hangs down: it turned about the forward axis (core −Y) by −90° from the T-pose.
    d = rot.rotate(t0.segment_quats[0, body.INDEX["LeftUpperArm"]], body.TPOSE_DIRECTIONS[body.INDEX["LeftUpperArm"]])
    np.testing.assert_allclose(d, [0, 0, -1], atol=1e-9)


def random_motion(J, n=40, seed=1, spine=False):
    rng = np.random.default_rng(seed)
    data = np.zeros((n, n_channels(J)))
    data[:, :3] = rng.normal(0, 3, (n, 3)) + [0, 17, 0]
    data[:, 3:6] = rng.uniform(-40, 40, (n, 3))
    fixed = {"LHipJoint", "RHipJoint", "Neck"} | (set() if spine else {"LowerBack", "Spine", "Spine1"})
    for jt in J[1:]:
        if jt.name not in fixed:
            set_rot(data, J, jt.name, rng.uniform(-50, 50, (n, 3)))
    data[0] = 0.0
    data[0, 1] = 17
    return data


def source_positions(path, t):
    m = B.bvh_motion(B.parse_bvh(path))
    d = 1 if t.meta["dropped_first_frame"] else 0
    w = np.asarray(t.meta["source_to_core"])
    return m, (lambda name: rot.rotate(w, m.pos[d:, m.index(name)]) * t.meta["units_m_per_unit"])


def test_fk_reproduces_source_positions(tmp_path):
    J = skeleton("mb")
    p = write(tmp_path, "rand.bvh", J, random_motion(J))
    t = B.read_bvh(p)
    _, pos = source_positions(p, t)
    fk = body.forward_kinematics(t.segment_quats, t.offsets_m, t.root_pos_m)
    for seg, joint in B.maps.CONVENTIONS["cgspeed_motionbuilder"]["map"].items():
        origin = joint if isinstance(joint, str) else joint[1]
        # The head hangs off Neck1 while the Neck segment starts at Neck: that chain is not rigid.
        tol = 0.02 if seg == "Head" else 1e-5
        np.testing.assert_allclose(fk[:, body.INDEX[seg]], pos(origin), atol=tol, err_msg=seg)
    # A moving spine (L3 interpolated; random ±50° per axis here) keeps the legs exact, the head within 5 cm.
    p2 = write(tmp_path, "rand2.bvh", J, random_motion(J, spine=True))
    t2 = B.read_bvh(p2)
    _, pos2 = source_positions(p2, t2)
    fk2 = body.forward_kinematics(t2.segment_quats, t2.offsets_m, t2.root_pos_m)
    np.testing.assert_allclose(fk2[:, body.INDEX["LeftFoot"]], pos2("LeftFoot"), atol=1e-6)
    assert np.linalg.norm(fk2[:, body.INDEX["Head"]] - pos2("Head"), axis=1).max() < 0.05


def test_spine_share_is_halfway(tmp_path):
    J = skeleton("mb")
    data = np.zeros((3, n_channels(J)))
    data[:, 1] = 17
    set_rot(data, J, "LowerBack", (0, 0, 30.0))  # bend forward 30° at L5; Spine turns back −30°: T12 upright
    set_rot(data, J, "Spine", (0, 0, -30.0))
    t = B.read_bvh(write(tmp_path, "spine.bvh", J, data))
    a = np.degrees(rot.angle_between(t.segment_quats[0], rot.identity()))
    assert a[body.INDEX["L5"]] == pytest.approx(30, abs=1e-6)
    assert a[body.INDEX["L3"]] == pytest.approx(15, abs=1e-6)
    assert a[body.INDEX["T12"]] == pytest.approx(0, abs=1e-6)


def test_two_conventions_same_motion(tmp_path):
    """The same motion with an extra Z-up root (like CC_Base's RL_BoneRoot) gives the same segments."""
    J = skeleton("mb")
    data = random_motion(J, spine=True)
    p_y = write(tmp_path, "y.bvh", J, data)
    Jz = [B.BvhJoint("RL_BoneRoot", -1, np.zeros(3), list(R6))] + [
        B.BvhJoint(j.name, j.parent + 1, j.offset, j.channels, j.end_site) for j in J
    ]
    dz = np.concatenate((np.zeros((data.shape[0], 6)), data), axis=1)
    dz[:, 5] = 90.0  # Xrotation of the new root: Y up → Z up every frame (the zero pose lies down)
    p_z = write(tmp_path, "z.bvh", Jz, dz)
    ty, tz = B.read_bvh(p_y), B.read_bvh(p_z)
    assert ty.meta["source_up_axis"] == [0.0, 1.0, 0.0] and tz.meta["source_up_axis"] == [0.0, 0.0, 1.0]
    assert np.degrees(rot.angle_between(ty.segment_quats, tz.segment_quats)).max() < 1e-4
    np.testing.assert_allclose(ty.root_pos_m, tz.root_pos_m, atol=1e-6)
    np.testing.assert_allclose(ty.offsets_m, tz.offsets_m, atol=1e-6)


def test_legs_flipped_rest_frames(tmp_path):
    """A rig whose zero pose has every bone along +Y (CC_Base style) still gives identity at a T-pose."""
    J = skeleton("mb")
    for jt in J:
        L = np.linalg.norm(jt.offset)
        if jt.name not in ("Hips", "LHipJoint", "RHipJoint", "LeftUpLeg", "RightUpLeg", "LeftShoulder", "RightShoulder"):
            jt.offset = np.array([0.0, L, 0.0])
        if jt.end_site is not None:
            jt.end_site = np.array([0.0, np.linalg.norm(jt.end_site), 0.0])
    data = np.zeros((3, n_channels(J)))
    data[:, 1] = 17
    for side, s in (("Left", 1), ("Right", -1)):
        set_rot(data, J, f"{side}UpLeg", (180.0, 0, 0))  # up → down about forward (+Z): flips the leg's left
        set_rot(data, J, f"{side}ToeBase", (0, 0, 20.2))  # toes flat (horizontal)
        set_rot(data, J, f"{side}Foot", (0, 0, 90 - 20.2))  # in the flipped leg: up → forward, 20° down
        set_rot(data, J, f"{side}Arm", (-90.0 * s, 0, 0))
    t = B.read_bvh(write(tmp_path, "up.bvh", J, data))
    ang = np.degrees(rot.angle_between(t.segment_quats[0], rot.identity()))
    legs = [body.INDEX[f"{s}{p}"] for s in ("Left", "Right") for p in ("UpperLeg", "LowerLeg", "Foot", "Toe")]
    assert ang[legs].max() < 0.2, ang


def test_user_mapping_and_unknown_skeleton(tmp_path):
    J = skeleton("mb")
    # opaque names: neither a known convention nor the name-based guess can place these joints
    rename = {"LeftUpLeg": "part07_l", "RightUpLeg": "part07_r", "LeftLeg": "part08_l", "RightLeg": "part08_r"}
    for jt in J:
        jt.name = rename.get(jt.name, jt.name)
    data = random_motion(skeleton("mb"))
    p = write(tmp_path, "custom.bvh", J, data)
    with pytest.raises(TakeError) as e:
        B.read_bvh(p)
    msg = str(e.value)
    assert "unknown skeleton" in msg and "LeftUpperLeg" in msg and "RightLowerLeg" in msg and "custom.bvh" in msg
    table = dict(B.maps.CONVENTIONS["cgspeed_motionbuilder"]["map"])
    table.update({"LeftUpperLeg": "part07_l", "RightUpperLeg": "part07_r", "LeftLowerLeg": "part08_l",
                  "RightLowerLeg": "part08_r"})
    ref = B.read_bvh(write(tmp_path, "ref.bvh", skeleton("mb"), data))
    import json

    (tmp_path / "map.json").write_text(json.dumps({"units": "cmu", "mapping": {
        k: (v if isinstance(v, str) else {"rotation": v[0], "origin": v[1]}) for k, v in table.items()}}))
    toml = "units = 'cmu'\n[mapping]\n" + "\n".join(
        f"{k} = '{v}'" if isinstance(v, str) else f"{k} = {{ rotation = '{v[0]}', origin = '{v[1]}' }}"
        for k, v in table.items())
    (tmp_path / "map.toml").write_text(toml)
    for mp in (tmp_path / "map.json", tmp_path / "map.toml"):
        t = B.read_bvh(p, mapping=mp)
        assert t.meta["convention"] == "user"
        np.testing.assert_allclose(t.segment_quats, ref.segment_quats[:], atol=1e-9) if not ref.meta[
            "dropped_first_frame"] else np.testing.assert_allclose(t.segment_quats[1:], ref.segment_quats, atol=1e-9)
    bad = dict(table)
    del bad["LeftForeArm"]
    with pytest.raises(TakeError, match="LeftForeArm"):
        B.read_bvh(p, mapping=bad)
    with pytest.raises(TakeError, match="unknown MVN segment"):
        B.read_bvh(p, mapping={"LeftKnee": "shin_l"})


def test_units_guess_and_override(tmp_path):
    J = skeleton("mb")
    for jt in J:
        jt.name = {"LeftUpLeg": "a_l", "RightUpLeg": "a_r"}.get(jt.name, jt.name)
    table = dict(B.maps.CONVENTIONS["cgspeed_motionbuilder"]["map"], LeftUpperLeg="a_l", RightUpperLeg="a_r")
    data = np.zeros((2, n_channels(J)))
    p = write(tmp_path, "u.bvh", J, data)
    t = B.read_bvh(p, mapping=table)  # leg 14.8 units → CMU units guessed
    assert t.meta["units_m_per_unit"] == pytest.approx(0.0254 / 0.45)
    t = B.read_bvh(p, mapping=table, units="cm")
    assert np.linalg.norm(t.offsets_m[body.INDEX["LeftLowerLeg"]]) == pytest.approx(0.075)
    with pytest.raises(TakeError, match="unknown units"):
        B.read_bvh(p, mapping=table, units="furlongs")


def test_rig_solver_is_the_documented_formula_per_frame_and_per_take():
    """rig_map.RigSolver (constants once, live and offline): B_b = P_b⁻¹ · Q_b with Q_b = M · G_s · A_b · M⁻¹ · W_b
    and P_b = Q_d · W_d⁻¹ · P_b(rest) for a follower of d, else P_b(rest); one frame equals the take's row."""
    from addon.core import rig_map

    rng = np.random.default_rng(7)
    n_bones, n_frames = 6, 5
    segs = [0, 1, 2, 15, 16, 19]
    follows = [-1, 0, 1, 0, 3, -1]
    m, align, rest, parent_rest = (rot.normalize(rng.normal(size=s)) for s in
                                   ((4,), (n_bones, 4), (n_bones, 4), (n_bones, 4)))
    quats = rot.normalize(rng.normal(size=(n_frames, body.N_SEGMENTS, 4)))
    solver = rig_map.RigSolver.build(segs, m, align, rest, follows, parent_rest)
    got = solver.basis(quats)
    mul = rot.multiply
    for f in range(n_frames):
        q = [mul(m, mul(quats[f, s], mul(align[k], mul(rot.conjugate(m), rest[k])))) for k, s in enumerate(segs)]
        for k, d in enumerate(follows):
            p = parent_rest[k] if d < 0 else mul(q[d], mul(rot.conjugate(rest[d]), parent_rest[k]))
            want = mul(rot.conjugate(p), q[k])
            assert np.allclose(rot.canonical(got[f, k]), rot.canonical(want), atol=1e-12)
        assert np.allclose(solver.basis(quats[f]), got[f], atol=1e-15)  # live: one frame, the same numbers
    cont = rig_map.solve(quats, segs, m, align, rest, follows, parent_rest)
    assert np.allclose(rot.canonical(cont), rot.canonical(got), atol=1e-12)


def test_shortest_arc_turns_a_onto_b_and_stays_unit_where_the_arc_is_undefined():
    from addon.core.retarget import _shortest_arc

    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(200, 3)) * 5.0, rng.normal(size=(200, 3)) * 0.01  # lengths do not matter
    q = _shortest_arc(a, b)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    turned = rot.rotate(q, a / np.linalg.norm(a, axis=-1, keepdims=True))
    np.testing.assert_allclose(turned, b / np.linalg.norm(b, axis=-1, keepdims=True), atol=1e-9)
    axis = np.cross(a, b)  # the smallest rotation: about a × b, by the angle between them
    np.testing.assert_allclose(np.cross(q[:, 1:], axis), 0.0, atol=1e-9)
    same = _shortest_arc(np.array([[0.0, 0.0, 2.0]]), np.array([[0.0, 0.0, 7.0]]))
    np.testing.assert_allclose(same, rot.identity((1,)), atol=1e-15)
    for x, y in (([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]), ([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]), ([1e-300, 0, 0], [0, 1e-300, 0])):
        out = _shortest_arc(np.array(x), np.array(y))  # opposite, zero or underflowing: a unit quaternion, no NaN
        assert np.isfinite(out).all() and abs(np.linalg.norm(out) - 1.0) < 1e-12, (x, y, out)
