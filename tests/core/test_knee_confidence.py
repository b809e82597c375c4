"""Predicted knee error: the leg's kinematics, sensor gaps, calibration files, models without a variance head."""
import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from addon.core import body, knee_confidence as kc, pipeline
from addon.core import rotations as rot
from addon.core.network import DEFAULT_MODEL, MODELS_DIR, Model
from scripts.devkit import synthetic


@pytest.fixture(scope="module")
def model():
    return Model.load()


def test_raw_sigma_is_the_thigh_length_times_the_angle_error_across_it():
    off = body.default_offsets(1.75)
    length = np.linalg.norm(off[body.KNEES], axis=-1)
    var = np.full((3, 23, 3), 1e-6)
    var[:, list(kc.UPPER_LEGS)] = 0.0
    var[0, list(kc.UPPER_LEGS), 0] = 0.01  # 0.1 rad about x (across the downward thigh)
    var[1, list(kc.UPPER_LEGS), 2] = 0.01  # about the thigh's own axis (z): moves no knee
    raw = kc.raw_knee_sigma(var, off)
    np.testing.assert_allclose(raw[0], 0.1 * length, rtol=1e-3)
    assert np.all(raw[1] < 1e-3 * length) and np.all(raw[2] == 0.0)


def test_raw_sigma_matches_sampled_forward_kinematics():
    """Root mean squared knee displacement of sampled upper-leg rotation errors (est = true · exp(r))."""
    rng = np.random.default_rng(1)
    off = body.default_offsets(1.8)
    take = synthetic.walking_take(0.5)
    true = take.segment_quats[10]
    sd = np.array([0.05, 0.08, 0.03])  # rad per axis
    var = np.tile(1e-12, (1, 23, 3))
    var[0, list(kc.UPPER_LEGS)] = sd ** 2
    n = 4000
    est = np.repeat(true[None], n, 0)
    for s in kc.UPPER_LEGS:
        est[:, s] = rot.multiply(true[s], rot.exp(rng.standard_normal((n, 3)) * sd))
    root = np.zeros((n, 3))
    d = body.forward_kinematics(est, off, root)[:, body.KNEES] - body.forward_kinematics(true[None], off, root[:1])[:, body.KNEES]
    mc = np.sqrt((d ** 2).sum(-1).mean(0))
    np.testing.assert_allclose(kc.raw_knee_sigma(var, off)[0], mc, rtol=0.05)


def test_gap_seconds_offline_and_causal():
    v = np.array([1, 1, 0, 0, 0, 1, 0, 0], bool)
    np.testing.assert_allclose(kc.gap_seconds(v, 1.0, causal=False), [0, 0, 1, 2, 1, 0, 1, 2])
    np.testing.assert_allclose(kc.gap_seconds(v, 1.0, causal=True), [0, 0, 1, 2, 3, 0, 1, 2])
    assert kc.gap_seconds(np.zeros(3, bool), 60.0, False).min() > 0


def _calibration():
    return kc.Calibration(modes={"rts": kc.ModeCalibration(2.0, 1.0, 0.0)}, gap_rate_m_s=0.2, gap_cap_m=0.3,
                          threshold_m=0.1)


def test_gap_frames_predict_more_than_their_edges_and_grow():
    raw = np.full((20, 2), 0.02)
    valid = np.ones(20, bool)
    valid[5:15] = False
    conf = kc.KneeConfidence(raw=raw, valid=valid, fps=10.0, calibration=_calibration())
    p = conf.predict("rts")
    np.testing.assert_allclose(p[valid], 0.04)
    assert np.all(p[~valid] > 0.04)
    assert p[9, 0] > p[6, 0] > p[5, 0]  # offline: the middle of the gap is the farthest from a valid frame
    assert np.all(p <= 0.3 + 1e-12)
    pc = conf.predict("kalman")  # causal: grows until the gap ends (kalman falls back to rts's curve)
    assert np.all(np.diff(pc[5:15, 0]) > 0)


def test_calibration_round_trips_and_rejects_another_format(tmp_path):
    cal = replace(_calibration(), model_sha256="ab", cv={"x": 1})
    path = tmp_path / "m.knee.json"
    cal.write(path)
    assert kc.Calibration.from_dict(json.loads(path.read_text())) == cal
    with pytest.raises(ValueError):
        kc.Calibration.from_dict({"format": "other"})
    assert kc.calibration_path(tmp_path / "default.onnx").name == "default.knee.json"


def test_shipped_model_has_a_matching_calibration(model):
    cal, note = kc.load_calibration(model.path, model.has_variance)
    assert note is None and cal is not None
    assert cal.model_sha256 == kc.file_sha256(DEFAULT_MODEL)
    assert {"none", "kalman", "rts"} <= set(cal.modes) and 0.0 < cal.threshold_m < 0.5
    assert cal.basis == "pose" and set(cal.pose_stats) == set(kc.POSE_ANGLES)  # chosen on the CV folds


def test_a_calibration_for_another_model_file_is_not_used(tmp_path, model):
    shutil.copy(model.path, tmp_path / "m.onnx")
    shutil.copy(model.path.with_suffix(".json"), tmp_path / "m.json")
    replace(_calibration(), model_sha256="0" * 64).write(tmp_path / "m.knee.json")
    other = Model.load(tmp_path / "m.onnx")
    est = pipeline.estimate(synthetic.walking_take(1.0), other)
    assert est.knee_error_predicted is None and "another model" in est.knee_confidence.note


def test_paper_model_says_it_cannot_predict():
    paper = Model.load(MODELS_DIR / "paper.onnx")
    est = pipeline.estimate(synthetic.walking_take(1.0), paper, mode="rts")
    assert est.knee_error_predicted is None
    assert "variance" in est.knee_confidence.note and "cannot be predicted" in est.knee_confidence.note


def test_pipeline_predicts_with_and_without_a_reference_and_per_mode(model):
    take = synthetic.walking_take(2.0)
    est = pipeline.estimate(take, model, mode="rts")
    p = est.knee_error_predicted
    assert p.shape == (est.n_frames, 2) and np.all(np.isfinite(p)) and np.all(p > 0)
    q, valid = take.sensors()
    sensor_only = replace(take, segment_quats=None, root_pos_m=None, sensor_quats=q, sensor_valid=valid)
    est2 = pipeline.estimate(sensor_only, model, mode="rts")
    assert est2.knee_error is None and est2.knee_error_predicted.shape == (est2.n_frames, 2)
    again = pipeline.resmooth(est, "kalman")
    assert again.knee_error_predicted is not None and est.knee_error_predicted is p  # the input is not changed


def test_dropped_sensor_frames_predict_a_higher_error(model):
    take = synthetic.walking_take(3.0)
    q, valid = take.sensors()
    valid = valid.copy()
    valid[60:90, 1] = False  # the left lower leg drops out for half a second
    est = pipeline.estimate(replace(take, sensor_quats=q, sensor_valid=valid), model, mode="rts")
    clean = pipeline.estimate(take, model, mode="rts")
    p, p0 = est.knee_error_predicted, clean.knee_error_predicted
    # the documented rule: inside a gap never below its edges (offline: the larger edge), growing inwards
    assert np.all(p[60:90] >= np.maximum(p[59], p[90]) - 1e-12)
    assert p[75].min() > max(p[59].max(), p[90].max())
    assert np.array_equal(p[:55], p0[:55]) and np.array_equal(p[95:], p0[95:])  # only the gap changes


def test_upper_leg_variance_without_expanding_the_rest():
    """The predicted knee error reads only the upper legs' variance: the same values as the full expansion."""
    from addon.core.network import Model
    from scripts.devkit import synthetic

    m = Model.load(None)
    s, v = synthetic.walking_take(2.0).sensors()
    out = m.predict(s, v)
    rows = out.variance_of(kc.UPPER_LEGS)
    assert out._variance is None  # still not expanded
    np.testing.assert_array_equal(rows, out.variance[:, list(kc.UPPER_LEGS)])


def test_pose_angles_are_the_knee_flexion_and_the_hip_angle():
    rel = rot.identity((3, 23))
    ul, ll = list(kc.UPPER_LEGS), list(body.KNEES)
    rel[1, ul[0]] = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(30.0))  # the left thigh forward
    rel[1, ll[0]] = rel[1, ul[0]]                                                       # its shin with it: straight
    rel[2, ll[1]] = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(-60.0))  # the right knee bent
    a = kc.pose_angles(rel)
    np.testing.assert_allclose(np.degrees(a["hip"]), [[0, 0], [30, 0], [0, 0]], atol=1e-9)
    np.testing.assert_allclose(np.degrees(a["flex"]), [[0, 0], [0, 0], [0, 60]], atol=1e-9)
    stats = {"flex": [0.3, 0.2], "hip": [0.2, 0.1]}
    raw = kc.pose_raw(rel, stats)
    assert raw[1, 0] > raw[0, 0] and raw[2, 1] > raw[0, 1] and np.all(raw > 0)  # more bent: more likely wrong


def test_a_calibration_names_a_known_basis_and_the_pose_basis_its_statistics():
    base = _calibration()
    pose = replace(base, basis="pose", pose_stats={"flex": [0.3, 0.2], "hip": [0.2, 0.1]})
    again = kc.Calibration.from_dict(json.loads(json.dumps(pose.to_dict())))
    assert again.basis == "pose" and again.pose_stats == pose.pose_stats
    assert kc.Calibration.from_dict(json.loads(json.dumps(base.to_dict()))).basis == "variance"
    with pytest.raises(ValueError, match="basis"):
        replace(base, basis="guess")
    with pytest.raises(ValueError, match="pose_stats"):
        replace(base, basis="pose")


def test_the_live_step_gives_the_offline_causal_prediction_also_across_a_dropout(model):
    """KneeStep (live) = KneeConfidence.predict for a causal mode: the same curve on the same network output,
    the same growth inside a gap (the live panel and the baked take agree)."""
    from addon.live.estimator import NetworkEstimator

    take = synthetic.walking_take(3.0)
    q, valid = take.sensors()
    valid = valid.copy()
    valid[70:100, 2] = False  # the right lower leg drops out for half a second
    est = pipeline.estimate(replace(take, sensor_quats=q, sensor_valid=valid), model, mode="kalman")
    live = NetworkEstimator(model, "kalman")
    assert live.knee_note is None and live.knee_threshold_m == kc.load_calibration(model.path)[0].threshold_m
    got = []
    for t in range(len(q)):
        live.step(q[t], valid[t])
        got.append(live.knee_predicted)
    got = np.array(got)
    np.testing.assert_allclose(got, est.knee_error_predicted, rtol=1e-4, atol=1e-6)
    assert np.all(got[70:100] >= got[69] - 1e-9)  # inside the gap: never below the last valid sample
