"""The pipeline's copy-free paths give the numbers of the straightforward composition."""
import numpy as np
import pytest

from addon.core import body, grounding, pipeline, smoothing
from addon.core import filter as kalman
from scripts.devkit import synthetic
from addon.core import rotations as rot
from addon.core.network import Model


def _reference_resmooth(est, mode, strength):
    """resmooth as first written: copy, replace the pelvis row, smooth, compose globally; then (the contacts
    root mode) the root solve and the legs pinned."""
    z = est.network.rel_quats.copy()
    z[:, 0] = est.pelvis_quats
    out_z = smoothing.smooth(z, mode, strength, est.fps, est.filter_params,
                             variance=est.network.variance, valid=est.network.valid)
    pelvis = out_z[:, 0].copy()
    out_z[:, 0] = rot.identity()
    q = body.global_from_pelvis(out_z, pelvis)
    assert est.root_mode == "contacts"
    g = grounding.solve(q, est.offsets_m, est.fps, valid=est.network.valid, start_xy=est.source_root_m[0]
                        if est.source_root_m is not None else None)
    return grounding.pin_legs(q, est.offsets_m, g.root_m, g.contacts, est.fps)[0]


@pytest.fixture(scope="module")
def est():
    take = synthetic.walking_take(70.0)  # > 4096 frames: blocked recursions and chunked products
    sensors, valid = take.sensors()
    valid = valid.copy()
    valid[1000:1010, 0] = False  # a pelvis gap and a limb gap
    valid[2000:2005, 2] = False
    rec = type(take)("rec", take.fps, sensor_quats=sensors, sensor_valid=valid, offsets_m=take.offsets())
    return pipeline.estimate(rec, Model.load(), mode="rts")


@pytest.mark.parametrize("mode", ["rts", "kalman", "rts_conf", "ema", "none"])
def test_resmooth_matches_reference(est, mode):
    before = est.network.rel_quats.copy()
    out = pipeline.resmooth(est, mode, 0.6)
    ref = _reference_resmooth(est, mode, 0.6)
    assert np.array_equal(est.network.rel_quats, before)  # the network output is never written
    np.testing.assert_allclose(out.quats, ref, rtol=0, atol=1e-12)
    again = pipeline.resmooth(est, mode, 0.6)
    assert np.array_equal(again.quats, out.quats) and not np.shares_memory(again.quats, out.quats)


def test_chunked_multiply_matches_small_blocks():
    rng = np.random.default_rng(3)
    a = rot.normalize(rng.normal(size=(5000, 1, 4)))
    b = rot.normalize(rng.normal(size=(5000, 23, 4)))
    small = np.concatenate([rot.multiply(a[i:i + 7], b[i:i + 7]) for i in range(0, 5000, 7)])
    assert np.array_equal(rot.multiply(a, b), small)
    inplace = b.copy()
    rot.multiply_into(a, inplace, inplace)
    assert np.array_equal(inplace, small)


def test_rts_into_the_filter_input_memory_gives_the_plain_numbers():
    rng = np.random.default_rng(4)
    z = rot.normalize(rng.normal(scale=0.05, size=(6000, 3, 4)) + [1.0, 0.0, 0.0, 0.0])
    params = kalman.FilterParams.default(3)
    res = kalman.kalman_filter(z, params, 1 / 60, q_scale=0.3, keep_input=True)
    ws = res.input_components
    first = kalman.rts_smooth(res, workspace=ws)
    assert np.shares_memory(first, ws)
    second = kalman.rts_smooth(res)
    assert not np.shares_memory(first, second)
    plain = kalman.rts_smooth(kalman.kalman_filter(z, params, 1 / 60, q_scale=0.3))
    assert kalman.kalman_filter(z, params, 1 / 60).input_components is None
    assert np.array_equal(first, plain) and np.array_equal(second, plain)
    small = kalman.rts_smooth(res, workspace=np.empty(10))  # too small: fresh memory, the same numbers
    assert np.array_equal(small, plain)


def test_segment0_replaces_the_first_row_without_a_copy():
    rng = np.random.default_rng(5)
    z = rot.normalize(rng.normal(scale=0.05, size=(3000, 3, 4)) + [1.0, 0.0, 0.0, 0.0])
    row = rot.normalize(rng.normal(scale=0.05, size=(3000, 4)) + [1.0, 0.0, 0.0, 0.0])
    valid = rng.random(3000) > 0.05
    params = kalman.FilterParams.default(3)
    zz = z.copy()
    zz[:, 0] = row
    for prec in ("float64", "float32"):
        a = kalman.kalman_filter(z, params, 1 / 60, valid=valid, precision=prec, segment0=row)
        b = kalman.kalman_filter(zz, params, 1 / 60, valid=valid, precision=prec)
        assert np.array_equal(a.quats, b.quats) and np.array_equal(a.valid, b.valid)
        assert np.array_equal(kalman.rts_smooth(a), kalman.rts_smooth(b))


def test_resmooth_returns_a_new_estimate_and_leaves_its_input_alone():
    take = synthetic.walking_take(5.0)
    est = pipeline.estimate(take, Model.load(), mode="rts")  # with a reference: scored
    before = {k: (v, np.array(v, copy=True) if isinstance(v, np.ndarray) else None) for k, v in vars(est).items()}
    out = pipeline.resmooth(est, "kalman", 0.4)
    assert out is not est and out.mode == "kalman" and est.mode == "rts"
    for k, (obj, arr) in before.items():
        assert getattr(est, k) is obj, k
        if arr is not None:
            assert np.array_equal(getattr(est, k), arr, equal_nan=True), k
    assert out.reference_positions_m is est.reference_positions_m  # computed once, in estimate
