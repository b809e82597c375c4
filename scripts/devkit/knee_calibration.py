"""Measure the knee-error calibration (addon/core/knee_confidence.py) by leave-one-subject-out
cross-validation on the training subjects, and write it beside the shipped model (dev-only).

    .venv/bin/python scripts/train.py --cv --cv-dir /tmp/cv      # the fold models (and the shipped model)
    .venv/bin/python -m scripts.devkit.knee_calibration --folds /tmp/cv [--basis pose|variance] [--write]

Each fold model (trained without one group of CMU 1, 2, 3, 5, DeepMimic) scores its held-out
group with the realistic sensor-noise model: the raw signal of the chosen basis
(``addon/core/knee_confidence.py``: ``pose``, the default, from each leg's knee flexion and hip angle
z-scored with these frames' own statistics; ``variance``, the variance head through the leg's
kinematics) and the measured knee error per frame and mode. A second noise realisation with
sensor dropouts measures how the error grows inside a gap. Per mode the curve
``scale · √(raw^(2b) + floor²)`` is chosen (b, floor by pooled correlation; scale so that the mean
predicted equals the mean measured), and checked fold by fold with a curve fit on the other folds.
No test subject (CMU 6, 131, the MVN sample) is read. ``--write`` writes ``addon/models/default.knee.json``.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import knee_confidence as kc  # noqa: E402
from addon.core import modes, pipeline, sensors  # noqa: E402
from addon.core.network import DEFAULT_MODEL, Model  # noqa: E402
from scripts.training.cv import GROUPS  # noqa: E402

NOISE = sensors.NoiseModel()
DROPOUT = sensors.NoiseModel(dropout=0.05, dropout_burst_s=1.0)
EXPONENTS = (0.5, 0.75, 1.0, 1.25, 1.5)
FLOORS = (0.0, 0.25, 0.5, 1.0, 2.0)


def collect(folds_dir: Path, seed: int = 0, log=print) -> dict:
    """``{group: {"var_raw": [N,2], "flex"/"hip": [N,2], "valid": [N], "gap_*": [N], mode: [N,2], "drop_*": ...}}``."""
    from scripts.training import dataset

    out = {}
    for g, entries in GROUPS.items():
        if not (folds_dir / f"fold_{g}.onnx").is_file():
            log(f"{g}: no fold model in {folds_dir}, skipped")
            continue
        model = Model.load(folds_dir / f"fold_{g}.onnx")
        takes = dataset.load_takes(dataset.entry_files(entries), log=lambda *a: None)
        rows: dict[str, list] = {}
        for i, t in enumerate(takes):
            for tag, noise in (("", NOISE), ("drop_", DROPOUT)):
                q, valid = sensors.virtual_sensors(t, noise, seed=seed + 7919 * i + (1 if tag else 0))
                base = pipeline.estimate(replace(t, sensor_quats=q, sensor_valid=valid), model, mode="none", strength=0.0)
                rows.setdefault(tag + "var_raw", []).append(kc.raw_knee_sigma(base.network.variance, base.offsets_m))
                for k, a in kc.pose_angles(base.network.rel_quats).items():
                    rows.setdefault(tag + k, []).append(a)
                rows.setdefault(tag + "valid", []).append(base.network.valid)
                rows.setdefault(tag + "gap_causal", []).append(kc.gap_seconds(base.network.valid, base.fps, True))
                rows.setdefault(tag + "gap_offline", []).append(kc.gap_seconds(base.network.valid, base.fps, False))
                rows.setdefault(tag + "take", []).append(np.full(base.n_frames, i))
                for m in modes.available(True):
                    e = base if m.name == "none" else pipeline.resmooth(base, m.name)
                    rows.setdefault(tag + m.name, []).append(e.knee_error)
        out[g] = {k: np.concatenate(v) for k, v in rows.items()}
        log(f"{g}: {len(takes)} takes, {out[g]['var_raw'].shape[0]} frames")
    return out


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.ravel(a), np.ravel(b)
    if a.size < 3 or a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def fit_curve(raw: np.ndarray, meas: np.ndarray) -> kc.ModeCalibration:
    """The (exponent, floor) of the best pooled correlation, then the scale that matches the mean.
    The floor is tried as a fraction (:data:`FLOORS`) of the mean ``raw^b``."""
    best = None
    for b in EXPONENTS:
        unit = float(np.power(raw, b).mean())
        for f in FLOORS:
            cur = kc.ModeCalibration(1.0, b, f * unit)
            r = _corr(cur.apply(raw), meas)
            if best is None or r > best[0] + 1e-4:
                best = (r, cur)
    cur = best[1]
    return replace(cur, scale=float(meas.mean() / cur.apply(raw).mean()))


def fit_gap(pred_edge: np.ndarray, meas: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """``(rate m/s, cap m)``: least squares of ``meas² − edge² ≈ (rate·t)²`` over gap frames; the cap
    the 95th percentile of the measured gap error."""
    y = np.maximum(meas ** 2 - pred_edge ** 2, 0.0)
    x = t ** 2
    rate2 = float((x * y).sum() / max((x * x).sum(), 1e-12))
    return float(np.sqrt(max(rate2, 0.0))), float(np.percentile(meas, 95))


def deciles(pred: np.ndarray, meas: np.ndarray) -> list[float]:
    order = np.argsort(np.ravel(pred), kind="stable")
    return [float(c.mean()) for c in np.array_split(np.ravel(meas)[order], 10)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--folds", type=Path, required=True, help="the fold models of scripts/train.py --cv --cv-dir")
    p.add_argument("--cache", type=Path, default=None, help="reuse/write the collected arrays here (.npz)")
    p.add_argument("--write", action="store_true", help="write the calibration beside the shipped model")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    p.add_argument("--basis", choices=kc.BASES, default="pose", help="the raw signal (knee_confidence.BASES)")
    args = p.parse_args(argv)
    if args.cache and args.cache.exists():
        z = np.load(args.cache)
        data: dict = {}
        for k in z.files:
            g, key = k.split("/", 1)
            data.setdefault(g, {})[key] = z[k]
    else:
        data = collect(args.folds)
        if args.cache:
            np.savez_compressed(args.cache, **{f"{g}/{k}": v for g, d in data.items() for k, v in d.items()})
    groups = list(data)
    ok = {g: data[g]["valid"] for g in groups}

    def pose_stats(of: list[str]) -> dict:  # the pose basis's statistics over these folds' valid frames
        return {k: [float(a.mean()), float(a.std())] for k in kc.POSE_ANGLES
                for a in [np.concatenate([data[g][k][ok[g]] for g in of])]}

    def raw_of(g: str, stats: dict, tag: str = "") -> np.ndarray:
        d = data[g]
        if args.basis == "pose":  # softplus(Σ z), z with ``stats``
            return kc.pose_raw_from_angles({k: d[tag + k] for k in kc.POSE_ANGLES}, stats)
        return d[tag + "var_raw"]

    stats = pose_stats(groups) if args.basis == "pose" else {}
    for g in groups:
        for tag in ("", "drop_"):
            data[g][tag + "raw"] = raw_of(g, stats, tag)
    # the fold-by-fold check: statistics and curve from the other folds only (nothing from the held-out fold)
    held_out_raw = {g: {h: raw_of(h, pose_stats([x for x in groups if x != g]) if stats else {})[ok[h]]
                        for h in groups} for g in groups}
    mode_names = [m.name for m in modes.available(True)]
    cal_modes, cv = {}, {}
    for m in mode_names:
        raw = {g: data[g]["raw"][ok[g]] for g in groups}
        meas = {g: data[g][m][ok[g]] for g in groups}
        cal_modes[m] = fit_curve(np.concatenate(list(raw.values())), np.concatenate(list(meas.values())))
        folds = {}
        for g in groups:  # the curve fit without g, scored on g
            others = [h for h in groups if h != g]
            r = held_out_raw[g]
            c = fit_curve(np.concatenate([r[h] for h in others]), np.concatenate([meas[h] for h in others]))
            pr = c.apply(r[g])
            folds[g] = {"corr": round(_corr(pr, meas[g]), 3), "ratio": round(float(pr.mean() / meas[g].mean()), 3),
                        "top_decile_vs_median": round(deciles(pr, meas[g])[-1] / float(np.median(meas[g])), 2)}
        cv[m] = folds
        print(f"{m:<12} curve {cal_modes[m]}  CV " + "  ".join(
            f"{g}: r {v['corr']:.2f} ratio {v['ratio']:.2f} top/med {v['top_decile_vs_median']:.1f}" for g, v in folds.items()))
    # gaps: the fallback (rts) and causal (kalman) forms on the dropout realisation
    rates, caps = [], []
    for m, causal in (("rts", False), ("kalman", True)):
        c = cal_modes[m]
        edge_l, meas_l, t_l = [], [], []
        for g in groups:
            d = data[g]
            v = d["drop_valid"]
            pred = c.apply(d["drop_raw"])
            edge = kc._edge_values(pred, v, causal)
            t = d["drop_gap_causal" if causal else "drop_gap_offline"]
            edge_l.append(edge[~v]), meas_l.append(d["drop_" + m][~v]), t_l.append(np.repeat(t[~v, None], 2, 1))
        rate, cap = fit_gap(np.concatenate(edge_l).ravel(), np.concatenate(meas_l).ravel(), np.concatenate(t_l).ravel())
        rates.append(rate), caps.append(cap)
        print(f"gap {m}: rate {rate:.3f} m/s cap {cap:.3f} m over {np.concatenate(t_l).size} knee-frames")
    rts_pred = np.concatenate([cal_modes["rts"].apply(data[g]["raw"][data[g]["valid"]]) for g in groups])
    threshold = float(np.percentile(rts_pred, 90))
    cal = kc.Calibration(modes=cal_modes, gap_rate_m_s=float(max(rates)), gap_cap_m=float(max(caps)),
                         threshold_m=round(threshold, 3), model_sha256=kc.file_sha256(args.model),
                         basis=args.basis, pose_stats=stats,
                         cv={"protocol": "leave-one-subject-out over CMU 1, 2, 3, 5, DeepMimic (fold models "
                                         "trained without the held-out group; realistic sensor noise, seed 0)",
                             "per_mode": cv})
    print(f"threshold (90th percentile of the predicted rts error): {threshold:.3f} m")
    if args.write:
        path = kc.calibration_path(args.model)
        cal.write(path)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
