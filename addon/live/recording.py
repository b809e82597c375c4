"""Recording: every frame kept in memory and journaled to a four-sensor CSV as it arrives.

The journal is the project's sensor CSV (``time,Pelvis.w,Pelvis.x,…,RightForeArm.z``): ``time`` is
device time in seconds from the first recorded frame, the quaternions are the calibrated global
segment orientations (core frame), a missing sample leaves its four cells empty (docs/recording_csv.md;
``readers.read_take`` reads it). When the sensors send acceleration (a frame before Record carried it), the
journal adds ``Pelvis.ax,…,RightForeArm.az`` after the quaternions: the specific force in the calibrated
segment frames, m/s², three empty cells where a sample has none. It is append-only: whole rows are written at least once a second
and fsync'ed, so a crash loses at most a second and the file always ends with a complete row (a full
disk included: the file is cut back to its last whole row and the rows are written when it can be).
The calibration goes beside it as ``<stem>.calibration.json`` (the CSV has no comment lines).
"""
from __future__ import annotations

import bisect
import itertools
import json
import os
import threading
import time
from pathlib import Path

import numpy as np

from ..core import body
from ..core import rotations as rot
from ..core.take import Take, TakeError, add_note, resample

COLUMNS: tuple[str, ...] = ("time",) + tuple(f"{s}.{c}" for s in body.SENSORS for c in "wxyz")
HEADER = ",".join(COLUMNS)
ACC_COLUMNS: tuple[str, ...] = tuple(f"{s}.{c}" for s in body.SENSORS for c in ("ax", "ay", "az"))
#: The journal's header when it carries acceleration.
HEADER_ACC = ",".join(COLUMNS + ACC_COLUMNS)


def calibration_path(csv_path: str | Path) -> Path:
    """The calibration sidecar of a journal: ``take.csv`` → ``take.calibration.json``."""
    p = Path(csv_path)
    return p.with_name(p.stem + ".calibration.json")


def next_take_path(folder: str | Path, stem: str = "take") -> Path:
    """``folder/stem_001.csv``, the first number not taken yet."""
    folder = Path(folder)
    i = 1
    while (folder / f"{stem}_{i:03d}.csv").exists():
        i += 1
    return folder / f"{stem}_{i:03d}.csv"


def format_row(t: float, quats: np.ndarray, valid: np.ndarray, acc: np.ndarray | None = None) -> str:
    """One CSV row (no newline): time (µs resolution) and 20 cells, empty where invalid; with ``acc [5, 3]``
    15 more (m/s², 5 decimals), empty where NaN."""
    cells = [f"{t:.6f}"]
    for q, ok in zip(quats, valid):
        cells.extend([f"{v:.7f}" for v in q] if ok else ["", "", "", ""])
    if acc is not None:
        for a in acc:
            cells.extend([f"{v:.5f}" for v in a] if np.isfinite(a).all() else ["", "", ""])
    return ",".join(cells)


class Journal:
    """Append-only CSV writer: rows are collected and written, whole lines in one write, at least
    every ``flush_s`` seconds (then fsync'ed), so the file on disk always ends with a complete row.

    A write that fails (disk full, a removed drive) never raises: the file is cut back to its last
    whole row, the rows stay pending and the next flush tries again; :attr:`error` says what failed
    and :meth:`problem` what the journal holds (the recording in memory is complete either way).
    Safe across threads (the pipeline thread writes and flushes, the one that stops the recording closes):
    two flushes at once would write the same pending rows twice.
    """

    def __init__(self, path: str | Path, flush_s: float = 1.0, fsync: bool = True, acceleration: bool = False):
        self._lock = threading.RLock()
        self.path = Path(path)
        self.header = HEADER_ACC if acceleration else HEADER
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() and self.path.stat().st_size > 0:
            raise FileExistsError(f"{self.path} already holds a take (choose a new name, e.g. with next_take_path)")
        self._f = open(self.path, "ab", buffering=0)
        self._pending: list[str] = [self.header + "\n"]
        self._pending_rows = 0
        self._size = 0          # bytes on disk, all whole lines
        self.flush_s = float(flush_s)
        self.fsync = fsync
        self._last_flush = time.monotonic()
        self.rows = 0           # rows written to the journal (on disk or pending)
        self.rows_on_disk = 0
        self.error = ""         # the failing write's error while the journal is behind, else ""
        self.first_error: tuple[int, str] | None = None  # (rows on disk, error) when a write first failed
        self.flush()

    def write(self, t: float, quats: np.ndarray, valid: np.ndarray, acc: np.ndarray | None = None) -> None:
        """One row; ``acc`` is written only by a journal opened with ``acceleration``."""
        if self.header == HEADER_ACC and acc is None:
            acc = np.full((len(body.SENSORS), 3), np.nan)
        row = format_row(t, quats, valid, acc if self.header == HEADER_ACC else None) + "\n"
        with self._lock:
            self._pending.append(row)
            self._pending_rows += 1
            self.rows += 1
            self.maybe_flush()

    def problem(self) -> str:
        """What went wrong writing the journal ('' when nothing did)."""
        if self.first_error is None:
            return ""
        row, err = self.first_error
        if self.error:
            return (f"the journal {self.path} could not be written from row {row + 1} on ({self.error}): it holds "
                    f"the first {self.rows_on_disk} of the take's {self.rows} rows, whole rows only")
        return f"the journal {self.path} fell behind at row {row + 1} ({err}) and caught up: it is complete"

    def maybe_flush(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        with self._lock:
            if now - self._last_flush >= self.flush_s:
                self._flush()
                self._last_flush = now

    def flush(self) -> None:
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        if self._f.closed or not self._pending:
            return
        data = "".join(self._pending).encode("ascii")  # one byte per character: item k ends at cum[k]
        view = memoryview(data)
        done = 0
        try:
            while done < len(data):
                done += self._f.write(view[done:])
        except OSError as exc:  # disk full, drive gone: keep the whole rows that made it, cut the rest off
            self.error = exc.strerror or str(exc)
            if self.first_error is None:
                self.first_error = (self.rows_on_disk, self.error)
            whole = bisect.bisect_right(list(itertools.accumulate(map(len, self._pending))), done)
            self._written(whole, sum(map(len, self._pending[:whole])))
            try:
                os.ftruncate(self._f.fileno(), self._size)
            except OSError:
                pass  # the readers drop a cut last row (with a note)
            return
        self._written(len(self._pending), len(data))
        self.error = ""
        if self.fsync:
            try:
                os.fsync(self._f.fileno())
            except OSError:
                pass

    def _written(self, items: int, size: int) -> None:
        """The first ``items`` pending lines (``size`` bytes) are on disk."""
        rows = items - (1 if self._pending and self._pending[0] == self.header + "\n" else 0)
        self._size += size
        self.rows_on_disk += max(0, rows)
        self._pending_rows -= max(0, rows)
        del self._pending[:items]

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._flush()
                try:
                    self._f.close()
                except OSError:
                    pass


class Recorder:
    """Frames of one take: in memory and in the journal (when a path is given)."""

    def __init__(self, path: str | Path | None = None, calibration: dict | None = None,
                 meta: dict | None = None, flush_s: float = 1.0, acceleration: bool = False):
        self.journal = Journal(path, flush_s, acceleration=acceleration) if path is not None else None
        self.acceleration = acceleration
        self.meta = dict(meta or {})
        self.calibration = calibration
        self.calibration_error = ""
        if path is not None and calibration is not None:
            try:
                calibration_path(path).write_text(json.dumps(calibration, indent=1))
            except OSError as exc:  # the calibration also travels in the take's meta
                self.calibration_error = f"{calibration_path(path).name} could not be written ({exc.strerror or exc})"
        self._t: list[float] = []
        self._q: list[np.ndarray] = []
        self._v: list[np.ndarray] = []
        self._a: list[np.ndarray] = []
        self._t0: float | None = None

    @property
    def n_frames(self) -> int:
        return len(self._t)

    def add(self, device_time_s: float, quats: np.ndarray, valid: np.ndarray, acc: np.ndarray | None = None) -> None:
        """One frame: calibrated global orientations ``[5, 4]``, ``valid [5]`` and, when recording acceleration,
        the calibrated accelerometer readings ``acc [5, 3]`` (m/s², NaN where missing; None: none this frame)."""
        if self._t0 is None:
            self._t0 = device_time_s
        t = round(device_time_s - self._t0, 6)  # the journal's resolution: memory and file hold equal values
        if self._t and t <= self._t[-1]:
            return  # device time must increase; a repeated stamp is not a new frame
        q = np.round(np.where(valid[:, None], quats, rot.identity()), 7)
        self._t.append(t)
        self._q.append(q)
        self._v.append(np.array(valid, bool))
        a = None
        if self.acceleration:
            a = np.full((len(body.SENSORS), 3), np.nan) if acc is None else np.round(np.asarray(acc, float), 5)
            self._a.append(a)
        if self.journal is not None:
            self.journal.write(t, q, valid, a)

    def tick(self, now: float | None = None) -> None:
        """Flush when due even if no frame arrives."""
        if self.journal is not None:
            self.journal.maybe_flush(now)

    def close(self) -> None:
        if self.journal is not None:
            self.journal.close()

    def raw_take(self, name: str = "live") -> Take:
        """The frames as recorded, on device time (``time_s``), at the measured mean rate."""
        t = np.asarray(self._t, float)
        q = np.stack(self._q) if self._q else np.zeros((0, len(body.SENSORS), 4))
        v = np.stack(self._v) if self._v else np.zeros((0, len(body.SENSORS)), bool)
        fps = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 60.0
        meta = dict(self.meta, format="live", calibration=self.calibration)
        if self.journal is not None:
            meta["journal_complete"] = not self.journal.error
            if self.journal.problem():
                add_note(meta, self.journal.problem() + "; the take in memory is complete")
        if self.calibration_error:
            add_note(meta, self.calibration_error)
        src = "" if self.journal is None else str(self.journal.path)
        acc = None
        if self.acceleration:
            acc = np.stack(self._a) if self._a else np.zeros((0, len(body.SENSORS), 3))
        return Take(name=name, fps=float(fps), sensor_quats=q, sensor_valid=v, time_s=t, source=src, meta=meta,
                    sensor_acc=acc)

    def take(self, fps: float, name: str = "live") -> Take:
        """The recording resampled to ``fps`` from device time (:func:`..take.resample`)."""
        raw = self.raw_take(name)
        if raw.n_frames == 0:
            return raw
        return resample(raw, fps)


def read_journal(path: str | Path) -> Take:
    """A journal back as a raw take (device time); for crash recovery and tests.

    The project's sensor CSV reader (``readers.read_take``) reads the same file; this one only
    knows the journal's exact columns.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.splitlines()
    if not lines or lines[0].strip() not in (HEADER, HEADER_ACC):
        raise TakeError(f"not a SparsePose journal (expected the header {HEADER[:40]}…)", path, line=1)
    n_col = len(lines[0].strip().split(","))
    rows = [ln.split(",") for ln in lines[1:] if ln.strip()]
    notes: list[str] = []
    if rows and (len(rows[-1]) != n_col or not text.endswith("\n")):
        rows = rows[:-1]  # a crash can cut the last line
        notes.append(f"the last row (line {len(rows) + 2}) is cut short (the recording stopped mid-write): dropped")
    cells = np.array([[c if c else "nan" for c in r] for r in rows if len(r) == n_col], dtype=float)
    cells = cells.reshape(-1, n_col)
    t = cells[:, 0]
    q = cells[:, 1:len(COLUMNS)].reshape(-1, len(body.SENSORS), 4)
    acc = cells[:, len(COLUMNS):].reshape(-1, len(body.SENSORS), 3) if n_col > len(COLUMNS) else None
    valid = np.isfinite(q).all(-1)
    q = np.where(valid[..., None], q, rot.identity())
    fps = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 60.0
    cal = calibration_path(path)
    meta = {"format": "live", "calibration": json.loads(cal.read_text()) if cal.exists() else None}
    if notes:
        meta["notes"] = notes
    return Take(name=path.stem, fps=float(fps), sensor_quats=q, sensor_valid=valid, time_s=t, source=str(path), meta=meta,
                sensor_acc=acc)
