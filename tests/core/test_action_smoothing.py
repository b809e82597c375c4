"""addon.core.action_smoothing: curve evaluation, Euler round trips without flips, SO(3) smoothing, the linear filter."""
from __future__ import annotations

import math

import numpy as np
import pytest

from addon.core import action_smoothing as acs
from addon.core import rotations as rot
from addon.core import smoothing
from addon.core.filter import covariance


def _walk(F=600, B=6, fps=60.0, seed=0, noise_deg=2.0):
    rng = np.random.default_rng(seed)
    t = np.arange(F) / fps
    axis = rng.normal(size=(B, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    clean = rot.exp(axis * (1.2 * np.sin(2 * np.pi * 0.8 * t[:, None] + rng.uniform(0, 6, B)))[..., None])
    noisy = rot.multiply(clean, rot.exp(rng.normal(scale=math.radians(noise_deg), size=(F, B, 3))))
    return clean, noisy


@pytest.mark.parametrize("order", acs.EULER_ORDERS)
def test_euler_round_trip_and_blender_convention(order):
    rng = np.random.default_rng(1)
    e = rng.uniform(-3.0, 3.0, size=(200, 3))
    q = acs.euler_to_quat(e, order)
    # Blender: order applied first to last, R = R_last · R_mid · R_first (checked against mathutils in tests/blender)
    i = {"X": 0, "Y": 1, "Z": 2}
    ref = rot.identity((200,))
    for a in order:
        ax = np.zeros(3)
        ax[i[a]] = 1.0
        ref = rot.multiply(rot.from_axis_angle(ax, e[:, i[a]]), ref)
    assert np.allclose(np.abs(np.sum(q * ref, -1)), 1.0, atol=1e-12)
    assert np.allclose(acs.quat_to_euler(q, order, near=e), e, atol=1e-9)  # the same branch and turn back
    back = acs.quat_to_euler(q, order)
    assert np.allclose(np.abs(np.sum(acs.euler_to_quat(back, order) * q, -1)), 1.0, atol=1e-12)


def test_quat_to_euler_follows_the_curves_turns_and_branch():
    e = np.stack([np.linspace(0, 4 * np.pi, 300), 0.3 * np.sin(np.linspace(0, 9, 300)), np.linspace(0, -3 * np.pi, 300)], -1)
    q = acs.euler_to_quat(e, "ZXY")
    assert acs.euler_flips(e) == 0
    out = acs.quat_to_euler(q, "ZXY", near=e)
    assert np.allclose(out, e, atol=1e-9) and acs.euler_flips(out) == 0
    assert acs.euler_flips(acs.quat_to_euler(q, "ZXY")) > 0  # principal angles wrap: what near= prevents
    alt = e + np.array([np.pi, 0.0, np.pi])
    alt[:, 1] = np.pi - e[:, 1]  # the other branch is the same rotation ...
    assert np.allclose(np.abs(np.sum(acs.euler_to_quat(alt, "XYZ") * acs.euler_to_quat(e, "XYZ"), -1)), 1, atol=1e-9)
    out_alt = acs.quat_to_euler(acs.euler_to_quat(alt, "XYZ"), "XYZ", near=alt)
    assert np.allclose(out_alt, alt, atol=1e-9)  # ... and is kept when the curves are on it


def test_bad_order_and_modes():
    with pytest.raises(ValueError, match="Euler order"):
        acs.euler_to_quat(np.zeros(3), "XXY")
    with pytest.raises(ValueError, match="confidence"):
        acs.check_mode("rts_conf")
    assert set(acs.MODES) >= {"kalman", "rts"} and "kalman_conf" not in acs.MODES


def test_evaluate_curve_linear_constant_and_extrapolation():
    co = np.array([[1.0, 0.0], [3.0, 2.0], [5.0, 2.0], [6.0, -1.0]])
    interp = np.array([acs.INTERP_LINEAR, acs.INTERP_CONSTANT, acs.INTERP_LINEAR, acs.INTERP_LINEAR])
    f = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.5, 6.0, 8.0])
    v = acs.evaluate_curve(co, f, interp)
    assert np.allclose(v, [0.0, 0.0, 1.0, 2.0, 2.0, 0.5, -1.0, -1.0])
    v = acs.evaluate_curve(co, f, interp, extrapolation="LINEAR")
    assert v[0] == pytest.approx(-1.0) and v[-1] == pytest.approx(-7.0)
    with pytest.raises(acs.Unsupported):
        acs.evaluate_curve(co, f, np.array([12, 1, 1, 1]))  # SINE easing


def test_evaluate_curve_bezier_matches_a_straight_line_and_is_monotonic_in_x():
    # handles on the chord at thirds: the Bézier is the straight line
    co = np.array([[0.0, 0.0], [3.0, 3.0]])
    hl = np.array([[-1.0, -1.0], [2.0, 2.0]])
    hr = np.array([[1.0, 1.0], [4.0, 4.0]])
    interp = np.full(2, acs.INTERP_BEZIER)
    f = np.linspace(0, 3, 13)
    assert np.allclose(acs.evaluate_curve(co, f, interp, hl, hr), f, atol=1e-9)
    # flat handles (ease in/out): symmetric S curve, halfway at the middle
    hl = np.array([[-1.0, 0.0], [2.0, 3.0]])
    hr = np.array([[1.0, 0.0], [4.0, 3.0]])
    v = acs.evaluate_curve(co, f, interp, hl, hr)
    assert v[6] == pytest.approx(1.5, abs=1e-9) and np.all(np.diff(v) >= 0) and v[1] < f[1]


def test_smooth_rotations_is_unit_continuous_and_closer_to_the_clean_motion():
    clean, noisy = _walk()
    flipped = noisy * np.where(np.random.default_rng(3).random(noisy.shape[:2]) < 0.3, -1.0, 1.0)[..., None]
    for mode, strength, gain in (("kalman", 0.2, 0.8), ("rts", 0.5, 0.6)):
        out = acs.smooth_rotations(flipped * 1.7, mode, strength, 60.0)  # any signs and norms in
        assert np.max(np.abs(np.linalg.norm(out, axis=-1) - 1.0)) < 1e-9
        assert np.all(np.sum(out[1:] * out[:-1], -1) > 0)  # sign-continuous
        assert np.all(np.sum(out[0] * flipped[0], -1) > 0)  # first frame on the input's side
        assert acs.angle_error_deg(out, clean).mean() < gain * acs.angle_error_deg(noisy, clean).mean()
    rts = acs.smooth_rotations(noisy, "rts", 0.5, 60.0)
    assert abs(acs.rotation_lag(rts, clean)) < 0.5
    assert acs.rotation_jitter(rts, 60).mean() < 0.05 * acs.rotation_jitter(noisy, 60).mean()


def test_strength_orders_the_smoothing_and_equals_smoothing_smooth():
    _, noisy = _walk(seed=2)
    j = [acs.rotation_jitter(acs.smooth_rotations(noisy, "rts", s, 60.0, despike=False), 60).mean() for s in (0.2, 0.5, 0.8)]
    assert j[0] > j[1] > j[2]
    direct = smoothing.smooth(noisy, "rts", 0.4, 60.0, acs.generic_params(noisy.shape[1]))
    assert np.allclose(acs.smooth_rotations(noisy, "rts", 0.4, 60.0, despike=False), direct, atol=1e-12)


def test_generic_params_cutoff_is_documented():
    """The module docstring's −3 dB cutoffs of the steady-state smoother (18 / 4.9 / 1.2 Hz at 60 fps) hold within 10 %."""
    for fps in (30.0, 60.0, 120.0):
        for s, hz in ((0.0, 18.0), (0.25, 9.5), (0.5, 4.9), (0.75, 2.5), (1.0, 1.2)):
            if hz >= 0.5 * fps:
                continue
            p = acs.generic_params(1)
            q = p.sigma_a2[0, 0] * smoothing.strength_to_q_scale(s) / fps**4
            k0, k1 = covariance.steady_state_gains(p.r_var[0, 0], q)
            w = 2 * np.pi * np.linspace(0.001, fps / 2, 100000) / fps
            z = np.exp(1j * w)
            # α-β filter transfer function, forward then backward (RTS ≈ |H|² in steady state)
            h = (k0 * z * z + (k1 - k0) * z) / (z * z + (k0 + k1 - 2) * z + (1 - k0))
            mag2 = np.abs(h) ** 2
            fc = w[np.argmax(mag2 < 0.5)] * fps / (2 * np.pi)
            assert fc == pytest.approx(hz, rel=0.1), (fps, s, fc)


def test_spikes_are_found_and_bridged():
    clean, noisy = _walk(F=800, B=4, seed=4)
    spiky = noisy.copy()
    rng = np.random.default_rng(5)
    at = rng.choice(np.arange(5, 795), size=(8, 4), replace=False)
    for b in range(4):
        axis = rng.normal(size=(8, 3))
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        spiky[at[:, b], b] = rot.multiply(spiky[at[:, b], b], rot.exp(axis * math.radians(20)))
    found = acs.find_spikes(spiky)
    truth = np.zeros(found.shape, bool)
    for b in range(4):
        truth[at[:, b], b] = True
    assert np.count_nonzero(found & truth) >= 0.9 * truth.sum() and np.count_nonzero(found & ~truth) <= 2
    assert not acs.find_spikes(clean).any()
    e_on = acs.angle_error_deg(acs.smooth_rotations(spiky, "rts", 0.5, 60.0), clean).mean()
    e_off = acs.angle_error_deg(acs.smooth_rotations(spiky, "rts", 0.5, 60.0, despike=False), clean).mean()
    assert e_on < 0.95 * e_off


def _linear_cv_rts(x, fps, strength, causal=False):
    """A plain constant-velocity Kalman filter + RTS smoother per channel (the textbook loop)."""
    p = acs.generic_params(1)
    dt = 1.0 / fps
    q = p.sigma_a2[0, 0] * smoothing.strength_to_q_scale(strength)
    r = p.r_var[0, 0]
    A = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    out = np.empty_like(x)
    for c in range(x.shape[1]):
        m = np.array([x[0, c], 0.0])
        P = np.diag([covariance.P0_ANGLE_VAR, (covariance.P0_OMEGA_SD) ** 2])
        ms, Ps, mp, Pp = [], [], [], []
        for t in range(x.shape[0]):
            if t:
                m, P = A @ m, A @ P @ A.T + Q
            mp.append(m)
            Pp.append(P)
            k = P[:, 0] / (P[0, 0] + r)
            m = m + k * (x[t, c] - m[0])
            P = P - np.outer(k, P[0])
            ms.append(m)
            Ps.append(P)
        if causal:
            out[:, c] = [v[0] for v in ms]
            continue
        s = ms[-1]
        res = [s]
        for t in range(x.shape[0] - 2, -1, -1):
            G = Ps[t] @ A.T @ np.linalg.inv(Pp[t + 1])
            s = ms[t] + G @ (s - mp[t + 1])
            res.append(s)
        out[:, c] = [v[0] for v in res[::-1]]
    return out


def test_smooth_linear_is_the_linear_constant_velocity_filter():
    rng = np.random.default_rng(6)
    F = 300
    x = np.stack([np.cumsum(np.cumsum(rng.normal(size=F))) * 1e-3, 5.0 + np.sin(np.arange(F) / 9), np.full(F, 2.0)], -1)
    x[:, :2] += rng.normal(scale=0.02, size=(F, 2))
    for mode, causal in (("rts", False), ("kalman", True)):
        got = acs.smooth_linear(x, mode, 0.5, 60.0)
        ref = _linear_cv_rts(x, 60.0, 0.5, causal)
        scale = np.ptp(x, axis=0) + 1e-12
        assert np.max(np.abs(got - ref) / scale) < 1e-6, mode  # the same filter, to rounding
        assert np.array_equal(got[:, 2], x[:, 2])  # a constant channel stays as it is
    y = acs.smooth_linear(1000.0 * x, "rts", 0.5, 60.0)
    assert np.allclose(y, 1000.0 * acs.smooth_linear(x, "rts", 0.5, 60.0), rtol=1e-9, atol=1e-9)  # unit-free


def test_at_frames_and_values_at_between_grid_frames():
    q = rot.exp(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.2], [0.0, 0.0, 0.4]]))
    out = acs.at_frames(q, 10.0, np.array([10.0, 10.5, 12.0, 13.0, 9.0]))
    assert np.allclose(out[1], rot.exp(np.array([0.0, 0.0, 0.1])))
    assert np.allclose(out[2], q[2]) and np.allclose(out[3], q[2]) and np.allclose(out[4], q[0])
    v = acs.values_at(np.array([0.0, 1.0, 4.0]), 1.0, np.array([1.5, 2.75]))
    assert np.allclose(v, [0.5, 3.25])


def test_empty_and_short_inputs():
    assert acs.smooth_rotations(np.zeros((0, 3, 4))).shape == (0, 3, 4)
    assert not acs.find_spikes(rot.identity((3, 2))).any()
    assert acs.euler_flips(np.zeros((1, 3))) == 0


# ----------------------------------------------------------------------------- per-bone strengths


def _mixed_bones(frames=900, fps=60.0, seed=3):
    """Three bones with the same 2° noise: nearly still, a slow sway, a fast spin (a thumb)."""
    t = np.arange(frames) / fps
    rng = np.random.default_rng(seed)
    still = rot.exp(np.stack([0.02 * np.sin(0.3 * t), 0 * t, 0 * t], -1))
    sway = rot.exp(np.stack([0.4 * np.sin(2 * np.pi * 0.5 * t), 0.2 * np.cos(2 * np.pi * 0.3 * t), 0 * t], -1))
    spin = rot.exp(np.stack([1.2 * np.sin(2 * np.pi * 3.0 * t), 0.6 * np.sin(2 * np.pi * 4.5 * t), 0 * t], -1))
    clean = np.stack([still, sway, spin], axis=1)
    noisy = rot.multiply(clean, rot.exp(rng.normal(scale=math.radians(2.0), size=clean.shape[:2] + (3,))))
    return clean, noisy, fps


def test_bone_strengths_follow_each_bones_motion():
    clean, noisy, fps = _mixed_bones()
    s = acs.bone_strengths(noisy, "rts", acs.DEFAULT_STRENGTH, fps)
    assert s.shape == (3,) and np.all((0 <= s) & (s <= 1))
    assert s[0] > s[1] > s[2]  # the still bone smoothed most, the spinning one least
    assert s[0] - s[2] > 0.3


def test_per_bone_strengths_beat_the_best_single_strength():
    clean, noisy, fps = _mixed_bones()
    per = acs.smooth_rotations(noisy, "rts", acs.bone_strengths(noisy, "rts", acs.DEFAULT_STRENGTH, fps), fps)
    err = acs.angle_error_deg(per, clean).mean()
    single = min(acs.angle_error_deg(acs.smooth_rotations(noisy, "rts", float(x), fps), clean).mean()
                 for x in np.arange(0.0, 1.01, 0.05))
    assert err < 0.85 * single
    np.testing.assert_allclose(np.linalg.norm(per, axis=-1), 1.0, atol=1e-9)


def test_the_slider_shifts_every_bones_choice_and_one_value_is_the_plain_strength():
    clean, noisy, fps = _mixed_bones()
    base = acs.bone_strengths(noisy, "rts", acs.DEFAULT_STRENGTH, fps)
    np.testing.assert_allclose(acs.bone_strengths(noisy, "rts", acs.DEFAULT_STRENGTH - 0.2, fps),
                               np.clip(base - 0.2, 0, 1))
    same = acs.smooth_rotations(noisy, "rts", np.full(3, 0.3), fps)
    np.testing.assert_allclose(same, acs.smooth_rotations(noisy, "rts", 0.3, fps), atol=1e-9)
    with pytest.raises(ValueError, match="per-bone strengths"):
        acs.smooth_rotations(noisy, "rts", np.full(2, 0.3), fps)


def test_bone_strengths_on_long_takes_read_windows_only():
    """A long take is cross-validated on a few windows: the same choice as on the whole take, to a grid step."""
    clean, noisy, fps = _mixed_bones(frames=6000)
    s = acs.bone_strengths(noisy, "rts", acs.DEFAULT_STRENGTH, fps)
    assert acs._windows(noisy, acs.CV_WINDOW_FRAMES, acs.CV_WINDOWS).shape == (acs.CV_WINDOW_FRAMES, 3 * acs.CV_WINDOWS, 4)
    short = acs.bone_strengths(noisy[:900], "rts", acs.DEFAULT_STRENGTH, fps)
    np.testing.assert_allclose(s, short, atol=0.1)


def test_smooth_linear_per_channel_strengths():
    """A still channel and a fast one with the same noise: each gets its own strength, both closer to the
    clean values than one strength for both."""
    rng = np.random.default_rng(5)
    t = np.arange(1200) / 60.0
    clean = np.stack([0.001 * t, 0.4 * np.sin(2 * np.pi * 2.5 * t)], -1)
    noisy = clean + rng.normal(scale=0.01, size=clean.shape)
    per = acs.smooth_linear(noisy, "rts", acs.DEFAULT_STRENGTH, 60.0, per_channel=True)
    err = np.abs(per - clean).mean(0)
    best_one = min((np.abs(acs.smooth_linear(noisy, "rts", float(x), 60.0) - clean).mean(0) for x in np.arange(0, 1.01, 0.1)),
                   key=lambda e: e.sum())
    assert err.sum() < 0.9 * best_one.sum()
