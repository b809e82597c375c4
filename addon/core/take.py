"""The one data model every reader returns and every consumer takes."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import body
from . import rotations as rot


#: Plausible time between frames (s), 10 kHz … 1 Hz. Outside it a frame time or a time column is a
#: mistake (milliseconds read as seconds, a typo), and a resampled take would have millions of frames, or one.
FRAME_TIME_RANGE_S = (1e-4, 1.0)
#: A step between samples longer than ``GAP_FACTOR`` median steps (and at least ``GAP_MIN_S``) is a gap:
#: resampled frames inside it are invalid (the filter predicts through them), never interpolated.
GAP_FACTOR = 4.0
GAP_MIN_S = 0.1
#: A gap longer than this (s: a long unplug, a device restart, a bad timestamp) is cut to this length,
#: so a resampled take has at most ``MAX_GAP_S × fps`` frames per source sample.
MAX_GAP_S = 5.0


#: A root position beyond this (m) is corruption (the readers check their raw values; this is the backstop).
MAX_POSITION_M = 1e5


def readable(text: str) -> str:
    """``text`` as valid UTF-8: bytes a file name holds that are not UTF-8 (Linux keeps them as surrogates)
    become U+FFFD, so Blender (which refuses surrogates), the console and report.csv can show it."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "replace")


class TakeError(ValueError):
    """Bad input, with a message meant for the user: the file, the line or frame, what was expected.

    ``path`` keeps the file's real name; the message shows it :func:`readable`."""

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None, frame: int | None = None):
        where = ""
        if path is not None:
            where = readable(str(path))
            if line is not None:
                where += f", line {line}"
            if frame is not None:
                where += f", frame {frame}"
            where += ": "
        super().__init__(where + message)
        self.path = None if path is None else str(path)
        self.line = line
        self.frame = frame


@dataclass
class Take:
    """A recording or a full-body reference, in the core frame (see :mod:`body`).

    Attributes (``F`` frames):
        name: a short name, usually the file stem.
        fps: frame rate in Hz.
        segment_quats: ``[F, 23, 4]`` global segment orientations (full-body reference), or None.
        root_pos_m: ``[F, 3]`` pelvis origin in metres, or None.
        offsets_m: ``[23, 3]`` the subject's T-pose segment offsets, or None (use :func:`body.default_offsets`).
        sensor_quats: ``[F, 5, 4]`` sensor orientations in :data:`body.SENSORS` order, or None.
        sensor_valid: ``[F, 5]`` False where a sensor dropped out (its quaternion is then not to be used).
        sensors_pelvis_relative: True when the recording had no pelvis sensor, so the limb
            sensors are already pelvis-relative and the pelvis row is the identity.
        time_s: ``[F]`` timestamps (device time for recordings), or None for a uniform grid.
        sensor_acc: ``[F, 5, 3]`` the sensors' accelerometers (specific force ``a − g``, m/s², in the frame
            each sensor quaternion rotates from, so ``rotate(q, a)`` is the world specific force, +9.81 up at
            rest), NaN where missing; None when the recording has no acceleration (docs/accelerometers.md).
        source: the file it came from.
        meta: anything else a reader wants to keep (format, skeleton convention, units).
    """

    name: str
    fps: float
    segment_quats: np.ndarray | None = None
    root_pos_m: np.ndarray | None = None
    offsets_m: np.ndarray | None = None
    sensor_quats: np.ndarray | None = None
    sensor_valid: np.ndarray | None = None
    sensors_pelvis_relative: bool = False
    time_s: np.ndarray | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)
    sensor_acc: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        for a in (self.segment_quats, self.sensor_quats, self.root_pos_m):
            if a is not None:
                return int(a.shape[0])
        return 0

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps if self.fps > 0 else 0.0

    @property
    def has_reference(self) -> bool:
        return self.segment_quats is not None

    def offsets(self, height_m: float | None = None) -> np.ndarray:
        """The take's own offsets, or the default body (scaled to ``height_m`` when given)."""
        if self.offsets_m is not None and height_m is None:
            return self.offsets_m
        if self.offsets_m is not None:
            return body.scale_offsets_to_height(self.offsets_m, height_m)
        return body.default_offsets(height_m or body.DEFAULT_HEIGHT_M)

    def sensors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(quats [F, 5, 4], valid [F, 5])``: the recorded sensors, or virtual ones from the reference."""
        if self.sensor_quats is not None:
            valid = self.sensor_valid if self.sensor_valid is not None else np.ones(self.sensor_quats.shape[:2], bool)
            return self.sensor_quats, valid
        if self.segment_quats is None:
            raise TakeError("the take has neither sensor orientations nor a full-body reference", self.source)
        q = self.segment_quats[:, body.SENSOR_SEGMENTS]
        return q, np.ones(q.shape[:2], bool)

    def validate(self) -> "Take":
        """Check shapes, finiteness and unit norms; normalise near-unit quaternions; make the name
        :func:`readable`. Returns self."""
        self.name = readable(self.name)
        if self.n_frames == 0:
            raise TakeError("the take has no frames (expected at least one)", self.source)
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise TakeError(f"frame rate must be positive, got {self.fps}", self.source)
        lo, hi = FRAME_TIME_RANGE_S
        if not 1.0 / hi <= self.fps <= 1.0 / lo:
            raise TakeError(f"frame rate {self.fps:g} Hz is implausible (expected {1 / hi:g}…{1 / lo:g} Hz)",
                            self.source)
        if self.root_pos_m is not None:
            bad = ~(np.abs(self.root_pos_m) <= MAX_POSITION_M).all(-1)  # NaN fails too
            if bad.any():
                f = int(np.argmax(bad))
                raise TakeError(f"root position {self.root_pos_m[f]} m is not finite or implausible (expected "
                                f"|x| ≤ {MAX_POSITION_M:g} m)", self.source, frame=f)
        if self.segment_quats is not None:
            self.segment_quats = check_quats(self.segment_quats, self.source, "segment orientation")
        if self.sensor_quats is not None:
            if self.sensor_valid is None:
                self.sensor_valid = np.isfinite(self.sensor_quats).all(-1)
            q = np.where(self.sensor_valid[..., None], self.sensor_quats, rot.identity())
            self.sensor_quats = check_quats(q, self.source, "sensor orientation")
        if self.sensor_acc is not None:
            self.sensor_acc = check_acc(self.sensor_acc, self.n_frames, self.source)
        return self

    def slice(self, start: int, stop: int) -> "Take":
        """Frames ``start:stop`` as a new take (arrays are views)."""
        sl = slice(start, stop)
        pick = lambda a: None if a is None else a[sl]  # noqa: E731
        return replace(
            self, segment_quats=pick(self.segment_quats), root_pos_m=pick(self.root_pos_m),
            sensor_quats=pick(self.sensor_quats), sensor_valid=pick(self.sensor_valid), time_s=pick(self.time_s),
            sensor_acc=pick(self.sensor_acc),
        )


def add_note(meta: dict, text: str) -> dict:
    """Append ``text`` to ``meta["notes"]`` (what a reader or resampling did that the user should know:
    it reaches the import report and the batch report). Returns ``meta``."""
    meta.setdefault("notes", []).append(text)
    return meta


def notes(meta: dict | None) -> list[str]:
    """The notes in a take's ``meta`` (see :func:`add_note`)."""
    return list((meta or {}).get("notes", []))


#: An accelerometer sample beyond this magnitude (m/s², 100 g) is corruption, not motion (sensors clip at 16 g).
MAX_ACC_M_S2 = 981.0


def check_acc(acc: np.ndarray, n_frames: int, source: str) -> np.ndarray:
    """``sensor_acc [F, 5, 3]`` (m/s², NaN = missing) checked: the shape, no inf, nothing beyond
    :data:`MAX_ACC_M_S2`. A TakeError names the frame and the sensor otherwise."""
    a = np.asarray(acc, dtype=float)
    if a.shape != (n_frames, len(body.SENSORS), 3):
        raise TakeError(f"sensor acceleration has shape {a.shape} (expected [{n_frames}, {len(body.SENSORS)}, 3])",
                        source)
    bad = np.isinf(a) | (np.abs(np.nan_to_num(a)) > MAX_ACC_M_S2)
    if bad.any():
        f, k = (int(v) for v in np.argwhere(bad)[0][:2])
        raise TakeError(f"{body.SENSORS[k]} acceleration {a[f, k]} m/s² is infinite or implausible (expected "
                        f"|a| ≤ {MAX_ACC_M_S2:g} m/s², NaN where missing)", source, frame=f)
    return a


def check_frame_time(dt: float, path: str | Path | None = None, *, line: int | None = None,
                     frame: int | None = None, what: str = "frame time", hint: str = "") -> float:
    """``dt`` (s) when it is within :data:`FRAME_TIME_RANGE_S`, else a :class:`TakeError` naming ``what``
    (and ``hint``, appended)."""
    lo, hi = FRAME_TIME_RANGE_S
    if not (np.isfinite(dt) and lo <= dt <= hi):
        raise TakeError(f"{what} {dt:g} s is implausible (expected {lo:g}…{hi:g} s between frames, "
                        f"{1 / hi:g}…{1 / lo:g} Hz){hint}", path, line=line, frame=frame)
    return float(dt)


#: A frame time within this relative distance of ``1/N`` s (N whole) is that rate rounded by the exporter:
#: files write 0.016667 for 60 Hz (20 ppm off), .0083333 for 120 Hz, 0.041667 for 24 Hz. A real clock
#: off by more (59.94 Hz NTSC video: 1,000 ppm) keeps its own rate.
NOMINAL_RATE_PPM = 50.0


def nominal_fps(frame_time_s: float) -> float:
    """The take's rate for a written frame time: the whole rate it rounds (:data:`NOMINAL_RATE_PPM`), else
    ``1 / frame_time_s``. Without this, 0.016667 s would be resampled from 59.9988 to 60 Hz: every frame
    of the take interpolated between two source frames (a slight low-pass), 3 frames added per hour."""
    fps = 1.0 / float(frame_time_s)
    whole = round(fps)
    return float(whole) if whole >= 1 and abs(whole * frame_time_s - 1.0) <= NOMINAL_RATE_PPM * 1e-6 else fps


def check_quats(q: np.ndarray, source: str, what: str, tolerance: float = 0.05) -> np.ndarray:
    """Normalise quaternions ``[F, ..., 4]`` whose norm is within ``tolerance`` of 1; raise otherwise."""
    q = np.asarray(q, dtype=float)
    n = np.sqrt(np.einsum("...i,...i->...", q, q))  # NaN or inf in any component makes the norm so too
    if not np.isfinite(n).all():
        bad = ~np.isfinite(q).all(-1)
        if bad.any():
            f = int(np.argwhere(bad)[0][0])
            raise TakeError(f"{what} is not a finite number (expected a unit quaternion w, x, y, z)", source,
                            frame=f)
        n = np.linalg.norm(q, axis=-1)  # finite but too large to square: the norm check below names it
    off = np.abs(n - 1.0) > tolerance
    if off.any():
        f = int(np.argwhere(off)[0][0])
        raise TakeError(
            f"{what} has norm {n[off][0]:.3f} (expected a unit quaternion, norm 1 ± {tolerance})", source, frame=f
        )
    return q / n[..., None]


@dataclass(frozen=True)
class SampleMap:
    """Where each sample of a new time grid falls on the old one: between ``i0[k]`` and ``i1[k]`` at ``w[k]``.

    The one resampling rule (slerp for orientations, linear for everything else) for takes
    (:func:`resample`) and for baking onto a scene's frame grid.
    """

    i0: np.ndarray
    i1: np.ndarray
    w: np.ndarray

    @classmethod
    def between(cls, t_src: np.ndarray, t_dst: np.ndarray) -> "SampleMap":
        """Source times ``t_src [N]`` (increasing, N ≥ 2) → targets ``t_dst [M]`` (clipped to the source span)."""
        n = len(t_src)
        i1 = np.clip(np.searchsorted(t_src, t_dst, side="right"), 1, n - 1)
        i0 = i1 - 1
        span = np.maximum(t_src[i1] - t_src[i0], 1e-12)
        return cls(i0, i1, np.clip((t_dst - t_src[i0]) / span, 0.0, 1.0))

    @classmethod
    def uniform(cls, fps_src: float, fps_dst: float, n_frames: int) -> "SampleMap":
        """``n_frames`` at ``fps_src`` shown at ``fps_dst`` (:func:`grid` of the take's duration); identity when equal."""
        if n_frames < 2 or abs(fps_src - fps_dst) < 1e-9:
            idx = np.arange(n_frames)
            return cls(idx, idx, np.zeros(n_frames))
        t_src = np.arange(n_frames) / float(fps_src)
        return cls.between(t_src, grid(t_src[-1], fps_dst))

    @property
    def n(self) -> int:
        return len(self.w)

    def quats(self, q: np.ndarray | None) -> np.ndarray | None:
        """Orientations ``[F, ..., 4]`` on the new grid (slerp)."""
        return None if q is None else rot.slerp(q[self.i0], q[self.i1], self.w.reshape((-1,) + (1,) * (q.ndim - 2)))

    def linear(self, p: np.ndarray | None) -> np.ndarray | None:
        """Any ``[F, ...]`` array on the new grid (linear)."""
        return None if p is None else p[self.i0] + (p[self.i1] - p[self.i0]) * self.w.reshape((-1,) + (1,) * (p.ndim - 1))

    def valid(self, v: np.ndarray | None) -> np.ndarray | None:
        """A sample is valid when both neighbours are."""
        return None if v is None else v[self.i0] & v[self.i1]


def grid(t_end: float, fps: float) -> np.ndarray:
    """Uniform times ``0, 1/fps, …`` up to ``t_end``; a last sample within a thousandth of a frame of the
    end still counts (CSV times are rounded)."""
    return np.minimum(np.arange(int(np.floor(t_end * fps + 1e-3)) + 1) / fps, t_end)


def cut_gaps(t: np.ndarray) -> tuple[np.ndarray, float, list[str]]:
    """Increasing source times ``t [N]`` (from 0) → ``(times, gap_s, notes)`` for resampling.

    Steps longer than :data:`MAX_GAP_S` are cut to it (the times after them move earlier); ``gap_s``
    is the step beyond which resampled frames are invalid (see :data:`GAP_FACTOR`); the notes say
    what was found.
    """
    dt = np.diff(t)
    gap_s = max(GAP_MIN_S, GAP_FACTOR * float(np.median(dt)))
    out: list[str] = []
    cut = dt > MAX_GAP_S
    short = (dt > gap_s) & ~cut
    if short.any():
        k = int(np.argmax(np.where(short, dt, 0.0)))
        out.append(f"{int(short.sum())} gap(s) without samples longer than {gap_s:.3g} s (longest {dt[k]:.3g} s "
                   f"at {t[k]:.3f} s): not interpolated, the frames inside are invalid")
    if cut.any():
        k = int(np.argmax(cut))
        more = f" and {int(cut.sum()) - 1} more such jump(s)" if cut.sum() > 1 else ""
        out.append(f"the time jumps by {dt[k]:.6g} s at {t[k]:.3f} s{more} (a device restart or a bad timestamp): "
                   f"cut to {MAX_GAP_S:g} s of invalid frames; the times after it are shifted")
        t = np.concatenate([[0.0], np.cumsum(np.minimum(dt, MAX_GAP_S))])
    return t, gap_s, out


def resample(take: Take, fps: float) -> Take:
    """The take on a uniform grid at ``fps`` Hz (slerp for orientations, linear for positions and accelerations).

    Uses ``take.time_s`` when present (device time), else the take's own uniform grid.
    A sample is invalid in the result when either neighbour was invalid, or when it falls inside a
    gap of the source times; gaps longer than :data:`MAX_GAP_S` are cut (:func:`cut_gaps`, noted in
    ``meta["notes"]``), so the result has at most ``MAX_GAP_S × fps`` frames per source sample.
    """
    n = take.n_frames
    t_src = take.time_s if take.time_s is not None else np.arange(n) / take.fps
    t_src = np.asarray(t_src, dtype=float) - float(t_src[0])
    if n < 2:
        return replace(take, fps=float(fps), time_s=None)
    t_src, gap_s, found = cut_gaps(t_src)
    m = SampleMap.between(t_src, grid(t_src[-1], fps))
    valid = take.sensor_valid
    if valid is None and take.sensor_quats is not None:
        valid = np.ones(take.sensor_quats.shape[:2], bool)
    valid = m.valid(valid)
    if valid is not None and found:
        inside = (t_src[m.i1] - t_src[m.i0] > gap_s) & (m.w > 0.0) & (m.w < 1.0)
        valid[inside] = False
    meta = take.meta
    if found:
        meta = dict(meta, notes=notes(meta) + found)
    acc = m.linear(take.sensor_acc)  # linear; NaN (missing) spreads to the frames next to it, like validity
    if acc is not None and valid is not None:
        acc[~valid] = np.nan  # inside gaps and where the orientation is invalid: no acceleration either
    return replace(
        take, fps=float(fps), segment_quats=m.quats(take.segment_quats), root_pos_m=m.linear(take.root_pos_m),
        sensor_quats=m.quats(take.sensor_quats), sensor_valid=valid, time_s=None, meta=meta, sensor_acc=acc,
    )
