"""Grounded motion (addon/core/grounding.py): contacts and root travel from the pose alone."""
from __future__ import annotations

import numpy as np
import pytest

from addon.core import body, grounding, metrics
from addon.core import rotations as rot
from scripts.devkit import synthetic

FPS = 60.0


def _path(xy: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(xy[:, :2], axis=0), axis=1).sum())


@pytest.fixture(scope="module")
def walk():
    return synthetic.walking_take(20.0)


def test_synthetic_walk_root_recovered_within_5_percent(walk):
    """The synthetic walk's root keeps its stance foot still (by gait phase); the solver sees only the pose."""
    ref = walk.root_pos_m
    sol = grounding.solve(walk.segment_quats, walk.offsets(), FPS, start_xy=ref[0])
    length = _path(ref)
    assert length > 20.0  # it walks
    assert abs(_path(sol.root_m) - length) < 0.05 * length
    assert np.linalg.norm(sol.root_m[-1, :2] - ref[-1, :2]) < 0.05 * length
    # the height comes from the legs: the lowest sole point is on the floor, never below it
    np.testing.assert_allclose(sol.root_m[:, 2], ref[:, 2], atol=1e-9)


def test_no_foot_below_the_floor_and_planted_feet_do_not_slide(walk):
    sol = grounding.solve(walk.segment_quats, walk.offsets(), FPS)
    soles = grounding.sole_points(walk.segment_quats, walk.offsets())[..., 2] + sol.root_m[:, None, None, 2]
    assert soles.min() > -1e-9
    planted = metrics.planted_frames(walk.segment_quats, walk.offsets(), walk.root_pos_m, FPS)
    own = metrics.foot_skate(walk.segment_quats, walk.offsets(), walk.root_pos_m, planted, FPS)
    skate = metrics.foot_skate(walk.segment_quats, walk.offsets(), sol.root_m, planted, FPS)
    assert skate < 1.5 * own


def test_hand_over_between_feet_has_no_pop(walk):
    """The root's horizontal speed changes smoothly: no frame jumps more than a walking stride allows."""
    sol = grounding.solve(walk.segment_quats, walk.offsets(), FPS)
    v = np.diff(sol.root_m[:, :2], axis=0) * FPS
    assert np.abs(v).max() < 3.0                       # m/s: never a jump
    assert np.abs(np.diff(v, axis=0)).max() * FPS < 60.0  # m/s²: accelerations of a walk, not of a pop


def test_contacts_alternate_in_walking(walk):
    sol = grounding.solve(walk.segment_quats, walk.offsets(), FPS)
    c = sol.contacts
    assert c.shape == (walk.n_frames, 2) and c.min() >= 0.0 and c.max() <= 1.0
    left_only = (c[:, 0] > 0.5) & (c[:, 1] < 0.5)
    right_only = (c[:, 1] > 0.5) & (c[:, 0] < 0.5)
    assert left_only.mean() > 0.05 and right_only.mean() > 0.05


def test_step_form_equals_whole_take(walk):
    q = walk.segment_quats[:400]
    valid = np.ones(400, bool)
    valid[150:190] = False  # a dropped sensor
    valid[:3] = False       # and a take that starts with a gap
    whole = grounding.solve(q, walk.offsets(), FPS, valid=valid, start_xy=np.array([0.3, -0.2]))
    step = grounding.RootStep(walk.offsets(), FPS, start_xy=np.array([0.3, -0.2]))
    out = [step.step(q[i], bool(valid[i])) for i in range(len(q))]
    np.testing.assert_allclose(np.array([r for r, _ in out]), whole.root_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array([c for _, c in out]), whole.contacts, rtol=0, atol=1e-9)


def test_a_gap_holds_the_contacts_and_the_root_does_not_jump(walk):
    q = walk.segment_quats[:400]
    valid = np.ones(400, bool)
    valid[150:190] = False
    sol = grounding.solve(q, walk.offsets(), FPS, valid=valid)
    assert np.array_equal(sol.contacts[150:190], np.repeat(sol.contacts[149:150], 40, axis=0))
    jumps = np.linalg.norm(np.diff(sol.root_m[:, :2], axis=0), axis=1)
    assert jumps[148:191].max() < 3.0 / FPS


def test_a_take_that_starts_mid_stride(walk):
    full = grounding.solve(walk.segment_quats, walk.offsets(), FPS)
    start = 47  # somewhere in a single stance
    late = grounding.solve(walk.segment_quats[start:], walk.offsets(), FPS, start_xy=full.root_m[start])
    travelled = _path(walk.root_pos_m[start:])
    assert np.linalg.norm(late.root_m[-1, :2] - full.root_m[-1, :2]) < 0.03 * travelled


def _standing(n: int, seed: int = 0) -> np.ndarray:
    """A minute of standing with the weight shifting from foot to foot and a little real-looking noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    sway = np.radians(3.0) * np.sin(2 * np.pi * 0.2 * t)
    q = rot.identity((n, body.N_SEGMENTS))
    roll = rot.from_axis_angle(np.array([0.0, 1.0, 0.0]), sway)  # the pelvis rolls over one foot, then the other
    for s in range(body.N_SEGMENTS):
        q[:, s] = roll
    for leg in ("Left", "Right"):
        for seg in ("UpperLeg", "LowerLeg", "Foot", "Toe"):
            q[:, body.INDEX[leg + seg]] = rot.identity((n,))  # the legs stay vertical: one hip, then the other, rises
    noise = rot.exp(rng.normal(scale=np.radians(0.3), size=(n, body.N_SEGMENTS, 3)))
    return rot.multiply(q, noise)


def test_standing_still_does_not_drift():
    q = _standing(int(60 * FPS))
    sol = grounding.solve(q, body.default_offsets(), FPS)
    assert np.linalg.norm(sol.root_m[-1, :2] - sol.root_m[0, :2]) < 0.02
    assert np.abs(sol.root_m[:, :2]).max() < 0.05
    assert sol.contacts.mean() > 0.5  # both feet are on the floor


def test_lying_has_no_contact_and_the_root_holds():
    n = 300
    lying = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)  # the whole T-pose tipped onto its back
    rng = np.random.default_rng(1)
    q = rot.multiply(np.broadcast_to(lying, (n, body.N_SEGMENTS, 4)),
                     rot.exp(rng.normal(scale=np.radians(5.0), size=(n, body.N_SEGMENTS, 3))))
    sol = grounding.solve(q, body.default_offsets(), FPS)
    assert sol.contacts.max() < 0.05
    assert np.abs(sol.root_m[:, :2] - sol.root_m[:1, :2]).max() < 1e-9


def test_sitting_fades_the_support():
    """Thighs horizontal, shanks down: the pelvis is a shank's length above the floor, no foot carries it."""
    n = 120
    q = rot.identity((n, body.N_SEGMENTS))
    flex = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)  # thighs forward
    for leg in ("Left", "Right"):
        q[:, body.INDEX[leg + "UpperLeg"]] = flex
    sol = grounding.solve(q, body.default_offsets(), FPS)
    assert sol.contacts.max() < 0.05


def test_ground_metrics_on_a_known_case(walk):
    q, o, r = walk.segment_quats, walk.offsets(), walk.root_pos_m
    own = metrics.ground_scores(q, r, q, r, o, FPS)
    assert own["root_drift_m_per_m"] == 0.0 and own["floor_penetration_m"] == 0.0
    still = np.tile(r[:1], (len(r), 1))
    in_place = metrics.ground_scores(q, still, q, r, o, FPS)
    assert in_place["root_drift_m_per_m"] > 0.7  # never left the start: the whole (turning) path's span is the error
    sunk = r - np.array([0.0, 0.0, 0.05])
    assert metrics.ground_scores(q, sunk, q, r, o, FPS)["floor_penetration_m"] == pytest.approx(0.05, abs=1e-9)
    short = metrics.root_drift(r[:10], r[:10], q[:10, 0], q[:10, 0])
    assert np.isnan(short[0])  # a path under a metre has no drift per metre


def test_real_walks_on_their_own_pose(shared_data):
    """On the real walks' own (reference) pose the solve keeps planted feet as still as the capture
    does and follows the captured path (CMU 6's walk: regular gait; 131: a stylised crouched one)."""
    from addon.core.readers import read_take
    from addon.core.take import resample

    for f, drift_max in (("cmu_iclone/006/006_01.bvh", 0.15), ("cmu_bvh/3dsmax_friendly/131_01.bvh", 0.08)):
        t = resample(read_take(shared_data / f), FPS)
        q, o, r = t.segment_quats, t.offsets(), t.root_pos_m
        sol = grounding.solve(q, o, FPS, start_xy=r[0])
        s = metrics.ground_scores(q, sol.root_m, q, r, o, FPS)
        own = metrics.ground_scores(q, r, q, r, o, FPS)
        assert s["foot_skate_m_s"] < 1.5 * own["foot_skate_m_s"], f
        assert s["root_drift_m_per_m"] < drift_max, f
        assert s["floor_penetration_m"] == 0.0


# ----------------------------------------------------------------------------- foot lock (issue 16)

LOCK_TAKES = ("cmu_bvh/3dsmax_friendly/131_02.bvh", "cmu_iclone/002/002_01.bvh", "cmu_iclone/006/006_01.bvh")


def _locked(q, o, root, fps):
    step = np.zeros((len(q), 2))
    step[1:] = np.diff(root[:, :2], axis=0)
    g = grounding.lock_steps(grounding.sole_points(q, o), step, fps, grounding.leg_length(o))
    out = root.copy()
    out[:, :2] = root[0, :2] + g.root_m[:, :2]
    return out, g


@pytest.mark.parametrize("name", LOCK_TAKES)
def test_foot_lock_removes_a_slide_on_real_walks(shared_data, name):
    """A real walk whose root slides (0.1 m and 0.06 m sines, ~0.5 m/s): planted feet stop sliding, the
    travel stays the walk's, the height is untouched."""
    from addon.core import readers

    t = readers.read_take(shared_data / name)
    q, r, o, fps = t.segment_quats, t.root_pos_m, t.offsets(), t.fps
    s = np.arange(len(q)) / fps
    slid = r.copy()
    slid[:, 0] += 0.10 * np.sin(2 * np.pi * 0.8 * s)
    slid[:, 1] += 0.06 * np.sin(2 * np.pi * 1.3 * s + 1.0)
    planted = metrics.planted_frames(q, o, r, fps)
    before = metrics.foot_skate(q, o, slid, planted, fps)
    own = metrics.foot_skate(q, o, r, planted, fps)
    locked, g = _locked(q, o, slid, fps)
    after = metrics.foot_skate(q, o, locked, planted, fps)
    assert before > 0.4
    assert after < 0.25 * before and after < 1.1 * own
    assert abs(_path(locked) - _path(r)) < 0.2 * _path(r)
    assert g.contacts.min() >= 0.0 and g.contacts.max() <= 1.0
    np.testing.assert_array_equal(locked[:, 2], slid[:, 2])


def test_foot_lock_keeps_the_animations_travel_in_flight():
    """Without support (the feet far from the floor below the pelvis: lying, flying) the own travel is kept."""
    walk = synthetic.walking_take(3.0)
    q, o = walk.segment_quats, walk.offsets()
    pts = grounding.sole_points(q, o) * 0.4  # legs pulled up: the lowest sole point ~0.4 leg lengths below
    own = np.zeros((len(q), 2))
    own[1:, 0] = 0.02
    g = grounding.lock_steps(pts, own, FPS, grounding.leg_length(o))
    np.testing.assert_allclose(g.root_m[:, 0], 0.02 * np.arange(len(q)), atol=1e-9)
    assert g.contacts.max() == 0.0
