"""The leg pin of the contacts root mode (grounding.pin_legs): planted feet held by re-aiming thigh and shin."""
from __future__ import annotations

import numpy as np
import pytest

from addon.core import body, grounding, metrics
from addon.core import rotations as rot

FPS = 60.0
LEGS = [body.INDEX[s] for s in ("LeftUpperLeg", "LeftLowerLeg", "RightUpperLeg", "RightLowerLeg")]


def test_hold_offsets_is_the_recursion():
    """Running sums within held runs and a geometric decay between them give the frame-by-frame recursion."""
    rng = np.random.default_rng(0)
    n = 2000
    push = rng.normal(scale=0.01, size=(n, 2, 2))
    held = np.repeat(rng.random((n // 40, 2)) < 0.6, 40, axis=0)
    held[:3] = True  # a run from frame 0
    push[~held] = 0.0
    for leak in (1.0, 0.99):
        got = grounding.hold_offsets(push, held, 0.9, leak)
        want = np.zeros_like(push)
        cur = np.zeros((2, 2))
        for t in range(n):
            cur = np.where(held[t][:, None], leak * cur - push[t], 0.9 * cur)
            want[t] = cur
        np.testing.assert_allclose(got, want, atol=1e-12)


def _leg(rng, n):
    o = body.default_offsets()
    up, lo, ft = (body.INDEX[s] for s in ("LeftUpperLeg", "LeftLowerLeg", "LeftFoot"))
    qu = rot.exp(rng.normal(scale=0.4, size=(n, 3)))
    ql = rot.multiply(qu, rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), rng.uniform(0.1, 1.2, n)))
    hip = rng.normal(size=(n, 3))
    knee = hip + rot.rotate(qu, o[lo])
    ankle = knee + rot.rotate(ql, o[ft])
    return o, (lo, ft), qu, ql, hip, knee, ankle


def test_two_bone_reaches_the_target_and_leaves_a_reached_leg_alone():
    rng = np.random.default_rng(1)
    o, (lo, ft), qu, ql, hip, knee, ankle = _leg(rng, 500)
    target = ankle + rng.normal(scale=0.05, size=ankle.shape)
    nu, nl = grounding.two_bone(qu, ql, hip, knee, ankle, target)
    reached = hip + rot.rotate(nu, o[lo]) + rot.rotate(nl, o[ft])
    l1, l2 = np.linalg.norm(o[lo]), np.linalg.norm(o[ft])
    d = np.linalg.norm(target - hip, axis=1)
    ok = (d < l1 + l2 - 1e-3) & (d > abs(l1 - l2) + 1e-3)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(reached[ok], target[ok], atol=1e-9)
    # out of reach: the leg straightens towards the target
    far = d >= l1 + l2
    along = np.einsum("fi,fi->f", reached[far] - hip[far], target[far] - hip[far]) / d[far]
    np.testing.assert_allclose(along, l1 + l2, atol=1e-9)
    su, sl = grounding.two_bone(qu, ql, hip, knee, ankle, ankle)
    np.testing.assert_allclose(su, qu, atol=1e-12)
    np.testing.assert_allclose(sl, ql, atol=1e-12)


def _double_support(n: int) -> np.ndarray:
    """Standing on both feet while the estimate's left leg sways at the hip (±5° at 0.5 Hz), as a network's leg
    error does: the root can keep one foot still, not both."""
    q = rot.identity((n, body.N_SEGMENTS))
    turn = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(5.0) * np.sin(np.pi * np.arange(n) / FPS))
    for seg in ("LeftUpperLeg", "LeftLowerLeg"):
        q[:, body.INDEX[seg]] = turn
    return q


def _ankle_speed(q, o, root) -> np.ndarray:
    ank = body.forward_kinematics(q, o, root)[:, [body.INDEX["LeftFoot"], body.INDEX["RightFoot"]], :2]
    return np.linalg.norm(np.diff(ank, axis=0), axis=-1) * FPS


def test_both_feet_hold_in_double_support():
    o = body.default_offsets()
    q = _double_support(int(8 * FPS))
    sol = grounding.solve(q, o, FPS)
    assert (sol.contacts > grounding.PIN_FULL).all()  # both feet down throughout
    pinned, root = grounding.pin_legs(q, o, sol.root_m, sol.contacts, FPS)
    before, after = _ankle_speed(q, o, sol.root_m), _ankle_speed(pinned, o, root)
    assert before.mean(axis=0).min() > 0.01  # each foot slid (m/s)
    # held against the slide of the last PIN_LEAK_S: what is left is the slide low-passed at that time constant
    w = np.pi * grounding.PIN_LEAK_S
    assert after.mean() < 1.5 / np.hypot(1.0, w) * before.mean()
    changed = np.flatnonzero(np.abs(pinned - q).max(axis=(0, 2)) > 0)
    assert set(changed.tolist()) <= set(LEGS)  # feet, toes and the rest keep their orientations
    soles = grounding.sole_points(pinned, o)[..., 2].min(axis=(1, 2)) + root[:, 2]
    np.testing.assert_allclose(soles, 0.0, atol=1e-12)  # the lowest sole point on the floor (to rounding)


def test_no_contact_no_change():
    o = body.default_offsets()
    q = _double_support(200)
    sol = grounding.solve(q, o, FPS)
    pinned, root = grounding.pin_legs(q, o, sol.root_m, np.zeros_like(sol.contacts), FPS)
    assert np.array_equal(pinned, q) and np.array_equal(root, sol.root_m)


def test_the_estimates_of_real_walks_slide_less_and_keep_their_knee_error(shared_data):
    """The test walks (CMU 6's regular walk, two of 131's stylised ones), RTS: the pinned legs (contacts root)
    against the same pose without the pin (measured: skate 0.127 -> 0.087 m/s, knee error 0.0814 -> 0.0813 m)."""
    from addon.core import pipeline
    from addon.core.network import Model
    from addon.core.readers import read_take

    model = Model.load()
    rows = []
    for name in ("cmu_iclone/006/006_01.bvh", "cmu_bvh/3dsmax_friendly/131_01.bvh", "cmu_bvh/3dsmax_friendly/131_02.bvh"):
        t = read_take(shared_data / name)
        pinned = pipeline.estimate(t, model, "rts", root="contacts")
        free = pipeline.estimate(t, model, "rts", root="in_place")  # the same smoothed pose, not pinned
        sol = grounding.solve(free.quats, free.offsets_m, free.fps, start_xy=free.source_root_m[0])
        unpinned = metrics.ground_scores(free.quats, sol.root_m, free.reference_quats, free.source_root_m,
                                         free.reference_offsets_m, free.fps)
        m = pinned.metrics
        assert m["floor_penetration_m"] < 1e-12
        rows.append((unpinned["foot_skate_m_s"], m["foot_skate_m_s"], free.metrics["knee_error_m"], m["knee_error_m"]))
    skate_free, skate_pinned, knee_free, knee_pinned = np.mean(rows, axis=0)
    assert skate_pinned < 0.8 * skate_free, rows
    assert knee_pinned < knee_free + 0.002, rows


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__])
