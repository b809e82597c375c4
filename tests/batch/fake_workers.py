"""Stand-in batch workers (no bpy) for the process-handling tests: importable in spawned workers."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from addon.batch import Job, Result


def _mark(job: Job, what: str) -> None:
    """Append ``what pid`` to ``<out_dir>/<job>.log``: which process ran a job, and how often."""
    with open(Path(job.options.out_dir) / f"{job.name}.log", "a") as fh:
        fh.write(f"{what} {os.getpid()}\n")


def ok(job: Job) -> Result:
    """Converts in tenths of a second given by the name (``t3…`` → 0.3 s; others 0.05 s)."""
    _mark(job, "start")
    time.sleep(int(job.name[1]) / 10.0 if job.name[:1] == "t" and job.name[1:2].isdigit() else 0.05)
    _mark(job, "done")
    return Result(job.name, job.path, None, True, frames=1)


def boom(job: Job) -> Result:
    """Kills its own process for the job named ``boom`` (an out-of-memory kill, a segfault)."""
    if job.name == "boom":
        _mark(job, "start")
        os.kill(os.getpid(), signal.SIGKILL)
    return ok(job)


def sleepy(job: Job) -> Result:
    _mark(job, "start")
    time.sleep(60)
    return ok(job)


def slow_commit(job: Job) -> Result:
    """Puts its output in place (``batch.begin_commit``), then takes a second before its result is in: a
    stop that lands in that second must still see the take converted."""
    from addon import batch

    _mark(job, "start")
    batch.begin_commit()
    (Path(job.options.out_dir) / f"{job.name}.out").write_text("done")
    _mark(job, "commit")
    time.sleep(1.0)
    return Result(job.name, job.path, None, True, frames=1)


def fails_when_stopped(job: Job) -> Result:
    """Turns the parent's stop into an error, as a C extension's import does ("initialization failed")."""
    _mark(job, "start")
    try:
        time.sleep(60)
    except SystemExit:
        raise ImportError("initialization failed") from None
    return Result(job.name, job.path, None, True, frames=1)
