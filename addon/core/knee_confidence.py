"""Predicted knee error: how far each estimated knee probably is from the true one, per frame (m).

Where no full-body reference exists (a real four-sensor recording), this is the animator's only
guide to which frames to check. A per-frame *raw* signal goes through a calibration measured on
held-out subjects. The calibration file says which signal (its ``basis``):

* ``pose`` (the shipped one): how bent the estimated legs are. :func:`pose_raw` is
  ``softplus(Σ (x − mean) / sd)`` over each leg's knee flexion and hip angle (the network's own
  pelvis-relative output, rad), with the fold statistics stored in the calibration: the hip and
  knee share one measured pitch (the lower leg's), so the more they bend the more the split between
  them can be wrong. On the cross-validation folds it ranks frames better than the variance head
  (pooled correlation +0.23 against +0.07, ``scripts/devkit/knee_features.py``); it needs no
  variance, so the live step computes it too (:class:`KneeStep`).
* ``variance``: the network's own variance head, propagated through the leg's forward kinematics:

1. **Propagation.** The knee (the lower leg's origin) is the hip plus the upper leg's rotation
   applied to the thigh vector ``o`` (the lower leg's T-pose offset). A small rotation error ``r``
   of the upper leg (in its own frame, the frame the variance head was trained in: ``est = true ·
   exp(r)``) moves the knee by ``r × o``, so with independent per-axis variances ``σ²`` the expected
   squared knee displacement is ``Σᵢ σᵢ² (|o|² − oᵢ²)``: the *raw* knee sigma is its square root.
   The pelvis's own error (a sensor's) is in the calibration's floor.
2. **Calibration** (:class:`Calibration`, the JSON beside the model, ``<model>.knee.json``, written by
   ``scripts/devkit/knee_calibration.py``): per smoothing mode, ``predicted = scale · √(raw^(2·exponent)
   + floor²)``, fit by leave-one-subject-out cross-validation on the training subjects (never the test
   subjects) so that the mean predicted error matches the mean measured one.
3. **Sensor gaps.** In frames where a sensor dropped out (:attr:`.network.NetworkOutput.valid` False)
   the network saw held samples and the smoother bridges the pose, so the variance head knows nothing:
   the prediction there grows with the time to the nearest valid frame (since the last valid one for a
   causal mode), ``√(edge² + (gap_rate · t)²)``, capped at ``gap_cap_m``, never below the edge's value.

A model without a calibration beside it (``paper``: and it has no variance head either) cannot predict:
:meth:`KneeConfidence.predict` returns None and :attr:`KneeConfidence.note` says why (never silent
zeros). A calibration file written for another model file (its SHA-256 differs) is not used either.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import body, modes

#: The calibration file beside a model: ``default.onnx`` → ``default.knee.json``.
CALIBRATION_SUFFIX = ".knee.json"
FORMAT = "sparsepose-knee-calibration-1"
UPPER_LEGS = (body.INDEX["LeftUpperLeg"], body.INDEX["RightUpperLeg"])
#: The raw signals a calibration can be measured on (its ``basis``; see the module docstring).
BASES = ("pose", "variance")
#: The pose basis's angles (:func:`pose_angles`).
POSE_ANGLES = ("flex", "hip")
_UPPER, _LOWER = np.array(UPPER_LEGS), np.array(body.KNEES)


def calibration_path(model_path: str | Path) -> Path:
    p = Path(model_path)
    return p.with_name(p.stem + CALIBRATION_SUFFIX)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class ModeCalibration:
    """One smoothing mode's curve: ``scale · √(raw^(2·exponent) + floor_m²)`` (raw in m; the floor in
    the units of ``raw^exponent``, metres when the exponent is 1)."""

    scale: float
    exponent: float = 1.0
    floor_m: float = 0.0

    def apply(self, raw: np.ndarray) -> np.ndarray:
        return self.scale * np.sqrt(np.power(raw, 2.0 * self.exponent) + self.floor_m ** 2)


@dataclass(frozen=True)
class Calibration:
    """The measured calibration of one model file (see the module docstring).

    modes: per smoothing mode name; a mode without its own row uses ``fallback_mode``'s.
    basis: the raw signal (:data:`BASES`); ``pose_stats``: for the pose basis, ``{angle: [mean, sd]}`` (rad)
        of :data:`POSE_ANGLES` over the folds' frames.
    gap_rate_m_s, gap_cap_m: the growth of the error inside a sensor gap.
    threshold_m: the default "check this frame" threshold (the 90th percentile of the predicted
        error on the cross-validation folds).
    model_sha256: the model file it was measured for.
    cv: the cross-validated figures (per fold), for the record.
    """

    modes: dict[str, ModeCalibration]
    gap_rate_m_s: float
    gap_cap_m: float
    threshold_m: float
    model_sha256: str = ""
    fallback_mode: str = "rts"
    cv: dict = field(default_factory=dict)
    basis: str = "variance"
    pose_stats: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise ValueError(f"knee-error calibration basis must be one of {', '.join(BASES)}, got {self.basis!r}")
        if self.basis == "pose" and set(self.pose_stats) != set(POSE_ANGLES):
            raise ValueError(f"a pose-basis knee-error calibration needs pose_stats for {', '.join(POSE_ANGLES)}")

    def raw(self, network, offsets_m: np.ndarray) -> np.ndarray | None:
        """``[F, 2]`` the raw signal of a :class:`.network.NetworkOutput` for this calibration, or None (no variance)."""
        if self.basis == "pose":
            return pose_raw(network.rel_quats, self.pose_stats)
        var = network.variance_of(UPPER_LEGS)  # the two upper legs only: a take's full variance is ~120 MB an hour
        return None if var is None else raw_knee_sigma(var, offsets_m)

    def for_mode(self, mode: str) -> ModeCalibration:
        return self.modes.get(mode) or self.modes[self.fallback_mode]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["format"] = FORMAT
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Calibration":
        if d.get("format") != FORMAT:
            raise ValueError(f"not a knee-error calibration (format {d.get('format')!r}, expected {FORMAT!r})")
        return cls(modes={k: ModeCalibration(**v) for k, v in d["modes"].items()},
                   gap_rate_m_s=float(d["gap_rate_m_s"]), gap_cap_m=float(d["gap_cap_m"]),
                   threshold_m=float(d["threshold_m"]), model_sha256=str(d.get("model_sha256", "")),
                   fallback_mode=str(d.get("fallback_mode", "rts")), cv=dict(d.get("cv", {})),
                   basis=str(d.get("basis", "variance")),
                   pose_stats={k: [float(x) for x in v] for k, v in d.get("pose_stats", {}).items()})

    def write(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")


_CACHE: dict[tuple[str, float], tuple[Calibration | None, str | None]] = {}


def load_calibration(model_path: str | Path, has_variance: bool = True) -> tuple[Calibration | None, str | None]:
    """``(calibration, None)`` for the model file at ``model_path``, or ``(None, why not)``."""
    model_path = Path(model_path)
    path = calibration_path(model_path)
    try:
        key = (str(path.resolve()), path.stat().st_mtime)
    except OSError:
        why = "" if has_variance else f" (model '{model_path.stem}' has no variance head either)"
        return None, (f"no knee-error calibration {path.name} beside the model{why}: the knee error cannot be "
                      f"predicted (use the default model)")
    if key not in _CACHE:
        try:
            cal = Calibration.from_dict(json.loads(path.read_text()))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            _CACHE[key] = (None, f"knee-error calibration {path.name} unreadable ({exc}): the knee error cannot be predicted")
        else:
            if cal.model_sha256 and model_path.is_file() and cal.model_sha256 != file_sha256(model_path):
                _CACHE[key] = (None, f"knee-error calibration {path.name} was measured for another model file "
                                     f"(re-run scripts/devkit/knee_calibration.py): the knee error cannot be predicted")
            else:
                _CACHE[key] = (cal, None)
    cal, note = _CACHE[key]
    if cal is not None and cal.basis == "variance" and not has_variance:
        return None, (f"model '{model_path.stem}' has no variance head and its calibration {path.name} needs one: "
                      f"the knee error cannot be predicted")
    return cal, note


def raw_knee_sigma(variance: np.ndarray, offsets_m: np.ndarray) -> np.ndarray:
    """``[F, 2]`` (left, right) root expected squared knee displacement (m) from the upper legs'
    rotation-error variance: ``variance [F, 23, 3]`` (rad², segment frame), or just the upper legs'
    ``[F, 2, 3]`` (:meth:`.network.NetworkOutput.variance_of`); ``offsets_m [23, 3]``."""
    var = np.asarray(variance, dtype=float)
    var = var if var.shape[1] == len(UPPER_LEGS) else var[:, list(UPPER_LEGS)]  # [F, 2, 3]
    o = np.asarray(offsets_m, dtype=float)[body.KNEES]  # [2, 3]: each thigh vector (the lower leg's offset)
    lever = (o * o).sum(-1, keepdims=True) - o * o  # |o|² − oᵢ²: how much an error about axis i moves the knee
    return np.sqrt((var * lever[None]).sum(-1))


def pose_angles(rel_quats: np.ndarray) -> dict[str, np.ndarray]:
    """``{"flex": [..., 2], "hip": [..., 2]}`` (rad, left and right): each knee's flexion (the angle between
    the upper and the lower leg) and hip angle (the upper leg's rotation from the pelvis), from pelvis-relative
    orientations ``rel_quats [..., 23, 4]``."""
    q = np.asarray(rel_quats, dtype=float)
    upper, lower = q[..., _UPPER, :], q[..., _LOWER, :]
    # unit quaternions: the angle of a⁻¹b is 2·acos|a·b| (a few array calls: the live step runs this per sample)
    flex = 2.0 * np.arccos(np.minimum(np.abs((upper * lower).sum(axis=-1)), 1.0))
    return {"flex": flex, "hip": 2.0 * np.arccos(np.minimum(np.abs(upper[..., 0]), 1.0))}


def pose_raw(rel_quats: np.ndarray, stats: dict) -> np.ndarray:
    """``[..., 2]`` the pose basis's raw signal: ``softplus(Σ (angle − mean) / sd)`` over :data:`POSE_ANGLES`
    (:func:`pose_angles`), ``stats = {angle: [mean, sd]}`` (the calibration's)."""
    return pose_raw_from_angles(pose_angles(rel_quats), stats)


def pose_raw_from_angles(angles: dict[str, np.ndarray], stats: dict) -> np.ndarray:
    """:func:`pose_raw` from :func:`pose_angles`' result."""
    (m0, s0), (m1, s1) = (stats[k] for k in POSE_ANGLES)
    z = (angles[POSE_ANGLES[0]] - m0) * (1.0 / s0) + (angles[POSE_ANGLES[1]] - m1) * (1.0 / s1)
    return np.logaddexp(0.0, z)  # softplus: positive, and only linear in the far bends (an exp would explode there)


def gap_seconds(valid: np.ndarray, fps: float, causal: bool) -> np.ndarray:
    """``[F]`` seconds from each frame to the nearest valid frame (0 on valid frames); for a causal
    mode, since the last valid one. A take without any valid frame: its length everywhere."""
    valid = np.asarray(valid, bool)
    f = valid.shape[0]
    if f == 0:
        return np.zeros(0)
    idx = np.arange(f)
    if not valid.any():
        return np.full(f, f / fps)
    last = np.maximum.accumulate(np.where(valid, idx, -1))
    since = np.where(last >= 0, idx - last, idx + f).astype(float)  # before the first valid frame: far
    if causal:
        return since / fps
    nxt = np.minimum.accumulate(np.where(valid, idx, 2 * f)[::-1])[::-1]
    until = np.where(nxt < 2 * f, nxt - idx, f + (f - idx)).astype(float)
    return np.minimum(since, until) / fps


def _edge_values(pred: np.ndarray, valid: np.ndarray, causal: bool) -> np.ndarray:
    """Each gap frame's predicted error at the gap's edge (the larger of both edges offline)."""
    f = valid.shape[0]
    idx = np.arange(f)
    last = np.maximum.accumulate(np.where(valid, idx, -1))
    nxt = np.minimum.accumulate(np.where(valid, idx, f)[::-1])[::-1]
    before = np.where((last >= 0)[:, None], pred[np.maximum(last, 0)], np.nan)
    after = np.where((nxt < f)[:, None], pred[np.minimum(nxt, f - 1)], np.nan)
    if causal:
        edge = np.where(np.isnan(before), after, before)
    else:
        edge = np.fmax(before, after)
    return np.nan_to_num(edge, nan=0.0)


@dataclass
class KneeConfidence:
    """What a take's predicted knee error is computed from (kept on the Estimate, so every
    re-smoothing only applies its mode's curve).

    raw: ``[F, 2]`` the raw knee sigma (m), or None when it cannot be predicted.
    valid: ``[F]`` the network's valid frames. note: why there is no prediction, or None.
    """

    raw: np.ndarray | None
    valid: np.ndarray
    fps: float
    calibration: Calibration | None
    note: str | None = None

    @property
    def available(self) -> bool:
        return self.raw is not None and self.calibration is not None

    @property
    def threshold_m(self) -> float | None:
        return None if self.calibration is None else self.calibration.threshold_m

    def predict(self, mode: str) -> np.ndarray | None:
        """``[F, 2]`` predicted knee error (m, left and right) for smoothing ``mode``, or None."""
        if not self.available:
            return None
        cal = self.calibration
        pred = cal.for_mode(mode).apply(self.raw)
        valid = np.asarray(self.valid, bool)
        if valid.all():
            return pred
        causal = modes.get(mode).causal if mode in modes.NAMES else False
        t = gap_seconds(valid, self.fps, causal)
        edge = _edge_values(pred, valid, causal)
        grown = np.minimum(np.sqrt(edge ** 2 + (cal.gap_rate_m_s * t[:, None]) ** 2), max(cal.gap_cap_m, 0.0))
        gap = np.maximum(grown, edge)  # never lower than the last reliable frame
        return np.where(valid[:, None], pred, gap)


def for_network(network, offsets_m: np.ndarray, fps: float, model_path: str | Path,
                has_variance: bool | None = None) -> KneeConfidence:
    """The :class:`KneeConfidence` of one network output (:class:`.network.NetworkOutput`)."""
    has_var = network.has_variance if has_variance is None else has_variance
    cal, note = load_calibration(model_path, has_var)
    raw = None
    if cal is not None:
        raw = cal.raw(network, offsets_m)
        if raw is None:
            note = "the network gave no variance: the knee error cannot be predicted"
    return KneeConfidence(raw=raw, valid=np.asarray(network.valid, bool), fps=float(fps), calibration=cal, note=note)


class KneeStep:
    """The predicted knee error one sample at a time (live): :meth:`KneeConfidence.predict`'s curve and causal
    gap rule for one smoothing mode, from the network's output of each sample (a pose-basis calibration only:
    the live stream computes no variance). Before the first valid sample it gives the gap cap."""

    def __init__(self, calibration: Calibration, mode: str, fps: float) -> None:
        if calibration.basis != "pose":
            raise ValueError("the live knee-error step needs a pose-basis calibration")
        self._cal = calibration
        self._curve = calibration.for_mode(mode)
        self._dt = 1.0 / float(fps)
        self._last: np.ndarray | None = None
        self._gap_s = 0.0
        self.threshold_m = calibration.threshold_m

    @classmethod
    def for_model(cls, model, mode: str) -> tuple["KneeStep | None", str | None]:
        """``(step, None)`` for a loaded :class:`.network.Model`, or ``(None, why not)`` (also for a model
        object without a file, whose calibration cannot be found)."""
        if getattr(model, "path", None) is None:
            return None, "the model has no file beside which a knee-error calibration could be: not predicted"
        cal, note = load_calibration(model.path, bool(getattr(model, "has_variance", False)))
        if cal is None:
            return None, note
        if cal.basis != "pose":
            return None, f"the knee-error calibration of '{Path(model.path).stem}' needs the variance: not predicted live"
        return cls(cal, mode, model.fps), None

    def step(self, rel_quats: np.ndarray, ok: bool) -> np.ndarray:
        """``[2]`` predicted knee error (m, left and right) for one sample's ``rel_quats [23, 4]``; ``ok`` False
        (a sensor missing) grows it from the last valid sample's, as offline."""
        if ok:
            self._last = self._curve.apply(pose_raw(rel_quats, self._cal.pose_stats))
            self._gap_s = 0.0
            return self._last
        cap = max(self._cal.gap_cap_m, 0.0)
        if self._last is None:
            return np.full(2, cap)
        self._gap_s += self._dt
        grown = np.minimum(np.sqrt(self._last ** 2 + (self._cal.gap_rate_m_s * self._gap_s) ** 2), cap)
        return np.maximum(grown, self._last)
