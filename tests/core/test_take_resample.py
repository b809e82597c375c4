"""The one resampling rule (core/take.py): SampleMap for takes and for baking onto a scene's frame grid."""
from __future__ import annotations

import numpy as np
import pytest

from addon.core import rotations as rot
from addon.core.take import SampleMap, Take, TakeError, grid, resample


def test_uniform_map_to_scene_rate():
    m = SampleMap.uniform(60.0, 24.0, 121)  # 2 s
    assert m.n == 49
    q = rot.normalize(np.random.default_rng(0).normal(size=(121, 23, 4)))
    out = m.quats(q)
    assert out.shape == (49, 23, 4)
    # every 2nd output frame (1/12 s) is every 5th input frame: the sample itself, up to sign
    assert np.allclose(np.abs(np.sum(out[::2] * q[::5][:25], -1)), 1.0, atol=1e-6)
    same = SampleMap.uniform(60.0, 60.0, 10)
    assert np.array_equal(same.i0, np.arange(10)) and not same.w.any()


def test_linear_and_validity():
    t = np.array([0.0, 1.0, 3.0])
    m = SampleMap.between(t, np.array([0.0, 0.5, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(m.linear(np.array([0.0, 10.0, 30.0])), [0.0, 5.0, 20.0, 30.0, 30.0])
    v = m.valid(np.array([True, False, True]))
    assert v.tolist() == [False, False, False, False, False]  # every target touches the invalid middle sample
    assert m.quats(None) is None and m.linear(None) is None and m.valid(None) is None


def test_grid_keeps_a_rounded_last_sample():
    assert len(grid(1.0 - 1e-6, 60.0)) == 61 and grid(1.0, 60.0)[-1] == 1.0


def test_resample_take_uses_device_time():
    q = rot.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.linspace(0, 1, 5))[:, None].repeat(5, 1)
    take = Take("t", 100.0, sensor_quats=q, sensor_valid=np.ones((5, 5), bool),
                time_s=np.array([0.0, 0.01, 0.03, 0.04, 0.05]))
    r = resample(take, 50.0)
    assert r.fps == 50.0 and r.n_frames == 3 and r.time_s is None
    # at t = 0.02 s the rotation is halfway between samples 1 and 2 (0.25 and 0.5 rad)
    angle = 2 * np.arctan2(r.sensor_quats[1, 0, 3], r.sensor_quats[1, 0, 0])
    assert abs(angle - 0.375) < 1e-9


def _walk_take(t: np.ndarray) -> Take:
    """Five sensors turning slowly about Z, sampled at the times ``t``."""
    q = rot.from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.01 * np.arange(len(t)))[:, None].repeat(5, 1)
    return Take("t", 60.0, sensor_quats=q, sensor_valid=np.ones((len(t), 5), bool), time_s=t)


def test_a_time_jump_is_cut_to_a_bounded_invalid_gap():
    """Issue 17.1: one bad timestamp (+10⁴ s; +24 h from an MTi restart) must not become 600,000
    interpolated frames: the gap is cut to MAX_GAP_S of invalid frames, with a note."""
    from addon.core.take import MAX_GAP_S

    t = np.arange(420) / 60.0
    t[210:] += 1e4
    r = resample(_walk_take(t), 60.0)
    assert r.n_frames <= 420 + MAX_GAP_S * 60 + 2
    v = r.sensor_valid.all(1)
    assert v[:200].all() and v[-200:].all()
    assert (~v).sum() >= MAX_GAP_S * 60 - 2  # the cut gap is there, and invalid (never interpolated)
    assert any("10000" in n and "cut" in n for n in r.meta["notes"])


def test_a_short_gap_is_invalid_not_interpolated():
    """Issue 17.12: a 2 s unplug (no rows at all) is not filled with valid frames."""
    t = np.concatenate([np.arange(100) / 100.0, 3.0 + np.arange(100) / 100.0])
    r = resample(_walk_take(t), 60.0)
    v = r.sensor_valid.all(1)
    assert r.n_frames == 240  # 0 … 3.99 s: a short gap keeps its real length
    gap = (np.arange(r.n_frames) / 60.0 > 0.99) & (np.arange(r.n_frames) / 60.0 < 3.0)
    assert not v[gap].any() and v[~gap].all()
    assert any("2.01 s" in n for n in r.meta["notes"])
    assert "notes" not in _walk_take(t).meta  # the source take's meta is not changed


def test_the_resampled_length_is_bounded_by_the_rows():
    """Steps just under the cut (slow but not broken) still give at most rows × MAX_GAP_S × fps frames."""
    from addon.core.take import MAX_GAP_S

    t = np.arange(50) * (MAX_GAP_S - 0.5)
    r = resample(_walk_take(t), 60.0)
    assert r.n_frames <= 50 * MAX_GAP_S * 60


@pytest.mark.parametrize("fps", [0.01, 1e5, float("inf")])
def test_validate_rejects_implausible_frame_rates(fps):
    take = Take("t", fps, sensor_quats=rot.identity((3, 5)))
    with pytest.raises(TakeError, match="frame"):
        take.validate()


def test_a_rounded_frame_time_gives_its_whole_rate_and_a_real_clock_keeps_its_own():
    from addon.core.take import nominal_fps

    assert nominal_fps(0.016667) == 60.0 and nominal_fps(0.0166670) == 60.0
    assert nominal_fps(0.0083333) == 120.0 and nominal_fps(0.041667) == 24.0 and nominal_fps(0.01) == 100.0
    assert nominal_fps(1 / 59.94) == pytest.approx(59.94)  # NTSC video: 1,000 ppm from 60
    assert nominal_fps(0.0167) == pytest.approx(1 / 0.0167)  # 0.2 % off: not a rounding
