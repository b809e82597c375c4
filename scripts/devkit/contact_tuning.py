"""Research helper (issue 12, dev-only): the contact solve's constants against foot skate and root drift on
subjects the network never saw — each cross-validation fold model on its own held-out group, no test subject.

    .venv/bin/python scripts/train.py --cv --cv-only --cv-dir /tmp/cv        # the fold models
    .venv/bin/python -m scripts.devkit.contact_tuning --folds /tmp/cv [--json out.json]

Each held-out take is estimated once (RTS at the fold model's strength, clean and noisy virtual sensors); then
for each setting of :mod:`addon.core.grounding`'s constants (one changed at a time from the shipped values)
the root is solved again on the same poses and scored with the project's ground metrics: foot skate pooled
over the reference's planted frames (as a ratio to the reference's own skate on the same frames) and the
median root drift per metre of the takes that walk at least ``metrics.MIN_PATH_M``. It also splits the shipped
solve's skate by what the estimate itself believes on those frames (both feet planted, this foot alone, this
foot not planted: contact below 0.5).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import grounding, metrics, pipeline, sensors  # noqa: E402
from addon.core.network import Model  # noqa: E402
from scripts.devkit.evaluation import with_sensors  # noqa: E402
from scripts.training import cv, dataset  # noqa: E402

#: One constant at a time, around the shipped value.
SWEEP = {
    "CONTACT_HEIGHT_M": [0.02, 0.03, 0.04, 0.05],
    "CONTACT_WIDTH_M": [0.005, 0.01, 0.02],
    "PLANTED_SPEED_M_S": [0.3, 0.4, 0.5, 0.7],
    "PLANTED_SPEED_WIDTH_M_S": [0.05, 0.1, 0.15, 0.3],
    "SPEED_SMOOTHING_S": [0.05, 0.1, 0.2],
    "RECENT_S": [0.25, 0.5, 1.0],
    "ROLL_WIDTH_M": [0.005, 0.01, 0.02],
}


def estimates(folds: Path, seed: int = 0, log=print) -> list[dict]:
    """Per held-out take and sensor set: the smoothed pose and what scoring needs."""
    out = []
    for g in cv.GROUPS:
        model = Model.load(folds / f"fold_{g}.onnx")
        takes = dataset.load_takes(dataset.split_files("validation", None, cv.fold_split(g)), log=lambda *a: None)
        for k, noise in enumerate((None, sensors.NoiseModel())):
            for i, t in enumerate(takes):
                if t.root_pos_m is None:
                    continue
                e = pipeline.estimate(with_sensors(t, noise, seed + 17 * i + k), model, "rts", root="contacts")
                ref_root = e.source_root_m
                planted = metrics.planted_frames(e.reference_quats, e.reference_offsets_m, ref_root, e.fps,
                                                 e.reference_positions_m)
                out.append({"group": g, "take": t.name, "noisy": bool(k), "quats": e.quats, "offsets": e.offsets_m,
                            "fps": e.fps, "valid": e.network.valid, "ref": e.reference_quats,
                            "ref_off": e.reference_offsets_m, "ref_root": ref_root, "ref_pos": e.reference_positions_m,
                            "planted": planted,
                            "ref_skate": metrics.foot_skate(e.reference_quats, e.reference_offsets_m, ref_root,
                                                            planted, e.fps)})
        log(f"[{g}] {sum(r['group'] == g for r in out)} estimates")
    return out


def score(rows: list[dict]) -> dict:
    """Pooled skate (m/s) and its ratio to the reference's, median drift (m/m) of the walking takes."""
    speed_sum = ref_sum = count = 0.0
    drifts = []
    for r in rows:
        gr = grounding.solve(r["quats"], r["offsets"], r["fps"], valid=r["valid"], start_xy=r["ref_root"][0])
        ankles, _ = metrics._ankles_and_soles(r["quats"], r["ref_off"], gr.root_m)
        sp = np.zeros(r["planted"].shape)
        sp[1:] = np.linalg.norm(np.diff(ankles[..., :2], axis=0), axis=-1) * r["fps"]
        n = int(r["planted"].sum())
        speed_sum += float(sp[r["planted"]].sum())
        ref_sum += r["ref_skate"] * n if n else 0.0
        count += n
        end, _ = metrics.root_drift(gr.root_m, r["ref_root"], r["quats"][:, 0], r["ref"][:, 0])
        if np.isfinite(end):
            drifts.append(end)
    return {"skate_m_s": speed_sum / count, "skate_ratio": speed_sum / ref_sum,
            "drift_median": float(np.median(drifts)), "drift_mean": float(np.mean(drifts)), "walking_takes": len(drifts)}


def skate_split(rows: list[dict]) -> dict:
    """Share of the pooled skate (shipped constants) by the estimate's own contacts on the reference's planted frames."""
    acc = {"both planted": [0.0, 0], "this foot alone": [0.0, 0], "this foot not planted": [0.0, 0]}
    for r in rows:
        gr = grounding.solve(r["quats"], r["offsets"], r["fps"], valid=r["valid"], start_xy=r["ref_root"][0])
        ankles, _ = metrics._ankles_and_soles(r["quats"], r["ref_off"], gr.root_m)
        sp = np.zeros(r["planted"].shape)
        sp[1:] = np.linalg.norm(np.diff(ankles[..., :2], axis=0), axis=-1) * r["fps"]
        own = gr.contacts > 0.5
        both = own.all(axis=1)
        for f in range(2):
            pl = r["planted"][:, f]
            for key, m in (("both planted", pl & both), ("this foot alone", pl & own[:, f] & ~both),
                           ("this foot not planted", pl & ~own[:, f])):
                acc[key][0] += float(sp[m, f].sum())
                acc[key][1] += int(m.sum())
    frames = sum(n for _, n in acc.values())
    total = sum(v for v, _ in acc.values())
    return {k: {"frames_share": n / frames, "mean_speed_m_s": v / max(n, 1), "skate_share": v / total}
            for k, (v, n) in acc.items()}


def sweep(rows: list[dict], log=print) -> list[dict]:
    results = [{"setting": "shipped", **score(rows)}]
    log(f"shipped: {results[0]}")
    for name, values in SWEEP.items():
        shipped = getattr(grounding, name)
        for v in values:
            if v == shipped:
                continue
            setattr(grounding, name, v)
            try:
                res = {"setting": f"{name}={v}", **score(rows)}
            finally:
                setattr(grounding, name, shipped)
            results.append(res)
            log(f"{res['setting']}: skate {res['skate_m_s']:.4f} m/s ({res['skate_ratio']:.3f}x), "
                f"drift median {res['drift_median']:.3f} mean {res['drift_mean']:.3f}")
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--folds", type=Path, required=True)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    rows = estimates(a.folds)
    split = skate_split(rows)
    for k, v in split.items():
        print(f"{k}: {v['frames_share']:.1%} of the planted frames, ankle {v['mean_speed_m_s']:.3f} m/s, "
              f"{v['skate_share']:.1%} of the skate")
    res = sweep(rows)
    if a.json:
        a.json.write_text(json.dumps({"skate_split": split, "sweep": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
