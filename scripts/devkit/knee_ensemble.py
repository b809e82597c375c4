"""Research helper (issue 18, dev-only): the spread of the cross-validation fold models' knees as a per-frame
knee-error signal, measured (never fitted) on the test subjects.

    .venv/bin/python scripts/train.py --cv --cv-only --cv-dir /tmp/cv          # the five fold models
    .venv/bin/python -m scripts.devkit.knee_ensemble --folds /tmp/cv

Per test take (realistic sensor noise): the five fold models and the shipped model each give the network's
pelvis-frame knees; their RMS distance from the mean is the spread, correlated frame by frame with the shipped
model's measured RTS knee error. Scale-free (a correlation) except the printed means: nothing is chosen on
the test subjects.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import body, pipeline, sensors  # noqa: E402
from addon.core import rotations as rot  # noqa: E402
from addon.core.network import DEFAULT_MODEL, Model  # noqa: E402
from scripts.devkit.evaluation import with_sensors  # noqa: E402
from scripts.training import cv, dataset  # noqa: E402

UL = [body.INDEX["LeftUpperLeg"], body.INDEX["RightUpperLeg"]]


def knees(e) -> np.ndarray:
    """``[F, 2, 3]`` the network's knees in the pelvis frame."""
    rel, o = e.network.rel_quats, e.offsets_m
    return o[UL][None] + rot.rotate(rel[:, UL], np.broadcast_to(o[body.KNEES], (rel.shape[0], 2, 3)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--folds", type=Path, required=True)
    a = ap.parse_args(argv)
    folds = [Model.load(a.folds / f"fold_{g}.onnx") for g in cv.GROUPS]
    ship = Model.load(DEFAULT_MODEL)
    spreads, errs = [], []
    for i, t in enumerate(dataset.load_takes(dataset.split_files("test", None), log=lambda *x: None)):
        ts = with_sensors(t, sensors.NoiseModel(), 900 + i)
        e = pipeline.estimate(ts, ship, "rts", root="reference")
        k = np.stack([knees(pipeline.estimate(ts, m, "none", root="reference")) for m in folds] + [knees(e)])
        spread = np.sqrt(((k - k.mean(0)) ** 2).sum(-1).mean(0))
        print(f"{t.name}: {e.n_frames} frames, corr {np.corrcoef(spread.ravel(), e.knee_error.ravel())[0, 1]:+.2f}")
        spreads.append(spread.ravel())
        errs.append(e.knee_error.ravel())
    p, m = np.concatenate(spreads), np.concatenate(errs)
    top = m[p >= np.quantile(p, 0.9)].mean() / np.median(m)
    print(f"pooled corr {np.corrcoef(p, m)[0, 1]:+.3f}; mean spread {p.mean():.3f} m, mean error {m.mean():.3f} m; "
          f"top decile of spread: {top:.2f}x the median error")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
