"""Virtual sensors and the noise model."""
from __future__ import annotations

import numpy as np
import pytest

from addon.core import body
from addon.core import rotations as rot
from addon.core.sensors import NoiseModel, apply_noise, virtual_sensors
from addon.core.take import Take, TakeError


def _take(n=3600, fps=60.0, seed=3):
    rng = np.random.default_rng(seed)
    q = rot.exp(rng.normal(0, 0.5, (n, 23, 3)))
    return Take(name="t", fps=fps, segment_quats=q, root_pos_m=np.zeros((n, 3)))


def test_clean_sensors_are_the_segments():
    t = _take(100)
    q, v = virtual_sensors(t)
    np.testing.assert_array_equal(q, t.segment_quats[:, body.SENSOR_SEGMENTS])
    assert v.all() and q.shape == (100, 5, 4)
    with pytest.raises(TakeError, match="reference"):
        virtual_sensors(Take(name="x", fps=60, sensor_quats=q))


def test_noise_statistics_and_determinism():
    t = _take()  # 60 s at 60 Hz
    clean, _ = virtual_sensors(t)
    nm = NoiseModel(misalignment_deg=3.0, white_deg=0.7, drift_deg_per_min=3.0, drift_walk_deg_per_sqrt_min=0.0)
    a, va = virtual_sensors(t, nm, seed=5)
    b, _ = virtual_sensors(t, nm, seed=5)
    c, _ = virtual_sensors(t, nm, seed=6)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c) and va.all()
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1.0, atol=1e-12)
    # Pelvis: constant misalignment + white noise only (no drift).
    err = rot.log(rot.multiply(rot.conjugate(clean[:, 0]), a[:, 0]))  # sensor-frame error
    mis = err.mean(axis=0)
    assert 0.0 < np.degrees(np.linalg.norm(mis)) < 15
    assert np.degrees(err - mis).std(axis=0) == pytest.approx([0.7] * 3, rel=0.1)
    # Limb sensors: the heading error relative to the pelvis grows linearly, at most 3°/min.
    for k in range(1, 5):
        world_err = rot.multiply(a[:, k], rot.conjugate(rot.multiply(clean[:, k], rot.exp(
            rot.log(rot.multiply(rot.conjugate(clean[:, k]), a[:, k])).mean(0)))))
        yaw = np.degrees(rot.log(world_err)[:, 2])
        drift_60s = np.median(yaw[-300:]) - np.median(yaw[:300])
        assert abs(drift_60s) < 3.5 * 55 / 60 + 1.5
    rates = [abs(np.median(np.degrees(rot.log(rot.multiply(a[-300:, k], rot.conjugate(clean[-300:, k]))))[:, 2]))
             for k in range(1, 5)]
    assert max(rates) > 0.3  # some drift happened


def test_dropout_fraction_and_hold():
    t = _take(6000)
    nm = NoiseModel(dropout=0.1, dropout_burst_s=0.2)
    q, v = virtual_sensors(t, nm, seed=1)
    frac = 1 - v.mean(axis=0)
    assert np.all((frac > 0.05) & (frac < 0.12))
    assert np.isfinite(q).all()
    # A dropped sample repeats the previous one (held), bursts are ≥ 1 frame long.
    k = 1
    drop = np.flatnonzero(~v[1:, k]) + 1
    np.testing.assert_array_equal(q[drop, k], q[drop - 1, k])
    assert NoiseModel.none() == NoiseModel(0, 0, 0, 0, 0)
    q0, v0 = apply_noise(t.segment_quats[:, body.SENSOR_SEGMENTS], 60.0, NoiseModel.none())
    assert np.degrees(rot.angle_between(q0, t.segment_quats[:, body.SENSOR_SEGMENTS])).max() < 1e-4 and v0.all()


def test_vectorised_speed():
    import time

    t = _take(60 * 60 * 5)  # 5 min
    t0 = time.perf_counter()
    virtual_sensors(t, NoiseModel(dropout=0.02), seed=0)
    assert time.perf_counter() - t0 < 1.0
