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
foot not planted: contact below 0.5). ``--pin``: the same for :func:`addon.core.grounding.pin_legs` (the legs
re-aimed so planted feet hold), with the knee error beside the skate, over a small grid of its constants.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import body, grounding, metrics  # noqa: E402
from scripts.devkit.evaluation import held_out_estimates  # noqa: E402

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
    """Per held-out take and sensor set: the smoothed pose (not pinned) and what scoring needs."""
    out = []
    for g, t, noisy, e in held_out_estimates(folds, "rts", "in_place", seed, keep=lambda t: t.root_pos_m is not None):
        ref_root = e.source_root_m
        planted = metrics.planted_frames(e.reference_quats, e.reference_offsets_m, ref_root, e.fps,
                                         e.reference_positions_m)
        out.append({"group": g, "take": t.name, "noisy": noisy, "quats": e.quats, "offsets": e.offsets_m,
                    "fps": e.fps, "valid": e.network.valid, "ref": e.reference_quats,
                    "ref_off": e.reference_offsets_m, "ref_root": ref_root, "ref_pos": e.reference_positions_m,
                    "planted": planted,
                    "ref_skate": metrics.foot_skate(e.reference_quats, e.reference_offsets_m, ref_root, planted, e.fps)})
    log(f"{len(out)} estimates")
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


#: :func:`pin_legs`'s constants tried with ``--pin`` (PIN_FROM, PIN_FULL, PIN_RELEASE_S, PIN_LEAK_S).
PIN_GRID = [(0.3, 0.7, 0.15, 2.0), (0.1, 0.5, 0.3, 2.0), (0.05, 0.35, 0.3, 1e9), (0.05, 0.35, 0.3, 1.0),
            (0.05, 0.35, 0.3, 0.5)]
_PIN_NAMES = ("PIN_FROM", "PIN_FULL", "PIN_RELEASE_S", "PIN_LEAK_S")
_KNEES = [body.INDEX["LeftLowerLeg"], body.INDEX["RightLowerLeg"]]


def pin_scores(rows: list[dict], pin: bool = True) -> dict:
    """Pooled skate (m/s) and knee error (m, the pose at the reference's root) with or without the leg pin."""
    speed_sum = count = knee_sum = knee_n = jit = 0.0
    for r in rows:
        gr = grounding.solve(r["quats"], r["offsets"], r["fps"], valid=r["valid"], start_xy=r["ref_root"][0])
        q, root = grounding.pin_legs(r["quats"], r["offsets"], gr.root_m, gr.contacts, r["fps"]) if pin else (
            r["quats"], gr.root_m)
        ankles, _ = metrics._ankles_and_soles(q, r["ref_off"], root)
        sp = np.zeros(r["planted"].shape)
        sp[1:] = np.linalg.norm(np.diff(ankles[..., :2], axis=0), axis=-1) * r["fps"]
        speed_sum += float(sp[r["planted"]].sum())
        count += int(r["planted"].sum())
        pe = metrics.positions(q, r["ref_off"], r["ref_root"])
        ke = np.linalg.norm(pe[:, _KNEES] - r["ref_pos"][:, _KNEES], axis=-1)
        knee_sum += float(ke.sum())
        knee_n += ke.size
        jit += metrics.jitter_knee_pelvis(q, r["ref_off"], r["ref_root"], r["fps"]) / len(rows)
    return {"skate_m_s": speed_sum / count, "knee_error_m": knee_sum / knee_n, "jitter_knee_pelvis": jit}


def pin_sweep(rows: list[dict], log=print) -> list[dict]:
    out = [{"setting": "no pin", **pin_scores(rows, pin=False)}]
    shipped = tuple(getattr(grounding, k) for k in _PIN_NAMES)
    for setting in [shipped] + [g for g in PIN_GRID if g != shipped]:
        for k, v in zip(_PIN_NAMES, setting):
            setattr(grounding, k, v)
        a, b, tau, leak = setting
        try:
            out.append({"setting": f"pin {a}-{b}, release {tau} s, leak {leak:g} s"
                        + (" (shipped)" if setting == shipped else ""), **pin_scores(rows)})
        finally:
            for k, v in zip(_PIN_NAMES, shipped):
                setattr(grounding, k, v)
    for r in out:
        log(f"{r['setting']}: skate {r['skate_m_s']:.4f} m/s, knee error {r['knee_error_m']:.4f} m, "
            f"pelvis-frame knee jitter {r['jitter_knee_pelvis']:.0f} m/s³")
    return out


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
    ap.add_argument("--pin", action="store_true", help="the leg pin's constants instead of the root solve's")
    a = ap.parse_args(argv)
    rows = estimates(a.folds)
    if a.pin:
        res = pin_sweep(rows)
        if a.json:
            a.json.write_text(json.dumps(res, indent=1))
        return 0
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
