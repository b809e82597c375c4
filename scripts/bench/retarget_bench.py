#!/usr/bin/env python3
"""Apply-to-rig speed: a one-minute take (3600 frames) applied to real rig hierarchies (Blender's own BVH
importer on the shared CC_Base and CMU files), best of ``repeats``; the target is < 1 s.

    python scripts/bench/retarget_bench.py [--seconds 60] [--live-frames 2000] [--json]

``bench_retarget()`` returns ``dict(frames, rigs: {name: {bones, seconds}}, seconds_max)``.
``bench_live_apply()``: the live timer's per-frame pose write onto a real Rigify rig (generated headless by the
bundled add-on; :class:`addon.blender.apply_rig.LiveRig`, planned once) beside the plain 23-bone write onto the
live armature (``live_ui.apply_pose``), p50/p99 over the frames of a synthetic walk, and the depsgraph evaluation
of both that follows (done by Blender at the next redraw, not in the timer) → ``dict(frames, bones, rig_bones,
plan_s, plain_ms, rig_ms, tick_ms, eval_ms)`` (each ``{p50, p99}``). bpy is imported by both; they register
the add-on, build the rigs and the estimate in the current file and leave them there (run them in a process of
their own or on an empty file).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RIGS = {"CC_Base (cmu_iclone 001_01)": "cmu_iclone/001/001_01.bvh",
        "CMU 3dsMax-friendly (131_01)": "cmu_bvh/3dsmax_friendly/131_01.bvh"}


def bench_retarget(data: Path | None = None, seconds: float = 60.0, repeats: int = 3) -> dict:
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import bpy

    import addon
    from addon.blender import apply_rig, importer
    from addon.core import pipeline
    from scripts.devkit import synthetic

    if data is None:
        from tests.conftest import data_dir

        data = data_dir()
    addon.register()
    est = pipeline.estimate(synthetic.walking_take(seconds=seconds), importer.load_model(), "rts")
    source = importer.build(bpy.context, est, importer.ImportOptions(mode="rts"), source="").obj
    out: dict = {"frames": int(est.n_frames), "rigs": {}}
    for name, rel in RIGS.items():
        bpy.ops.import_anim.bvh(filepath=str(Path(data) / rel), update_scene_fps=False, update_scene_duration=False)
        rig = bpy.context.active_object
        runs = [apply_rig.apply(bpy.context, source, rig) for _ in range(repeats)]
        out["rigs"][name] = {"bones": len(runs[0].mapping.bones), "seconds": min(r.seconds for r in runs)}
    out["seconds_max"] = max(r["seconds"] for r in out["rigs"].values())
    return out


def _pcts(seconds: list[float]) -> dict:
    import numpy as np

    ms = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99))}


def bench_live_apply(n_frames: int = 2000, warmup: int = 50) -> dict:
    """Per-frame live write onto a generated Rigify rig vs the plain 23-bone live armature (see the module docstring)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import time

    import bpy  # first: it puts Blender's own modules (addon_utils) on the path
    import addon_utils
    import numpy as np

    import addon
    from addon.blender import apply_rig, armature, live_ui
    from addon.core import body
    from scripts.devkit import synthetic

    addon.register()
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = bpy.data.objects["rig"]
    plain = armature.create("SparsePose_Live", body.default_offsets(), armature.ROLE_ESTIMATE, bpy.context.collection)
    take = synthetic.walking_take(seconds=(n_frames + warmup) / 60.0 + 0.5, fps=60.0)
    quats, root = take.segment_quats, take.root_pos_m
    contacts = np.zeros(2)
    t0 = time.perf_counter()
    live = apply_rig.LiveRig(rig, body.default_offsets())
    plan_s = time.perf_counter() - t0
    t_plain, t_rig, evals = [], [], []
    layer = bpy.context.view_layer
    try:
        for k in range(n_frames + warmup):
            t0 = time.perf_counter()
            live_ui.apply_pose(plain, quats[k], root[k], contacts)
            t1 = time.perf_counter()
            live.write(quats[k], root[k])
            t2 = time.perf_counter()
            layer.update()  # both written objects evaluated (what the next redraw does)
            t3 = time.perf_counter()
            if k >= warmup:
                t_plain.append(t1 - t0)
                t_rig.append(t2 - t1)
                evals.append(t3 - t2)
    finally:
        live.stop()
    return {"frames": n_frames, "bones": len(live.plan.bones), "rig_bones": len(rig.pose.bones), "plan_s": plan_s,
            "plain_ms": _pcts(t_plain), "rig_ms": _pcts(t_rig), "tick_ms": _pcts([a + b for a, b in zip(t_plain, t_rig)]),
            "eval_ms": _pcts(evals)}


SOAKS = (("xbus", 5, 240.0), ("line", 1, 60.0))  # five MTis at their usual rate; one ESP32 + BNO08x port


def bench_live_soak_rig(seconds: float = 20.0, soaks=SOAKS) -> dict:
    """The live session's estimator step p99 while Blender's live timer drives a generated Rigify rig.

    It starts from an empty file (the depsgraph evaluation a redraw does grows with the scene: ~0.07 ms
    for the live armature alone, ~1.3 ms once a Rigify rig is in the file). For each
    ``(protocol, ports, rate_hz)`` in ``soaks``, the simulator streams a walk into a real
    :class:`~addon.live.session.LiveSession` three times; on the main thread, every 1/60 s: ``drain`` only
    (no armature), the live timer :func:`addon.blender.live_ui.tick` writing the live armature, and the same
    tick also driving the Rigify rig, each followed by the depsgraph evaluation a redraw does. The step runs on
    the session's pipeline thread and the tick on the main thread; they share the GIL, so this measures how
    much driving a rig costs the step → ``{soak: {variant: live_soak result}}``.
    """
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import bpy
    import addon_utils

    import addon
    from addon.blender import apply_rig, armature, live_ui
    from addon.core import body
    from scripts.bench import live_bench

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    if not hasattr(bpy.types.Scene, "sparsepose_live"):
        addon.register()
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = bpy.data.objects["rig"]
    plain = armature.create("SparsePose_Live", body.default_offsets(), armature.ROLE_ESTIMATE, bpy.context.collection)
    layer = bpy.context.view_layer
    saved = dict(live_ui._state)

    def drain(session):
        return session.drain()

    def timer(session):
        live_ui._state["session"] = session
        live_ui.tick()
        layer.update()  # the evaluation the next redraw does, also on the main thread
        return True

    out: dict = {}
    try:
        for protocol, ports, rate in soaks:
            key = f"{protocol} {ports} port{'s' if ports > 1 else ''} × {rate:g} Hz"
            out[key] = {"drain": live_bench.live_soak(ports, rate, seconds, protocol, tick=drain)}
            live_ui._state.update(target=plain.name, rig=None)
            out[key]["armature"] = live_bench.live_soak(ports, rate, seconds, protocol, tick=timer)
            live_ui._state["rig"] = apply_rig.LiveRig(rig, body.default_offsets())
            try:
                out[key]["armature_and_rig"] = live_bench.live_soak(ports, rate, seconds, protocol, tick=timer)
            finally:
                live_ui._state["rig"].stop()
                live_ui._state["rig"] = None
    finally:
        live_ui._state.clear()
        live_ui._state.update(saved)
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--live-frames", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--soak-seconds", type=float, default=0.0,
                    help="also the live session's step p99 while the timer drives a Rigify rig (bench_live_soak_rig)")
    a = ap.parse_args()
    if a.soak_seconds > 0:
        print(json.dumps(bench_live_soak_rig(a.soak_seconds), indent=1))
        sys.stdout.flush()
        import os

        os._exit(0)
    res = bench_retarget(seconds=a.seconds)
    res["live_apply"] = lv = bench_live_apply(a.live_frames)
    print(json.dumps(res, indent=1) if a.json else
          "\n".join(f"{k}: {v['bones']} bones, {res['frames']} frames in {v['seconds'] * 1000:.0f} ms"
                    for k, v in res["rigs"].items())
          + f"\nlive write per frame, p50 / p99: Rigify ({lv['bones']} of {lv['rig_bones']} bones) "
            f"{lv['rig_ms']['p50']:.3f} / {lv['rig_ms']['p99']:.3f} ms, plain 23-bone {lv['plain_ms']['p50']:.3f} / "
            f"{lv['plain_ms']['p99']:.3f} ms, both {lv['tick_ms']['p50']:.3f} / {lv['tick_ms']['p99']:.3f} ms; "
            f"plan {lv['plan_s'] * 1000:.0f} ms once; depsgraph evaluation of both after the write (at redraw) "
            f"{lv['eval_ms']['p50']:.2f} ms (p50)")
    import os

    sys.stdout.flush()
    os._exit(0)
