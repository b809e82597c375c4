#!/usr/bin/env python
"""SparsePose performance, each figure beside a straightforward baseline measured in the same run.

    .venv/bin/python scripts/benchmark.py --json bench.json            # everything (~5 min)
    .venv/bin/python scripts/benchmark.py --json bench.json --quick    # shorter soak and batch

Sections: offline (one-hour take from tiled real data: network, Kalman, RTS, whole pipeline vs a
per-frame Python loop), live (per-sample network + filter step vs the loop), bake (bulk F-curves
vs keyframe_insert), live_soak (five simulated Xbus ports at 240 Hz), batch (takes/s, 1 vs 2 jobs).
Targets live here, as ratios and budgets; nothing here is a timed test.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # "on one core"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from addon.core import body, smoothing, synthetic  # noqa: E402
from addon.core.network import Model  # noqa: E402
from addon.core.pipeline import estimate  # noqa: E402
from addon.core.take import Take, resample  # noqa: E402
from scripts.bench import smoothing_bench  # noqa: E402

ONE_HOUR = 216_000  # frames at 60 Hz
REPEATS = 3  # offline figures: best of this many runs
TARGETS = {"pipeline_fps": 100_000, "step_p99_ms": 0.5, "bake_ratio": 100, "one_hour_take_s": 10.0}


def data_root() -> Path:
    env = os.environ.get("SPARSEPOSE_DATA")
    return Path(env) if env else ROOT.parent / "shared" / "data"


def one_hour_take(frames: int = ONE_HOUR) -> tuple[Take, str]:
    """Real walking/other takes tiled to ``frames`` (the synthetic walk if the data is absent)."""
    from addon.core.readers import read_take

    src = sorted((data_root() / "cmu_iclone").rglob("*.bvh"))[:12]
    parts = []
    for f in src:
        try:
            parts.append(resample(read_take(f), 60.0))
        except Exception:  # noqa: BLE001 - any unreadable file is simply not used for tiling
            continue
    origin = f"{len(parts)} cmu_iclone takes tiled"
    if not parts:
        parts, origin = [synthetic.walking_take(60.0)], "synthetic walk tiled"
    q = np.concatenate([p.segment_quats for p in parts])
    r = np.concatenate([p.root_pos_m - p.root_pos_m[:1] for p in parts])
    reps = int(np.ceil(frames / q.shape[0]))
    q = np.tile(q, (reps, 1, 1))[:frames]
    r = np.tile(r, (reps, 1))[:frames]
    return Take("one_hour", 60.0, segment_quats=q, root_pos_m=r, offsets_m=parts[0].offsets()), origin


def _best(fn, repeats: int = 2) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def loop_pipeline_fps(model: Model, take: Take, mode_strength: float, frames: int = 600) -> float:
    """The straightforward way: one network call and one pure-Python filter step per frame."""
    sensors, valid = take.sensors()
    stream = model.stream()
    loop = smoothing_bench._LoopKalman(model.filter_params, 1.0 / model.fps, smoothing.strength_to_q_scale(mode_strength))
    t0 = time.perf_counter()
    for t in range(frames):
        rel, _, _ = stream.step(sensors[t], valid[t])
        loop.step(rel.tolist())
    return frames / (time.perf_counter() - t0)


def bench_offline(model: Model) -> dict:
    take, origin = one_hour_take()
    n = take.n_frames
    sensors, valid = take.sensors()
    net = None

    def run_net():
        nonlocal net
        net = model.predict(sensors, valid)

    recording = Take("one_hour_recording", 60.0, sensor_quats=sensors, sensor_valid=valid, offsets_m=take.offsets())
    # the first run in a fresh process also pays for faulting in its memory: reported apart ("cold");
    # the figures are the best of REPEATS runs, as timeit does
    t0 = time.perf_counter()
    estimate(recording, model, mode="rts")
    t_cold = time.perf_counter() - t0
    t_net = _best(run_net, REPEATS)
    rts_s = model.meta.get("smoothing_defaults", {}).get("rts", 0.5)
    kf_s = model.meta.get("smoothing_defaults", {}).get("kalman", 0.5)
    sm = smoothing_bench.bench_offline(net.rel_quats, model.filter_params, model.fps,
                                       q_scale=smoothing.strength_to_q_scale(rts_s), repeats=REPEATS)
    sm64 = smoothing_bench.bench_offline(net.rel_quats, model.filter_params, model.fps, precision="float64",
                                         q_scale=smoothing.strength_to_q_scale(rts_s), repeats=REPEATS)
    t_pipe = _best(lambda: estimate(recording, model, mode="rts"), REPEATS)
    t_scored = _best(lambda: estimate(take, model, mode="rts"), REPEATS)
    base = loop_pipeline_fps(model, take, kf_s)
    return {"frames": n, "source": origin, "network_fps": n / t_net, "kalman_fps": sm["kalman_fps"],
            "rts_fps": sm["rts_fps"], "smoothing_precision": sm["precision"],
            "kalman_fps_float64": sm64["kalman_fps"], "rts_fps_float64": sm64["rts_fps"], "pipeline_fps": n / t_pipe, "baseline_loop_pipeline_fps": base,
            "pipeline_mode": "recording → network → Kalman + RTS → global poses",
            "pipeline_with_metrics_fps": n / t_scored, "pipeline_cold_first_run_fps": n / t_cold,
            "repeats": REPEATS,
            "speedup_vs_loop": (n / t_pipe) / base}


def bench_live(model: Model, n: int = 3000) -> dict:
    """Per-sample step: streaming network + causal Kalman step, vs the network step + loop filter."""
    take = synthetic.walking_take(n / 60.0 + 1)
    sensors, valid = take.sensors()
    strength = model.meta.get("smoothing_defaults", {}).get("kalman", 0.5)
    stream = model.stream()
    step = smoothing.make_stream("kalman", strength, model.fps, model.filter_params)
    times = np.empty(n)
    for t in range(n):
        t0 = time.perf_counter()
        rel, var, ok = stream.step(sensors[t], valid[t])
        step(rel, var, ok)
        times[t] = time.perf_counter() - t0
    stream2 = model.stream()
    loop = smoothing_bench._LoopKalman(model.filter_params, 1.0 / model.fps, smoothing.strength_to_q_scale(strength))
    base = np.empty(min(n, 1000))
    for t in range(base.size):
        t0 = time.perf_counter()
        rel, _, _ = stream2.step(sensors[t], valid[t])
        loop.step(rel.tolist())
        base[t] = time.perf_counter() - t0
    ms = times[100:] * 1e3
    return {"step_p50_ms": float(np.percentile(ms, 50)), "step_p99_ms": float(np.percentile(ms, 99)),
            "baseline_loop_step_p99_ms": float(np.percentile(base[100:] * 1e3, 99)), "samples": n}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("--quick", action="store_true", help="a 10 s soak and a smaller batch set")
    p.add_argument("--skip", nargs="*", default=[], choices=["offline", "live", "live_decode", "bake", "live_soak", "batch"])
    args = p.parse_args(argv)
    model = Model.load()
    out: dict = {"model": model.path.name, "targets": TARGETS, "machine": {"cpus": os.cpu_count()}}

    def section(name, fn):
        if name in args.skip:
            return
        t0 = time.time()
        print(f"[{name}] ...", flush=True)
        try:
            out[name] = fn()
        except Exception as exc:  # noqa: BLE001 - a section that cannot run is reported, not fatal
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
        print(f"[{name}] {json.dumps(out[name])} ({time.time() - t0:.0f} s)", flush=True)

    section("offline", lambda: bench_offline(model))
    section("live", lambda: bench_live(model))

    def bake():
        from scripts.bench import bake_bench

        return bake_bench.bench_bake()

    def soak():
        from scripts.bench import live_bench

        return live_bench.live_soak(ports=5, rate_hz=240.0, seconds=10.0 if args.quick else 60.0)

    def batch():
        from scripts.bench import batch_bench

        files = sorted((data_root() / "cmu_iclone" / "002").glob("*.bvh"))[: 4 if args.quick else 8]
        return batch_bench.bench_batch(files or [ROOT / "samples"])

    def live_decode():
        from scripts.bench import live_bench

        return live_bench.bench_live_step(n_frames=3000, protocol="xbus", model=model)

    section("live_decode", live_decode)
    section("bake", bake)
    section("live_soak", soak)
    section("batch", batch)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    os.replace(tmp, args.json)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
