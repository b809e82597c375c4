"""BVH reader: parsing, bad input, and the real cgspeed / CC_Base / Xsens files."""
from __future__ import annotations

import time

import numpy as np
import pytest

from addon.core import body
from addon.core import rotations as rot
from addon.core.readers import SUPPORTED_EXTENSIONS, bvh as B, read_take
from addon.core.take import TakeError

from .test_retarget import n_channels, skeleton, write

I = body.INDEX


def _good(tmp_path, frames=3):
    J = skeleton("mb")
    data = np.zeros((frames, n_channels(J)))
    data[:, 1] = 17
    return write(tmp_path, "good.bvh", J, data)


def test_parse_channels_and_end_sites(tmp_path):
    p = tmp_path / "tiny.bvh"
    p.write_text(
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\n"
        " JOINT Arm\n {\n  OFFSET 1 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        "  End Site\n  {\n   OFFSET 0 2 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.02\n"
        "0 1 2 90 0 0 5 0 0 0 0 0\n0 1 2 0 0 0 1 0 0 0 90 0\n"
    )
    f = B.parse_bvh(p)
    assert [j.name for j in f.joints] == ["Hips", "Arm"] and f.frame_time == 0.02
    assert f.joints[1].channels[3:] == ["Zrotation", "Xrotation", "Yrotation"]
    np.testing.assert_allclose(f.joints[1].end_site, [0, 2, 0])
    m = B.bvh_motion(f)
    # frame 0: root turned 90° about Y; the child's position channel (5, 0, 0) replaces its OFFSET.
    np.testing.assert_allclose(m.pos[0, 1], [0, 1, 2 - 5], atol=1e-9)
    np.testing.assert_allclose(m.pos[1, 1], [1, 1, 2], atol=1e-9)
    np.testing.assert_allclose(m.end_sites[1], [1, 2, 0])


@pytest.mark.parametrize(
    "mutate, expect",
    [
        (lambda L: L[:-1], "truncated"),
        (lambda L: L[:-1] + [L[-1] + " 0.5"], "values (expected"),
        (lambda L: L[:-1] + [L[-1].replace("0.000000", "nan", 1)], "NaN"),
        (lambda L: L[:-1] + [L[-1].replace("0.000000", "abc", 1)], "not a number"),
        (lambda L: [x.replace("Frame Time: 0.0083333", "Frame Time: 0") for x in L], "Frame Time"),
        # issue 17.1: 'Frame Time: 100' made 1.46 M frames at the scene rate
        (lambda L: [x.replace("Frame Time: 0.0083333", "Frame Time: 100") for x in L], "'Frame Time:' 100 s is implausible"),
        (lambda L: [x.replace("Frame Time: 0.0083333", "Frame Time: 1e-7") for x in L], "implausible"),
        (lambda L: [x.replace("Frames: 3", "Frames: 0") for x in L], "no frames"),
        (lambda L: L[: L.index("MOTION")], "no MOTION"),
        (lambda L: ["HIERARCHY"] + [x for x in L[1:] if x.strip() != "}"], "MOTION before"),
        (lambda L: [x.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation", 1) for x in L], "CHANNELS 4"),
        (lambda L: [x.replace("OFFSET 0.000000 -7.500000", "OFFSET 0.000000 x", 1) for x in L], "OFFSET"),
        (lambda L: ["HIERARCHY?"] + L[1:], "not a BVH"),
    ],
)
def test_bad_files(tmp_path, mutate, expect):
    lines = _good(tmp_path).read_text().splitlines()
    bad = tmp_path / "bad.bvh"
    bad.write_text("\n".join(mutate(lines)) + "\n")
    with pytest.raises(TakeError) as e:
        read_take(bad)
    assert expect in str(e.value) and "bad.bvh" in str(e.value)


def test_error_names_line(tmp_path):
    lines = _good(tmp_path).read_text().splitlines()
    lines[-2] = lines[-2] + " 1.0"
    bad = tmp_path / "bad.bvh"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(TakeError) as e:
        read_take(bad)
    assert e.value.line == len(lines) - 1 and "frame 1" in str(e.value)


def test_unknown_extension_and_missing_file(tmp_path):
    with pytest.raises(TakeError, match="unknown file type"):
        read_take(tmp_path / "x.fbx")
    with pytest.raises(TakeError, match="not found"):
        read_take(tmp_path / "x.bvh")
    assert ".bvh" in SUPPORTED_EXTENSIONS and ".amc" in SUPPORTED_EXTENSIONS


def test_daz_names_detected(tmp_path):
    J = skeleton("mb")
    daz = {"Hips": "hip", "LowerBack": "abdomen", "Spine": "abdomen2", "Spine1": "chest", "Neck": "neck",
           "Neck1": "neck1", "Head": "head"}
    for side, s in (("Left", "l"), ("Right", "r")):
        daz.update({f"{side}Shoulder": f"{s}Collar", f"{side}Arm": f"{s}Shldr", f"{side}ForeArm": f"{s}ForeArm",
                    f"{side}Hand": f"{s}Hand", f"{side}UpLeg": f"{s}Thigh", f"{side}Leg": f"{s}Shin",
                    f"{side}Foot": f"{s}Foot", f"{side}ToeBase": f"{s}Toe", f"{side[0]}HipJoint": f"{s}Buttock"})
    for jt in J:
        jt.name = daz[jt.name]
    data = np.zeros((3, n_channels(J)))
    data[:, 1] = 17
    t = read_take(write(tmp_path, "daz.bvh", J, data))
    assert t.meta["convention"] == "cgspeed_daz" and t.n_frames == 2
    np.testing.assert_allclose(rot.angle_between(t.segment_quats, rot.identity()), 0, atol=1e-5)
    # Daz has no mapped toe: the Toe segment moves with the foot, its origin at the foot's child joint.
    np.testing.assert_allclose(t.offsets_m[I["LeftToe"]], np.array([0, -0.106, -0.039]) / np.hypot(0.106, 0.039)
                               * 2.3 * 0.0254 / 0.45, atol=1e-5)
    # Two spine joints (abdomen, chest) for four segments: L3 and T12 are interpolated.
    assert "abdomen2" not in str(B.maps.CONVENTIONS["cgspeed_daz"]["map"])


# ---------------------------------------------------------------- real files

def _fk(t):
    return body.forward_kinematics(t.segment_quats, t.offsets_m, t.root_pos_m)


def _source_error(path, t):
    """Max FK error (m) per mapped segment against the source joint positions."""
    m = B.bvh_motion(B.parse_bvh(path))
    d = 1 if t.meta["dropped_first_frame"] else 0
    w = np.asarray(t.meta["source_to_core"])
    table = B.maps.CONVENTIONS[t.meta["convention"]]["map"]
    fk = _fk(t)
    out = {}
    for seg, ref in table.items():
        o = ref if isinstance(ref, str) else ref[1]
        src = rot.rotate(w, m.pos[d:, m.index(o)]) * t.meta["units_m_per_unit"]
        out[seg] = float(np.linalg.norm(fk[:, I[seg]] - src, axis=1).max())
    return out


def _walk_checks(t):
    q, pos = t.segment_quats, _fk(t)
    assert (pos[:, I["LeftLowerLeg"], 2] < pos[:, I["LeftUpperLeg"], 2] - 0.2).mean() > 0.95  # knee below hip
    assert (pos[:, I["Head"], 2] > pos[:, I["Pelvis"], 2] + 0.3).mean() > 0.95
    # Left/right: the left knee is on +X in the pelvis frame; feet in front of their ankle.
    lk = rot.rotate(rot.conjugate(q[:, 0]), pos[:, I["LeftLowerLeg"]] - pos[:, 0])
    rk = rot.rotate(rot.conjugate(q[:, 0]), pos[:, I["RightLowerLeg"]] - pos[:, 0])
    assert np.median(lk[:, 0]) > 0.03 and np.median(rk[:, 0]) < -0.03
    # Knee flexion is a positive rotation about the thigh's +X (left) axis on both sides.
    for s in ("Left", "Right"):
        r = rot.log(rot.multiply(rot.conjugate(q[:, I[s + "UpperLeg"]]), q[:, I[s + "LowerLeg"]]))
        big = np.linalg.norm(r, axis=1) > np.radians(25)
        assert big.sum() > 5
        assert np.median(r[big, 0] / np.linalg.norm(r[big], axis=1)) > 0.9
    # Standing/walking legs are near the T-pose orientation (no 180° flips): median below 45° (toes 60°).
    legs = [I[s + p] for s in ("Left", "Right") for p in ("UpperLeg", "LowerLeg", "Foot")]
    rel = rot.angle_between(body.relative_to_pelvis(q[:, legs], q[:, 0]), rot.identity())
    assert np.degrees(np.median(rel, axis=0)).max() < 45
    toes = rot.angle_between(body.relative_to_pelvis(q[:, [I["LeftToe"], I["RightToe"]]], q[:, 0]), rot.identity())
    assert np.degrees(np.median(toes, axis=0)).max() < 60


def test_cc_base_both_roots(shared_data):
    ty = read_take(shared_data / "cmu_iclone/005/005_01.bvh")
    tz = read_take(shared_data / "cmu_iclone/002/002_01.bvh")
    for t, root in ((ty, "CC_Base_Hip"), (tz, "RL_BoneRoot")):
        assert t.meta["convention"] == "cc_base" and t.meta["root_joint"] == root
        assert t.meta["dropped_first_frame"] and t.fps == pytest.approx(60.0, rel=1e-3)
        _walk_checks(t)
        # One body for every CC_Base take: thigh 0.477 m, shank 0.498 m.
        assert np.linalg.norm(t.offsets_m[I["LeftLowerLeg"]]) == pytest.approx(0.477, abs=0.002)
        assert np.linalg.norm(t.offsets_m[I["LeftFoot"]]) == pytest.approx(0.498, abs=0.002)
        err = _source_error(t.source, t)
        assert max(err[s] for s in err if "Leg" in s or "Foot" in s or "Toe" in s) < 1e-3
        assert max(err.values()) < 0.01  # spine interpolation (L3) moves the upper body by a few mm
    np.testing.assert_allclose(ty.offsets_m, tz.offsets_m, atol=6e-3)  # one rig; motion-mean offsets
    assert ty.n_frames == 298 and tz.n_frames == 170


def test_cc_base_z_up_wrapper_agrees(shared_data, tmp_path):
    """A CC_Base Y-up take re-rooted under a Z-up RL_BoneRoot reads to the same segments."""
    f = B.parse_bvh(shared_data / "cmu_iclone/005/005_01.bvh")
    J = [B.BvhJoint("RL_BoneRoot", -1, np.zeros(3), ["Xposition", "Yposition", "Zposition",
                                                      "Zrotation", "Yrotation", "Xrotation"])]
    J += [B.BvhJoint(j.name, j.parent + 1, j.offset, j.channels, j.end_site) for j in f.joints]
    data = np.concatenate((np.zeros((60, 6)), f.data[:60]), axis=1)
    data[:, 5] = 90.0
    ty = B.read_bvh(write(tmp_path, "y.bvh", f.joints, f.data[:60], 1 / 60))
    tz = B.read_bvh(write(tmp_path, "z.bvh", J, data, 1 / 60))
    assert np.degrees(rot.angle_between(ty.segment_quats, tz.segment_quats)).max() < 0.01
    np.testing.assert_allclose(ty.root_pos_m, tz.root_pos_m, atol=1e-5)


def test_3dsmax_friendly(shared_data):
    p = shared_data / "cmu_bvh/3dsmax_friendly/131_02.bvh"
    t0 = time.perf_counter()
    t = read_take(p)
    assert time.perf_counter() - t0 < 1.0  # 10 s at 120 Hz
    assert t.meta["convention"] == "cgspeed_3dsmax" and t.fps == pytest.approx(120.0, rel=1e-3)
    assert t.n_frames in (1246, 1247)
    _walk_checks(t)
    err = _source_error(p, t)
    assert max(err[s] for s in err if "Leg" in s or "Foot" in s or "Toe" in s) < 1e-3
    assert max(err.values()) < 0.015
    # Arms hang down while walking (≈90° from the T-pose at the upper arms), the body stands upright.
    ua = np.degrees(rot.angle_between(t.segment_quats[:, [I["LeftUpperArm"], I["RightUpperArm"]]], rot.identity()))
    assert 60 < np.median(ua) < 120
    up = rot.rotate(t.segment_quats[:, I["T8"]], body.UP)
    assert np.median(up[:, 2]) > 0.9


def test_xsens_mvn_bvh(shared_data):
    # The export wrote the MVN T-pose over frame 0: it is detected as a jump and dropped.
    t = read_take(shared_data / "mvn/test_mocap.bvh")
    assert t.meta["convention"] == "xsens_mvn_bvh" and t.n_frames == 111 and t.meta["dropped_first_frame"]
    f = B.parse_bvh(shared_data / "mvn/test_mocap.bvh")
    m = B.bvh_motion(f)
    table = dict(B.maps.CONVENTIONS["xsens_mvn_bvh"]["map"])
    t0 = B.retarget(m, table, units_m=0.01, fps=60, name="x")
    # ... and that frame 0 is the Xsens T-pose: every segment within 15° of identity (the spine's own curve).
    assert np.degrees(rot.angle_between(t0.segment_quats[0], rot.identity())).max() < 15
    err = _source_error(t.source, t)
    assert max(err.values()) < 1e-3  # four spine joints: nothing interpolated


def test_root_without_position_channels_stands_on_the_floor(tmp_path):
    """Some exporters write rotations only: no root motion in the file, so the take has none (not the
    rest offset's pelvis at the floor) and the pipeline shows the body standing with its soles at z = 0."""
    from addon.core.network import Model
    from addon.core.body import standing_root
    from addon.core import grounding
    from addon.core.pipeline import estimate

    from .test_retarget import R3, random_motion

    J = skeleton("mb")
    data = random_motion(J)
    moving = B.read_bvh(write(tmp_path, "moving.bvh", J, data))
    assert moving.root_pos_m is not None and "root_motion" not in moving.meta
    J[0].channels = list(R3)
    t = B.read_bvh(write(tmp_path, "rot_only.bvh", J, data[:, 3:]))
    assert t.root_pos_m is None and "no position channels" in t.meta["root_motion"]
    np.testing.assert_allclose(t.segment_quats, moving.segment_quats, atol=1e-12)
    est = estimate(t, Model.load(), mode="none")
    # scored at the standing body's root; shown with the feet on the floor (the contact solve)
    np.testing.assert_allclose(est.source_root_m, np.tile(standing_root(t.offsets_m), (est.n_frames, 1)))
    assert est.source_root_m[0, 2] > 0.5 and est.knee_error is not None
    soles = grounding.sole_points(est.quats, est.offsets_m)[..., 2].min(axis=(1, 2)) + est.root_pos_m[:, 2]
    np.testing.assert_allclose(soles, 0.0, atol=1e-9)


def test_a_row_shifted_by_one_value_is_rejected(tmp_path):
    """Issue 17.6: a row one value short then one value long had the right total, so every channel of
    the rows between moved by one place. Each row is checked."""
    lines = _good(tmp_path, frames=4).read_text().splitlines()
    lines[-3] = lines[-3].rsplit(" ", 1)[0]          # frame 1: one value short
    lines[-2] = lines[-2] + " 0.000000"              # frame 2: one value long
    bad = tmp_path / "shifted.bvh"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(TakeError) as e:
        read_take(bad)
    assert e.value.line == len(lines) - 2 and "frame 1" in str(e.value) and "expected" in str(e.value)


@pytest.mark.parametrize("value", ["1e308", "-3e200", "2e7"])
def test_huge_values_are_rejected_with_the_line(tmp_path, value):
    """Issue 17.7: a finite 1e308 root position became inf keys and an exported BVH with inf."""
    lines = _good(tmp_path).read_text().splitlines()
    lines[-2] = value + lines[-2][lines[-2].index(" "):]
    bad = tmp_path / "huge.bvh"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(TakeError) as e:
        read_take(bad)
    assert e.value.line == len(lines) - 1 and "implausible" in str(e.value) and "frame 1" in str(e.value)


def test_windows_line_ends_a_rounded_frame_time_and_trailing_blank_lines(tmp_path):
    J = skeleton("mb")
    rng = np.random.default_rng(5)
    data = rng.uniform(-40, 40, size=(30, n_channels(J)))
    data[:, 1] = 17.0
    unix = write(tmp_path, "unix.bvh", J, data, ft=1 / 60)
    text = unix.read_text()
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame Time"))
    lines[k] = "Frame Time: 0.016667"  # 1/60 s as exporters round it
    dos = tmp_path / "dos.bvh"
    dos.write_bytes(("\r\n".join(lines) + "\r\n\r\n  \r\n").encode())
    a, b = B.parse_bvh(unix), B.parse_bvh(dos)
    np.testing.assert_array_equal(a.data, b.data)
    assert b.frame_time == 0.016667 and read_take(dos).fps == 60.0  # the whole rate, not 59.9988 Hz
    blank = tmp_path / "blank.bvh"  # a blank line between rows: the rows' path reads it as before
    blank.write_text("\n".join(lines[:k + 5] + [""] + lines[k + 5:]) + "\n")
    np.testing.assert_array_equal(B.parse_bvh(blank).data, a.data)
