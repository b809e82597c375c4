"""Live with acceleration (issue 15): the session feeds an acceleration model the calibrated accelerometers on
the model's grid, and its poses are the offline pipeline's on the recorded samples; without acceleration on
every sensor the orientation-only default runs, as offline, and the status says so."""
from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from addon.core import pipeline
from addon.core import rotations as rot
from addon.core.accelerometers import virtual_accelerometers
from addon.core.network import Model
from addon.live.assembler import Frame
from addon.live.calibration import Calibration
from addon.live.estimator import LiveResampler
from addon.live.session import LiveSession
from addon.live.worker import PortConfig
from scripts.devkit import synthetic
from tests.core.test_acceleration_model import tiny_accel_model

RATE = 100.0  # device rate: the session resamples to the model's 60 Hz


def _walk(seconds: float = 2.0, rate: float = RATE):
    take = synthetic.walking_take(seconds, fps=rate)
    q, _ = take.sensors()
    return q, virtual_accelerometers(replace(take, sensor_acc=None))


def _calibration() -> Calibration:
    """A non-trivial sensor-to-segment calibration (the accelerometers are turned by its offsets too)."""
    rng = np.random.default_rng(4)
    offsets = rot.normalize(rot.identity((5,)) + 0.2 * rng.normal(size=(5, 4)))
    heading = rot.from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.4)
    return Calibration(offsets, heading, pose="npose", n_samples=100)


def replay(session: LiveSession, q, acc, valid=None):
    """Feed every frame through the session's frame API; returns the poses, one per model-grid sample."""
    session.calibration = _calibration()
    session.start_recording(None)
    out = []
    for k in range(len(q)):
        v = np.ones(5, bool) if valid is None else valid[k]
        a = None if acc is None else acc[k]
        session.feed(Frame(k / RATE, q[k], v, 0.0, 0.0, acc=a))
        r = session.drain()
        if r is not None:
            out.append(r.quats)
    take = session.stop_recording(fps=60.0)
    return np.array(out), take


def same_pose(live, offline, atol=1e-4):
    """Every segment of every frame within ``atol`` rad (quaternion signs may differ)."""
    assert live.shape == offline.shape
    assert float(rot.angle_between(live, offline).max()) < atol


def _session(model, **kw) -> LiveSession:
    return LiveSession([PortConfig("loop://", None, "line", 921600, RATE)], model=model, mode="none",
                       queue_size=4, **kw)


def test_live_poses_are_the_offline_pipelines_with_an_acceleration_model(tmp_path):
    accel = tiny_accel_model(tmp_path)
    q, acc = _walk()
    acc[50:58, 2] = np.nan        # a saturated burst on one shank: flagged samples, still the acceleration model
    session = _session(accel)
    live, take = replay(session, q, acc)
    assert session.estimator.model is accel and session.estimator.takes_acceleration
    st = session.status()
    assert st.note.startswith("acceleration on all 5 sensors: orientation + acceleration model accel_tiny")
    assert "samples lacked some acceleration" in st.acceleration and st.acceleration in "\n".join(st.lines())
    est = pipeline.estimate(take, accel, mode="none", accel_model=None, root="in_place")
    assert est.model_name == "accel_tiny"
    same_pose(live, est.quats)
    # the acceleration reached the network: the same frames without it give other poses
    other, _ = replay(_session(accel), q, acc * 1.3)
    assert float(rot.angle_between(other, live).max()) > 1e-3


@pytest.mark.parametrize("drop", ["none", "two_sensors"])
def test_frames_without_acceleration_fall_back_to_the_orientation_only_default(tmp_path, drop):
    accel = tiny_accel_model(tmp_path)
    q, acc = _walk(1.0)
    if drop == "none":
        acc = None
    else:
        acc[:, 3:] = np.nan       # the forearm sensors send no acceleration
    session = _session(accel)
    live, take = replay(session, q, acc)
    assert not session.estimator.takes_acceleration and session.estimator.model.path.stem == "default"
    note = session.status().note
    assert note.endswith("orientation-only model default instead of accel_tiny")
    assert ("no acceleration" in note) and (drop == "none" or "2 of 5 sensors (LeftForeArm, RightForeArm)" in note)
    est = pipeline.estimate(take, accel, mode="none", root="in_place")  # offline gives way to the same default
    assert est.model_name == "default"
    same_pose(live, est.quats)


def test_an_orientation_only_model_is_unchanged_by_acceleration_in_the_frames():
    default = Model.load()
    q, acc = _walk(1.0)
    with_acc = _session(default)
    a, _ = replay(with_acc, q, acc)
    b, _ = replay(_session(default), q, None)
    np.testing.assert_array_equal(a, b)
    assert with_acc.estimator.model is default and with_acc.status().note == "" and with_acc.status().acceleration == ""


def test_resampler_interpolates_acceleration_like_the_take_resampler():
    r = LiveResampler(fps=60.0)
    q = rot.identity((5,))
    a0, a1 = np.zeros((5, 3)), np.ones((5, 3))
    a1[2] = np.nan
    out = r.push(0.0, q, np.ones(5, bool), a0)
    v = np.ones(5, bool)
    v[4] = False
    out += r.push(0.02, q, v, a1)
    (_, _, _, first), (_, _, sv, mid) = out
    np.testing.assert_array_equal(first, a0)
    np.testing.assert_allclose(mid[:2], np.full((2, 3), (1 / 60) / 0.02))
    assert np.isnan(mid[2]).all() and np.isnan(mid[4]).all() and not sv[4]  # NaN spreads; invalid: no acceleration
    assert r.push(0.04, q, np.ones(5, bool))[0][3].shape == (5, 3)  # a side without acceleration: NaN rows
    assert LiveResampler(60.0).push(0.0, q, v)[0][3] is None


@pytest.mark.skipif(sys.platform == "win32", reason="pseudo-terminals need POSIX")
def test_simulated_line_protocol_with_acceleration_gives_the_offline_pose(tmp_path):
    """Over a pseudo-terminal: simulator (line protocol v2) → port worker → session → acceleration model."""
    from scripts.devkit.simulator import PtySimulator

    accel = tiny_accel_model(tmp_path)
    q, acc = _walk(1.5, rate=60.0)
    sim = PtySimulator(q, 60.0, "line", link_dir=tmp_path / "pty", sensor_acc=acc)
    session = LiveSession([PortConfig(sim.paths[0], None, "line", 921600, 60.0)], model=accel, mode="none",
                          queue_size=1000)
    session.start()
    assert session.wait_open(3.0) == []
    session.start_recording(None)
    sim.start()
    while not sim.done:
        time.sleep(0.05)
    time.sleep(0.3)
    with session._lock:
        live = np.array([r.quats for r in session._results])
    take = session.stop_recording(fps=60.0)
    session.stop()
    sim.close()
    assert sim.error == "" and session.error == ""
    assert session.estimator.model is accel and take.sensor_acc is not None
    est = pipeline.estimate(take, accel, mode="none", accel_model=None, root="in_place")
    assert len(live) == take.n_frames == sim.frames_sent
    # the line protocol's whole-µs clock puts a grid sample up to 1e-3 frame past a frame: live takes that frame
    # (no waiting for the next one), the recording's resampling steps 2e-5 of a frame towards the next one
    same_pose(live, est.quats, atol=1e-3)
