"""End to end over pseudo-terminals: simulator → port workers → assembler → journal → LiveSession."""
from __future__ import annotations

import os
import sys
import time

import numpy as np
import pytest

from addon.core import body
from scripts.devkit import synthetic
from addon.core import rotations as rot
from scripts.devkit import simulator as simmod
from addon.live.calibration import pose_segments
from addon.live.estimator import SensorOnlyEstimator
from addon.live.recording import read_journal
from addon.live.session import LiveSession
from addon.live.worker import PortConfig, baud_warning
from addon.core.take import resample

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="pseudo-terminals need POSIX")


def sensor_quats(seconds: float, rate: float) -> np.ndarray:
    q, _ = synthetic.walking_take(seconds=seconds, fps=rate).sensors()
    return q


def ports_for(sim, baud: int = 921600) -> list[PortConfig]:
    if sim.protocol == "line":
        return [PortConfig(sim.paths[0], None, "line", baud, sim.rate_hz)]
    return [PortConfig(p, s, "xbus", baud, sim.rate_hz) for p, s in zip(sim.paths, sim.sensors)]


def run(sim, session: LiveSession, journal=None, watch=None, fps=None):
    """Start the session, wait for the ports, play the simulator to its end; returns (take, status)."""
    session.start()
    assert session.wait_open(3.0) == []
    session.start_recording(journal)
    sim.start()
    while not sim.done:
        if watch is not None:
            watch(session)
        time.sleep(0.05)
    time.sleep(0.3)  # the last frames through the pipeline
    status = session.status()
    take = session.stop_recording(fps)
    session.stop()
    sim.close()
    assert sim.error == "" and session.error == ""
    return take, status


def frame_index(take, rate):
    """The simulator frame index k of every recorded frame (device time is k / rate)."""
    return np.round(take.time_s * rate).astype(int)


def check_values(take, sim, k0: int, atol: float):
    k = frame_index(take, sim.rate_hz) + k0
    want = sim.quats[k]
    v = take.sensor_valid
    err = np.abs(rot.canonical(take.sensor_quats) - rot.canonical(want))[v]
    assert err.max() < atol


@pytest.mark.parametrize("protocol", ["xbus", "line"])
def test_all_valid_frames_decoded_in_order(tmp_path, protocol):
    rate = 100.0
    sim = simmod.PtySimulator(sensor_quats(1.0, rate), rate, protocol, link_dir=tmp_path / "pty")
    take, status = run(sim, LiveSession(ports_for(sim), estimator=SensorOnlyEstimator()), tmp_path / "take.csv")
    assert sim.frames_sent == 100
    assert take.n_frames == 100 and take.sensor_valid.all()
    np.testing.assert_array_equal(frame_index(take, rate), np.arange(100))  # in order, none missing
    check_values(take, sim, 0, 1e-6 if protocol == "xbus" else 2e-5)
    for p in status.ports:
        assert p.state == "streaming" and p.damaged == 0 and p.dropped == 0 and p.packets == 100
    assert status.results > 0 and status.incomplete_frames == 0 and status.late_samples == 0


@pytest.mark.parametrize("protocol", ["xbus", "line"])
def test_garbage_every_damaged_frame_counted_none_recorded(tmp_path, protocol):
    rate = 200.0
    sim = simmod.PtySimulator(sensor_quats(1.5, rate), rate, protocol, garbage=0.01, seed=5,
                              link_dir=tmp_path / "pty")
    take, status = run(sim, LiveSession(ports_for(sim), estimator=SensorOnlyEstimator()))
    corrupt = sum(log.count(simmod.CORRUPT) for log in sim.logs)
    assert corrupt >= 2, "the seed should damage a few frames"
    sensors = [body.SENSORS.index(s) for s in sim.sensors] if protocol == "xbus" else [None]
    k0 = min(next(i for i, c in enumerate(log.status) if c == simmod.SENT) for log in sim.logs)
    k = frame_index(take, rate) + k0
    for log, s, p in zip(sim.logs, sensors, status.ports):
        st = np.array(log.status)
        last_ok = np.flatnonzero(st == simmod.SENT).max()
        counted = int(np.sum(st[:last_ok] == simmod.CORRUPT))  # a gap is seen once a later frame arrives
        assert p.dropped == counted, f"{p.port}: {p.dropped} dropped, {counted} damaged frames before the last good one"
        assert p.packets == int(np.sum(st == simmod.SENT))
        assert p.damaged + p.resyncs >= 1
        ok_frames = np.flatnonzero(st == simmod.SENT)
        if s is None:  # line protocol: a damaged line is no frame at all
            np.testing.assert_array_equal(k, ok_frames)
        else:  # Xbus: the damaged sensor is invalid in its frame, the others are kept
            assert set(k[take.sensor_valid[:, s]]) == set(ok_frames)
    check_values(take, sim, k0, 1e-6 if protocol == "xbus" else 2e-5)  # nothing damaged was recorded


@pytest.mark.parametrize("protocol", ["xbus", "line"])
def test_unplug_mid_stream_keeps_recording(tmp_path, protocol):
    rate = 100.0
    sim = simmod.PtySimulator(sensor_quats(2.6, rate), rate, protocol, unplug_after=0.5, unplug_for=0.7,
                              unplug_sensor="LeftForeArm", link_dir=tmp_path / "pty")
    session = LiveSession(ports_for(sim), estimator=SensorOnlyEstimator(), retry_s=1.0)
    gone_port = sim.paths[sim.sensors.index("LeftForeArm") if protocol == "xbus" else 0]
    seen = {"down": None, "gap_result": False}

    def watch(s: LiveSession):
        for p in s.status().ports:
            if p.port == gone_port and p.state == "disconnected":
                seen["down"] = p.last_error
        r = s.drain()
        if r is not None and not r.sensor_valid[3]:
            seen["gap_result"] = True

    take, status = run(sim, session, tmp_path / "take.csv", watch)
    assert seen["down"] and gone_port in seen["down"]
    (p,) = [p for p in status.ports if p.port == gone_port]
    assert p.state == "streaming" and p.reconnects >= 1
    v = take.sensor_valid
    t = take.time_s
    before, during, after = t < 0.45, (t > 0.6) & (t < 1.15), t > 1.9
    assert before.sum() > 30 and after.sum() > 30
    assert v[before].all() and v[after].all()
    if protocol == "xbus":  # the other sensors kept streaming through the gap, the missing one is marked
        assert during.sum() > 40 and not v[during, 3].any() and v[during][:, [0, 1, 2, 4]].all()
        assert seen["gap_result"]
    else:  # the one port carries every sensor: the gap has no frames
        assert during.sum() == 0
    # the journal holds every frame Stop returned
    back = read_journal(tmp_path / "take.csv")
    assert back.n_frames == take.n_frames
    np.testing.assert_array_equal(back.sensor_valid, take.sensor_valid)


def test_journal_reimports_to_the_frames_stop_produced(tmp_path):
    rate = 100.0
    sim = simmod.PtySimulator(sensor_quats(1.0, rate), rate, "xbus", drop=0.02, seed=2, link_dir=tmp_path / "pty")
    path = tmp_path / "take.csv"
    take60, _ = run(sim, LiveSession(ports_for(sim), estimator=SensorOnlyEstimator()), path, fps=60.0)
    raw = read_journal(path)
    assert not raw.sensor_valid.all()  # the drops left empty cells
    again = resample(raw, 60.0)
    assert again.n_frames == take60.n_frames and take60.fps == 60.0
    np.testing.assert_array_equal(again.sensor_valid, take60.sensor_valid)
    np.testing.assert_allclose(again.sensor_quats, take60.sensor_quats, atol=1e-6)
    assert (path.with_name("take.calibration.json")).is_file()
    lines = path.read_text().splitlines()
    assert lines[0].split(",")[:5] == ["time", "Pelvis.w", "Pelvis.x", "Pelvis.y", "Pelvis.z"]
    assert len(lines[0].split(",")) == 21 and lines[0].split(",")[-1] == "RightForeArm.z"


def test_journal_reads_with_the_project_csv_reader(tmp_path):
    """The journal is the project's sensor CSV: ``readers.read_take`` gives the same frames."""
    from addon.live.recording import Recorder

    from addon.core.readers import read_take

    q = sensor_quats(0.5, 100.0)
    valid = np.ones(q.shape[:2], bool)
    valid[10:14, 2] = False
    rec = Recorder(tmp_path / "take.csv")
    for k in range(len(q)):
        rec.add(5.0 + k / 100.0, q[k], valid[k])
    rec.close()
    raw = read_journal(tmp_path / "take.csv")
    other = read_take(tmp_path / "take.csv")
    oq, ov = other.sensors()
    np.testing.assert_array_equal(ov, raw.sensor_valid)
    np.testing.assert_allclose(np.where(ov[..., None], oq, 0), np.where(ov[..., None], raw.sensor_quats, 0), atol=1e-6)
    if other.time_s is not None:
        np.testing.assert_allclose(other.time_s - other.time_s[0], raw.time_s, atol=1e-6)


def test_drain_gives_newest_only_and_calibration_runs_on_stream(tmp_path):
    rate = 100.0
    pose = pose_segments("npose")
    mount = rot.normalize(np.random.default_rng(4).normal(size=(5, 4)))
    mount[0] = rot.identity()
    facing = rot.from_axis_angle(np.array([0, 0, 1.0]), 1.1)
    q = np.tile(rot.multiply(facing, rot.multiply(pose, rot.conjugate(mount))), (150, 1, 1))
    sim = simmod.PtySimulator(q, rate, "line", link_dir=tmp_path / "pty")
    session = LiveSession(ports_for(sim), estimator=SensorOnlyEstimator())
    session.start()
    assert session.wait_open(3.0) == []
    session.calibrate("npose", seconds=0.5)
    sim.start()
    sim.join()
    time.sleep(0.3)
    r = session.drain()
    assert r is not None and r.index == session.status().results
    assert session.drain() is None
    assert "calibrated (npose" in session.status().calibration
    np.testing.assert_allclose(rot.angle_between(r.sensor_quats, pose), 0.0, atol=2e-4)
    session.stop()
    sim.close()


def test_no_valid_frame_status_shows_first_bytes(tmp_path):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    session = LiveSession([PortConfig(path, "Pelvis", "xbus", 115200)], estimator=SensorOnlyEstimator(),
                          no_frame_s=0.4)
    session.start()
    session.wait_open(2.0)
    os.write(master, b"AT+GMR\r\nOK\r\n" * 3)
    deadline = time.time() + 3.0
    msg = ""
    while time.time() < deadline and "no valid" not in msg:
        time.sleep(0.05)
        msg = session.status().ports[0].message
    session.stop()
    os.close(master)
    os.close(slave)
    assert "no valid xbus frame" in msg and "41 54 2b 47 4d 52" in msg and "FA FF 36" in msg


def test_unopenable_port_reports_and_raises_nothing(tmp_path):
    session = LiveSession([PortConfig(str(tmp_path / "nope"), None, "line", 460800)], estimator=SensorOnlyEstimator())
    session.start()
    assert session.wait_open(2.0) == [str(tmp_path / "nope")]
    p = session.status().ports[0]
    session.stop()
    assert p.state == "disconnected" and "cannot open" in p.last_error


def test_baud_warning_and_session_checks():
    assert baud_warning("xbus", 115200, 100) == ""
    assert "use 230400 baud" in baud_warning("xbus", 115200, 400)
    assert "kB/s" in baud_warning("line", 115200, 100, 5)
    with pytest.raises(ValueError, match="segment"):
        LiveSession([PortConfig("/dev/null", "Head", "xbus")], estimator=SensorOnlyEstimator())
    with pytest.raises(ValueError, match="one port"):
        LiveSession([PortConfig("a", None, "line"), PortConfig("b", None, "line")], estimator=SensorOnlyEstimator())


def test_four_ports_without_pelvis_is_pelvis_relative(tmp_path):
    rate = 100.0
    sim = simmod.PtySimulator(sensor_quats(0.5, rate), rate, "xbus", sensors=body.LIMB_SENSORS,
                              link_dir=tmp_path / "pty")
    take, status = run(sim, LiveSession(ports_for(sim), estimator=SensorOnlyEstimator()))
    assert take.sensors_pelvis_relative and take.sensor_valid.all() and take.n_frames == 50
    np.testing.assert_allclose(take.sensor_quats[:, 0], rot.identity((50,)))


def test_journal_is_flushed_within_a_second_with_whole_rows(tmp_path):
    from addon.live.recording import Journal

    j = Journal(tmp_path / "j.csv", flush_s=0.2)
    q = rot.identity((5,))
    v = np.ones(5, bool)
    j.write(0.0, q, v)
    assert (tmp_path / "j.csv").read_text().count("\n") == 1  # header only: the row waits for the flush
    time.sleep(0.25)
    j.write(0.01, q, v)  # due: both rows go out in one write
    text = (tmp_path / "j.csv").read_text()
    assert text.count("\n") == 3 and text.endswith("\n")
    with pytest.raises(FileExistsError):
        Journal(tmp_path / "j.csv")
    j.close()
    assert read_journal(tmp_path / "j.csv").n_frames == 2


def test_live_walk_travels_with_contacts(tmp_path):
    """Live results carry the root solved from the planted feet (the same definition as the offline
    solve), and ``in_place`` keeps the pelvis over the start."""
    from addon.core import grounding

    rate = 60.0
    take = synthetic.walking_take(seconds=4.0, fps=rate)
    q, _ = take.sensors()
    out = {}
    for root in ("contacts", "in_place"):
        sim = simmod.PtySimulator(q, rate, "line", link_dir=tmp_path / root)
        session = LiveSession(ports_for(sim), root=root)  # the shipped network, causal Kalman
        session.start()
        assert session.wait_open(3.0) == []
        sim.start()
        sim.join()
        time.sleep(0.3)
        results = [session.drain()]  # the newest result
        session.stop()
        sim.close()
        out[root] = results
    assert out["contacts"][0] is not None and out["in_place"][0] is not None
    last = out["contacts"][-1]
    assert last.root_m.shape == (3,) and last.contacts.shape == (2,) and 0 <= last.contacts.min() <= last.contacts.max() <= 1
    assert np.linalg.norm(last.root_m[:2]) > 0.2 and 0.7 < last.root_m[2] < 1.1  # it moved, standing on its legs
    assert abs(out["in_place"][-1].root_m[:2]).max() == 0.0
    with pytest.raises(ValueError, match="reference"):
        LiveSession([PortConfig("/dev/null", None, "line")], estimator=SensorOnlyEstimator(), root="reference")
    assert grounding.ROOT_MODES  # the live modes are a subset of the table


def test_journal_flushed_from_two_threads_writes_each_row_once(tmp_path):
    """The pipeline thread flushes the journal while another thread stops the recording and closes it (a 1 s
    recording through the simulator once came back with every row twice): no row is written twice."""
    import threading

    from addon.live.recording import Journal

    q = rot.identity((len(body.SENSORS),))
    ok = np.ones(len(body.SENSORS), bool)
    for trial in range(20):
        j = Journal(tmp_path / f"take{trial}.csv", flush_s=1e9, fsync=False)
        for k in range(200):
            j.write(k / 100.0, q, ok)  # all pending
        j.flush_s = 0.0  # now every maybe_flush is due
        go = threading.Barrier(3)

        def flush_many(j=j, go=go):
            go.wait()
            for _ in range(50):
                j.maybe_flush()

        threads = [threading.Thread(target=flush_many) for _ in range(2)]
        for t in threads:
            t.start()
        go.wait()
        j.close()
        for t in threads:
            t.join()
        take = read_journal(j.path)
        assert take.n_frames == 200 and np.all(np.diff(take.time_s) > 0), trial
