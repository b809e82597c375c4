"""The acceleration block's one function (features.acceleration_features) against its plain definition:
its block form (component planes, chunked), its one-frame form (the live step) and its ``out`` argument."""
from dataclasses import replace

import numpy as np
import pytest

from addon.core import features
from addon.core import rotations as rot
from addon.core.accelerometers import G_M_S2, virtual_accelerometers
from scripts.devkit import synthetic


def plain(q, acc, valid=None, pelvis_relative=False):
    """The definition, written the straightforward way: rotate to the world, remove the heading twist."""
    ok = np.isfinite(acc).all(-1) & (True if valid is None else valid)
    world = rot.rotate(q, np.where(ok[..., None], acc, 0.0))
    if not pelvis_relative:
        world = rot.rotate(rot.conjugate(features.heading_twist(q[:, 0]))[:, None], world)
    block = np.where(ok[..., None], world / G_M_S2, features.ACC_AT_REST).reshape(len(q), -1)
    return np.concatenate((block, ok.astype(float)), axis=1)


def _samples(seconds=3.0):
    take = synthetic.walking_take(seconds)
    q, valid = take.sensors()
    acc = virtual_accelerometers(replace(take, sensor_acc=None))
    acc[10:20, 2] = np.nan          # dropped / saturated
    acc[25, 3, 1] = np.inf          # damage
    valid = valid.copy()
    valid[30, 4] = False            # an orientation dropout
    q = q.copy()
    q[40, 0] = [0.0, 1.0, 0.0, 0.0]  # a pelvis half turn about a horizontal axis: no heading
    return q, acc, valid


@pytest.mark.parametrize("pelvis_relative", [False, True])
def test_block_form_is_the_plain_definition_across_chunks(monkeypatch, pelvis_relative):
    q, acc, valid = _samples()
    monkeypatch.setattr(features, "ACC_CHUNK", 64)  # many blocks, a short last one
    got = features.acceleration_features(q, acc, valid, pelvis_relative)
    np.testing.assert_allclose(got, plain(q, acc, valid, pelvis_relative), rtol=0, atol=1e-12)
    assert np.isfinite(got).all()


def test_one_frame_form_gives_the_block_forms_numbers():
    q, acc, valid = _samples()
    block = features.acceleration_features(q, acc, valid)
    for t in range(len(q)):  # complete frames take the few-call form, the others the planes
        one = features.acceleration_features(q[t:t + 1], acc[t:t + 1], valid[t:t + 1])
        np.testing.assert_allclose(one, block[t:t + 1], rtol=0, atol=1e-12)
    assert features._acc_one_frame(q[0], acc[0], valid[0], np.empty(20))
    assert not features._acc_one_frame(q[15], acc[15], valid[15], np.empty(20))  # a missing sample: planes


def test_out_fills_only_its_columns_of_a_float32_input():
    q, acc, valid = _samples(1.0)
    x = np.full((len(q), 30), -7.0, np.float32)
    features.acceleration_features(q, acc, valid, out=x[:, 5:25])
    np.testing.assert_allclose(x[:, 5:25], features.acceleration_features(q, acc, valid), atol=1e-6)
    assert (x[:, :5] == -7).all() and (x[:, 25:] == -7).all()
    one = np.zeros((1, 20), np.float32)
    features.acceleration_features(q[:1], acc[:1], valid[:1], out=one)
    np.testing.assert_allclose(one, x[:1, 5:25])
    features.acceleration_features(q, None, out=x[:, 5:25])  # no accelerometers: at rest, flags down
    assert (x[:, 20:25] == 0).all() and np.array_equal(x[:, 5:20], np.tile(features.ACC_AT_REST, (len(q), 5)))


def test_finite_samples_marks_nan_and_inf():
    a = np.zeros((3, 5, 3))
    a[0, 1, 2] = np.nan
    a[1, 4, 0] = -np.inf
    a[2, 0] = [np.inf, -np.inf, 0.0]
    expect = np.isfinite(a).all(-1)
    np.testing.assert_array_equal(features.finite_samples(a), expect)
