"""The network: shipped model loads and gives unit outputs; batch equals streaming; gaps are marked."""
import json

import numpy as np
import pytest

from addon.core import body, features, synthetic
from addon.core import rotations as rot
from addon.core.network import DEFAULT_MODEL, Model
from scripts.training.export_onnx import export
from scripts.training.mlp import MLP
from scripts.training.recipe import CONFIGS


def tiny_model(tmp_path, name="default", variance=True):
    cfg = CONFIGS[name]["config"]
    rng = np.random.default_rng(0)
    d_in = features.window_features(np.tile(rot.identity((1, 5)), (3, 1, 1)), np.ones((3, 5), bool), cfg)[0].shape[1]
    net = MLP.init([d_in, 16, features.output_size(cfg)], rng)
    net.W[-1] *= 10
    n_var = 3 * len(cfg["predicted_segments"]) + features.n_hinges(cfg)
    head = (rng.standard_normal((16, n_var)).astype(np.float32) * 0.1, np.full(n_var, -4.0, np.float32)) if variance else None
    path = tmp_path / f"{name}.onnx"
    export(path, net, np.zeros(d_in, np.float32), np.ones(d_in, np.float32), head)
    meta = {"config": cfg, "fps": 60.0, "variance_scale": 1.0,
            "filter": {"r_var": np.full((23, 3), 1e-3).tolist(), "sigma_a2": np.full((23, 3), 50.0).tolist()}}
    path.with_suffix(".json").write_text(json.dumps(meta))
    return Model.load(path)


def sensors_with_gaps(n=120):
    take = synthetic.walking_take(n / 60.0)
    q, valid = take.sensors()
    valid = valid.copy()
    valid[40:44, 1] = False   # a dropped lower-leg sensor
    valid[70, 0] = False      # a dropped pelvis sample
    q = np.where(valid[..., None], q, np.nan)
    return q, valid


@pytest.mark.parametrize("name", ["default", "paper"])
def test_batch_equals_streaming(tmp_path, name):
    model = tiny_model(tmp_path, name, variance=(name == "default"))
    q, valid = sensors_with_gaps()
    batch = model.predict(q, valid)
    stream = model.stream()
    for t in range(q.shape[0]):
        rel, var, ok = stream.step(q[t], valid[t])
        assert ok == batch.valid[t]
        np.testing.assert_allclose(rel, batch.rel_quats[t], atol=1e-5)
        if batch.variance is not None:
            np.testing.assert_allclose(var, batch.variance[t], rtol=1e-4)


def test_gaps_are_marked_and_never_reach_the_network_as_nan(tmp_path):
    model = tiny_model(tmp_path)
    q, valid = sensors_with_gaps()
    out = model.predict(q, valid)
    assert not out.valid[40:44].any() and not out.valid[70] and out.valid[:40].all()
    assert np.isfinite(out.rel_quats).all() and np.isfinite(out.variance).all()


def test_sensor_segments_are_overridden_by_the_measurement(tmp_path):
    model = tiny_model(tmp_path)
    take = synthetic.walking_take(0.5)
    q, valid = take.sensors()
    out = model.predict(q, valid)
    rel = body.relative_to_pelvis(q[:, 1:], q[:, 0])
    np.testing.assert_allclose(rot.canonical(out.rel_quats[:, body.SENSOR_SEGMENTS[1:]]), rot.canonical(rel), atol=1e-9)


def test_knee_hinge_decodes_the_upper_leg_from_the_lower_leg_and_the_angle():
    take = synthetic.walking_take(1.0)
    q = take.segment_quats
    rel = body.relative_to_pelvis(q, q[:, 0])
    cfg = CONFIGS["default"]["config"]
    y = features.encode_targets(rel, cfg)
    theta = features.knee_angles(rel)
    assert theta.shape == (60, 2) and (theta > 0).all()          # the synthetic walk always bends its knees
    back = features.decode_output(y, rel[:, body.SENSOR_SEGMENTS[1:]], cfg)
    for seg in ("LeftUpperLeg", "RightUpperLeg", "T8", "LeftUpperArm"):
        i = body.INDEX[seg]
        np.testing.assert_allclose(rot.angle_between(back[:, i], rel[:, i]), 0.0, atol=1e-6)


def test_shipped_model_loads_and_gives_finite_unit_outputs():
    assert DEFAULT_MODEL.is_file(), "the default model must be committed under addon/models/"
    model = Model.load()
    take = synthetic.walking_take(1.0)
    q, valid = take.sensors()
    out = model.predict(q, valid)
    assert out.rel_quats.shape == (60, 23, 4)
    assert np.isfinite(out.rel_quats).all()
    np.testing.assert_allclose(np.linalg.norm(out.rel_quats, axis=-1), 1.0, atol=1e-6)
    for key in ("config", "fps", "split", "filter", "metrics", "smoothing_defaults"):
        assert key in model.meta, key
    assert set(model.meta["split"]) == {"train", "validation", "test"}


def test_missing_model_is_a_clear_error(tmp_path):
    from addon.core.take import TakeError

    with pytest.raises(TakeError, match="model file not found"):
        Model.load(tmp_path / "nope.onnx")
