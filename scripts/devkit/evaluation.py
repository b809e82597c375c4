"""Score full-body takes: virtual sensors → network → each smoothing mode → the metrics of method.md §5.

Used by ``scripts/evaluate.py``, the trainer's strength tuning and the benchmarks,
so every figure SparsePose reports is computed one way.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from addon.core import accelerometers, metrics, modes, sensors
from addon.core.grounding import ROOT_MODES
from addon.core.network import Model
from addon.core.pipeline import Estimate, estimate, global_quats, resmooth, smoothed_outputs
from addon.core.take import Take


@dataclass(frozen=True)
class Variant:
    """One way to smooth: a label for reports, a mode, a strength (None: the model's tuned default)
    and a root mode (:data:`addon.core.grounding.ROOT_MODES`)."""

    label: str
    mode: str
    strength: float | None = None
    root: str = "contacts"


def default_variants(model: Model, root: str = "contacts", compare_roots_of: str | None = "rts") -> list[Variant]:
    """Every mode the model supports, at its tuned strength, with ``root``; and ``compare_roots_of``
    (a mode) again with each other root mode, labelled ``mode/root``, for the ground table."""
    out = [Variant(m.name, m.name, root=root) for m in modes.available(model.has_variance)]
    if compare_roots_of:
        out += [Variant(f"{compare_roots_of}/{r}", compare_roots_of, root=r) for r in ROOT_MODES if r != root]
    return out


def with_sensors(take: Take, noise: sensors.NoiseModel | None, seed: int, acceleration: bool = False) -> Take:
    """The take with virtual sensors (noisy when ``noise`` is given); with ``acceleration`` also with
    accelerometers (the take's own or the reference's virtual ones, noisy with the default
    :class:`sensors.AccelNoiseModel` and the orientation noise's seed when ``noise`` is given)."""
    acc = {}
    if acceleration:
        clean = accelerometers.take_accelerations(take)
        acc["sensor_acc"] = clean if noise is None else sensors.apply_accel_noise(
            clean, take.fps, sensors.AccelNoiseModel(), seed, orientation_noise=noise)
    if noise is None:
        return replace(take, **acc) if acc else take
    q, valid = sensors.virtual_sensors(take, noise, seed=seed)
    return replace(take, sensor_quats=q, sensor_valid=valid, **acc)


def held_out_estimates(folds, mode: str = "rts", root: str = "contacts", seed: int = 0, keep=None, noisy: bool = True):
    """Each cross-validation fold model ``folds/fold_<group>.onnx`` (``train.py --cv``) on its own held-out group,
    clean then (``noisy``) noisy virtual sensors: yields ``(group, take, noisy, estimate)`` for the takes
    ``keep(take)`` accepts (research scripts; no test subject is read)."""
    from pathlib import Path

    from scripts.training import cv, dataset  # the trainer imports this module: not at its top

    for g in cv.GROUPS:
        model = Model.load(Path(folds) / f"fold_{g}.onnx")
        takes = dataset.load_takes(dataset.split_files("validation", None, cv.fold_split(g)), log=lambda *a: None)
        for k, noise in enumerate((None, sensors.NoiseModel()) if noisy else (None,)):
            for i, t in enumerate(takes):
                if keep is None or keep(t):
                    yield g, t, bool(k), estimate(with_sensors(t, noise, seed + 17 * i + k), model, mode, root=root)


def score_take(take: Take, model: Model, variants: list[Variant], noise: sensors.NoiseModel | None = None,
               seed: int = 0) -> tuple[dict, dict[str, Estimate]]:
    """Metrics of every variant on one full-body take, and the estimates (for plots).

    Returns ``({"file", "frames", <label>: metrics, ..., "ground_truth": jitter}, {label: Estimate})``.
    """
    base = estimate(with_sensors(take, noise, seed, acceleration=model.takes_acceleration), model, mode="none",
                    strength=0.0, root=variants[0].root)
    row: dict = {"file": take.source or take.name, "frames": base.n_frames}
    if base.reference_note:
        row["note"] = base.reference_note
    ests: dict[str, Estimate] = {}
    still = metrics.still_frames(base.source_root_m, base.fps)
    row["still_frames"] = int(still.sum())
    row["segments"] = {}
    grids: dict[str, list[float]] = {}  # a mode's strengths filtered in one pass when there are several
    for v in variants:
        if v.strength is not None:
            grids.setdefault(v.mode, []).append(float(v.strength))
    smoothed = {m: dict(zip(ss, smoothed_outputs(base, m, ss))) for m, ss in grids.items() if len(ss) > 1}
    for v in variants:
        pre = smoothed.get(v.mode, {}).get(None if v.strength is None else float(v.strength))
        e = base if v.mode == "none" and v.root == base.root_mode else resmooth(base, v.mode, v.strength, root=v.root,
                                                                                smoothed=pre)
        row[v.label] = dict(e.metrics, strength=e.strength, **where_scores(e, still))
        if "/" not in v.label:
            row["segments"][v.label] = metrics.angle_deg_per_segment(e.quats, base.reference_quats).tolist()
        if e.knee_error_predicted is not None:  # how well the predicted knee error follows the measured one
            p = knee_prediction_scores(e.knee_error_predicted, e.knee_error)
            row[v.label].update({k: p[k] for k in PREDICTION_KEYS})
        ests[v.label] = e
    ref, ref_off, ref_root = base.reference_quats, base.reference_offsets_m, base.source_root_m
    row["ground_truth"] = dict(metrics.reference_jitter(ref, ref_off, ref_root, base.fps),
                               **metrics.ground_scores(ref, ref_root, ref, ref_root, ref_off, base.fps,
                                                       ref_pos=base.reference_positions_m))
    return row, ests


def where_scores(e: Estimate, still: np.ndarray) -> dict:
    """The knee error on still and on moving frames (:func:`metrics.still_frames`) and the torso's lean bias."""
    ke = e.knee_error.mean(axis=1)
    return {"knee_error_still_m": float(ke[still].mean()) if still.any() else float("nan"),
            "knee_error_moving_m": float(ke[~still].mean()) if (~still).any() else float("nan"),
            "torso_lean_bias_deg": metrics.torso_lean_bias_deg(e.quats, e.reference_quats)}


def pool_still_moving(rows: list[dict], agg: dict) -> None:
    """Replace the take-weighted still/moving knee errors of ``agg`` by means over the still (moving) frames."""
    for label, m in agg.items():
        for key, count in (("knee_error_still_m", lambda r: r["still_frames"]),
                           ("knee_error_moving_m", lambda r: r["frames"] - r["still_frames"])):
            pairs = [(count(r), r[label][key]) for r in rows if label in r and key in r[label] and count(r) > 0]
            if pairs:
                n = sum(c for c, _ in pairs)
                m[key] = float(sum(c * v for c, v in pairs) / n)
        if label != "ground_truth" and any(label in r for r in rows):
            m["still_frames"] = int(sum(r["still_frames"] for r in rows if label in r))


def pooled_segments(rows: list[dict]) -> dict[str, list[float]]:
    """Frame-weighted mean angle error per segment (23 values, deg) of every mode over the takes."""
    out = {}
    for label in rows[0].get("segments", {}) if rows else ():
        out[label] = np.average([r["segments"][label] for r in rows], axis=0,
                                weights=[r["frames"] for r in rows]).tolist()
    return out


def grid_scores(takes: list[Take], model: Model, grid: dict[str, list[float]], noise: sensors.NoiseModel | None = None,
                seed: int = 0) -> dict:
    """Frame-weighted pose metrics ``{(mode, strength): metrics}`` of every grid point over ``takes``
    (strength tuning and cross-validation): the same virtual sensors, network, filter and metrics as
    :func:`evaluate`, without what a strength does not change (the root solve, the ground metrics,
    the predicted knee error). ``("ground_truth", 0.0)``: the reference's own jitter."""
    usable = {m.name for m in modes.available(model.has_variance)}
    rows: dict[tuple[str, float], list] = {}
    for i, t in enumerate(takes):
        base = estimate(with_sensors(t, noise, seed + i, acceleration=model.takes_acceleration), model, mode="none",
                        strength=0.0)
        ref, off, root = base.reference_quats, base.reference_offsets_m, base.source_root_m
        for mode, ss in grid.items():
            if mode not in usable:
                continue
            for s, out_z in zip(ss, smoothed_outputs(base, mode, [float(x) for x in ss])):
                sc, _ = metrics.score_with_knee_error(global_quats(out_z), ref, off, root, base.fps,
                                                      ref_pos=base.reference_positions_m)
                rows.setdefault((mode, float(s)), []).append((base.n_frames, sc))
        rows.setdefault(("ground_truth", 0.0), []).append((base.n_frames, metrics.reference_jitter(ref, off, root, base.fps)))
    return {k: metrics.aggregate(v) for k, v in rows.items()}


#: Per-take and aggregate keys of the predicted knee error's check (docs/method.md).
PREDICTION_KEYS = ("knee_error_predicted_corr", "knee_error_predicted_ratio", "knee_error_predicted_m")


def knee_prediction_scores(predicted: np.ndarray, measured: np.ndarray) -> dict:
    """The predicted knee error against the measured one, over every frame and knee: Pearson
    correlation, ratio of the means (predicted / measured), and the reliability table (the measured
    error per decile of the predicted one, lowest first) with the median measured error."""
    pr, me = np.ravel(predicted).astype(float), np.ravel(measured).astype(float)
    corr = float(np.corrcoef(pr, me)[0, 1]) if pr.size > 2 and pr.std() > 0 and me.std() > 0 else float("nan")
    order = np.argsort(pr, kind="stable")
    dec_pr = [float(c.mean()) for c in np.array_split(pr[order], 10) if c.size]
    dec_me = [float(c.mean()) for c in np.array_split(me[order], 10) if c.size]
    median = float(np.median(me)) if me.size else float("nan")
    return {"knee_error_predicted_corr": corr,
            "knee_error_predicted_ratio": float(pr.mean() / me.mean()) if me.size and me.mean() > 0 else float("nan"),
            "knee_error_predicted_m": float(pr.mean()) if pr.size else float("nan"),
            "deciles_predicted_m": dec_pr, "deciles_measured_m": dec_me, "median_measured_m": median,
            "top_decile_vs_median": dec_me[-1] / median if dec_me and median > 0 else float("nan")}


def aggregate(rows: list[dict], labels: list[str]) -> dict:
    """Frame-weighted means of every label's metrics over takes (plus the reference's own jitter)."""
    out = {}
    for label in labels + ["ground_truth"]:
        pairs = [(r["frames"], {k: v for k, v in r[label].items() if k != "strength"}) for r in rows if label in r]
        if pairs:
            out[label] = metrics.aggregate(pairs)
    return out


def evaluate(takes: list[Take], model: Model, variants: list[Variant] | None = None,
             noise: sensors.NoiseModel | None = None, seed: int = 0, keep_estimates: bool = False):
    """``{"aggregate": {...}, "takes": [...]}`` over full-body ``takes`` (and the estimates when asked).

    The first variant's root mode is the take's estimate's (the others re-solve theirs)."""
    variants = variants or default_variants(model)
    rows, all_ests = [], []
    pooled: dict[str, tuple[list, list]] = {}
    for i, t in enumerate(takes):
        row, ests = score_take(t, model, variants, noise, seed + i)
        rows.append(row)
        for label, e in ests.items():
            if e.knee_error_predicted is not None and "/" not in label:
                pooled.setdefault(label, ([], []))
                pooled[label][0].append(e.knee_error_predicted)
                pooled[label][1].append(e.knee_error)
        if keep_estimates:
            all_ests.append(ests)
    result = {"aggregate": aggregate(rows, [v.label for v in variants]), "takes": rows}
    pool_still_moving(rows, result["aggregate"])
    result["segments"] = pooled_segments(rows)
    if pooled:  # over every frame of every take (not a mean of per-take correlations)
        result["knee_error_predicted"] = {
            label: knee_prediction_scores(np.concatenate(p), np.concatenate(m)) for label, (p, m) in pooled.items()}
        for label, sc in result["knee_error_predicted"].items():
            result["aggregate"][label].update({k: sc[k] for k in PREDICTION_KEYS})
    return (result, all_ests) if keep_estimates else result


def knee_error_series(est: Estimate) -> np.ndarray:
    """Per-frame knee error ``[F]`` (mean of both knees), metres."""
    return est.knee_error.mean(axis=1)
