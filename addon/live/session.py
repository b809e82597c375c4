"""LiveSession: port workers → frame assembler → calibration → recording → network + filter → newest pose.

Threads: one :class:`~.worker.PortWorker` per port (pyserial and decoding) and one pipeline
thread (assembly, calibration, journal, network and causal filter). The main thread (Blender's
timer, or a headless loop) only calls :meth:`LiveSession.drain` for the newest result and
:meth:`LiveSession.status`. Nothing here imports bpy.
"""
from __future__ import annotations

import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..core import body
from ..core import rotations as rot
from ..core.features import finite_samples
from ..core.grounding import RootStep
from ..core.take import Take, add_note
from .assembler import Frame, FrameAssembler, frame_from_packet
from .calibration import Calibration, calibrate
from .estimator import Estimator, LiveResampler, choose_for_stream, make_estimator
from .recording import Recorder
from .worker import PortConfig, PortStatus, PortWorker

N = len(body.SENSORS)


@dataclass(slots=True)
class LiveResult:
    """One estimated pose.

    time_s: device time (s). quats ``[23, 4]`` global segment orientations (core frame, w first).
    sensor_quats ``[5, 4]`` calibrated sensor-segment orientations; sensor_valid ``[5]``.
    ok: False when a sensor was missing and the filter predicted. latency_s: newest sample read → result.
    index: running count of results. root_m ``[3]``: the pelvis position (the session's root mode,
    floor at z = 0); contacts ``[2]``: left/right foot contact probability (:mod:`..core.grounding`).
    knee_predicted ``[2]``: the predicted knee error (m, left/right) of this sample, or None (the estimator's
    ``knee_note`` says why; :class:`..core.knee_confidence.KneeStep`).
    """

    time_s: float
    quats: np.ndarray
    sensor_quats: np.ndarray
    sensor_valid: np.ndarray
    ok: bool
    latency_s: float
    index: int
    root_m: np.ndarray | None = None
    contacts: np.ndarray | None = None
    knee_predicted: np.ndarray | None = None


@dataclass
class SessionStatus:
    """A snapshot for the panel / the headless tool."""

    running: bool
    ports: list[PortStatus]
    frames: int = 0
    frames_per_s: float = 0.0
    results: int = 0
    latency_ms: float | None = None
    recording: bool = False
    recorded_frames: int = 0
    journal: str = ""
    calibration: str = "not calibrated"
    estimator: str = ""
    note: str = ""
    late_samples: int = 0
    incomplete_frames: int = 0
    step_ms_p99: float | None = None
    #: why the journal is behind (a full disk), '' when it is not; the recording in memory goes on
    journal_error: str = ""
    #: which model runs and whether it reads the accelerometers (the choice at the first complete frame,
    #: :func:`.estimator.choose_for_stream`), with the samples that reached it without acceleration; ''
    #: when no acceleration model is involved
    acceleration: str = ""
    extra: dict = field(default_factory=dict)

    def lines(self) -> list[str]:
        lat = "-" if self.latency_ms is None else f"{self.latency_ms:.1f} ms"
        head = (f"{self.frames} frames ({self.frames_per_s:.0f}/s), latency {lat}, {self.calibration}"
                + (f", recording {self.recorded_frames} frames → {self.journal}" if self.recording else ""))
        warn = [f"journal not written ({self.journal_error}): the recording is kept in memory, retrying"] \
            if self.journal_error else []
        acc = [self.acceleration] if self.acceleration and self.acceleration != self.note else []
        return [head] + [p.line() for p in self.ports] + ([self.note] if self.note else []) + acc + warn


class _Calibrating:
    def __init__(self, pose: str, seconds: float, heading_offset_deg: float):
        self.pose, self.seconds, self.heading_offset_deg = pose, seconds, heading_offset_deg
        self.q: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.t0: float | None = None


class LiveSession:
    """Live streaming from serial IMUs; see the module docstring.

    ports: one :class:`PortConfig` per port (Xbus: one per sensor with its ``segment``; line
    protocol: a single port). estimator: an :class:`Estimator` (default: :func:`make_estimator`
    with ``model``/``mode``/``strength``, falling back to sensor segments only). Acceleration: at the
    first frame with every sensor valid, the network estimator's model is chosen as the pipeline
    chooses it (:func:`.estimator.choose_for_stream`): an acceleration model runs only when every
    sensor sends acceleration in that frame, else the orientation-only default does (the status note
    says which and why); an acceleration model then gets each sample's calibrated accelerometers, on
    the model's grid like the orientations, and samples without one enter flagged as missing (counted
    in the status). queue_size: results
    kept for :meth:`drain` (oldest dropped). opener: replaces pyserial (tests). pelvis: False for a rig
    without a pelvis sensor (the pelvis is then held at identity and the take is pelvis-relative);
    None: Xbus decides by the ports' segments, the line protocol assumes one. root: ``contacts``
    (root travel from the planted feet) or ``in_place`` (feet on the floor, no travel); the body
    the root is solved on is ``offsets_m`` (default: the default body, as the live armature's).
    """

    def __init__(self, ports: Sequence[PortConfig], *, estimator: Estimator | None = None, model=None,
                 mode: str = "kalman", strength: float | None = None, queue_size: int = 4,
                 opener: Callable | None = None, timeout_s: float = 0.1, retry_s: float = 1.0,
                 no_frame_s: float = 2.0, pelvis: bool | None = None, root: str = "contacts",
                 offsets_m: np.ndarray | None = None):
        if root not in ("contacts", "in_place"):
            raise ValueError(f"live root must be 'contacts' or 'in_place' (got {root!r}; a live stream has no reference)")
        ports = list(ports)
        if not ports:
            raise ValueError("no port given (expected one port per sensor for Xbus, or one for the line protocol)")
        protos = {p.protocol for p in ports}
        if len(protos) != 1:
            raise ValueError(f"all ports must use one protocol (got {', '.join(sorted(protos))})")
        self.protocol = protos.pop()
        if self.protocol == "line" and len(ports) != 1:
            raise ValueError("the line protocol carries every sensor on one port (got %d ports)" % len(ports))
        self._sensor_of_port: list[int] = []
        if self.protocol == "xbus":
            seen = set()
            for p in ports:
                if p.segment not in body.SENSORS:
                    raise ValueError(f"port {p.port}: segment {p.segment!r} is not a sensor segment "
                                     f"(expected one of {', '.join(body.SENSORS)})")
                if p.segment in seen:
                    raise ValueError(f"segment {p.segment} is assigned to two ports")
                seen.add(p.segment)
                self._sensor_of_port.append(body.SENSORS.index(p.segment))
        self.ports = ports
        self.rate_hz = max(p.rate_hz for p in ports)
        if pelvis is None:  # Xbus: is there a Pelvis port; line protocol: assume the rig has one
            pelvis = self.protocol == "line" or "Pelvis" in {p.segment for p in ports}
        self.has_pelvis = bool(pelvis)
        self._opener = opener
        self._retry_s = retry_s
        self._no_frame_s = no_frame_s
        self._timeout_s = timeout_s
        if estimator is None:
            estimator, note = make_estimator(model, mode, strength)
        else:
            note = ""
        self.estimator = estimator
        self.note = note
        self.root_mode = root
        self._root = RootStep(body.default_offsets() if offsets_m is None else offsets_m, estimator.fps)
        self._results: deque[LiveResult] = deque(maxlen=max(1, int(queue_size)))
        self._lock = threading.Lock()
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._workers: list[PortWorker] = []
        self._thread: threading.Thread | None = None
        self.calibration = Calibration()
        self._calibrating: _Calibrating | None = None
        self.calibration_message = ""
        self._recorder: Recorder | None = None
        self._frames = 0
        self._results_n = 0
        self._rate = (time.monotonic(), 0)
        self._frames_per_s = 0.0
        self._port_frames = np.zeros(len(ports), int)
        self._port_rate = (time.monotonic(), np.zeros(len(ports), int))
        self._port_fps = np.zeros(len(ports))
        self._port_latency: list[deque] = [deque(maxlen=64) for _ in ports]
        self._latency: deque = deque(maxlen=64)
        self._steps: deque = deque(maxlen=2048)
        self._assembler = FrameAssembler(self.rate_hz, timeout_s, N, self._sensor_of_port)
        self._resampler = LiveResampler(estimator.fps)
        self._last_segment = rot.identity((N,))
        self._acc_seen = False  # some frame carried acceleration: recordings get the acceleration columns
        self._acc_chosen = False  # the model was chosen for the stream's accelerometers (first complete frame)
        self._acc_note = (note or "acceleration model: chosen at the first complete frame") \
            if getattr(estimator, "takes_acceleration", False) else ""
        self._acc_samples = 0     # samples an acceleration model read, and those lacking some acceleration
        self._acc_missing = 0
        self._heading_request = False
        self._clock_counts: list[tuple[int, int]] = [(0, 0)] * len(ports)
        self.error = ""

    # ------------------------------------------------------------------ control
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> "LiveSession":
        """Start the port workers and the pipeline thread (returns at once)."""
        if self.running:
            return self
        self._stop.clear()
        self._workers = [PortWorker(i, cfg, self._inbox, self._opener, self._retry_s, self._no_frame_s)
                         for i, cfg in enumerate(self.ports)]
        self._thread = threading.Thread(target=self._run, name="sparsepose-pipeline", daemon=True)
        self._thread.start()
        for w in self._workers:
            w.start()
        return self

    def stop(self, timeout: float = 3.0) -> None:
        """Stop every thread (a running recording is kept for :meth:`stop_recording`)."""
        for w in self._workers:
            w.stop()
        for w in self._workers:
            w.join(timeout)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._thread = None

    def wait_open(self, timeout: float = 2.0) -> list[str]:
        """Block until every port has been opened once (or failed to); returns the ports that failed."""
        deadline = time.monotonic() + timeout
        for w in self._workers:
            while not (w.opened_once.is_set() or w.open_failed.is_set()) and time.monotonic() < deadline:
                time.sleep(0.01)
        return [w.cfg.port for w in self._workers if not w.opened_once.is_set()]

    def drain(self) -> LiveResult | None:
        """The newest result since the last call, or None; older ones are discarded."""
        with self._lock:
            if not self._results:
                return None
            r = self._results[-1]
            self._results.clear()
            return r

    def calibrate(self, pose: str = "npose", seconds: float = 2.0, heading_offset_deg: float = 0.0) -> None:
        """Collect ``seconds`` of device time in ``pose`` and replace the calibration (asynchronous)."""
        from .calibration import pose_segments

        pose_segments(pose)  # validates the name
        with self._lock:
            self._calibrating = _Calibrating(pose, float(seconds), heading_offset_deg)
            self.calibration_message = f"calibrating ({pose}, hold still {seconds:g} s)"

    @property
    def calibrating(self) -> bool:
        return self._calibrating is not None

    def reset_heading(self) -> None:
        """Make the body face −Y now (applied to the next frame)."""
        self._heading_request = True

    def start_recording(self, path: str | Path | None = None, meta: dict | None = None) -> Path | None:
        """Start keeping frames (and journaling them to ``path``, a CSV). Returns the journal path.

        The recording carries acceleration columns when a frame before it carried acceleration, or, before
        the first frame, when the estimator reads acceleration (empty cells when the frames have none).
        """
        info = {"protocol": self.protocol, "ports": [p.port for p in self.ports],
                "segments": [p.segment for p in self.ports], "rate_hz": self.rate_hz,
                "estimator": self.estimator.kind, **(meta or {})}
        # acceleration columns when a frame carried acceleration, or before any frame when an acceleration model runs
        with_acc = self._acc_seen or (self._frames == 0 and bool(getattr(self.estimator, "takes_acceleration", False)))
        rec = Recorder(path, self.calibration.to_dict(), info, acceleration=with_acc)
        self._clock_counts = self._clock_faults()
        with self._lock:
            old, self._recorder = self._recorder, rec
        if old is not None:
            old.close()
        return None if path is None else Path(path)

    @property
    def recording(self) -> bool:
        return self._recorder is not None

    def stop_recording(self, fps: float | None = None, name: str = "live") -> Take | None:
        """End the recording: the take resampled to ``fps`` from device time (raw device time when None)."""
        with self._lock:
            rec, self._recorder = self._recorder, None
        if rec is None:
            return None
        rec.close()
        take = rec.raw_take(name) if fps is None else rec.take(fps, name)
        take.sensors_pelvis_relative = not self.has_pelvis
        for port, (r0, o0), (r1, o1) in zip(self.ports, self._clock_counts, self._clock_faults()):
            if r1 > r0:
                add_note(take.meta, f"{port.port}: the device clock reset {r1 - r0}× while recording (a reboot "
                                    "or a counter glitch): re-anchored to the host clock")
            if o1 > o0:
                add_note(take.meta, f"{port.port}: {o1 - o0} sample(s) with a device time far off the host clock "
                                    "(time outliers) dropped")
        return take

    def _clock_faults(self) -> list[tuple[int, int]]:
        """``(time_resets, time_outliers)`` per port so far."""
        st = [w.status() for w in self._workers]
        return [(p.time_resets, p.time_outliers) for p in st] or [(0, 0)] * len(self.ports)

    def timings(self) -> dict:
        """Recent per-step estimator times and sample-read → result latencies (s), copies."""
        return {"step_s": list(self._steps), "latency_s": list(self._latency)}

    def status(self) -> SessionStatus:
        """A snapshot of every port and of the pipeline."""
        ports = [w.status() for w in self._workers] or [PortStatus(p.port, p.segment, p.protocol, state="stopped")
                                                        for p in self.ports]
        for i, p in enumerate(ports):
            if i < len(self._port_fps):
                p.frames_per_s = float(self._port_fps[i])
                lat = list(self._port_latency[i])
                p.latency_ms = 1000.0 * float(np.median(lat)) if lat else None
        lat = list(self._latency)
        steps = list(self._steps)
        rec = self._recorder
        cal = self.calibration_message or ("not calibrated" if self.calibration.is_identity
                                           else f"calibrated ({self.calibration.pose})")
        return SessionStatus(
            running=self.running, ports=ports, frames=self._frames, frames_per_s=self._frames_per_s,
            results=self._results_n, latency_ms=1000.0 * float(np.median(lat)) if lat else None,
            recording=rec is not None, recorded_frames=0 if rec is None else rec.n_frames,
            journal="" if rec is None or rec.journal is None else str(rec.journal.path),
            calibration=cal, estimator=self.estimator.kind, note=self.note or self.error,
            late_samples=self._assembler.late, incomplete_frames=self._assembler.incomplete,
            step_ms_p99=1000.0 * float(np.percentile(steps, 99)) if steps else None,
            journal_error="" if rec is None or rec.journal is None else rec.journal.error,
            acceleration=self._acceleration_status(),
        )

    def _acceleration_status(self) -> str:
        """The model choice's note and, for an acceleration model, the samples it read without acceleration."""
        if not getattr(self.estimator, "takes_acceleration", False) or not self._acc_samples:
            return self._acc_note
        return (f"{self._acc_note}; {self._acc_missing} of {self._acc_samples} samples lacked some acceleration "
                "(entered flagged as missing)")

    # ------------------------------------------------------------------ pipeline thread
    def _run(self) -> None:
        while True:
            stopping = self._stop.is_set()
            try:
                self._pump(0.0 if stopping else 0.005)
                frames = self._assembler.flush() if stopping else self._assembler.poll(time.monotonic())
                for f in frames:
                    self._frame(f)
                self._tick_rates()
                with self._lock:  # not while stop_recording takes it away to close it
                    rec = self._recorder
                    if rec is not None:
                        rec.tick()
            except Exception as exc:  # noqa: BLE001 - never let the thread die silently
                self.error = f"pipeline error: {type(exc).__name__}: {exc}"
            if stopping:
                break

    def _pump(self, wait: float) -> None:
        """Move everything in the inbox into the assembler (line frames go straight to processing)."""
        try:
            item = self._inbox.get(timeout=wait) if wait > 0 else self._inbox.get_nowait()
        except queue.Empty:
            return
        while True:
            port, packets = item
            if packets is None:
                if self.protocol == "xbus":
                    self._assembler.set_connected(self._sensor_of_port[port], False)
            elif self.protocol == "line":
                for pkt in packets:
                    self._frame(frame_from_packet(pkt))
            else:
                s = self._sensor_of_port[port]
                for pkt in packets:
                    self._assembler.add_packet(pkt, s)
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return

    def feed(self, frame: Frame) -> None:
        """Process one assembled frame in the caller's thread, as the pipeline thread does (replaying
        frames without ports, tests); not while the session is running."""
        if self.running:
            raise RuntimeError("feed() runs the pipeline in the caller's thread: stop the session first")
        self._frame(frame)

    def _choose_model(self, v: np.ndarray, acc: np.ndarray | None) -> None:
        """At the first frame with every sensor valid: the model for the sensors that send acceleration."""
        if self._acc_chosen or not v.all():
            return
        self._acc_chosen = True
        has = np.zeros(N, bool) if acc is None else finite_samples(acc)
        est, note = choose_for_stream(self.estimator, has)
        if est is not self.estimator:
            if est.fps != self.estimator.fps:
                self._resampler = LiveResampler(est.fps)
                self._root = RootStep(self._root.offsets_m, est.fps)
            self.estimator = est
        if note:
            self._acc_note = self.note = note

    def _frame(self, f: Frame) -> None:
        self._frames += 1
        q, v = f.quats, f.valid.copy()
        if not self.has_pelvis:
            q = q.copy()
            q[0] = rot.identity()
            v[0] = True
        if self.protocol == "xbus":
            for i, s in enumerate(self._sensor_of_port):
                self._port_frames[i] += bool(v[s])
        else:
            self._port_frames[0] += 1
        self._collect_calibration(f.time_s, q, v)
        seg = self.calibration.apply(q)
        if self._heading_request and v[0]:
            self._heading_request = False
            self.calibration.reset_heading(seg)
            seg = self.calibration.apply(q)
        seg = np.where(v[:, None], seg, self._last_segment)
        self._last_segment = seg
        acc = None
        if f.acc is not None:
            self._acc_seen = True
            acc = np.where(v[:, None], self.calibration.apply_acc(f.acc), np.nan)
            if not self.has_pelvis:
                acc[0] = np.nan
        with self._lock:
            rec = self._recorder
            if rec is not None:
                rec.add(f.time_s, seg, v, acc)
        self._choose_model(v, acc)
        with_acc = bool(getattr(self.estimator, "takes_acceleration", False))
        for t, sq, sv, sa in self._resampler.push(f.time_s, seg, v, acc):
            if with_acc:
                self._acc_samples += 1
                self._acc_missing += sa is None or not finite_samples(sa)[sv].all()
            t0 = time.perf_counter()
            quats, ok = self.estimator.step(sq, sv, sa) if with_acc else self.estimator.step(sq, sv)
            root_m, contacts = self._root.step(quats, ok)
            if self.root_mode == "in_place":
                root_m[:2] = 0.0
            self._steps.append(time.perf_counter() - t0)
            now = time.monotonic()
            lat = now - f.host_last
            self._latency.append(lat)
            if f.host_times is not None:
                for i, s in enumerate(self._sensor_of_port or [0]):
                    h = f.host_times[s] if self.protocol == "xbus" else f.host_last
                    if np.isfinite(h):
                        self._port_latency[i].append(now - h)
            self._results_n += 1
            knee = getattr(self.estimator, "knee_predicted", None)
            res = LiveResult(float(t), quats, sq, sv, ok, lat, self._results_n, root_m, contacts,
                             None if knee is None else np.array(knee))
            with self._lock:
                self._results.append(res)

    def _collect_calibration(self, t: float, q: np.ndarray, v: np.ndarray) -> None:
        c = self._calibrating
        if c is None:
            return
        if c.t0 is None:
            c.t0 = t
        c.q.append(q)
        c.v.append(v)
        if t - c.t0 < c.seconds:
            return
        try:
            cal = calibrate(np.stack(c.q), np.stack(c.v), c.pose, c.heading_offset_deg)
            self.calibration = cal
            msg = f"calibrated ({c.pose}, {cal.n_samples} frames, spread ≤ {float(np.max(cal.spread_deg)):.1f}°)"
        except ValueError as exc:
            msg = f"calibration failed: {exc}"
        with self._lock:
            self._calibrating = None
            self.calibration_message = msg

    def _tick_rates(self) -> None:
        now = time.monotonic()
        t0, n0 = self._rate
        if now - t0 >= 1.0:
            self._frames_per_s = (self._frames - n0) / (now - t0)
            self._rate = (now, self._frames)
            pt, pn = self._port_rate
            self._port_fps = (self._port_frames - pn) / (now - pt)
            self._port_rate = (now, self._port_frames.copy())
