"""Research helper (issue 12, dev-only): could the lower-leg accelerometers measure the stride the root drifts on?

    .venv/bin/python -m scripts.devkit.shank_stride [--json out.json]

The contact root drifts because the estimated legs swing less than the person's (docs/results.md, *Why the drift
misses*). A lower-leg sensor's accelerometer sees the swing itself. Between two stances of a foot, its world
acceleration (``rotate(q, f) + g``) is integrated twice; at each end the sensor's velocity is the one it has if
the ankle stands still (``ω × R·r``, ``r`` the sensor's offset from the ankle, :mod:`addon.core.accelerometers`'
placement), the velocity's drift between them removed linearly (a zero-velocity update on the ankle), and the
ankle's displacement is the sensor's minus the change of ``R·r``. Stances: the frames where the estimate's
contact probability (RTS, ``contacts`` root) of that foot is above 0.5, each represented by its frame of least
estimated ankle speed.

Per stride (horizontal ankle displacement ≥ 0.2 m in the reference): the relative error of the accelerometer
stride and of the estimated pose's own stride (the solved root plus the estimated leg), against the reference's,
on the test walks (006_01 and subject 131), clean and noisy virtual sensors (the default noise models).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import accelerometers, body, pipeline, sensors  # noqa: E402
from addon.core import rotations as rot  # noqa: E402
from addon.core.network import Model  # noqa: E402
from scripts.devkit.evaluation import with_sensors  # noqa: E402
from scripts.training import dataset  # noqa: E402

WALKS = ["cmu_iclone/006/006_01.bvh"] + [f"cmu_bvh/3dsmax_friendly/131_0{i}.bvh" for i in (1, 2, 3)]
LEGS = ((1, "LeftFoot"), (2, "RightFoot"))  # (sensor index, ankle segment)


def angular_velocity(q: np.ndarray, fps: float) -> np.ndarray:
    """World angular velocity ``[F, 3]`` (rad/s) of orientations ``q [F, 4]``, central differences."""
    w = np.zeros(q.shape[:-1] + (3,))
    w[1:-1] = rot.log(rot.multiply(q[2:], rot.conjugate(q[:-2]))) * (fps / 2.0)
    w[0], w[-1] = w[1], w[-2]
    return w


def stance_anchors(contact: np.ndarray, speed: np.ndarray) -> list[int]:
    """One frame per run of ``contact > 0.5``: the one of least ``speed``."""
    on = np.r_[False, contact > 0.5, False]
    starts, stops = np.flatnonzero(on[1:] & ~on[:-1]), np.flatnonzero(~on[1:] & on[:-1])
    return [int(a + np.argmin(speed[a:b])) for a, b in zip(starts, stops)]


def accelerometer_stride(a_w: np.ndarray, v_pin: np.ndarray, rr: np.ndarray, a0: int, a1: int, fps: float) -> np.ndarray:
    """The ankle's displacement from frame ``a0`` to ``a1`` (both stances) from the sensor's world acceleration."""
    dt = 1.0 / fps
    acc = a_w[a0:a1 + 1]
    v = v_pin[a0] + np.vstack([np.zeros(3), np.cumsum((acc[1:] + acc[:-1]) * (0.5 * dt), axis=0)])
    v -= np.linspace(0.0, 1.0, len(v))[:, None] * (v[-1] - v_pin[a1])
    return np.sum((v[1:] + v[:-1]) * (0.5 * dt), axis=0) - (rr[a1] - rr[a0])


def collect(log=print) -> list[dict]:
    model = Model.load()
    rows = []
    takes = dataset.load_takes([dataset.data_root() / w for w in WALKS], log=lambda *a: None)
    for i, t in enumerate(takes):
        offs = t.offsets()
        ref_pos = body.forward_kinematics(t.segment_quats, offs, t.root_pos_m)
        for noisy in (False, True):
            ts = with_sensors(t, sensors.NoiseModel() if noisy else None, 31 + i, acceleration=True)
            e = pipeline.estimate(ts, model, "rts", root="contacts")
            est_pos = body.forward_kinematics(e.quats, e.offsets_m, e.root_pos_m)
            q_s = ts.sensors()[0]
            so = accelerometers.sensor_offsets(offs)
            for side, (k, ankle) in enumerate(LEGS):
                a_w = rot.rotate(q_s[:, k], ts.sensor_acc[:, k]) + accelerometers.GRAVITY
                rr = rot.rotate(q_s[:, k], so[k] - offs[body.INDEX[ankle]])
                v_pin = np.cross(angular_velocity(q_s[:, k], t.fps), rr)
                est_ankle = est_pos[:, body.INDEX[ankle]]
                speed = np.linalg.norm(np.gradient(est_ankle[:, :2], axis=0), axis=1) * t.fps
                anchors = stance_anchors(e.contacts[:, side], speed)
                for a0, a1 in zip(anchors[:-1], anchors[1:]):
                    ref = (ref_pos[a1, body.INDEX[ankle]] - ref_pos[a0, body.INDEX[ankle]])[:2]
                    length = float(np.linalg.norm(ref))
                    if length < 0.2:
                        continue
                    acc = accelerometer_stride(a_w, v_pin, rr, a0, a1, t.fps)[:2]
                    pose = (est_ankle[a1] - est_ankle[a0])[:2]
                    rows.append({"take": t.name, "noisy": noisy, "foot": ankle, "frames": [a0, a1], "ref_m": length,
                                 "accel_rel_err": float(np.linalg.norm(acc - ref)) / length,
                                 "accel_ratio": float(np.linalg.norm(acc)) / length,
                                 "pose_rel_err": float(np.linalg.norm(pose - ref)) / length,
                                 "pose_ratio": float(np.linalg.norm(pose)) / length})
    for noisy in (False, True):
        sub = [r for r in rows if r["noisy"] == noisy]
        if sub:
            log(f"{'noisy' if noisy else 'clean'}: {len(sub)} strides; relative error median (IQR) "
                f"accelerometers {_summary(sub, 'accel_rel_err')}, estimated pose {_summary(sub, 'pose_rel_err')}; "
                f"length ratio median accelerometers {np.median([r['accel_ratio'] for r in sub]):.3f}, "
                f"pose {np.median([r['pose_ratio'] for r in sub]):.3f}")
    return rows


def _summary(rows: list[dict], key: str) -> str:
    x = np.array([r[key] for r in rows])
    return f"{np.median(x):.3f} ({np.percentile(x, 25):.3f}–{np.percentile(x, 75):.3f})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=str)
    a = ap.parse_args(argv)
    rows = collect()
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
