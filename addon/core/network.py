"""The four-sensor network through onnxruntime: a whole take at once, or one sample at a time.

A model is an ONNX file (its inputs and outputs: :mod:`.network_session`; ``log_var`` is the
confidence the ``*_conf`` smoothing modes use) plus a JSON file beside it with the metadata:
feature ``config`` (see :mod:`features`), frame rate, the subject-wise split, the filter's R and
Q estimates and the measured metrics. :meth:`Model.stream` gives the one-sample form
(:mod:`.network_stream`), which shares the model's :class:`.network_session.NetworkSession`.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from . import body, features, parallel
from . import rotations as rot
from .filter.params import FilterParams
from .network_session import NetworkSession
from .network_stream import NetworkStream
from .take import TakeError

if TYPE_CHECKING:  # onnxruntime is imported when a model is loaded, not with this module
    import onnxruntime

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
DEFAULT_MODEL = MODELS_DIR / "default.onnx"
#: The orientation + acceleration model the pipeline runs instead of the default when a take's five
#: sensors all have accelerometers (:func:`choose_model`); optional: without the file, the default runs.
ACCEL_MODEL = MODELS_DIR / "accel.onnx"


class NetworkOutput:
    """What the network said about a take.

    rel_quats: ``[F, 23, 4]`` pelvis-relative segment orientations.
    variance: ``[F, 23, 3]`` rad², the network's own error variance per segment and axis, or None.
        Only the ``*_conf`` modes read it, so a batch prediction keeps the raw ``log_var``
        (float32, a fifth of the size) and expands it on first access.
    valid: ``[F]`` False where a sensor was missing (the smoother bridges these frames).
    """

    def __init__(self, rel_quats: np.ndarray, variance: np.ndarray | None, valid: np.ndarray,
                 log_var: np.ndarray | None = None,
                 expand: Callable[[np.ndarray], np.ndarray] | None = None,
                 expand_rows: Callable[[np.ndarray, Sequence[int]], np.ndarray] | None = None) -> None:
        self.rel_quats = rel_quats
        self.valid = valid
        self._variance = variance
        self._log_var = log_var if variance is None else None
        self._expand = expand
        self._expand_rows = expand_rows

    @property
    def has_variance(self) -> bool:
        """Whether the model gave a variance (without expanding it)."""
        return self._variance is not None or self._log_var is not None

    @property
    def variance(self) -> np.ndarray | None:
        if self._variance is None and self._log_var is not None:
            self._variance = self._expand(self._log_var)
            self._log_var = None
        return self._variance

    def variance_of(self, segments: Sequence[int]) -> np.ndarray | None:
        """``[F, len(segments), 3]``: :attr:`variance` of a few segments, without expanding the others."""
        if self._variance is None and self._log_var is not None and self._expand_rows is not None:
            return self._expand_rows(self._log_var, segments)
        v = self.variance
        return None if v is None else v[:, list(segments)]

    def head(self, n: int) -> "NetworkOutput":
        """The first ``n`` frames (views; a variance not yet expanded stays unexpanded)."""
        if self._variance is not None:
            return NetworkOutput(self.rel_quats[:n], self._variance[:n], self.valid[:n])
        lv = None if self._log_var is None else self._log_var[:n]
        return NetworkOutput(self.rel_quats[:n], None, self.valid[:n], lv, self._expand, self._expand_rows)


def metadata_path(model_path: Path) -> Path:
    return Path(model_path).with_suffix(".json")


class Model:
    """A loaded network with its metadata (``meta``)."""

    def __init__(self, path: Path, meta: dict, ort_session: "onnxruntime.InferenceSession") -> None:
        self.path = Path(path)
        self.meta = meta
        self.config: dict = meta["config"]
        self.fps = float(meta.get("fps", 60.0))
        #: the graph and how its outputs become poses (shared with :meth:`stream`)
        self.session = NetworkSession(ort_session, self.config, float(meta.get("variance_scale", 1.0)))
        self.has_variance = self.session.has_variance
        self.has_quats = self.session.has_quats
        #: the model reads the accelerometers too (``config["acceleration"]``, :mod:`.features`)
        self.takes_acceleration = features.takes_acceleration(self.config)
        self._threaded: NetworkSession | None = None  # :meth:`_take_session`

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Model":
        """Load ``path`` (default: the shipped model) and the JSON metadata beside it."""
        path = Path(path) if path else DEFAULT_MODEL
        meta_file = metadata_path(path)
        if not path.is_file():
            raise TakeError("model file not found (expected an .onnx file with a .json beside it)", path)
        if not meta_file.is_file():
            raise TakeError(f"model metadata {meta_file.name} not found beside the model", path)
        meta = json.loads(meta_file.read_text())
        return cls(path, meta, _ort_session(path, 1))

    def _take_session(self, n_frames: int) -> NetworkSession:
        """The session a whole take of ``n_frames`` runs on: for a long one on a machine with more cores, a
        second session of the same graph with that many intra-op threads (not spinning; the same numbers,
        a one-hour take 1.44 → 1.11 s on 2 cores), made once; else the one the stream shares (one thread,
        for the live step's latency)."""
        threads = min(parallel.MAX_THREADS, os.cpu_count() or 1)
        if n_frames < parallel.FROM_FRAMES or threads < 2 or not self.path.is_file():
            return self.session
        if self._threaded is None:
            self._threaded = NetworkSession(_ort_session(self.path, threads), self.config,
                                            float(self.meta.get("variance_scale", 1.0)))
        return self._threaded

    @property
    def filter_params(self) -> FilterParams:
        return FilterParams.from_dict(self.meta["filter"])

    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Raw network outputs for features ``x [N, D]``: ``(pose [N, D_out], log_var [N, S·3] | None)``."""
        y, lv, _ = self.session.run(x)
        return y, lv

    def predict(self, sensor_quats: np.ndarray, valid: np.ndarray | None = None, pelvis_relative: bool = False,
                chunk: int = 4096, acc: np.ndarray | None = None) -> NetworkOutput:
        """Network output for a whole take: ``sensor_quats [F, 5, 4]`` in SENSORS order, ``valid [F, 5]``,
        ``acc [F, 5, 3]`` the accelerometers (m/s², NaN missing; read by acceleration models only).

        Runs in chunks of ``chunk`` frames so that every temporary stays small and is reused
        (large fresh arrays cost page faults that dominate on a one-hour take).
        """
        sensor_quats = np.asarray(sensor_quats, dtype=float)
        if valid is None:
            valid = np.isfinite(sensor_quats).all(-1)
        sensor_quats = np.where(valid[..., None], sensor_quats, rot.identity())
        x, ok, limbs = features.window_features(sensor_quats, valid, self.config, pelvis_relative, with_limbs=True,
                                                acc=acc)
        n = x.shape[0]
        rel = np.empty((n, body.N_SEGMENTS, 4))
        log_var = None
        session = self._take_session(n)
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            y, lv, qs = session.run(x[s:e])
            session.decode(y, qs, limbs[s:e], out=rel[s:e])
            if lv is not None:
                if log_var is None:
                    log_var = np.empty((n, lv.shape[1]), dtype=lv.dtype)
                log_var[s:e] = lv
        return NetworkOutput(rel, None, ok, log_var, session.expand_variance, session.variance_rows)

    def stream(self, pelvis_relative: bool = False, variance: bool = True) -> NetworkStream:
        """A streaming estimator (:class:`.network_stream.NetworkStream`) with its own window state (live mode).

        ``variance``: False when the caller's smoothing does not read the variance (saves its computation).
        """
        return NetworkStream(self.session, pelvis_relative, variance, name=self.path.name)


def _ort_session(path: Path, threads: int) -> "onnxruntime.InferenceSession":
    """An onnxruntime CPU session of ``path`` with ``threads`` intra-op threads that sleep when idle."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    if threads > 1:
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


_LOADED: dict[tuple[str, int], Model] = {}


def load_cached(path: Path) -> Model:
    """:meth:`Model.load` once per file version (the pipeline's model choice runs for every take)."""
    path = Path(path).resolve()
    key = (str(path), path.stat().st_mtime_ns if path.is_file() else 0)
    if key not in _LOADED:
        _LOADED[key] = Model.load(path)
    return _LOADED[key]


def acceleration_coverage(acc: np.ndarray | None, n_sensors: int = len(body.SENSORS)) -> tuple[np.ndarray, np.ndarray]:
    """``(has [5], missing [F, 5])``: which sensors have any finite acceleration sample in ``acc [F, 5, 3]``
    (None: none), and which samples are missing (NaN: dropped out or saturated)."""
    if acc is None:
        return np.zeros(n_sensors, bool), np.ones((0, n_sensors), bool)
    missing = ~features.finite_samples(np.asarray(acc, dtype=float))
    return ~missing.all(0), missing


def choose_model(model: Model, acc: np.ndarray | None, companion: "Model | Path | str | None" = "auto"
                 ) -> tuple[Model, str]:
    """The model to run on a take with accelerometers ``acc [F, 5, 3]`` (None: none), and why.

    An acceleration model runs only when every sensor has acceleration on the take; then samples that
    are missing or saturated (NaN) enter as "at rest" with their availability flag 0, which the model
    was trained with (random acceleration dropout), never as a silent zero. Otherwise the
    orientation-only model runs: ``model`` itself, or the shipped default when ``model`` needs
    acceleration. An orientation-only ``model`` is replaced by ``companion`` (an acceleration model;
    "auto": :data:`ACCEL_MODEL` when ``model`` is the shipped default and the file is installed) when
    the take has acceleration on every sensor. Returns ``(model, note)``; the note names the model.
    """
    has, missing = acceleration_coverage(acc)
    absent = [s for s, h in zip(body.SENSORS, has) if not h]
    if not model.takes_acceleration:
        if companion == "auto":
            companion = ACCEL_MODEL if model.path.resolve() == DEFAULT_MODEL.resolve() and ACCEL_MODEL.is_file() else None
        if companion is not None and not absent:
            accel = companion if isinstance(companion, Model) else load_cached(Path(companion))
            return accel, _accel_note(accel, missing)
        if acc is None:
            return model, f"the take has no acceleration: orientation-only model {model.path.stem}"
        if absent:
            return model, (f"no acceleration in {len(absent)} of {len(has)} sensors ({', '.join(absent)}): "
                           f"orientation-only model {model.path.stem}")
        return model, f"no acceleration model installed: orientation-only model {model.path.stem}"
    if absent:
        fallback = load_cached(DEFAULT_MODEL)
        why = ("the take has no acceleration" if acc is None else
               f"no acceleration in {len(absent)} of {len(has)} sensors ({', '.join(absent)})")
        return fallback, f"{why}: orientation-only model {fallback.path.stem} instead of {model.path.stem}"
    return model, _accel_note(model, missing)


def _accel_note(model: Model, missing: np.ndarray) -> str:
    note = f"acceleration on all {missing.shape[1]} sensors: orientation + acceleration model {model.path.stem}"
    frames = missing.any(1)
    if frames.any():
        worst = body.SENSORS[int(np.argmax(missing.sum(0)))]
        note += (f"; acceleration missing or saturated on {int(frames.sum())} of {len(frames)} frames (most in "
                 f"{worst}): those samples enter flagged as missing")
    return note
