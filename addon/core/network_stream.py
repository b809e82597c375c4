"""The network one sample at a time (live mode), with its window state.

Gives the same numbers as :meth:`network.Model.predict` on the same samples (a test checks it).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import body, features
from . import rotations as rot

if TYPE_CHECKING:
    from .network import Model

# One frame's features in a few numpy calls (live mode): ``conj(p) ⊗ l = L(p) · l`` with
# ``L(p) = p[_L_IDX] · _L_SIGN``; a rotation matrix is ``1·diag + (q qᵀ).flat @ _QQ_TO_MAT``.
_L_IDX = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_L_SIGN = np.array([[1, -1, -1, -1], [1, 1, -1, 1], [1, 1, 1, -1], [1, -1, 1, 1]], float) * np.array([1.0, -1, -1, -1])[_L_IDX]
_QQ_TO_MAT = np.zeros((16, 9))
for _col, _terms in enumerate(((("yy", -2), ("zz", -2)), (("xy", 2), ("wz", -2)), (("xz", 2), ("wy", 2)),
                               (("xy", 2), ("wz", 2)), (("xx", -2), ("zz", -2)), (("yz", 2), ("wx", -2)),
                               (("xz", 2), ("wy", -2)), (("yz", 2), ("wx", 2)), (("xx", -2), ("yy", -2)))):
    for _ij, _c in _terms:
        _QQ_TO_MAT["wxyz".index(_ij[0]) * 4 + "wxyz".index(_ij[1]), _col] = _c
_MAT_ONE = np.array([1.0, 0, 0, 0, 1, 0, 0, 0, 1])


class NetworkStream:
    """One sample at a time; gives the same numbers as :meth:`Model.predict` on the same samples."""

    def __init__(self, model: "Model", pelvis_relative: bool = False) -> None:
        self.model = model
        self.pelvis_relative = pelvis_relative
        cfg = model.config
        self._lags = [int(l) for l in cfg["window"]]
        if min(self._lags) < 0:
            raise ValueError(f"{model.path.name} looks ahead (window {cfg['window']}): it is offline-only and cannot stream")
        self._history: np.ndarray | None = None  # [max_lag + 1, D1] ring of per-frame vectors
        self._pos = 0
        self._last = None

    def reset(self) -> None:
        self._history = None
        self._last = None

    def step(self, sensor_quats: np.ndarray, valid: np.ndarray | None = None):
        """``sensor_quats [5, 4]``, ``valid [5]`` → ``(rel_quats [23, 4], variance [23, 3] | None, ok)``.

        When a limb (or the pelvis) sample is missing the last valid sample is reused
        for the window and ``ok`` is False: the caller's filter then only predicts.
        """
        cfg = self.model.config
        q = np.asarray(sensor_quats, dtype=float)
        v = np.isfinite(q).all(-1) if valid is None else np.asarray(valid, bool)
        ok = bool(v[features.LIMB_COLUMNS].all() and (v[0] or self.pelvis_relative))
        if ok:
            self._last = q.copy()
        elif self._last is None:
            return rot.identity((body.N_SEGMENTS,)), None, False
        q = self._last
        fast = cfg["input"] == "rotmat"
        if fast:  # the same numbers as features.relative_limbs / frame_vectors / gravity_in_pelvis, in fewer calls
            limbs = q[features.LIMB_COLUMNS]
            rel = limbs if self.pelvis_relative else limbs @ (q[0][_L_IDX] * _L_SIGN).T
            both = np.concatenate((rel, q[:1]))                      # the pelvis last, for gravity
            mats = (both[:, :, None] * both[:, None, :]).reshape(5, 16) @ _QQ_TO_MAT + _MAT_ONE
            vec = mats[:4].reshape(-1)
            rel = rel[None]
        else:
            rel = features.relative_limbs(q[None], self.pelvis_relative)
            vec = features.frame_vectors(rel, cfg)[0]
        size = max(self._lags) + 1
        if self._history is None:
            self._history = np.tile(vec, (size, 1))
            self._pos = 0
        else:
            self._pos = (self._pos + 1) % size
            self._history[self._pos] = vec
        parts = [self._history[(self._pos - lag) % size] for lag in self._lags]
        if cfg.get("gravity"):
            if self.pelvis_relative:
                g = np.array([0.0, 0.0, 1.0])
            else:  # R(p)ᵀ·z, the third row of R(p)
                g = mats[4, 6:] if fast else features.gravity_in_pelvis(q[0])
            parts.append(g)
        x = np.concatenate(parts)[None].astype(np.float32)
        y, lv, qs = self.model._run_all(x)
        out = self.model._decode(y, qs, rel)[0]
        var = self.model._variance(lv, 1)
        return out, (None if var is None else var[0]), ok
