"""Research helper (issue 18, dev-only): can a run-time signal predict the knee error frame by frame on subjects
the network never saw? Each cross-validation fold model runs on its own held-out group (realistic sensor
noise); per frame and knee it records candidate features and the measured knee error (RTS), then reports each
feature's pooled correlation and leave-one-group-out linear predictors (log-linear and linear).

    .venv/bin/python scripts/train.py --cv --cv-only --cv-dir /tmp/cv          # the fold models
    .venv/bin/python -m scripts.devkit.knee_features --folds /tmp/cv [--npz /tmp/kf.npz] [--test]

Features: ``lraw`` log of the variance head's knee sigma; ``flex`` knee flexion and ``hip`` the upper leg's
angle from the pelvis (rad); ``w_ll`` / ``w_ul`` lower / upper leg angular speed; ``inst`` the network knee's
distance from its own 0.2 s moving mean; ``dis`` the network knee's distance from the RTS-smoothed knee; ``_s``
and the speeds averaged over 0.5 s. No test subject is read, unless ``--test``: then the shipped model on the
test subjects (clean and noisy) gives the same pooled correlations, beside those of the shipped predictor
(``pred``), and of sums of features z-scored with the folds' means and deviations (:data:`COMBINATIONS`, each
feature's sign the folds' own: nothing is fitted to the test subjects).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import body, pipeline, sensors  # noqa: E402
from addon.core import knee_confidence as kc  # noqa: E402
from addon.core import rotations as rot  # noqa: E402
from addon.core.network import Model  # noqa: E402
from scripts.devkit.evaluation import with_sensors  # noqa: E402
from scripts.training import cv, dataset  # noqa: E402

UL, LL = list(kc.UPPER_LEGS), list(body.KNEES)
#: Equal-weight sums of z-scored features (``--test``): the two pose angles, and every feature whose pooled
#: correlation on the folds is above +0.1 except the ones that are the same signal smoothed or in other axes.
COMBINATIONS = {"flex+hip": ("flex", "hip"), "flex+hip+w_ll+w_ul+inst": ("flex", "hip", "w_ll", "w_ul", "inst")}


def mmean(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving mean over ``w`` frames along axis 0 (shorter at the ends)."""
    f = x.shape[0]
    h = max(int(w), 1) // 2
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    i = np.arange(f)
    lo, hi = np.maximum(i - h, 0), np.minimum(i + h + 1, f)
    return (c[hi] - c[lo]) / (hi - lo).reshape((f,) + (1,) * (x.ndim - 1))


def features(e) -> dict[str, np.ndarray]:
    """``{name: [F, 2]}`` of one estimate (see the module docstring)."""
    net, fps, o = e.network, e.fps, e.offsets_m
    rel = net.rel_quats
    raw = kc.raw_knee_sigma(net.variance_of(kc.UPPER_LEGS), o)
    ul, ll = rel[:, UL], rel[:, LL]
    thigh = np.broadcast_to(o[body.KNEES], ul.shape[:-1] + (3,))
    knee = o[UL][None] + rot.rotate(ul, thigh)
    angles = kc.pose_angles(rel)  # the shipped predictor's own definition
    flex, hip = angles["flex"], angles["hip"]
    w = np.zeros(flex.shape)
    w[1:] = rot.angle_between(ll[1:], ll[:-1]) * fps
    wu = np.zeros(flex.shape)
    wu[1:] = rot.angle_between(ul[1:], ul[:-1]) * fps
    inst = np.linalg.norm(knee - mmean(knee, int(0.2 * fps)), axis=-1)
    rq = rot.multiply(rot.conjugate(e.quats[:, :1]), e.quats)
    dis = np.linalg.norm(knee - (o[UL][None] + rot.rotate(rq[:, UL], thigh)), axis=-1)
    n = int(0.5 * fps)
    return {"lraw": np.log(raw), "flex": flex, "hip": hip, "w_ll": mmean(w, n), "w_ul": mmean(wu, n),
            "inst": mmean(inst, n), "dis": mmean(dis, n), "lraw_s": mmean(np.log(raw), n),
            "knee_z": knee[..., 2], "knee_x": knee[..., 0]}


def collect(folds: Path, log=print) -> dict[str, np.ndarray]:
    rows: dict[str, list] = {}
    for gi, g in enumerate(cv.GROUPS):
        model = Model.load(folds / f"fold_{g}.onnx")
        takes = dataset.load_takes(dataset.split_files("validation", None, cv.fold_split(g)), log=lambda *a: None)
        for i, t in enumerate(takes):
            e = pipeline.estimate(with_sensors(t, sensors.NoiseModel(), 500 + i), model, "rts", root="reference")
            f = features(e)
            f["err"] = e.knee_error
            f["group"] = np.full(e.knee_error.shape, gi)
            for k, v in f.items():
                rows.setdefault(k, []).append(np.asarray(v, float))
        log(f"[{g}] {len(takes)} takes")
    return {k: np.concatenate(v) for k, v in rows.items()}


def _fit(xt: np.ndarray, yt: np.ndarray, lam: float = 1e-3):
    mu, sd = xt.mean(0), xt.std(0) + 1e-12
    z = np.c_[(xt - mu) / sd, np.ones(len(xt))]
    w = np.linalg.solve(z.T @ z + lam * np.eye(z.shape[1]), z.T @ yt)
    return lambda xn: np.c_[(xn - mu) / sd, np.ones(len(xn))] @ w


def _corr(a, b) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def report(d: dict[str, np.ndarray]) -> None:
    names = [k for k in d if k not in ("err", "group")]
    err, grp = d["err"].ravel(), d["group"].ravel()
    x = np.stack([d[k].ravel() for k in names], -1)
    print("pooled correlation with the knee error:", ", ".join(f"{k} {_corr(x[:, i], err):+.2f}" for i, k in enumerate(names)))
    for label, target, link in (("log-linear", np.log(np.maximum(err, 1e-3)), np.exp), ("linear", err, lambda v: np.maximum(v, 0.01))):
        for use in (["lraw"], ["flex", "hip"], ["dis", "inst"], names):
            idx = [names.index(n) for n in use]
            pred = np.empty_like(err)
            for g in np.unique(grp):
                tr = grp != g
                f = _fit(x[tr][:, idx], target[tr])
                scale = err[tr].mean() / link(f(x[tr][:, idx])).mean()
                pred[~tr] = link(f(x[~tr][:, idx])) * scale
            per = ", ".join(f"{list(cv.GROUPS)[int(g)]} {_corr(pred[grp == g], err[grp == g]):+.2f}" for g in np.unique(grp))
            print(f"{label} on {'+'.join(use) if len(use) < 5 else 'all'}: leave-one-group-out corr {_corr(pred, err):+.2f} "
                  f"(per group {per})")


def test_rows(takes: list, ship: Model, noisy: bool) -> dict[str, np.ndarray]:
    """The features, the measured error and the shipped prediction of the shipped model on the test ``takes``."""
    rows: dict[str, list] = {}
    for i, t in enumerate(takes):
        e = pipeline.estimate(with_sensors(t, sensors.NoiseModel() if noisy else None, i), ship, "rts", root="reference")
        f = features(e)
        f["err"], f["pred"] = e.knee_error, e.knee_error_predicted
        for k, v in f.items():
            rows.setdefault(k, []).append(np.asarray(v, float))
    return {k: np.concatenate(v) for k, v in rows.items()}


def zsum(d: dict[str, np.ndarray], names: tuple[str, ...], ref: dict[str, np.ndarray]) -> np.ndarray:
    """Σ of ``d``'s features z-scored with ``ref``'s mean and deviation, each signed as its correlation in ``ref``."""
    out = 0.0
    for k in names:
        r = ref[k].ravel()
        out = out + np.sign(_corr(r, ref["err"].ravel())) * (d[k].ravel() - r.mean()) / r.std()
    return out


def report_test(d: dict[str, np.ndarray]) -> None:
    names = [k for k in d if k not in ("err", "group")]
    takes, ship = dataset.load_takes(dataset.split_files("test"), log=lambda *a: None), Model.load()
    for noisy in (False, True):
        t = test_rows(takes, ship, noisy)
        err = t["err"].ravel()
        cols = ["pred"] + names
        print(f"test subjects, {'noisy' if noisy else 'clean'}, pooled correlation:",
              ", ".join(f"{k} {_corr(t[k].ravel(), err):+.2f}" for k in cols))
        for label, combo in COMBINATIONS.items():
            print(f"  {label}: folds {_corr(zsum(d, combo, d), d['err'].ravel()):+.2f}, "
                  f"test {_corr(zsum(t, combo, d), err):+.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--folds", type=Path, required=True)
    ap.add_argument("--npz", type=Path, help="also keep the rows here")
    ap.add_argument("--test", action="store_true", help="also the test subjects with the shipped model (see above)")
    a = ap.parse_args(argv)
    d = collect(a.folds)
    if a.npz:
        np.savez(a.npz, **d)
    report(d)
    if a.test:
        report_test(d)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
