"""Research helper (issue 12, dev-only): how far the contact root travels against the reference on subjects
the network never saw — each cross-validation fold model on its own held-out group.

    .venv/bin/python scripts/train.py --cv --cv-only --cv-dir /tmp/cv        # the fold models
    .venv/bin/python -m scripts.devkit.stride_gain --folds /tmp/cv [--json out.json]

Per held-out take with a path of at least ``metrics.MIN_PATH_M``: the reference's path length, the contact
root's path length and their ratio, and the root drift (end / mean), RTS at the fold model's strength,
clean and noisy virtual sensors. No test subject (CMU 6, 131, the MVN sample) is read.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import metrics  # noqa: E402
from scripts.devkit.evaluation import held_out_estimates  # noqa: E402


def path_length(root: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(np.asarray(root)[:, :2], axis=0), axis=1).sum())


def collect(folds: Path, seed: int = 0, log=print) -> list[dict]:
    rows = []
    walks = held_out_estimates(folds, "rts", "contacts", seed,
                               keep=lambda t: t.root_pos_m is not None and path_length(t.root_pos_m) >= metrics.MIN_PATH_M)
    for g, t, noisy, e in walks:
        ref, est = e.source_root_m, e.root_pos_m
        end, mean = metrics.root_drift(est, ref, e.quats[:, 0], e.reference_quats[:, 0])
        rows.append({"group": g, "take": t.name, "noisy": noisy, "frames": int(e.n_frames),
                     "ref_path_m": path_length(ref), "est_path_m": path_length(est),
                     "ratio": path_length(est) / path_length(ref), "drift_end": end, "drift_mean": mean})
    for g in dict.fromkeys(r["group"] for r in rows):
        sub = [r for r in rows if r["group"] == g]
        log(f"[{g}] {len(sub)} rows: median path ratio {np.median([r['ratio'] for r in sub]):.3f}, "
            f"median drift {np.median([r['drift_end'] for r in sub]):.3f} m/m")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--folds", type=Path, required=True)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    rows = collect(a.folds)
    r = np.array([x["ratio"] for x in rows])
    print(f"{len(rows)} takes: path ratio median {np.median(r):.3f}, mean {r.mean():.3f}, "
          f"IQR {np.percentile(r, 25):.3f}-{np.percentile(r, 75):.3f}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
