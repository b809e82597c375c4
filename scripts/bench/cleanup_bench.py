#!/usr/bin/env python3
"""Action cleanup: SparsePose's filter and smoother on any rig's curves vs Blender's own Graph Editor smoothing.

    .venv/bin/python scripts/bench/cleanup_bench.py --json /tmp/cleanup.json --markdown docs/results.md

Real takes from ``../shared/data`` are imported with Blender's own BVH importer (plain armature;
``rotate_mode='QUATERNION'`` and the file's own Euler orders, ``'NATIVE'``). Noise of a known kind is
added to every bone's rotation: white noise of 2° per axis (``q ⊗ Exp(n)``, ``n ~ N(0, (2°)² I)``) and
spikes (1 % of each bone's frames turned by 20° about a random axis); the quaternion curves keep the
importer's own signs. On the same curves then run: SparsePose's causal filter (``kalman``) and smoother
(``rts``) at the strengths tuned on a separate take (``TUNE``), and Blender's *Smooth (Gaussian)* and
*Butterworth Smooth* operators (run headless in a Graph Editor context), each at the setting whose
jitter equals the smoother's (bisection). Scored against the clean take: mean angle error per bone,
jitter (mean angular jerk), lag, max |‖q‖ − 1| of the written quaternion curves, Euler flips.
Speed: a 60-bone rig with 10 minutes at 60 fps of quaternion keys (8.64 M keys), smoothed and written back.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
TUNE = "cmu_bvh/3dsmax_friendly/131_03.bvh"
TAKES = ("cmu_bvh/3dsmax_friendly/131_01.bvh", "cmu_bvh/3dsmax_friendly/131_02.bvh",
         "cmu_iclone/006/006_01.bvh", "cmu_iclone/006/006_02.bvh")
NOISE_DEG, SPIKE_FRAC, SPIKE_DEG = 2.0, 0.01, 20.0
STRENGTHS = tuple(np.round(np.arange(0.0, 0.951, 0.05), 2))
TARGETS = {"error_reduction": 0.30, "unit_tol": 1e-6, "kalman_lag": 1.0, "rts_lag": 0.0, "speed_s": 2.0}


def data_root() -> Path:
    env = os.environ.get("SPARSEPOSE_DATA")
    return Path(env) if env else ROOT.parent / "shared" / "data"


# --------------------------------------------------------------------------- Blender side


def _bpy():
    import bpy

    return bpy


def clear() -> None:
    bpy = _bpy()
    for coll in (bpy.data.objects, bpy.data.armatures, bpy.data.actions):
        for item in list(coll):
            coll.remove(item)


def import_bvh(path: Path, rotate_mode: str):
    bpy = _bpy()
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # the importer prints a line per zero-length bone
        bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode=rotate_mode, update_scene_fps=True,
                                update_scene_duration=True)
    obj = bpy.context.view_layer.objects.active
    lo, hi = obj.animation_data.action.frame_range
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = int(lo), int(hi)
    return obj


def rotation_curves(obj) -> tuple[list[str], list[str], list[list]]:
    """Bone names, kinds ('QUATERNION' or an Euler order) and their rotation F-curves, in bone order."""
    from addon.blender import action_cleanup as ac
    from addon.blender import compat

    ch = compat.channels(obj)
    by = {(fc.data_path, fc.array_index): fc for fc in ch.fcurves}
    names, kinds, curves = [], [], []
    for pb in obj.pose.bones:
        quat = pb.rotation_mode == "QUATERNION"
        prop, n = ("rotation_quaternion", 4) if quat else ("rotation_euler", 3)
        fcs = [by.get((ac._path(pb.name, prop), i)) for i in range(n)]
        if all(fc is not None for fc in fcs):
            names.append(pb.name)
            kinds.append("QUATERNION" if quat else pb.rotation_mode)
            curves.append(fcs)
    return names, kinds, curves


def read_values(obj) -> tuple[list[str], np.ndarray]:
    """``(kinds, values [F, B, 4 or 3])`` of the rotation curves (keys on every frame, as the importer writes)."""
    from addon.blender.action_cleanup import read_keys

    _, kinds, curves = rotation_curves(obj)
    vals = np.stack([np.stack([read_keys(fc)[:, 1] for fc in fcs], axis=-1) for fcs in curves], axis=1)
    return kinds, vals


def write_values(obj, vals: np.ndarray) -> None:
    _, _, curves = rotation_curves(obj)
    for b, fcs in enumerate(curves):
        for k, fc in enumerate(fcs):
            kp = fc.keyframe_points
            co = np.empty(2 * len(kp), dtype=np.float32)
            kp.foreach_get("co", co)
            co[1::2] = vals[:, b, k]
            kp.foreach_set("co", co)
            fc.update()


def to_quats(kinds: list[str], vals: np.ndarray) -> np.ndarray:
    from addon.core import action_smoothing as acs

    if kinds[0] == "QUATERNION":
        return vals
    return np.stack([acs.euler_to_quat(vals[:, b], kinds[b]) for b in range(vals.shape[1])], axis=1)


def graph_smooth(obj, op: str, **kw) -> None:
    """Run Blender's Graph Editor operator ``graph.<op>`` on every curve of ``obj``, headless (context override)."""
    bpy = _bpy()
    win = bpy.context.window_manager.windows[0]
    area = win.screen.areas[0]
    old = area.type
    area.type = "GRAPH_EDITOR"
    try:
        space = area.spaces.active
        space.dopesheet.show_only_selected = False
        region = next(r for r in area.regions if r.type == "WINDOW")
        for o in bpy.context.view_layer.objects:
            o.select_set(o == obj)
        with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region, space_data=space,
                                       active_object=obj, object=obj, selected_objects=[obj],
                                       selected_editable_objects=[obj]):
            bpy.ops.graph.select_all(action="SELECT")
            getattr(bpy.ops.graph, op)(**kw)
    finally:
        area.type = old


def fresh_copy(obj, noisy):
    from addon.blender import action_cleanup as ac

    act = noisy.copy()
    ac._assign(obj, act, ac._slot_identifier(obj))
    return act


# --------------------------------------------------------------------------- measures


def add_noise(q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """White rotation noise (NOISE_DEG per axis) and spikes (SPIKE_FRAC of each bone's frames, SPIKE_DEG)."""
    from addon.core import rotations as rot

    F, B = q.shape[:2]
    n = rng.normal(scale=math.radians(NOISE_DEG), size=(F, B, 3))
    spikes = rng.random((F, B)) < SPIKE_FRAC
    axis = rng.normal(size=(F, B, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    n[spikes] = axis[spikes] * math.radians(SPIKE_DEG)
    return rot.multiply(q, rot.exp(n))


def score(q: np.ndarray, clean: np.ndarray, fps: float, raw: np.ndarray | None = None,
          euler: np.ndarray | None = None) -> dict:
    from addon.core import action_smoothing as acs

    err = acs.angle_error_deg(q, clean)
    out = {"angle_error_deg": float(err.mean()), "angle_error_worst_bone_deg": float(err.max()),
           "jitter_deg_s3": float(np.degrees(acs.rotation_jitter(q, fps)).mean()),
           "lag_frames": acs.rotation_lag(q, clean)}
    if raw is not None and raw.shape[-1] == 4:
        out["max_norm_dev"] = float(np.max(np.abs(np.linalg.norm(raw, axis=-1) - 1.0)))
    if euler is not None:
        out["euler_flips"] = acs.euler_flips(euler)
    return out


def tune(clean: np.ndarray, fps: float, rng) -> dict:
    """The strengths with the lowest mean angle error on the tuning take (kalman: lag ≤ 1 frame too)."""
    from addon.core import action_smoothing as acs

    noisy = add_noise(clean, rng)
    out = {}
    for mode in ("kalman", "rts"):
        rows = []
        for s in STRENGTHS:  # the slider over the per-bone strengths, as the operator runs by default
            q = acs.smooth_rotations(noisy, mode, acs.bone_strengths(noisy, mode, float(s), fps), fps)
            rows.append((float(acs.angle_error_deg(q, clean).mean()), acs.rotation_lag(q, clean), float(s)))
        ok = [r for r in rows if mode != "kalman" or r[1] <= TARGETS["kalman_lag"]] or rows
        out[mode] = min(ok)[2]
    return out


def run_ours(obj, noisy_action, mode: str, strength: float) -> None:
    from addon.blender import action_cleanup as ac

    fresh_copy(obj, noisy_action)
    out = ac.smooth_object(obj, mode=mode, strength=strength, only_selected=False, in_place=True, despike=True)
    if not out.ok:
        raise RuntimeError(out.summary())


def _match(run, lo: float, hi: float, target: float, log: bool, iters: int = 14) -> tuple[float, dict]:
    """Bisection of a setting in [lo, hi] (jitter decreasing in it when ``log`` is False, else increasing)
    to the jitter ``target``; returns the best setting and its scores."""
    best = None
    a, b = lo, hi
    for _ in range(iters):
        x = math.sqrt(a * b) if log else 0.5 * (a + b)
        sc = run(x)
        if best is None or abs(sc["jitter_deg_s3"] - target) < abs(best[1]["jitter_deg_s3"] - target):
            best = (x, sc)
        too_smooth = sc["jitter_deg_s3"] < target
        if log:  # cutoff: higher = less smooth
            a, b = (x, b) if too_smooth else (a, x)
        else:  # sigma: higher = smoother
            a, b = (a, x) if too_smooth else (x, b)
    return best


def bench_take(path: Path, rotate_mode: str, strengths: dict, seed: int) -> dict:
    bpy = _bpy()
    from addon.core import rotations as rot

    clear()
    obj = import_bvh(path, rotate_mode)
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    kinds, clean_vals = read_values(obj)
    clean = to_quats(kinds, clean_vals)
    rng = np.random.default_rng(seed)
    noisy_q = add_noise(clean, rng)
    if kinds[0] == "QUATERNION":
        noisy_q = np.where(np.sum(noisy_q * clean, axis=-1, keepdims=True) < 0, -noisy_q, noisy_q)  # the importer's signs
        noisy_vals = noisy_q
    else:
        from addon.core import action_smoothing as acs

        noisy_vals = np.stack([acs.quat_to_euler(noisy_q[:, b], kinds[b], near=clean_vals[:, b])
                               for b in range(clean.shape[1])], axis=1)
    write_values(obj, noisy_vals)
    noisy_action = obj.animation_data.action
    noisy_action.use_fake_user = True
    euler = kinds[0] != "QUATERNION"

    def result() -> dict:
        _, vals = read_values(obj)
        q = to_quats(kinds, vals)
        sc = score(q, clean, fps, raw=None if euler else vals, euler=vals if euler else None)
        act = obj.animation_data.action
        ac_assign_back(obj, noisy_action)
        bpy.data.actions.remove(act)
        return sc

    out = {"take": str(path.relative_to(data_root())), "rotate_mode": rotate_mode, "frames": int(clean.shape[0]),
           "bones": int(clean.shape[1]), "fps": fps, "kinds": sorted(set(kinds)),
           "noisy": score(noisy_q, clean, fps, euler=noisy_vals if euler else None),
           "clean_euler_flips": __import__("addon.core.action_smoothing", fromlist=["x"]).euler_flips(clean_vals) if euler else None}
    for mode in ("kalman", "rts"):
        t0 = time.perf_counter()
        run_ours(obj, noisy_action, mode, strengths[mode])
        secs = time.perf_counter() - t0
        out[mode] = {**result(), "strength": strengths[mode], "seconds": secs}
    target = out["rts"]["jitter_deg_s3"]

    def gauss(sigma):
        fresh_copy(obj, noisy_action)
        graph_smooth(obj, "gaussian_smooth", sigma=float(sigma), filter_width=32)
        return result()

    def butter(cutoff):
        fresh_copy(obj, noisy_action)
        graph_smooth(obj, "butterworth_smooth", cutoff_frequency=float(cutoff), filter_order=4)
        return result()

    x, sc = _match(gauss, 0.001, 1.0, target, log=False)
    out["gaussian"] = {**sc, "sigma": x, "filter_width": 32}
    x, sc = _match(butter, 0.05, min(fps / 2.0, 100.0), target, log=True)
    out["butterworth"] = {**sc, "cutoff_hz": x, "filter_order": 4}
    del rot
    clear()
    return out


def ac_assign_back(obj, action) -> None:
    from addon.blender import action_cleanup as ac

    ac._assign(obj, action, ac._slot_identifier(obj))


def bench_speed(minutes: float = 10.0, bones: int = 60, fps: int = 60, repeats: int = 3) -> dict:
    """A ``bones``-bone rig with ``minutes`` of quaternion keys on every frame: smoothed (rts, default
    strength, spikes bridged) and written back, in place and into the preview copy; best of ``repeats``."""
    bpy = _bpy()
    from addon.blender import action_cleanup as ac
    from addon.blender import compat
    from addon.core import rotations as rot

    clear()
    F = int(minutes * 60 * fps)
    arm = bpy.data.armatures.new("SpeedRig")
    obj = bpy.data.objects.new("SpeedRig", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for i in range(bones):
        eb = arm.edit_bones.new(f"b{i}")
        eb.head, eb.tail = (0.1 * i, 0, 0), (0.1 * i, 0, 0.1)
    bpy.ops.object.mode_set(mode="OBJECT")
    rng = np.random.default_rng(0)
    t = np.arange(F) / fps
    axis = rng.normal(size=(bones, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    q = rot.multiply(rot.exp(axis * (0.8 * np.sin(2 * np.pi * 0.9 * t[:, None] + rng.uniform(0, 6, bones)))[..., None]),
                     rot.exp(rng.normal(scale=math.radians(NOISE_DEG), size=(F, bones, 3))))
    ch = compat.assign(obj, bpy.data.actions.new("SpeedTake"))
    co = np.empty((F, 2), np.float32)
    co[:, 0] = np.arange(1, F + 1)
    interp = np.full(F, compat.INTERPOLATION_LINEAR, np.int32)
    for b in range(bones):
        for k in range(4):
            fc = ch.new(f'pose.bones["b{b}"].rotation_quaternion', k, f"b{b}")
            fc.keyframe_points.add(F)
            co[:, 1] = q[:, b, k]
            fc.keyframe_points.foreach_set("co", co.ravel())
            fc.keyframe_points.foreach_set("interpolation", interp)
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end, sc.render.fps, sc.render.fps_base = 1, F, fps, 1.0
    out = {"frames": F, "bones": bones, "fps": fps, "keys": F * bones * 4}
    for label, in_place in (("in_place", True), ("preview_copy", False)):
        best = None
        for _ in range(repeats):
            c0 = time.process_time()
            res = ac.smooth_object(obj, mode="rts", only_selected=False, in_place=in_place)
            cpu = time.process_time() - c0
            if not res.ok:
                raise RuntimeError(res.summary())
            if best is None or res.seconds < best["seconds"]:
                best = {"seconds": res.seconds, "cpu_seconds": cpu, **{k: round(v, 3) for k, v in res.timings.items()}}
            if not in_place:
                ac.discard(obj)
        out[label] = best
    clear()
    return out


def bench_cleanup(quick: bool = False, seed: int = 0) -> dict:
    """Everything: the tuned strengths, per-take quality for both import modes, speed."""
    bpy = _bpy()
    root = data_root()
    clear()
    obj = import_bvh(root / TUNE, "QUATERNION")
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    kinds, vals = read_values(obj)
    strengths = tune(to_quats(kinds, vals), fps, np.random.default_rng(seed + 100))
    takes = TAKES[:2] if quick else TAKES
    out = {"tuned_on": TUNE, "strengths": strengths, "noise": {"white_deg_per_axis": NOISE_DEG,
           "spike_fraction": SPIKE_FRAC, "spike_deg": SPIKE_DEG}, "blender": bpy.app.version_string, "takes": []}
    for i, rel in enumerate(takes):
        for mode in ("QUATERNION", "NATIVE"):
            out["takes"].append(bench_take(root / rel, mode, strengths, seed + i))
    out["speed"] = bench_speed(repeats=2 if quick else 3)
    out["summary"] = summarise(out)
    return out


METHODS = ("noisy", "kalman", "rts", "gaussian", "butterworth")


def summarise(out: dict) -> dict:
    """Frame-weighted means over the takes, per import mode and method."""
    s: dict = {}
    for mode in ("QUATERNION", "NATIVE"):
        rows = [t for t in out["takes"] if t["rotate_mode"] == mode]
        if not rows:
            continue
        w = np.array([t["frames"] * t["bones"] for t in rows], float)
        d = {}
        for m in METHODS:
            keys = [k for k in rows[0][m] if isinstance(rows[0][m][k], (int, float)) and k not in ("seconds",)]
            d[m] = {}
            for k in keys:
                v = np.array([t[m][k] for t in rows], float)
                d[m][k] = float(v.max()) if k in ("max_norm_dev", "angle_error_worst_bone_deg", "euler_flips") \
                    else float(np.sum(v * w) / w.sum())
        d["clean_euler_flips"] = sum(int(t.get("clean_euler_flips") or 0) for t in rows)
        better = min(d["gaussian"]["angle_error_deg"], d["butterworth"]["angle_error_deg"])
        d["rts_error_reduction"] = 1.0 - d["rts"]["angle_error_deg"] / better
        s[mode] = d
    return s


# --------------------------------------------------------------------------- report


def _met(ok: bool, detail: str) -> str:
    return ("yes" if ok else "**no**") + f" ({detail})"


def markdown(out: dict) -> str:
    lines = []
    st = out["strengths"]
    labels = {"noisy": "noisy input", "kalman": f"SparsePose kalman (causal), strength {st['kalman']:g}",
              "rts": f"SparsePose rts (smoother), strength {st['rts']:g}",
              "gaussian": "Blender Smooth (Gaussian), jitter-matched", "butterworth": "Blender Butterworth, jitter-matched"}
    for mode, d in out["summary"].items():
        title = {"QUATERNION": "quaternion curves (importer `rotate_mode='QUATERNION'`)",
                 "NATIVE": "Euler curves in the file's own orders (importer `rotate_mode='NATIVE'`)"}[mode]
        lines += [f"**{title}**", "",
                  "| method | mean angle error per bone (°) | worst bone (°) | jitter (°/s³) | lag (frames) | "
                  + ("max \\|‖q‖ − 1\\| |" if mode == "QUATERNION" else "Euler flips (clean take: "
                     f"{d['clean_euler_flips']}) |"),
                  "|---|---|---|---|---|---|"]
        for m in METHODS:
            r = d[m]
            last = f"{r.get('max_norm_dev', float('nan')):.2g}" if mode == "QUATERNION" else f"{int(r.get('euler_flips', 0))}"
            if m == "noisy" and mode == "QUATERNION":
                last = "(normalised input)"
            lines.append(f"| {labels[m]} | {r['angle_error_deg']:.2f} | {r['angle_error_worst_bone_deg']:.1f} | "
                         f"{r['jitter_deg_s3']:,.0f} | {r['lag_frames']:+.2f} | {last} |")
        lines.append("")
    settings = "; ".join(f"{t['take']} {t['rotate_mode']}: Gaussian σ={t['gaussian']['sigma']:.3f} (width 32), "
                         f"Butterworth {t['butterworth']['cutoff_hz']:.2f} Hz" for t in out["takes"])
    lines += [f"Blender's settings found per take: {settings}.", ""]
    q = out["summary"].get("QUATERNION", {})
    e = out["summary"].get("NATIVE", {})
    sp = out["speed"]
    tg = TARGETS
    rows = [
        ("≥ 30 % lower mean angle error than the better Blender smoother at equal jitter (quaternion curves)",
         _met(q.get("rts_error_reduction", 0) >= tg["error_reduction"], f"{100 * q.get('rts_error_reduction', 0):.0f} % lower")),
        ("… the same on Euler curves", _met(e.get("rts_error_reduction", 0) >= tg["error_reduction"],
                                            f"{100 * e.get('rts_error_reduction', 0):.0f} % lower")),
        ("unit quaternions to 1e-6 (written curves, float32)",
         _met(max(q["kalman"]["max_norm_dev"], q["rts"]["max_norm_dev"]) <= tg["unit_tol"],
              f"max {max(q['kalman']['max_norm_dev'], q['rts']['max_norm_dev']):.1e}")),
        ("no Euler flip introduced", _met(max(e["kalman"]["euler_flips"], e["rts"]["euler_flips"]) <= e["clean_euler_flips"],
                                          f"kalman {int(e['kalman']['euler_flips'])}, rts {int(e['rts']['euler_flips'])} jumps > 90° in the "
                                          f"output; {e['clean_euler_flips']} in the clean takes")),
        ("lag ≤ 1 frame (causal filter)", _met(abs(q["kalman"]["lag_frames"]) <= tg["kalman_lag"],
                                               f"{q['kalman']['lag_frames']:+.2f}")),
        ("lag 0 (smoother)", _met(abs(q["rts"]["lag_frames"]) < 0.5, f"{q['rts']['lag_frames']:+.2f}")),
        (f"speed: {sp['frames'] // (60 * sp['fps'])} min × {sp['bones']} bones ({sp['keys'] / 1e6:.2f} M keys) smoothed "
         "and written back ≤ 2 s",
         _met(sp["in_place"]["seconds"] <= tg["speed_s"],
              f"in place {sp['in_place']['seconds']:.2f} s (read {sp['in_place'].get('read', 0):.2f}, smooth "
              f"{sp['in_place'].get('smooth', 0):.2f}, write {sp['in_place'].get('write', 0):.2f}); into the preview copy "
              f"{sp['preview_copy']['seconds']:.2f} s (Blender's action copy is most of the difference)")),
    ]
    lines += ["| target | met? |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines)


def markdown_section(out: dict) -> str:
    takes = ", ".join(f"`{t}`" for t in dict.fromkeys(t["take"] for t in out["takes"]))
    n = out["noise"]
    return (f"`scripts/bench/cleanup_bench.py` ({out.get('date', '')}, bpy {out['blender']}): {takes}, imported with "
            f"Blender's BVH importer; noise: {n['white_deg_per_axis']:g}° white per axis + spikes on "
            f"{100 * n['spike_fraction']:g} % of frames of {n['spike_deg']:g}°. Strengths tuned on `{out['tuned_on']}`; "
            "Blender's own operators run headless (Graph Editor context override) at the setting matching the "
            "smoother's jitter. Frame-weighted means over the takes (worst bone, |‖q‖−1| and flips: maxima).\n\n"
            + markdown(out))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", type=Path, help="write the results here")
    p.add_argument("--markdown", type=Path, metavar="FILE", help="rewrite the 'cleanup' section of FILE")
    p.add_argument("--from-json", type=Path, metavar="JSON", help="render an earlier --json run")
    p.add_argument("--quick", action="store_true", help="two takes, two speed repeats")
    args = p.parse_args(argv)
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    if args.from_json:
        out = json.loads(args.from_json.read_text())
    else:
        out = bench_cleanup(quick=args.quick)
        out["date"] = time.strftime("%Y-%m-%d")
        if args.json:
            args.json.write_text(json.dumps(out, indent=1))
    print(markdown(out))
    if args.markdown:
        from scripts.results_doc import write_section

        write_section(args.markdown, "cleanup", markdown_section(out))
    sys.stdout.flush()
    os._exit(0) if "bpy" in sys.modules else None
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
