#!/usr/bin/env python3
"""Batch conversion throughput: the same takes converted with ``--jobs 1`` and ``--jobs 2``, same run.

    python scripts/bench/batch_bench.py TAKES_DIR_OR_FILES... [--model FILE] [--format bvh] [--json]

``bench_batch(takes_dir_or_files, ...)`` returns ``dict(takes, takes_per_s_1_job, takes_per_s_2_jobs,
...)``. Each measurement is one whole ``scripts/convert.py`` run as a subprocess (interpreter and
``bpy`` start-up, model load, every take, the report), i.e. what a user waits for. Importing this
module does nothing.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterable, Sequence

ROOT = Path(__file__).resolve().parents[2]
CONVERT = ROOT / "scripts" / "convert.py"


def _run(inputs: Sequence[str], out: Path, jobs: int, extra: Sequence[str], python: str) -> tuple[float, dict]:
    t = time.perf_counter()
    proc = subprocess.run([python, str(CONVERT), *inputs, "--out", str(out), "--report", "--quiet", "--jobs", str(jobs),
                           *extra], capture_output=True, text=True)
    seconds = time.perf_counter() - t
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"convert.py --jobs {jobs} exited {proc.returncode}:\n{proc.stderr}")
    return seconds, json.loads((out / "report.json").read_text())


def bench_batch(takes_dir_or_files: str | Path | Iterable[str | Path], *, model: str | Path | None = None,
                formats: Sequence[str] = (), plots: bool = False, python: str | None = None,
                out_dir: str | Path | None = None) -> dict:
    """Convert the same takes at ``--jobs 1`` then ``--jobs 2``; takes per second of wall time for each.

    Also: wall seconds of both runs, the mean in-worker seconds per take, and the count of failed takes.
    """
    if isinstance(takes_dir_or_files, (str, Path)):
        takes_dir_or_files = [takes_dir_or_files]
    inputs = [str(p) for p in takes_dir_or_files]
    extra: list[str] = []
    if model:
        extra += ["--model", str(model)]
    for f in formats:
        extra += ["--format", f]
    if plots:
        extra.append("--plots")
    python = python or sys.executable
    with tempfile.TemporaryDirectory(prefix="sparsepose-bench-", dir=out_dir) as tmp:
        t1, r1 = _run(inputs, Path(tmp) / "j1", 1, extra, python)
        t2, r2 = _run(inputs, Path(tmp) / "j2", 2, extra, python)
    n = len(r1["takes"])
    ok = [t for t in r1["takes"] if t["status"] == "converted"]
    return {
        "takes": n,
        "takes_per_s_1_job": n / t1,
        "takes_per_s_2_jobs": n / t2,
        "seconds_1_job": t1,
        "seconds_2_jobs": t2,
        "speedup": t1 / t2,
        "seconds_per_take_in_worker": sum(t["seconds"] for t in ok) / max(len(ok), 1),
        "frames": sum(t["frames"] for t in ok),
        "failed": r1["failed"],
    }


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("takes", nargs="+")
    ap.add_argument("--model")
    ap.add_argument("--format", action="append", default=[], choices=("blend", "bvh"))
    ap.add_argument("--plots", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = bench_batch(a.takes, model=a.model, formats=a.format, plots=a.plots)
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"{res['takes']} takes ({res['frames']} frames): {res['takes_per_s_1_job']:.3f} takes/s with 1 job, "
              f"{res['takes_per_s_2_jobs']:.3f} with 2 (×{res['speedup']:.2f}); "
              f"{res['seconds_per_take_in_worker']:.2f} s per take inside a worker")
    return 0


if __name__ == "__main__":
    sys.exit(main())
