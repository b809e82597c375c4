"""Research helper (issue 14, dev-only): does the estimated torso lean follow the person's, or the training prior?

    .venv/bin/python scripts/train.py --cv --cv-only --cv-dir /tmp/cv        # the fold models
    .venv/bin/python -m scripts.devkit.torso_lean --folds /tmp/cv [--json out.json] [--markdown docs/results.md]

The torso (L5 … Neck) carries no sensor. Per take, RTS on clean virtual sensors: the mean forward lean of T8
relative to the pelvis (:func:`addon.core.metrics.torso_lean_deg`) of the reference and of the estimate, and
the correlation over frames of the two leans. Takes: each cross-validation fold model on its own held-out
group, and the shipped model on the test subjects and on ReActIdle's unseen performers. Across takes, the
least-squares slope of the estimate's mean lean on the reference's says how much of a person's own posture
reaches the estimate (1: all of it; 0: none, the estimate keeps the prior of its training mixture).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import metrics, pipeline  # noqa: E402
from addon.core.network import DEFAULT_MODEL, Model  # noqa: E402
from scripts.devkit.evaluation import held_out_estimates, with_sensors  # noqa: E402
from scripts.training import dataset  # noqa: E402


def lean_row(group: str, name: str, e) -> dict:
    ref, est = metrics.torso_lean_deg(e.reference_quats), metrics.torso_lean_deg(e.quats)
    both = np.std(ref) > 1e-6 and np.std(est) > 1e-6
    return {"group": group, "take": name, "frames": int(e.n_frames), "ref_lean": float(ref.mean()),
            "est_lean": float(est.mean()), "ref_lean_sd": float(ref.std()),
            "corr_over_frames": float(np.corrcoef(ref, est)[0, 1]) if both else float("nan")}


def collect(folds: Path | None, log=print) -> list[dict]:
    rows = []
    if folds is not None:
        for g, t, _, e in held_out_estimates(folds, "rts", "reference", noisy=False):
            rows.append(lean_row(f"held out {g}", t.name, e))
    ship = Model.load(DEFAULT_MODEL)
    for part, files in (("test", dataset.split_files("test")), ("reactidle", dataset.entry_files(dataset.STANDING_TEST))):
        for i, t in enumerate(dataset.load_takes(files, log=lambda *a: None)):
            group = part if part == "reactidle" else Path(t.source).parent.name
            e = pipeline.estimate(with_sensors(t, None, i), ship, "rts", root="reference")
            rows.append(lean_row(f"{part} {group}" if part == "test" else part, t.name, e))
    for g in dict.fromkeys(r["group"] for r in rows):
        sub = [r for r in rows if r["group"] == g]
        log(f"[{g}] {len(sub)} takes: reference lean {np.mean([r['ref_lean'] for r in sub]):+.1f}°, "
            f"estimate {np.mean([r['est_lean'] for r in sub]):+.1f}°, median correlation over frames "
            f"{np.nanmedian([r['corr_over_frames'] for r in sub]):+.2f}")
    return rows


def slope(rows: list[dict]) -> tuple[float, float]:
    """Least-squares slope and intercept of the estimate's mean lean on the reference's, across takes."""
    x, y = np.array([r["ref_lean"] for r in rows]), np.array([r["est_lean"] for r in rows])
    b, a = np.polyfit(x, y, 1)
    return float(b), float(a)


def markdown(rows: list[dict]) -> str:
    """The per-group table and the across-take fit (docs/results.md section ``torso lean``)."""
    b, c = slope(rows)
    x = np.array([r["ref_lean"] for r in rows])
    lines = ["RTS, clean virtual sensors; lean = forward pitch of T8 relative to the pelvis (deg), mean over each "
             "take's frames, then over the group's takes.", "",
             "| group | takes | reference lean | estimated lean | bias | correlation over frames (median) |",
             "|---|---|---|---|---|---|"]
    for g in dict.fromkeys(r["group"] for r in rows):
        sub = [r for r in rows if r["group"] == g]
        ref, est = np.mean([r["ref_lean"] for r in sub]), np.mean([r["est_lean"] for r in sub])
        corr = np.nanmedian([r["corr_over_frames"] for r in sub])
        lines.append(f"| {g} | {len(sub)} | {ref:+.1f} | {est:+.1f} | {est - ref:+.1f} | {corr:+.2f} |")
    lines += ["", f"Across all {len(rows)} takes (reference means {x.min():+.1f}…{x.max():+.1f}°, sd {x.std():.1f}°): "
              f"estimated mean lean = {b:.2f} × the reference's {c:+.1f}°."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--folds", type=Path, default=None, help="the CV fold models (train.py --cv); none: test sets only")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path, help="rewrite this file's 'torso lean' section (docs/results.md)")
    a = ap.parse_args(argv)
    rows = collect(a.folds)
    b, c = slope(rows)
    x = np.array([r["ref_lean"] for r in rows])
    print(f"{len(rows)} takes: reference mean lean {x.min():+.1f}…{x.max():+.1f}° (sd {x.std():.1f}°); estimate = "
          f"{b:.2f} × reference {c:+.1f}°; median correlation over frames "
          f"{np.nanmedian([r['corr_over_frames'] for r in rows]):+.2f}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    if a.markdown:
        from scripts.results_doc import write_section

        write_section(a.markdown, "torso lean", markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
