#!/usr/bin/env python
"""SparsePose performance, each figure beside a straightforward baseline measured in the same run.

    .venv/bin/python scripts/benchmark.py --json bench.json            # everything (~10 min with hour_file)
    .venv/bin/python scripts/benchmark.py --json bench.json --quick    # shorter soak and batch, no hour_file
    .venv/bin/python scripts/benchmark.py --json bench.json --markdown docs/results.md  # also its section there
    .venv/bin/python scripts/benchmark.py --from-json bench.json --markdown docs/results.md  # no new run
    .venv/bin/python scripts/benchmark.py --json accel.json --only accel [--accel-model M.onnx]  # one section

Sections: offline (one-hour take from tiled real data: network, Kalman, RTS, whole pipeline vs a
per-frame Python loop), live (per-sample network + filter step vs the loop), bake (bulk F-curves
vs keyframe_insert), live_soak (five simulated Xbus ports at 240 Hz), batch (takes/s, 1 vs 2 jobs),
hour_file (a one-hour BVH through convert.py and the import operator: wall time, peak memory; not with --quick),
accel (an orientation + acceleration model: the offline pipeline on a one-hour recording with accelerometers
and the live step, beside the orientation-only default and the loops, scripts/bench/accel_bench.py;
--accel-model picks the model, default the installed one, else a stand-in with the same layers).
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

from addon.core import smoothing  # noqa: E402
from scripts.devkit import synthetic  # noqa: E402
from addon.core.network import Model  # noqa: E402
from addon.core.pipeline import estimate  # noqa: E402
from addon.core.take import Take, resample  # noqa: E402
from scripts.bench import smoothing_bench  # noqa: E402
from addon.core.filter import ReferenceFilter  # noqa: E402

ONE_HOUR = 216_000  # frames at 60 Hz
REPEATS = 3  # offline figures: best of this many runs
TARGETS = {"pipeline_fps": 100_000, "step_p99_ms": 0.5, "bake_ratio": 100, "one_hour_take_s": 10.0,
           "retarget_s": 1.0}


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
    """The straightforward way: one network call and one step of the filter's plain-loop definition per frame."""
    sensors, valid = take.sensors()
    stream = model.stream()
    loop = ReferenceFilter(model.filter_params, 1.0 / model.fps, smoothing.strength_to_q_scale(mode_strength))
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


def _live_steps(model: Model, take: Take, n: int, pace_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-sample times (s) of the live step (with the root solve) and of the root solve inside it, and the
    smoothing strength (:func:`scripts.bench.live_bench.live_step_times`)."""
    from addon.core.grounding import RootStep
    from addon.live.estimator import NetworkEstimator
    from scripts.bench.live_bench import live_step_times

    sensors, valid = take.sensors()
    est = NetworkEstimator(model, "kalman")
    times, root_times = live_step_times(est, RootStep(take.offsets(), model.fps), sensors, valid, n, pace_s=pace_s)
    return times, root_times, est.strength


def bench_live(model: Model, n: int = 3000, paced: int = 1200) -> dict:
    """Per-sample step: streaming network + causal Kalman step + the root solve (as a live session runs
    them), back to back and paced at the model's rate (``paced`` samples 1/fps apart, as a stream delivers
    them: the step then starts with cold caches), vs the network step + loop filter."""
    take = synthetic.walking_take(max(n, paced) / 60.0 + 1)
    sensors, valid = take.sensors()
    times, root_times, strength = _live_steps(model, take, n)
    paced_times = _live_steps(model, take, paced, 1.0 / model.fps)[0] if paced else np.zeros(0)
    stream2 = model.stream()
    loop = ReferenceFilter(model.filter_params, 1.0 / model.fps, smoothing.strength_to_q_scale(strength))
    base = np.empty(min(n, 1000))
    for t in range(base.size):
        t0 = time.perf_counter()
        rel, _, _ = stream2.step(sensors[t], valid[t])
        loop.step(rel.tolist())
        base[t] = time.perf_counter() - t0
    ms = times[100:] * 1e3
    out = {"step_p50_ms": float(np.percentile(ms, 50)), "step_p99_ms": float(np.percentile(ms, 99)),
           "root_step_p99_ms": float(np.percentile(root_times[100:] * 1e3, 99)),
           "baseline_loop_step_p99_ms": float(np.percentile(base[100:] * 1e3, 99)), "samples": n}
    if paced:
        pm = paced_times[100:] * 1e3
        out.update(paced_samples=paced, paced_step_p50_ms=float(np.percentile(pm, 50)),
                   paced_step_p99_ms=float(np.percentile(pm, 99)))
    return out


def _fps(v: float) -> str:
    return f"{v:,.0f}"


def _ms(us: float) -> str:
    return f"{us / 1e3:.2f}"


def _met(ok: bool, detail: str = "") -> str:
    return ("yes" if ok else "**no**") + (f" ({detail})" if detail else "")


def retarget_bench_label(variant: str) -> str:
    """The words of a live-session variant of :func:`scripts.bench.retarget_bench.bench_live_soak_rig`."""
    return {"drain": "nothing written", "armature": "live armature",
            "armature_and_rig": "live armature + Rigify rig"}.get(variant, variant)


def markdown(out: dict) -> str:
    """The speed table of one run (docs/results.md): every figure beside its baseline and target."""
    tg = {**TARGETS, **out.get("targets", {})}
    rows: list[tuple[str, ...]] = []

    def section(name: str) -> dict | None:
        d = out.get(name)
        if d is not None and "error" in d:
            rows.append((f"{name}: not measured", d["error"], "", "", ""))
            return None
        return d

    if (o := section("offline")) is not None:
        prec = o.get("smoothing_precision", "float64")
        rows += [
            (f"offline network, one-hour take ({o['frames']:,} frames, {o['source']})",
             f"{_fps(o['network_fps'])} frames/s", "", "", ""),
            (f"offline causal Kalman filter, 23 segments ({prec} recursion, as the pipeline runs it on a take this long)",
             f"{_fps(o['kalman_fps'])} frames/s (float64: {_fps(o['kalman_fps_float64'])})", "", "", ""),
            (f"offline Kalman + RTS smoother ({prec}; float64 beside it)",
             f"{_fps(o['rts_fps'])} frames/s (float64: {_fps(o['rts_fps_float64'])})", "", "", ""),
            (f"whole offline pipeline: {o['pipeline_mode']}",
             f"{_fps(o['pipeline_fps'])} frames/s (best of {o['repeats']}; "
             f"first run in the process {_fps(o['pipeline_cold_first_run_fps'])})",
             f"{_fps(o['baseline_loop_pipeline_fps'])} frames/s (per-frame network call + pure-Python filter)",
             f"≥ {tg['pipeline_fps']:,} frames/s",
             _met(o["pipeline_fps"] >= tg["pipeline_fps"], f"{o['speedup_vs_loop']:.0f}× the loop")),
            ("… the same with a reference, scored (knee error, MPJPE, SIP, jitter, lag)",
             f"{_fps(o['pipeline_with_metrics_fps'])} frames/s", "", "", ""),
        ]
    if (lv := section("live")) is not None:
        rows.append(("live step: streaming network + causal Kalman, p50 / p99",
                     f"{lv['step_p50_ms']:.2f} / {lv['step_p99_ms']:.2f} ms",
                     f"network step + pure-Python filter p99 {lv['baseline_loop_step_p99_ms']:.2f} ms",
                     f"p99 ≤ {tg['step_p99_ms']:g} ms", _met(lv["step_p99_ms"] <= tg["step_p99_ms"])))
        if "paced_step_p99_ms" in lv:
            rows.append(("… the same step paced as a stream delivers it (one sample every 1/60 s: it starts with cold "
                         "caches), p50 / p99",
                         f"{lv['paced_step_p50_ms']:.2f} / {lv['paced_step_p99_ms']:.2f} ms", "",
                         f"p99 ≤ {tg['step_p99_ms']:g} ms", _met(lv["paced_step_p99_ms"] <= tg["step_p99_ms"])))
    if (ld := section("live_decode")) is not None:
        proto = {"xbus": "Xbus", "line": "line protocol"}.get(ld.get("protocol"), ld.get("protocol"))
        rows.append((f"live frame from the wire: {proto} decode + assembly + calibration + network + filter, p50 / p99",
                     f"{_ms(ld['step_us_p50'])} / {_ms(ld['step_us_p99'])} ms "
                     f"(decode part {_ms(ld['decode_us_p50'])} / {_ms(ld['decode_us_p99'])})",
                     "", f"p99 ≤ {tg['step_p99_ms']:g} ms", _met(ld["step_us_p99"] / 1e3 <= tg["step_p99_ms"])))
    if (bk := section("bake")) is not None:
        rows += [
            (f"bake (23 bones × 4 + root, bpy {bk['blender']})", f"{bk['keys_per_s'] / 1e6:.1f} M keys/s",
             f"keyframe_insert {bk['keyframe_insert_keys_per_s'] / 1e3:.1f} k keys/s", f"≥ {tg['bake_ratio']:g}×",
             _met(bk["ratio"] >= tg["bake_ratio"], f"{bk['ratio']:.0f}×")),
            (f"bake a one-hour take ({'measured' if bk['one_hour_measured'] else 'extrapolated'})",
             f"{bk['one_hour_take_s']:.1f} s", "", f"≤ {tg['one_hour_take_s']:g} s",
             _met(bk["one_hour_take_s"] <= tg["one_hour_take_s"])),
        ]
    if (sk := section("live_soak")) is not None:
        proto = {"xbus": "Xbus", "line": "line-protocol"}.get(sk.get("protocol"), sk.get("protocol"))
        rows.append((f"live soak: {sk['ports']} {proto} ports × {sk['rate_hz']:g} Hz × {sk['seconds']:g} s through the simulator",
                     f"{sk['frames_received']:,} of {sk['frames_sent']:,} frames, {sk['frames_lost']} lost; estimator step "
                     f"p50 {sk['step_p50_ms']:.2f} / p99 {sk['step_p99_ms']:.2f} ms inside the threaded session "
                     f"({sk['ports']} reader threads share the GIL), sample → pose latency p50 {sk['latency_ms_p50']:.2f} ms",
                     "", "0 valid frames lost", _met(sk["frames_lost"] == 0)))
    if (bt := section("batch")) is not None:
        rows.append((f"batch, {bt['takes']} takes ({bt['frames']:,} frames)",
                     f"1 job {bt['takes_per_s_1_job']:.1f} takes/s, 2 jobs {bt['takes_per_s_2_jobs']:.1f} takes/s", "", "", ""))
    if (rt := section("retarget")) is not None:
        rows.append((f"apply to rig: a one-minute take ({rt['frames']:,} frames) onto {len(rt['rigs'])} real rigs",
                     ", ".join(f"{k} {v['seconds'] * 1000:.0f} ms" for k, v in rt["rigs"].items()), "",
                     f"< {tg['retarget_s']:g} s", _met(rt["seconds_max"] < tg["retarget_s"])))
        if (la := rt.get("live_apply")) is not None:
            rows.append((f"live pose write onto a generated Rigify rig ({la['bones']} of {la['rig_bones']} bones driven; "
                         f"planned once in {la['plan_s'] * 1000:.0f} ms), per frame p50 / p99",
                         f"{la['rig_ms']['p50']:.2f} / {la['rig_ms']['p99']:.2f} ms (with the live armature's: "
                         f"{la['tick_ms']['p50']:.2f} / {la['tick_ms']['p99']:.2f} ms; depsgraph evaluation at redraw "
                         f"p50 {la['eval_ms']['p50']:.1f} ms)",
                         f"plain 23-bone live armature {la['plain_ms']['p50']:.2f} / {la['plain_ms']['p99']:.2f} ms",
                         f"p99 ≤ {tg['step_p99_ms']:g} ms", _met(la["rig_ms"]["p99"] <= tg["step_p99_ms"])))
        for soak, variants in rt.get("live_session", {}).items():
            cells = "; ".join(f"{retarget_bench_label(v)}: step {r['step_p50_ms']:.2f} / {r['step_p99_ms']:.2f} ms, "
                              f"tick {r['tick_ms_p50']:.1f} / {r['tick_ms_p99']:.1f} ms, {r['frames_lost']} lost"
                              for v, r in variants.items())
            rows.append((f"live session ({soak}, {variants['drain']['seconds']:g} s each) while the live timer writes: "
                         "estimator step on the pipeline thread and the timer's tick (write + depsgraph evaluation) "
                         "on the main thread, p50 / p99", cells, "", f"step p99 ≤ {tg['step_p99_ms']:g} ms",
                         _met(max(r["step_p99_ms"] for r in variants.values()) <= tg["step_p99_ms"])))
    if (hf := section("hour_file")) is not None:
        from scripts.bench import hour_file_bench

        rows += hour_file_bench.markdown_rows(hf, out.get("targets"))
    if (ac := section("accel")) is not None:
        from scripts.bench import accel_bench

        rows += accel_bench.markdown_rows(ac, out.get("targets"))
    lines = ["| what | SparsePose | straightforward baseline (same run) | target | met? |", "|---|---|---|---|---|"]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines)


def section_key(out: dict) -> str:
    """The docs/results.md section of a run: ``benchmark default`` for the shipped model."""
    return f"benchmark {Path(out['model']).stem}"


def markdown_section(out: dict) -> str:
    """This run's docs/results.md section: where and when it ran, then the speed table."""
    m = out.get("machine", {})
    where = ", ".join(x for x in (out.get("date"), f"model `{out['model']}`",
                                  f"{m['cpus']} CPUs" if m.get("cpus") else None,
                                  f"CPython {m['python']}" if m.get("python") else None) if x)
    note = f" {out['note']}" if out.get("note") else ""  # e.g. where a hand-made --from-json file came from
    return f"`benchmark.py`, {where}; OpenBLAS on one thread.{note}\n\n{markdown(out)}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", type=Path, default=None, help="write the results here (required unless --from-json)")
    p.add_argument("--quick", action="store_true", help="a 10 s soak and a smaller batch set")
    names = ["offline", "live", "live_decode", "bake", "live_soak", "batch", "cleanup", "retarget", "hour_file", "accel"]
    p.add_argument("--skip", nargs="*", default=[], choices=names)
    p.add_argument("--only", nargs="*", default=None, choices=names, help="run only these sections, e.g. --only accel")
    p.add_argument("--accel-model", type=Path, default=None, metavar="ONNX",
                   help="the acceleration model of the accel section (default: installed, else a stand-in)")
    p.add_argument("--markdown", type=Path, default=None, metavar="FILE",
                   help="also print the speed table and rewrite this run's section of FILE (e.g. docs/results.md)")
    p.add_argument("--from-json", type=Path, default=None, metavar="JSON",
                   help="measure nothing: render the results of an earlier --json run (with --markdown)")
    args = p.parse_args(argv)
    if args.markdown is not None and args.markdown.suffix != ".md":
        p.error(f"--markdown FILE must be a .md file, got {str(args.markdown)!r}")
    if args.from_json is not None:
        if args.markdown is None:
            p.error("--from-json needs --markdown FILE")
        write_markdown(json.loads(args.from_json.read_text()), args.markdown)
        return 0
    if args.json is None:
        p.error("--json is required (or --from-json with --markdown)")
    model = Model.load()
    out: dict = {"model": model.path.name, "targets": TARGETS, "date": time.strftime("%Y-%m-%d"),
                 "machine": {"cpus": os.cpu_count(), "python": ".".join(map(str, sys.version_info[:2]))}}

    def section(name, fn):
        if name in args.skip or (args.only is not None and name not in args.only):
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

    def cleanup():
        from scripts.bench import cleanup_bench

        return cleanup_bench.bench_cleanup(quick=args.quick)

    section("cleanup", cleanup)

    def retarget():
        from scripts.bench import retarget_bench

        out = retarget_bench.bench_retarget(data_root(), seconds=60.0)
        out["live_apply"] = retarget_bench.bench_live_apply(n_frames=2000)
        out["live_session"] = retarget_bench.bench_live_soak_rig(seconds=10.0 if args.quick else 20.0)
        return out

    section("retarget", retarget)

    def hour_file():
        from scripts.bench import hour_file_bench

        return hour_file_bench.bench_hour_file(hour_file_bench.HOUR_FRAMES, also=hour_file_bench.HOUR_FRAMES // 4,
                                               data=data_root())

    if not args.quick:  # ~6 min: two sizes, each through convert.py and the operator
        section("hour_file", hour_file)

    def accel():
        from scripts.bench import accel_bench

        return accel_bench.bench_accel(args.accel_model)

    section("accel", accel)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    os.replace(tmp, args.json)
    print(f"wrote {args.json}")
    if args.markdown is not None:
        write_markdown(out, args.markdown)
        if "cleanup" in out and "error" not in out["cleanup"]:
            from scripts.bench import cleanup_bench
            from scripts.results_doc import write_section

            write_section(args.markdown, "cleanup", cleanup_bench.markdown_section(out["cleanup"]))
    return 0


def write_markdown(out: dict, path: Path) -> None:
    """Print the speed table and rewrite the run's section of ``path``."""
    from scripts.results_doc import write_section

    print(markdown(out))
    write_section(path, section_key(out), markdown_section(out))
    print(f"wrote section '{section_key(out)}' of {path}")


if __name__ == "__main__":
    raise SystemExit(main())
