#!/usr/bin/env python3
"""Acceleration input (issue 15): offline pipeline and live step with an orientation + acceleration model, each
beside straightforward baselines measured in the same run.

    python scripts/bench/accel_bench.py [--model accel.onnx] [--frames 216000] [--json]

``bench_accel(model=None, frames=216000)`` → dict with ``offline`` (a one-hour recording with accelerometers:
the whole pipeline's frames/s with the acceleration model, the orientation-only default's on the same
recording, a per-frame loop's, and the acceleration feature block against its plain definition) and
``live`` (the live step, streaming network + causal Kalman + root, p50/p99 with acceleration, beside the
orientation-only default's and a per-frame loop's), plus which model ran (``model``, ``model_source``).

The model: ``--model``, else an installed ``addon/models/accel.onnx``, else a stand-in built here with the
trained acceleration model's layout (:func:`standin_accel_model`: the shipped default's graph and weights,
its first layer widened by the 20 acceleration inputs with small random weights), so its compute per
frame is the real model's and its poses stay the default's plausible ones. Importing this module does nothing.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TARGETS = {"pipeline_fps": 100_000, "step_p99_ms": 0.5}
ONE_HOUR = 216_000
REPEATS = 3


def _path() -> None:
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))


def standin_accel_model(directory: Path, seed: int = 0):
    """An acceleration model with the shipped default's layers (``onnx`` graph surgery, no training): the
    default's first layer gets 20 more input rows (5 × 3 specific forces, 5 flags; normalised by mean 0,
    std 1 as the trainer leaves the flags) with small random weights. Returns the loaded ``Model``."""
    _path()
    import numpy as np
    import onnx
    from onnx import numpy_helper

    from addon.core import features
    from addon.core.network import DEFAULT_MODEL, Model, metadata_path

    proto = onnx.load(str(DEFAULT_MODEL))
    inits = {i.name: i for i in proto.graph.initializer}
    n_acc = features.N_ACC_FEATURES
    rng = np.random.default_rng(seed)
    w0 = numpy_helper.to_array(inits["W0"])
    grow = {"x_mean": np.zeros(n_acc, np.float32), "x_std": np.ones(n_acc, np.float32),
            "W0": (0.02 * rng.standard_normal((n_acc, w0.shape[1]))).astype(np.float32)}
    for name, extra in grow.items():
        old = numpy_helper.to_array(inits[name])
        inits[name].CopyFrom(numpy_helper.from_array(np.concatenate((old, extra)), name))
    dim = proto.graph.input[0].type.tensor_type.shape.dim[1]
    dim.dim_value = dim.dim_value + n_acc
    onnx.checker.check_model(proto)
    path = Path(directory) / "accel_standin.onnx"
    path.write_bytes(proto.SerializeToString())
    meta = json.loads(metadata_path(DEFAULT_MODEL).read_text())
    meta["config"] = dict(meta["config"], acceleration=True)
    meta["name"] = "accel_standin (the default's layers + 20 acceleration inputs, untrained weights)"
    metadata_path(path).write_text(json.dumps(meta))
    return Model.load(path)


def accel_model(path: str | Path | None, directory: Path):
    """``(model, source)``: ``path``, else the installed acceleration model, else :func:`standin_accel_model`."""
    _path()
    from addon.core.network import ACCEL_MODEL, Model

    if path:
        return Model.load(path), str(path)
    if ACCEL_MODEL.is_file():
        return Model.load(ACCEL_MODEL), str(ACCEL_MODEL.relative_to(ROOT))
    return standin_accel_model(directory), "stand-in: the shipped default's layers + 20 acceleration inputs (untrained)"


def _best(fn, repeats: int = REPEATS) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def plain_acceleration_features(q, acc, valid):
    """The acceleration block written the straightforward way (the baseline): :func:`..rotations.rotate` to the
    world, the inverse heading twist, at-rest where missing (the definition the tests pin the fast one to)."""
    import numpy as np

    from addon.core import features
    from addon.core import rotations as rot
    from addon.core.accelerometers import G_M_S2

    ok = np.isfinite(acc).all(-1) & valid
    world = rot.rotate(q, np.where(ok[..., None], acc, 0.0))
    world = rot.rotate(rot.conjugate(features.heading_twist(q[:, 0]))[:, None], world)
    block = np.where(ok[..., None], world / G_M_S2, features.ACC_AT_REST).reshape(len(q), -1)
    return np.concatenate((block, ok.astype(float)), axis=1)


def recording(frames: int):
    """A one-hour sensor recording with accelerometers: real takes tiled (``benchmark.one_hour_take``), their
    virtual accelerometers; ``(take, origin)``."""
    _path()
    from addon.core.accelerometers import virtual_accelerometers
    from addon.core.take import Take
    from scripts.benchmark import one_hour_take

    take, origin = one_hour_take(frames)
    q, valid = take.sensors()
    acc = virtual_accelerometers(take)
    rec = Take("one_hour_recording_acc", 60.0, sensor_quats=q.copy(), sensor_valid=valid, offsets_m=take.offsets(),
               sensor_acc=acc)
    return rec, origin + ", virtual accelerometers"


def bench_offline(model, default, frames: int = ONE_HOUR) -> dict:
    """The whole pipeline (recording → network → Kalman + RTS → global poses) with ``model`` beside the
    orientation-only ``default`` on the same recording, a per-frame loop, and the feature block alone."""
    _path()
    import numpy as np

    from addon.core import features, smoothing
    from addon.core.filter import ReferenceFilter
    from addon.core.pipeline import estimate

    rec, origin = recording(frames)
    n = rec.n_frames
    q, valid = rec.sensors()
    estimate(rec, model, mode="rts", accel_model=None)  # warm: first-touch page faults, the model's session
    t_acc = _best(lambda: estimate(rec, model, mode="rts", accel_model=None))
    t_plain = _best(lambda: estimate(rec, default, mode="rts", accel_model=None))
    sq = np.where(valid[..., None], q, [1.0, 0.0, 0.0, 0.0])
    t_feat = _best(lambda: features.acceleration_features(sq, rec.sensor_acc, valid))
    t_feat_plain = _best(lambda: plain_acceleration_features(sq, rec.sensor_acc, valid))
    stream = model.stream()
    kf = ReferenceFilter(model.filter_params, 1.0 / model.fps,
                         smoothing.strength_to_q_scale(model.meta.get("smoothing_defaults", {}).get("kalman", 0.5)))
    loop_n = 600
    t0 = time.perf_counter()
    for t in range(loop_n):
        rel, _, _ = stream.step(q[t], valid[t], rec.sensor_acc[t])
        kf.step(rel.tolist())
    loop_fps = loop_n / (time.perf_counter() - t0)
    fps = n / t_acc
    return {"frames": n, "source": origin, "pipeline_fps": fps, "orientation_only_pipeline_fps": n / t_plain,
            "acceleration_cost_ratio": (n / t_plain) / fps, "baseline_loop_pipeline_fps": loop_fps,
            "speedup_vs_loop": fps / loop_fps, "features_ms": 1e3 * t_feat, "plain_features_ms": 1e3 * t_feat_plain,
            "features_speedup": t_feat_plain / t_feat, "repeats": REPEATS,
            "pipeline_mode": "recording with accelerometers → network → Kalman + RTS → global poses"}


def bench_live(model, default, n: int = 3000, paced: int = 600) -> dict:
    """The live step (streaming network + causal Kalman + root) with acceleration, the orientation-only
    default's on the same samples, and the loop (network step with acceleration + pure-Python filter);
    back to back, and both steps again on ``paced`` samples 1/60 s apart (as a stream delivers them)."""
    _path()
    import numpy as np

    from addon.core import smoothing
    from addon.core.accelerometers import virtual_accelerometers
    from addon.core.filter import ReferenceFilter
    from addon.core.grounding import RootStep
    from addon.live.estimator import NetworkEstimator
    from scripts.bench.live_bench import live_step_times
    from scripts.devkit import synthetic

    take = synthetic.walking_take(max(n, paced) / 60.0 + 1)
    q, valid = take.sensors()
    acc = virtual_accelerometers(take)
    est = NetworkEstimator(model, "kalman")
    assert est.takes_acceleration

    def steps(m, a, count: int, pace_s: float = 0.0):
        return live_step_times(NetworkEstimator(m, "kalman"), RootStep(take.offsets(), m.fps), q, valid, count,
                               acc=a, pace_s=pace_s)[0]

    with_acc, plain = steps(model, acc, n), steps(default, None, n)
    stream = model.stream()
    loop = ReferenceFilter(model.filter_params, 1.0 / model.fps, smoothing.strength_to_q_scale(est.strength))
    base = np.empty(min(n, 1000))
    for t in range(base.size):
        t0 = time.perf_counter()
        rel, _, _ = stream.step(q[t], valid[t], acc[t])
        loop.step(rel.tolist())
        base[t] = time.perf_counter() - t0

    def pct(x, p):
        return float(np.percentile(np.asarray(x[100:]) * 1e3, p))

    out = {"samples": n, "step_p50_ms": pct(with_acc, 50), "step_p99_ms": pct(with_acc, 99),
           "orientation_only_step_p50_ms": pct(plain, 50), "orientation_only_step_p99_ms": pct(plain, 99),
           "baseline_loop_step_p50_ms": pct(base, 50), "baseline_loop_step_p99_ms": pct(base, 99)}
    if paced:
        pa, pp = steps(model, acc, paced, 1.0 / model.fps), steps(default, None, paced, 1.0 / default.fps)
        out.update(paced_samples=paced, paced_step_p50_ms=pct(pa, 50), paced_step_p99_ms=pct(pa, 99),
                   paced_orientation_only_step_p50_ms=pct(pp, 50), paced_orientation_only_step_p99_ms=pct(pp, 99))
    return out


def bench_accel(model: str | Path | None = None, frames: int = ONE_HOUR, live_samples: int = 3000) -> dict:
    """Both sections with one acceleration model (see the module docstring)."""
    _path()
    from addon.core.network import Model

    with tempfile.TemporaryDirectory() as tmp:
        acc_model, source = accel_model(model, Path(tmp))
        default = Model.load()
        out = {"model": acc_model.path.name, "model_source": source, "targets": TARGETS}
        out["offline"] = bench_offline(acc_model, default, frames)
        out["live"] = bench_live(acc_model, default, live_samples)
    return out


def markdown_rows(ac: dict, targets: dict | None = None) -> list[tuple[str, str, str, str, str]]:
    """Rows of the benchmark table (``scripts/benchmark.py``) for a :func:`bench_accel` result."""
    tg = {**TARGETS, **(targets or {})}
    o, lv = ac["offline"], ac["live"]

    def met(ok: bool, detail: str = "") -> str:
        return ("yes" if ok else "**no**") + (f" ({detail})" if detail else "")

    return [
        (f"offline pipeline with acceleration, model {ac['model']} ({ac['model_source']}): {o['pipeline_mode']}, "
         f"{o['frames']:,} frames ({o['source']})",
         f"{o['pipeline_fps']:,.0f} frames/s (best of {o['repeats']})",
         f"orientation-only default {o['orientation_only_pipeline_fps']:,.0f} frames/s "
         f"({o['acceleration_cost_ratio']:.2f}× the time); per-frame loop {o['baseline_loop_pipeline_fps']:,.0f} frames/s",
         f"≥ {tg['pipeline_fps']:,} frames/s",
         met(o["pipeline_fps"] >= tg["pipeline_fps"], f"{o['speedup_vs_loop']:.0f}× the loop")),
        ("… its acceleration feature block (one function, offline and live)", f"{o['features_ms']:.0f} ms",
         f"plain definition (rotate + heading twist) {o['plain_features_ms']:.0f} ms ({o['features_speedup']:.1f}×)",
         "", ""),
        ("live step with acceleration: streaming network + causal Kalman + root, p50 / p99",
         f"{lv['step_p50_ms']:.2f} / {lv['step_p99_ms']:.2f} ms",
         f"orientation-only default {lv['orientation_only_step_p50_ms']:.2f} / {lv['orientation_only_step_p99_ms']:.2f} ms; "
         f"network step + pure-Python filter {lv['baseline_loop_step_p50_ms']:.2f} / {lv['baseline_loop_step_p99_ms']:.2f} ms",
         f"p99 ≤ {tg['step_p99_ms']:g} ms", met(lv["step_p99_ms"] <= tg["step_p99_ms"])),
    ] + ([
        ("… the same step paced as a stream delivers it (one sample every 1/60 s: cold caches), p50 / p99",
         f"{lv['paced_step_p50_ms']:.2f} / {lv['paced_step_p99_ms']:.2f} ms",
         f"orientation-only default {lv['paced_orientation_only_step_p50_ms']:.2f} / "
         f"{lv['paced_orientation_only_step_p99_ms']:.2f} ms", f"p99 ≤ {tg['step_p99_ms']:g} ms",
         met(lv["paced_step_p99_ms"] <= tg["step_p99_ms"]))] if "paced_step_p99_ms" in lv else [])


def main(argv: list[str] | None = None) -> int:
    import argparse

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default=None, help="an acceleration model (default: installed, else a stand-in)")
    ap.add_argument("--frames", type=int, default=ONE_HOUR)
    ap.add_argument("--live-samples", type=int, default=3000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = bench_accel(a.model, a.frames, a.live_samples)
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        for row in markdown_rows(out):
            print(" | ".join(c for c in row if c))
    return 0


if __name__ == "__main__":
    sys.exit(main())
