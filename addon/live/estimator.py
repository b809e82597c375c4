"""The one adapter between live frames and the pose core (network stream + causal smoothing).

Live frames arrive at the device rate; the network's window is defined at the model's rate,
so :class:`LiveResampler` puts frames on the model's grid first (slerp, the same rule as
:func:`..take.resample`). :func:`make_estimator` wires ``network.Model.stream()`` and
``smoothing.make_stream``; when the model is unavailable (no model file, no onnxruntime)
:class:`SensorOnlyEstimator` keeps live mode usable: the sensor segments follow their sensors
and the rest of the body follows its parents.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from ..core import body, modes
from ..core import rotations as rot
from ..core import rotations_fast as rf


class Estimator(Protocol):
    """``step(sensor_quats [5, 4] calibrated global, valid [5]) -> (quats [23, 4] global, ok)``; an
    estimator whose ``takes_acceleration`` is True also reads ``step(..., acc=[5, 3])`` (m/s², calibrated
    sensor frames, NaN missing; None: none this sample)."""

    fps: float
    kind: str

    def step(self, sensor_quats: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, bool]: ...


class LiveResampler:
    """Device-time frames → samples on a uniform grid at ``fps`` (slerp; invalid if a neighbour is).

    The grid is :func:`..core.take.grid`'s: ``t_first + k / fps``, a sample within a thousandth of a
    frame past the newest frame still counts (device clocks in whole µs), so a live stream and its
    recording resampled by :func:`..core.take.resample` give the same samples.
    """

    #: A grid sample this many frames past the newest frame time is emitted (take.grid's rule).
    SLACK_FRAMES = 1e-3

    def __init__(self, fps: float):
        self.dt = 1.0 / float(fps)
        self._prev: tuple | None = None
        self._start = 0.0
        self._k = 0

    def push(self, t: float, quats: np.ndarray, valid: np.ndarray, acc: np.ndarray | None = None
             ) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray | None]]:
        """Grid samples ``(t, quats [5, 4], valid [5], acc [5, 3] | None)`` up to device time ``t``.

        ``acc``: the frame's accelerometers (NaN missing; None: none). They are interpolated linearly, as
        :func:`..core.take.resample` does for a recording (NaN spreads to the samples next to it; a
        frame without acceleration next to one with it counts as all NaN) and are NaN where the sample
        is invalid; None when neither neighbour has any.
        """
        out = []
        if self._prev is None or (t > self._prev[0] and t - self._prev[0] > 2.0):
            # the first frame, or a long silence: restart the grid rather than interpolate over it
            self._prev = (t, quats, valid, acc)
            self._start, self._k = t, 1
            return [(t, quats, valid, acc)]
        t0, q0, v0, a0 = self._prev
        if t <= t0:
            return out
        edge = t + self.SLACK_FRAMES * self.dt
        while (tk := self._start + self._k * self.dt) <= edge:
            w = min((tk - t0) / (t - t0), 1.0)
            v = v0 & valid
            out.append((tk, rot.slerp(q0, quats, w), v, _lerp_acc(a0, acc, w, v)))
            self._k += 1
        self._prev = (t, quats, valid, acc)
        return out


def _lerp_acc(a0: np.ndarray | None, a1: np.ndarray | None, w: float, valid: np.ndarray) -> np.ndarray | None:
    """``a0 + (a1 − a0)·w`` (:meth:`..core.take.SampleMap.linear`'s formula), NaN where not ``valid``;
    a missing side (None) reads as NaN, None when both are."""
    if a0 is None and a1 is None:
        return None
    if a0 is None or a1 is None:
        return np.full((len(valid), 3), np.nan)
    return np.where(valid[:, None], a0 + (a1 - a0) * w, np.nan)


class SensorOnlyEstimator:
    """No network: sensor segments from the sensors, every other segment copies its parent."""

    kind = "sensors-only"
    takes_acceleration = False

    def __init__(self, fps: float = 60.0):
        self.fps = float(fps)
        self._last = rot.identity((len(body.SENSORS),))

    def step(self, sensor_quats: np.ndarray, valid: np.ndarray, acc: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        self._last = np.where(np.asarray(valid, bool)[:, None], sensor_quats, self._last)
        q = rot.identity((body.N_SEGMENTS,))
        fixed = np.zeros(body.N_SEGMENTS, bool)
        q[body.SENSOR_SEGMENTS] = self._last
        fixed[body.SENSOR_SEGMENTS] = True
        for child in ("LeftUpperLeg", "RightUpperLeg", "LeftUpperArm", "RightUpperArm"):
            i = body.INDEX[child]
            below = body.INDEX[child.replace("Upper", "Lower" if "Leg" in child else "Fore")]
            q[i], fixed[i] = q[below], True
        for i in range(1, body.N_SEGMENTS):
            if not fixed[i]:
                q[i] = q[body.PARENTS[i]]
        return q, bool(np.all(valid))


class NetworkEstimator:
    """``Model.stream()`` → ``smoothing.make_stream(mode, …)`` → global pose (pelvis ⊗ relative)."""

    kind = "network"

    def __init__(self, model, mode: str = "kalman", strength: float | None = None):
        from ..core import pipeline, smoothing

        if not modes.get(mode).causal:
            raise ValueError(f"live smoothing must be causal, one of {', '.join(modes.CAUSAL)} (got {mode!r})")
        self.fps = float(model.fps)
        self.mode = mode
        #: the model it runs, and the strength asked for (None: the model's default), for a change of model
        self.model = model
        self.requested_strength = strength
        self.strength = pipeline.default_strength(model, mode) if strength is None else float(strength)
        self._net = model.stream(variance=modes.get(mode).uses_variance)
        #: the model reads the accelerometers: pass ``acc`` to :meth:`step` (missing ones enter flagged)
        self.takes_acceleration = bool(getattr(model, "takes_acceleration", False))
        self._smooth = smoothing.make_stream(mode, self.strength, self.fps, model.filter_params)
        self._pelvis = rot.identity()
        from ..core.knee_confidence import KneeStep

        #: the predicted knee error of the newest sample ``[2]`` (m) and the threshold to warn above, or None
        #: with ``knee_note`` saying why (:class:`..core.knee_confidence.KneeStep`: the offline curve, causal)
        self._knee, self.knee_note = KneeStep.for_model(model, mode)
        self.knee_threshold_m = None if self._knee is None else self._knee.threshold_m
        self.knee_predicted: np.ndarray | None = None

    def step(self, sensor_quats: np.ndarray, valid: np.ndarray, acc: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """One sample; ``acc [5, 3]`` (m/s², NaN missing) is read by an acceleration model only."""
        if self.takes_acceleration:
            rel, var, ok = self._net.step(sensor_quats, valid, acc)
        else:  # the orientation-only stream's contract, unchanged
            rel, var, ok = self._net.step(sensor_quats, valid)
        if self._knee is not None:  # from the network's own output, as offline
            self.knee_predicted = self._knee.step(rel, ok)
        rel = self._smooth(rel, var, ok)
        if valid[0]:
            self._pelvis = sensor_quats[0]
        return rf.multiply_rows(self._pelvis, rel), bool(ok)


def make_estimator(model=None, mode: str = "kalman", strength: float | None = None,
                   fps: float = 60.0, acceleration: np.ndarray | None = None) -> tuple[Estimator, str]:
    """The network estimator when the model loads, else the sensor-only one (live mode stays usable).

    ``model``: a loaded ``network.Model``, a path, or None for the shipped default.
    ``acceleration``: which sensors stream accelerometers (``[5]`` bool); the model is then chosen as
    the pipeline chooses it (:func:`..core.network.choose_model`: an acceleration model only when all
    five have one, else the orientation-only default; the shipped default gives way to an installed
    acceleration model when all five have one), and the note says so. None: not known yet, the model
    runs as given and :class:`..session.LiveSession` chooses at the first complete frame
    (:func:`choose_for_stream`). Returns ``(estimator, note)``; ``note`` says why it fell back or which
    model runs ('' for the plain default). A mode that cannot run live is an error, not a fall-back.
    """
    if model is None or isinstance(model, (str, bytes)) or hasattr(model, "__fspath__"):
        from ..core.network import Model

        try:
            model = Model.load(model)
        except (OSError, ValueError, ImportError, RuntimeError) as exc:  # missing/broken file, no onnxruntime
            return SensorOnlyEstimator(fps), f"network unavailable ({type(exc).__name__}: {exc}); showing sensor segments only"
    note = ""
    if acceleration is not None:
        model, note = _choose(model, acceleration)
    elif getattr(model, "takes_acceleration", False):
        note = (f"acceleration model {model.path.stem}: kept if every sensor sends acceleration in the first "
                "complete frame, else the orientation-only default runs")
    return NetworkEstimator(model, mode, strength), note


def _choose(model, acceleration) -> tuple[object, str]:
    """:func:`..core.network.choose_model` for a stream whose sensors ``acceleration [5]`` send accelerometers."""
    from ..core.network import choose_model

    # one frame standing for the stream: finite where a sensor has an accelerometer
    acc = np.where(np.asarray(acceleration, bool)[None, :, None], np.zeros((1, len(body.SENSORS), 3)), np.nan)
    return choose_model(model, acc)


def choose_for_stream(est: Estimator, acceleration: np.ndarray) -> tuple[Estimator, str]:
    """The estimator for a stream once its first complete frame shows which sensors send acceleration
    (``acceleration [5]`` bool): the pipeline's choice (:func:`make_estimator`), so the live pose and
    the recorded take's offline estimate come from the same model.

    ``est`` itself when the model stays (its filter state kept), a new :class:`NetworkEstimator` with the
    same mode and requested strength when it changes; estimators without a model (sensor-only, custom)
    are kept. The note says which model runs and why; '' when an orientation-only model simply stays.
    """
    model = getattr(est, "model", None)
    if model is None or not isinstance(est, NetworkEstimator):
        return est, ""
    chosen, note = _choose(model, acceleration)
    if chosen is model:
        return est, (note if model.takes_acceleration else "")
    return NetworkEstimator(chosen, est.mode, est.requested_strength), note
