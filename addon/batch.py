"""Batch conversion, the parts without Blender: take discovery and pairing, jobs, the process pool,
progress lines, the reports and exit codes. ``scripts/convert.py`` is a thin shell over this module
and :mod:`addon.blender.batch_convert` (the per-take worker, which needs ``bpy``).

Pairing rule for four-sensor CSV takes (``docs/batch.md``): the reference of ``DIR/walk.csv`` is the
first of ``walk.bvh``, ``walk.mvnx``, ``walk.amc``, ``walk_reference.bvh``, ``walk_reference.mvnx``,
``walk_reference.amc`` in ``DIR`` (or ``--reference FILE`` for a single CSV take). A full-body file
used as a CSV take's reference is not converted as a take of its own.
"""
from __future__ import annotations

import csv
import io
import json
import multiprocessing
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

from .core.readers.discover import FULL_BODY, collect_files
from .core.take import readable
from .core.writers import temp_name, write_text_atomic

REFERENCE_SUFFIXES: tuple[str, ...] = ("", "_reference")
REFERENCE_EXTENSIONS: tuple[str, ...] = (".bvh", ".mvnx", ".amc")
REPORT_VERSION = 1
NO_REFERENCE = "no reference"
#: Metric columns of ``report.csv``, in this order (any other metric the core adds follows).
METRIC_COLUMNS: tuple[str, ...] = ("knee_error_m", "mpjpe_m", "sip_deg", "angle_deg", "jitter_knee_world",
                                   "jitter_knee_pelvis", "lag_frames", "foot_skate_m_s", "root_drift_m_per_m",
                                   "root_drift_mean_m_per_m", "floor_penetration_m")

EXIT_OK, EXIT_SOME_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: Units of the BVH files written: metres, so Blender's own BVH importer opens them at the right size at its
#: default Scale (1.0: one BVH unit = one Blender unit = 1 m); ``--bvh-units cm`` for tools that expect cm.
BVH_UNITS = "m"


@dataclass
class Options:
    """What every take of a run is converted with (picklable: it travels to the workers)."""

    out_dir: str
    model: str | None = None
    mode: str = "rts"
    strength: float | None = None
    #: root travel (``core.grounding.ROOT_MODES``): contacts, reference (needs a reference root), in_place
    root: str = "contacts"
    fps: float | None = None
    bvh: bool = False
    bone_names: dict[str, str] | None = None
    bvh_units: str | float = BVH_UNITS
    plots: bool = False
    #: reading BVH/AMC sources: a JSON/TOML joint-mapping file, and the source length units ("" = guessed)
    mapping: str | None = None
    units: str | None = None
    #: a studio's character: ``rig`` a .blend, ``rig_object`` the armature in it (None: its only armature);
    #: each take's .blend then holds that character animated (``sparsepose.apply_to_rig``)
    rig: str | None = None
    rig_object: str | None = None
    #: also write ``<take>.fbx`` through Blender's own FBX exporter (the character when ``rig``, else the estimate)
    fbx: bool = False
    #: how the pose curves are stored (``blender.bake.STORE_*``): AUTO (samples for takes over 10 min),
    #: KEYFRAMES or SAMPLES
    curves: str = "AUTO"


@dataclass
class Job:
    """One take to convert: ``name`` (output stem), the take file and its reference (or None)."""

    name: str
    path: str
    reference: str | None
    options: Options


@dataclass
class Result:
    """What converting one take gave (picklable; one row of the report)."""

    name: str
    source: str
    reference: str | None
    ok: bool
    error: str | None = None
    frames: int = 0
    duration_s: float = 0.0
    fps: float = 0.0
    mode: str = ""
    strength: float | None = None
    metrics: dict | None = None
    outputs: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)
    #: Ctrl-C stopped the batch before this take was converted (its status is "interrupted")
    interrupted: bool = False

    @classmethod
    def failed(cls, job: Job, reason: str, seconds: float = 0.0, interrupted: bool = False) -> "Result":
        return cls(job.name, job.path, job.reference, False, error=reason, seconds=seconds, interrupted=interrupted)

    @property
    def status(self) -> str:
        """converted | failed | interrupted (the report's status column)."""
        return "converted" if self.ok else "interrupted" if self.interrupted else "failed"

    @property
    def knee_error_m(self) -> float | None:
        return None if not self.metrics else self.metrics.get("knee_error_m")


# --------------------------------------------------------------------------- arguments

def script_args(argv: Sequence[str], inside_blender: bool) -> list[str]:
    """The script's own arguments from ``sys.argv``.

    Inside the Blender executable (``blender --background --python convert.py -- ARGS``) they are
    everything after the first ``--`` (none without one); under a plain Python with the ``bpy``
    module (``python convert.py ARGS``) everything after the script name.
    """
    argv = list(argv)
    if inside_blender:
        return argv[argv.index("--") + 1:] if "--" in argv else []
    return argv[1:]


# --------------------------------------------------------------------------- planning

def find_reference(take: Path) -> Path | None:
    """The full-body reference beside a CSV take by the pairing rule (module docstring), or None."""
    take = Path(take)
    for suffix in REFERENCE_SUFFIXES:
        for ext in REFERENCE_EXTENSIONS:
            cand = take.with_name(take.stem + suffix + ext)
            if cand.is_file():
                return cand
            upper = take.with_name(take.stem + suffix + ext.upper())
            if upper.is_file():
                return upper
    return None


def _unique_names(paths: list[Path]) -> list[str]:
    """Output stems: the file stem, prefixed with parent folder names where two takes share a stem;
    always valid UTF-8 (a file name that is not becomes U+FFFD there, :func:`core.take.readable`)."""
    names = [readable(p.stem) for p in paths]
    depth = 0
    while len(set(names)) < len(names) and depth < 8:
        depth += 1
        counts: dict[str, int] = {}
        for n in names:
            counts[n] = counts.get(n, 0) + 1
        names = [
            readable("_".join([*p.resolve().parent.parts[-depth:], p.stem])) if counts[n] > 1 else n
            for p, n in zip(paths, names)
        ]
    seen: dict[str, int] = {}
    out = []
    for n in names:  # still equal (same folder names all the way up): number them
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


def prepare_out_dir(out: str | Path) -> Path:
    """Create the output folder (and its parents) and check that a file can be made in it, before any
    take is converted; ValueError naming the folder and why (read-only, below a file, uncreatable)."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        temp_name(out / "report.json").unlink()
    except OSError as exc:
        raise ValueError(f"cannot write into {out} ({exc.strerror or exc})") from None
    return out


def plan_jobs(inputs: Iterable[str | Path], options: Options, reference: str | Path | None = None,
              duplicates: list[tuple[Path, Path]] | None = None) -> list[Job]:
    """Jobs for every take under ``inputs`` (files, folders recursively), CSV takes paired with references.

    Files inside ``options.out_dir`` are skipped (an output folder inside an input folder is not re-read).
    A file reached under two names (a link) is one take; ``duplicates`` receives ``(skipped, kept)`` names.

    Raises ``FileNotFoundError`` for a missing input and ``ValueError`` when ``reference`` is given
    but the inputs do not hold exactly one CSV take, or when no take is found.
    """
    inputs = [Path(p) for p in inputs]
    out_dir = Path(options.out_dir).resolve()
    files = [f for f in collect_files(inputs, duplicates=duplicates)
             if out_dir not in f.resolve().parents]  # never our own outputs
    csvs = [f for f in files if f.suffix.lower() == ".csv"]
    refs: dict[Path, Path | None] = {}
    if reference is not None:
        reference = Path(reference)
        if not reference.is_file():
            raise FileNotFoundError(f"{reference}: reference file not found")
        if reference.suffix.lower() not in FULL_BODY:
            raise ValueError(f"{reference}: a reference must be a full-body take ({', '.join(FULL_BODY)})")
        if len(csvs) != 1:
            raise ValueError(f"--reference needs exactly one CSV take among the inputs, found {len(csvs)}")
        refs[csvs[0]] = reference
    else:
        for c in csvs:
            refs[c] = find_reference(c)
    used = {r.resolve() for r in refs.values() if r is not None}
    takes = [f for f in files if f.resolve() not in used]
    if not takes:
        raise ValueError("no takes found in " + ", ".join(map(str, inputs))
                         + " (expected .csv, .bvh, .amc or .mvnx files)")
    names = _unique_names(takes)
    return [Job(n, str(f), str(refs[f]) if refs.get(f) else None, options) for n, f in zip(names, takes)]


# --------------------------------------------------------------------------- running

def call_in(module: str, func: str, *args):
    """``module.func(*args)``, imported on first use: a picklable worker that keeps ``bpy`` out of the parent."""
    import importlib

    return getattr(importlib.import_module(module), func)(*args)


#: A take is tried this often when its worker process dies under it (an out-of-memory kill, a crash).
ATTEMPTS = 2
#: ``Result.error`` of a take that Ctrl-C stopped before it was converted.
INTERRUPTED = "interrupted before it was converted"
#: Seconds the workers get to clean up their temporary files after Ctrl-C before they are killed.
STOP_GRACE_S = 3.0
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_jobs`: the workers are stopped; ``results`` holds every job in order,
    those not finished marked :attr:`Result.interrupted`."""

    def __init__(self, results: list[Result]):
        super().__init__("interrupted")
        self.results = results


def die_with_parent(parent_pid: int | None = None) -> None:
    """End this (worker) process when its parent ends, ``kill -9`` included: ``PR_SET_PDEATHSIG`` on
    Linux, and everywhere a daemon thread checking ``os.getppid()`` every second (an orphan is re-parented)."""
    import os
    import signal
    import sys
    import threading

    parent = os.getppid() if parent_pid is None else parent_pid
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl
            pass
    if os.getppid() != parent:  # the parent is already gone
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="sparsepose-parent-watch", daemon=True).start()


def exit_reason(code: int | None) -> str:
    """A worker process's exit code as words (``-9`` → killed by SIGKILL)."""
    import signal

    if code is None:
        return "still running"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"killed by {name}" + (" — out of memory?" if name == "SIGKILL" else "")
    return f"exit code {code}"


_children: set = set()  # worker child processes of subprocess_worker, to stop on Ctrl-C


def subprocess_worker(cmd: Sequence[str], job: Job) -> Result:
    """Convert ``job`` in a child process ``cmd + ["--_worker", JOB.json, RESULT.json]`` (one ``bpy`` each);
    a child that dies without a result is tried once more (:data:`ATTEMPTS`).

    The pool for the Blender executable, whose own Python cannot start a ``bpy`` of its own.
    """
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory(prefix="sparsepose-job-") as tmp:
        jf, rf = Path(tmp) / "job.json", Path(tmp) / "result.json"
        jf.write_text(json.dumps(asdict(job)))
        for _attempt in range(ATTEMPTS):
            proc = subprocess.Popen([*cmd, "--_worker", str(jf), str(rf)], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            _children.add(proc)
            try:
                out, err = proc.communicate()
            finally:
                _children.discard(proc)
            if rf.is_file():
                return Result(**json.loads(rf.read_text()))
            if proc.returncode == 0:
                break  # it ran and wrote nothing: trying again would not help
        tail = (err or out or "").strip().splitlines()[-1:] or ["no output"]
        return Result.failed(job, f"worker process died ({exit_reason(proc.returncode)}): {tail[0]}")


def run_jobs(
    jobs: Sequence[Job], worker: Callable[[Job], Result], n_jobs: int = 1, *,
    initializer: Callable | None = None, initargs: tuple = (), on_result: Callable[[Result, int, int], None] | None = None,
    threads: bool = False,
) -> list[Result]:
    """Convert every job; results in job order. ``on_result(result, done, total)`` as each finishes.

    ``n_jobs == 1``: in this process. Otherwise ``n_jobs`` worker processes from a *spawn* context
    (each a fresh interpreter with its own ``bpy``; ``initializer(*initargs)`` runs once in each), each
    converting one whole take at a time (:func:`_run_processes`): a worker that dies costs only its
    take, which is tried once more in a new worker; the workers die with this process.
    ``threads``: a thread pool instead, for workers that start their own process (:func:`subprocess_worker`).

    Ctrl-C stops the workers (their temporary files are removed) and raises :class:`Interrupted` with
    the results so far.
    """
    results: list[Result | None] = [None] * len(jobs)
    total = len(jobs)
    done = 0

    def finish(i: int, r: Result) -> None:
        nonlocal done
        results[i] = r
        done += 1
        if on_result is not None:
            on_result(r, done, total)

    try:
        if n_jobs <= 1 or total <= 1:
            _run_here(jobs, worker, initializer, initargs, finish)
        elif threads:
            _run_threads(jobs, worker, min(n_jobs, total), finish)
        else:
            _run_processes(jobs, worker, min(n_jobs, total), initializer, initargs, finish)
    except KeyboardInterrupt:
        raise Interrupted([r if r is not None else Result.failed(j, INTERRUPTED, interrupted=True)
                           for r, j in zip(results, jobs)]) from None
    return results  # type: ignore[return-value]


#: ``active`` from :func:`begin_commit` until the take's result is in (sent by a worker, or handed on in
#: this process): a stop that comes meanwhile waits for it (``deferred`` in a worker).
_COMMIT = {"active": False, "deferred": False}


def begin_commit() -> None:
    """Say that the take's finished outputs are being moved into place: from now a stop (Ctrl-C in this
    process, the parent's SIGTERM in a worker) waits until this take's result is in, so a take whose
    outputs are in place is never reported interrupted."""
    _COMMIT["active"] = True


class _CtrlC:
    """Context manager: Ctrl-C raises KeyboardInterrupt *and* leaves a flag (:meth:`check` raises it
    again), because ``bpy`` runs Python handlers that swallow a KeyboardInterrupt (file loads) and a
    swallowed one must still stop the batch at the next take."""

    def __init__(self):
        import threading

        self.stop = threading.Event()
        self.mine = threading.current_thread() is threading.main_thread()
        self.before = None

    def _on(self, _sig, _frame):
        self.stop.set()
        if not _COMMIT["active"]:  # a take putting its outputs in place ends first; check() stops after it
            raise KeyboardInterrupt

    def __enter__(self) -> "_CtrlC":
        import signal

        if self.mine:
            self.before = signal.signal(signal.SIGINT, self._on)
        return self

    def __exit__(self, *exc) -> None:
        import signal

        if self.mine:
            signal.signal(signal.SIGINT, self.before)

    def check(self) -> None:
        if self.stop.is_set():
            raise KeyboardInterrupt


def _run_here(jobs: Sequence[Job], worker, initializer, initargs, finish) -> None:
    """In this process; Ctrl-C also stops after the take it came in (:class:`_CtrlC`)."""
    with _CtrlC() as ctrl_c:
        if initializer is not None:
            initializer(*initargs)
        for i, job in enumerate(jobs):
            ctrl_c.check()
            result = _guarded(worker, job)
            _COMMIT["active"] = False
            finish(i, result)
        ctrl_c.check()


def _run_threads(jobs: Sequence[Job], worker: Callable[[Job], Result], n: int, finish) -> None:
    pool = ThreadPoolExecutor(max_workers=n)
    try:
        futures = {pool.submit(_guarded, worker, job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            finish(futures[fut], fut.result())
    except KeyboardInterrupt:
        for proc in list(_children):  # each thread waits on its child: stop them so the threads end
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _process_main(conn, parent_pid: int, worker, initializer, initargs) -> None:
    """A worker process: jobs ``(index, job)`` from ``conn``, results back, until None or the parent is gone."""
    import signal

    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the workers

    def stop(_sig, _frame):  # the parent's stop: unwind, so a take's temporary files are deleted
        if _COMMIT["active"]:
            _COMMIT["deferred"] = True  # its outputs are in place: the result is sent first
            return
        raise SystemExit(143)

    signal.signal(signal.SIGTERM, stop)
    if initializer is not None:
        initializer(*initargs)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        i, job = msg
        result = _guarded(worker, job)
        _send(conn, (i, result))
        _COMMIT["active"] = False
        if _COMMIT["deferred"]:
            raise SystemExit(143)


def _run_processes(jobs: Sequence[Job], worker, n: int, initializer, initargs, finish) -> None:
    """``n`` worker processes, each given one job at a time, so a death is charged to the job it ran."""
    import os
    from collections import deque
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context("spawn")
    todo = deque(range(len(jobs)))
    tries = [0] * len(jobs)
    busy: dict = {}  # process → (connection, job index)
    idle: list = []

    def give(proc, conn) -> None:
        if not todo:
            _send(conn, None)
            idle.append(proc)
            return
        i = todo.popleft()
        tries[i] += 1
        busy[proc] = (conn, i)
        if not _send(conn, (i, jobs[i])):
            proc.kill()  # a pipe already broken: the death below puts the job back

    def start() -> None:
        mine, theirs = ctx.Pipe()
        proc = ctx.Process(target=_process_main, args=(theirs, os.getpid(), worker, initializer, initargs),
                           name="sparsepose-batch-worker", daemon=True)
        proc.start()
        theirs.close()
        give(proc, mine)

    with _CtrlC() as ctrl_c:
        try:
            for _ in range(min(n, len(todo))):
                start()
            while busy:
                ctrl_c.check()
                ready = set(wait([c for c, _ in busy.values()] + [p.sentinel for p in busy]))
                for proc, (conn, i) in list(busy.items()):
                    if conn not in ready and proc.sentinel not in ready:
                        continue
                    got = _recv(conn)
                    if got is not None:
                        del busy[proc]
                        finish(*got)
                        give(proc, conn)
                    elif proc.sentinel in ready or conn in ready:  # EOF or exited: it died with job i
                        del busy[proc]
                        proc.join()
                        conn.close()
                        if tries[i] < ATTEMPTS:
                            todo.appendleft(i)
                        else:
                            finish(i, Result.failed(jobs[i], f"worker process died converting this take "
                                                             f"({exit_reason(proc.exitcode)}), also when tried again"))
                        if todo and len(busy) < n:
                            start()
        except KeyboardInterrupt:
            for proc in busy:
                proc.terminate()  # SIGTERM: the worker unwinds and deletes its temporary files
            deadline = time.monotonic() + STOP_GRACE_S
            for proc in busy:
                proc.join(max(0.0, deadline - time.monotonic()))
            for conn, _ in list(busy.values()):  # a take converted as the stop came counts; a failure now is the stop's
                got = _recv(conn)
                if got is not None and got[1].ok:
                    finish(*got)
            raise
        finally:
            for proc in list(busy) + idle:
                proc.join(0.5 if proc in idle else 0.0)
                if proc.is_alive():
                    proc.kill()
                    proc.join()


def _send(conn, msg) -> bool:
    try:
        conn.send(msg)
        return True
    except (OSError, ValueError):
        return False


def _recv(conn):
    """The worker's result if one is waiting on ``conn``, else None (nothing yet, or the pipe is closed)."""
    try:
        return conn.recv() if conn.poll() else None
    except (EOFError, OSError):
        return None


def _guarded(worker: Callable[[Job], Result], job: Job) -> Result:
    """``worker(job)``, any exception turned into a failed result naming the file."""
    t0 = time.perf_counter()
    try:
        return worker(job)
    except Exception as exc:  # noqa: BLE001 - one bad take never stops the batch
        return Result.failed(job, describe_error(exc), time.perf_counter() - t0)


def describe_error(exc: BaseException) -> str:
    """A one-line reason: a ``TakeError``'s own text (it names the file), else the type and message."""
    from .core.take import TakeError

    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if isinstance(exc, TakeError):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


# --------------------------------------------------------------------------- progress and reports

def progress_line(r: Result, done: int, total: int) -> str:
    """``[3/10] walk: 600 frames, 2.1 s, knee error 9.4 cm`` (or the reason it failed)."""
    head = f"[{done}/{total}] {r.name}"
    if not r.ok:
        where = "" if r.error and r.source in r.error else f" ({r.source})"
        return f"{head}: FAILED{where}: {r.error}"
    err = NO_REFERENCE if r.knee_error_m is None else f"knee error {r.knee_error_m * 100:.1f} cm"
    return f"{head}: {r.frames} frames, {r.seconds:.1f} s, {err}"


def summary_line(results: Sequence[Result], seconds: float, out_dir: str | Path) -> str:
    ok = sum(r.ok for r in results)
    failed = sum(r.status == "failed" for r in results)
    stopped = sum(r.interrupted for r in results)
    tail = ", ".join(([f"{failed} failed"] if failed else []) + ([f"{stopped} interrupted"] if stopped else []))
    tail = f" ({tail})" if tail else ""
    return f"converted {ok} of {len(results)} takes{tail} in {seconds:.1f} s; outputs in {out_dir}"


def exit_code(results: Sequence[Result]) -> int:
    if any(r.interrupted for r in results):
        return EXIT_INTERRUPTED
    return EXIT_OK if all(r.ok for r in results) else EXIT_SOME_FAILED


def report_dict(results: Sequence[Result], options: Options, seconds: float | None = None) -> dict:
    """The ``report.json`` content: the run's options and one entry per take (job order)."""
    takes = []
    for r in results:
        d = asdict(r)
        d["status"] = r.status
        if r.ok and r.metrics is None:
            d["metrics"] = NO_REFERENCE
        takes.append(d)
    opts = {k: v for k, v in asdict(options).items() if k != "out_dir"}
    out = {"sparsepose_batch_report": REPORT_VERSION, "options": opts, "takes": takes,
           "converted": sum(r.ok for r in results), "failed": sum(r.status == "failed" for r in results)}
    if any(r.interrupted for r in results):
        out["interrupted"] = sum(r.interrupted for r in results)
    if seconds is not None:
        out["seconds"] = seconds
    return out


def report_csv_text(results: Sequence[Result]) -> str:
    """The ``report.csv`` content: one row per take; metric cells empty and ``reference`` = "no reference" without one."""
    extra = []
    for r in results:
        for k in (r.metrics or {}):
            if k not in METRIC_COLUMNS and k not in extra:
                extra.append(k)
    metric_cols = list(METRIC_COLUMNS) + extra
    cols = ["name", "status", "source", "reference", "frames", "duration_s", "fps", "mode", "strength",
            *metric_cols, "seconds", "error"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in results:
        m = r.metrics or {}
        row = [r.name, r.status, r.source,
               r.reference or (NO_REFERENCE if r.ok and r.metrics is None else ""),
               r.frames, f"{r.duration_s:.4f}", f"{r.fps:g}", r.mode,
               "" if r.strength is None else f"{r.strength:.6g}"]
        row += ["" if m.get(k) is None else f"{float(m[k]):.6g}" for k in metric_cols]
        row += [f"{r.seconds:.3f}", r.error or ""]
        w.writerow([readable(c) if isinstance(c, str) else c for c in row])  # UTF-8 even for odd file names
    return buf.getvalue()


def write_reports(out_dir: str | Path, results: Sequence[Result], options: Options,
                  seconds: float | None = None) -> tuple[Path, Path]:
    """Write ``report.json`` and ``report.csv`` into ``out_dir`` (atomically). Returns both paths."""
    out_dir = Path(out_dir)
    j = write_text_atomic(out_dir / "report.json",
                          json.dumps(report_dict(results, options, seconds), indent=1, default=_json_default) + "\n")
    c = write_text_atomic(out_dir / "report.csv", report_csv_text(results))
    return j, c


def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
