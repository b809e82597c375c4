#!/usr/bin/env python3
"""Live-mode benchmarks: per-frame cost of decode + network + filter, and a soak over pseudo-terminals.

    python scripts/bench/live_bench.py [--frames 2000] [--soak-seconds 60] [--ports 5] [--rate 240] [--model M.onnx] [--json]

``bench_live_step(...)`` → dict with decode / estimator / total per-frame p50 and p99 (µs) and the
decoders' byte throughput. ``live_soak(ports=5, rate_hz=240, seconds=60)`` → dict(ports, rate_hz,
seconds, frames_sent, frames_received, step_p99_ms, ...): the simulator over pseudo-terminals into a
LiveSession, every frame recorded; ``frames_lost`` must be 0. Importing this module does nothing.
The estimator is the network + causal filter when the model and the smoothing module load, else the
sensor-only fallback (the result says which: ``estimator``).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _path() -> None:
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))


def _pct(x, q) -> float:
    import numpy as np

    return float(np.percentile(np.asarray(x, float), q)) if len(x) else float("nan")


def _walk(seconds: float, rate: float):
    from scripts.devkit import synthetic

    return synthetic.walking_take(seconds=seconds, fps=rate).sensors()[0]


def live_step_times(est, root, q, valid, n: int, acc=None, pace_s: float = 0.0):
    """Per-sample times (s) of the live estimator step with its root solve, and of the root solve alone,
    over samples ``q [n, 5, 4]``, ``valid``, ``acc`` (None: the orientation-only step); ``pace_s``: the pause
    before each sample (a stream's samples arrive that far apart, so each step starts with cold caches)."""
    import numpy as np

    times, root_times = np.empty(n), np.empty(n)
    for t in range(n):
        if pace_s:
            time.sleep(pace_s)
        t0 = time.perf_counter()
        quats, ok = est.step(q[t], valid[t], acc[t]) if acc is not None else est.step(q[t], valid[t])
        t1 = time.perf_counter()
        root.step(quats, ok)
        t2 = time.perf_counter()
        times[t], root_times[t] = t2 - t0, t2 - t1
    return times, root_times


def bench_live_step(n_frames: int = 2000, protocol: str = "xbus", rate_hz: float = 60.0, model=None,
                    mode: str = "kalman") -> dict:
    """Per-frame cost on the pipeline's path: wire bytes → decode → frame → calibration → network + filter.

    Frames are encoded once (5 sensors, at ``rate_hz`` = the model's rate, so every frame reaches the
    network); timings are per frame in µs. Also measures bulk decode throughput (MB/s, frames/s).
    """
    _path()

    from addon.live import line_protocol, xbus
    from addon.live.assembler import FrameAssembler, frame_from_packet
    from addon.live.calibration import Calibration
    from addon.core import body
    from addon.core.grounding import RootStep
    from addon.live.estimator import make_estimator

    q = _walk(n_frames / rate_hz + 1.0, rate_hz)[:n_frames]
    est, note = make_estimator(model, mode)
    root = RootStep(body.default_offsets(), est.fps)  # the live session's root solve, timed with the estimator
    cal = Calibration()
    if protocol == "xbus":
        wire = [[xbus.encode_mtdata2(k & 0xFFFF, 100 * k, q[k, s]) for s in range(5)] for k in range(n_frames)]
        decs = [xbus.XbusDecoder() for _ in range(5)]
        asm = FrameAssembler(rate_hz, 0.1)
    else:
        wire = [[line_protocol.encode_line(k, int(k * 1e6 / rate_hz), range(5), q[k])] for k in range(n_frames)]
        dec = line_protocol.LineDecoder()
    t_dec, t_est, t_all = [], [], []
    for k in range(n_frames):
        t0 = time.perf_counter()
        if protocol == "xbus":
            for s in range(5):
                for p in decs[s].feed(wire[k][s], t0):
                    asm.add_packet(p, s)
            frames = asm.poll(t0)
        else:
            frames = [frame_from_packet(p) for p in dec.feed(wire[k][0], t0)]
        seg = [cal.apply(f.quats) for f in frames]
        t1 = time.perf_counter()
        for f, sq in zip(frames, seg):
            quats, ok = est.step(sq, f.valid)
            root.step(quats, ok)
        t2 = time.perf_counter()
        t_dec.append(t1 - t0)
        t_est.append(t2 - t1)
        t_all.append(t2 - t0)
    blob = b"".join(b for row in wire for b in row)
    t0 = time.perf_counter()
    if protocol == "xbus":
        n = len(xbus.XbusDecoder().feed(blob))
    else:
        n = len(line_protocol.LineDecoder().feed(blob))
    bulk = time.perf_counter() - t0
    us = 1e6
    return {
        "protocol": protocol, "frames": n_frames, "estimator": est.kind, "note": note,
        "decode_us_p50": _pct(t_dec, 50) * us, "decode_us_p99": _pct(t_dec, 99) * us,
        "estimator_us_p50": _pct(t_est, 50) * us, "estimator_us_p99": _pct(t_est, 99) * us,
        "step_us_p50": _pct(t_all, 50) * us, "step_us_p99": _pct(t_all, 99) * us,
        "bulk_decode_MB_s": len(blob) / bulk / 1e6, "bulk_decode_packets_s": n / bulk,
    }


def live_soak(ports: int = 5, rate_hz: float = 240.0, seconds: float = 60.0, protocol: str = "xbus",
              model=None, mode: str = "kalman", baud: int = 921600, tick=None) -> dict:
    """Stream ``seconds`` of a walk from ``ports`` simulated MTis (or one line-protocol port) into a LiveSession.

    frames_received counts recorded frames with every sensor valid; frames_lost = sent − received.
    step_p99_ms is the estimator's per-step p99; latency_ms_p50 the sample-read → result median.
    ``tick(session)``: what the display-rate loop does on the main thread (default ``session.drain()``; the
    Blender benchmark passes the live timer's real callback, which writes the pose to the armatures);
    its p50/p99 are ``tick_ms_p50`` / ``tick_ms_p99``.
    """
    _path()
    import numpy as np

    from addon.core import body
    from addon.live.estimator import make_estimator
    from addon.live.session import LiveSession
    from scripts.devkit.simulator import PtySimulator
    from addon.live.worker import PortConfig

    sensors = body.SENSORS[:ports] if protocol == "xbus" else body.SENSORS
    q = _walk(seconds + 1.0, rate_hz)[: int(round(seconds * rate_hz))]
    sim = PtySimulator(q, rate_hz, protocol, sensors=sensors)
    if protocol == "xbus":
        cfg = [PortConfig(p, s, "xbus", baud, rate_hz) for p, s in zip(sim.paths, sim.sensors)]
    else:
        cfg = [PortConfig(sim.paths[0], None, "line", baud, rate_hz)]
    est, note = make_estimator(model, mode)
    session = LiveSession(cfg, estimator=est, queue_size=4)
    session.start()
    failed = session.wait_open(5.0)
    if failed:
        session.stop()
        sim.close()
        raise RuntimeError(f"soak: could not open {failed}")
    session.start_recording(None)
    t0 = time.monotonic()
    sim.start()
    drained = 0
    ticks = []
    tick = tick or (lambda s: s.drain())
    while not sim.done:
        time.sleep(1 / 60)  # what Blender's timer does: take the newest pose at display rate
        t1 = time.perf_counter()
        drained += tick(session) is not None
        ticks.append(time.perf_counter() - t1)
    time.sleep(0.5)
    wall = time.monotonic() - t0
    status = session.status()
    tm = session.timings()
    steps, lat = tm["step_s"], tm["latency_s"]
    take = session.stop_recording()
    session.stop()
    sim.close()
    valid = take.sensor_valid[:, [body.SENSORS.index(s) for s in sensors]] if take.n_frames else np.zeros((0, 1), bool)
    received = int(valid.all(axis=1).sum())
    return {
        "ports": len(cfg), "sensors": len(sensors), "protocol": protocol, "rate_hz": rate_hz, "seconds": seconds,
        "frames_sent": sim.frames_sent, "frames_received": received, "frames_lost": sim.frames_sent - received,
        "recorded_frames": take.n_frames, "damaged": sum(p.damaged for p in status.ports),
        "dropped": sum(p.dropped for p in status.ports), "late_samples": status.late_samples,
        "incomplete_frames": status.incomplete_frames, "results": status.results, "drained": drained,
        "step_p99_ms": _pct(steps, 99) * 1e3, "step_p50_ms": _pct(steps, 50) * 1e3,
        "latency_ms_p50": _pct(lat, 50) * 1e3, "latency_ms_p99": _pct(lat, 99) * 1e3,
        "tick_ms_p50": _pct(ticks, 50) * 1e3, "tick_ms_p99": _pct(ticks, 99) * 1e3,
        "wall_s": wall, "estimator": est.kind, "note": note,
    }


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--soak-seconds", type=float, default=60.0)
    p.add_argument("--ports", type=int, default=5)
    p.add_argument("--rate", type=float, default=240.0)
    p.add_argument("--protocol", choices=("xbus", "line"), default="xbus")
    p.add_argument("--model", default=None, help="ONNX model (default: the shipped one; none: sensor segments only)")
    p.add_argument("--mode", default="kalman", help="causal smoothing mode")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    out = {"step_xbus": bench_live_step(a.frames, "xbus", model=a.model, mode=a.mode),
           "step_line": bench_live_step(a.frames, "line", model=a.model, mode=a.mode)}
    if a.soak_seconds > 0:
        out["soak"] = live_soak(a.ports, a.rate, a.soak_seconds, a.protocol, model=a.model, mode=a.mode)
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(k, {kk: (round(vv, 2) if isinstance(vv, float) else vv) for kk, vv in v.items()})
    return 0 if out.get("soak", {}).get("frames_lost", 0) == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
