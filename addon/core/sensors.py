"""Virtual sensors from a full-body reference, and a realistic IMU noise model (method.md §4).

The five sensors (:data:`body.SENSORS`: pelvis, both lower legs, both forearms) are the mapped
segments' global orientations, sensor-to-segment calibrated (alignment = identity). The noise
model adds, per take and sensor, what a calibrated magnetometer-free IMU set really shows:

* a constant misalignment (calibration error), a rotation in the sensor's own frame with
  ``misalignment_deg`` standard deviation per axis;
* white orientation noise, ``white_deg`` standard deviation per axis and frame (sensor frame);
* a slow heading drift of the four limb sensors relative to the pelvis: a rotation about the
  world vertical growing linearly, at a rate drawn per sensor uniformly in
  ``±drift_deg_per_min`` (plus a random-walk part of ``drift_walk_deg_per_sqrt_min``);
* optional dropouts: a fraction ``dropout`` of each sensor's frames invalid, in bursts of
  ``dropout_burst_s`` on average; a dropped sample holds the last valid value (as a receiver
  would) and is flagged invalid.

Everything is vectorised over frames and deterministic for a seed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import body
from . import rotations as rot
from .take import Take, TakeError


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise parameters (degrees, minutes, seconds); see the module docstring."""

    misalignment_deg: float = 3.0
    white_deg: float = 0.7
    drift_deg_per_min: float = 3.0
    drift_walk_deg_per_sqrt_min: float = 0.5
    dropout: float = 0.0
    dropout_burst_s: float = 0.2

    @classmethod
    def none(cls) -> "NoiseModel":
        """A model that changes nothing (every term zero)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0)


def apply_noise(quats: np.ndarray, fps: float, noise: NoiseModel, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Noisy copies of clean sensor orientations ``quats [F, 5, 4]`` → ``(quats [F, 5, 4], valid [F, 5])``."""
    q = np.asarray(quats, dtype=float)
    n_f, n_s = q.shape[:2]
    rng = np.random.default_rng(seed)
    mis = rot.exp(np.radians(noise.misalignment_deg) * rng.standard_normal((n_s, 3)))
    white = rot.exp(np.radians(noise.white_deg) * rng.standard_normal((n_f, n_s, 3)))
    t_min = np.arange(n_f) / fps / 60.0
    rate = np.radians(noise.drift_deg_per_min) * rng.uniform(-1.0, 1.0, n_s)
    walk_step = np.radians(noise.drift_walk_deg_per_sqrt_min) * np.sqrt(1.0 / fps / 60.0)
    walk = np.cumsum(walk_step * rng.standard_normal((n_f, n_s)), axis=0)
    heading = t_min[:, None] * rate[None, :] + walk
    limb = np.array([s != "Pelvis" for s in body.SENSORS][:n_s])
    heading = np.where(limb[None, :], heading, 0.0)
    drift = rot.from_axis_angle(np.array([0.0, 0.0, 1.0]), heading)
    out = rot.multiply(drift, rot.multiply(rot.multiply(q, mis[None]), white))
    valid = np.ones((n_f, n_s), bool)
    if noise.dropout > 0 and n_f > 0:
        burst = max(1, int(round(noise.dropout_burst_s * fps)))
        n_bursts = int(np.ceil(noise.dropout * n_f / burst))
        starts = rng.integers(0, max(1, n_f - burst + 1), (n_s, n_bursts))
        marks = np.zeros((n_f + 1, n_s), int)
        cols = np.broadcast_to(np.arange(n_s)[:, None], starts.shape)
        np.add.at(marks, (starts, cols), 1)
        np.add.at(marks, (np.minimum(starts + burst, n_f), cols), -1)
        valid = np.cumsum(marks[:-1], axis=0) == 0
        # Hold the last valid sample (identity before the first one).
        idx = np.where(valid, np.arange(n_f)[:, None], -1)
        last = np.maximum.accumulate(idx, axis=0)
        held = np.take_along_axis(out, np.maximum(last, 0)[..., None], axis=0)
        out = np.where((last >= 0)[..., None], held, rot.identity())
    return rot.normalize(out), valid


def virtual_sensors(take: Take, noise: NoiseModel | None = None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The five sensors of a full-body reference: ``(quats [F, 5, 4], valid [F, 5])``, core frame, global.

    ``noise=None`` gives the clean segment orientations (all valid).
    """
    if take.segment_quats is None:
        raise TakeError("virtual sensors need a full-body reference (the take has no segment orientations)",
                        take.source)
    q = np.asarray(take.segment_quats, dtype=float)[:, body.SENSOR_SEGMENTS]
    if noise is None:
        return q.copy(), np.ones(q.shape[:2], bool)
    return apply_noise(q, take.fps, noise, seed)
