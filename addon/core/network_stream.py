"""The network one sample at a time (live mode), with its window state.

Gives the same numbers as :meth:`.network.Model.predict` on the same samples (a test checks it);
built on the model's :class:`.network_session.NetworkSession` by :meth:`.network.Model.stream`.
"""
from __future__ import annotations

import numpy as np

from . import body, features
from . import rotations as rot
from . import rotations_fast as rf
from .network_session import NetworkSession

# One frame's features in a few numpy calls (live mode): ``conj(p) ⊗ l = L(p̄) · l`` and a rotation
# matrix as a quadratic form of q (:data:`.features.OUTER_I` and the tables of :mod:`.rotations_fast`).
_OUTER_I, _OUTER_J, _MAT_ONE5 = features.OUTER_I, features.OUTER_J, features.MAT_ONE5


class _BoundRun:
    """One onnxruntime call per sample into preallocated buffers (IOBinding; ~6 µs less per call).

    The input is an ``OrtValue`` over :attr:`x` ``[1, D]`` (write the features there before
    :meth:`run`); the outputs land in preallocated arrays, overwritten by every run, in the order
    of :attr:`.NetworkSession.output_names`, so :meth:`run` returns what :meth:`.NetworkSession.run`
    returns (same numbers). When the session cannot be bound that way (an output of unknown size,
    an unexpected type) :meth:`run` simply calls :meth:`.NetworkSession.run`.
    """

    _DTYPES = {"tensor(float)": np.float32, "tensor(double)": np.float64}

    def __init__(self, session: NetworkSession, size: int) -> None:
        self.x = np.zeros((1, size), np.float32)
        self._network = session
        try:
            self._io, self._outputs = self._bind(session)
        except Exception:  # noqa: BLE001 - any binding problem: the plain call still works
            self._io = self._outputs = None

    def _bind(self, network: NetworkSession):
        import onnxruntime as ort

        session = network.ort_session
        (inp,) = session.get_inputs()
        io = session.io_binding()
        io.bind_ortvalue_input(inp.name, ort.OrtValue.ortvalue_from_numpy(self.x))
        info = {o.name: o for o in session.get_outputs()}
        outputs = []
        for name in network.output_names:
            o = info[name]
            buf = np.empty([1] + [int(d) for d in o.shape[1:]], self._DTYPES[o.type])
            io.bind_output(name, "cpu", 0, buf.dtype, list(buf.shape), buf.ctypes.data)
            outputs.append(buf)
        self._session = session
        return io, outputs

    def run(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """``(pose, log_var | None, rel_quats | None)`` for the features in :attr:`x`."""
        if self._io is None:
            return self._network.run(self.x)
        self._session.run_with_iobinding(self._io)
        return self._network.split(self._outputs)


class NetworkStream:
    """One sample at a time; gives the same numbers as :meth:`.network.Model.predict` on the same samples.

    ``session``: the model's graph (``Model.session``); ``name``: the model's, for messages.
    ``variance``: False when the caller does not read the variance (every causal mode but
    ``kalman_conf``): :meth:`step` then returns None for it and skips computing it.
    """

    def __init__(self, session: NetworkSession, pelvis_relative: bool = False, variance: bool = True,
                 name: str = "the model") -> None:
        self.session = session
        self.pelvis_relative = pelvis_relative
        self.variance = variance
        cfg = session.config
        self._lags = [int(l) for l in cfg["window"]]
        if min(self._lags) < 0:
            raise ValueError(f"{name} looks ahead (window {cfg['window']}): it is offline-only and cannot stream")
        self._size = max(self._lags) + 1
        self._fast = cfg["input"] == "rotmat"
        self._gravity = bool(cfg.get("gravity"))
        self._acc = features.takes_acceleration(cfg)
        self._n_acc = features.N_ACC_FEATURES if self._acc else 0
        self._limbs = features.LIMB_COLUMNS.tolist()
        self._history: np.ndarray | None = None  # [max_lag + 1, D1] ring of per-frame vectors
        self._pos = 0
        self._last = None
        self._bound: _BoundRun | None = None
        self._sources = self._plan = None
        if cfg["output"] == "6d" and session.has_quats:  # the one-frame decode below applies
            n_pred, self._hinges = len(cfg["predicted_segments"]), features.n_hinges(cfg)
            self._plan = features.decode_plan(cfg, self._hinges)
            self._sources = np.zeros((1 + n_pred + len(self._limbs) + self._hinges, 4))
            self._sources[0, 0] = 1.0  # the identity row
            self._rows = (1, 1 + n_pred, 1 + n_pred + len(self._limbs))
            # each knee's lower-leg row and its HINGE_PERM shuffle, as flat indices into rel [4, 4]
            cols = features.HINGE_COLS[:self._hinges, None] * 4
            self._hinge_idx = np.stack((cols + np.arange(4), cols + features.HINGE_PERM))
            # each knee's angle in y [1, D_out] repeated over the 4 components, and the signs
            self._angle_idx = np.repeat(np.arange(self._hinges), 4).reshape(-1, 4)
            self._hinge_sign = np.tile(features.HINGE_SIGN, (self._hinges, 1))

    def reset(self) -> None:
        self._history = None
        self._last = None

    def step(self, sensor_quats: np.ndarray, valid: np.ndarray | None = None, acc: np.ndarray | None = None):
        """``sensor_quats [5, 4]``, ``valid [5]`` → ``(rel_quats [23, 4], variance [23, 3] | None, ok)``.

        When a limb (or the pelvis) sample is missing the last valid sample is reused
        for the window and ``ok`` is False: the caller's filter then only predicts.
        ``acc [5, 3]``: the accelerometers (m/s², NaN missing; None: none), read by acceleration models
        only; a sample whose orientation is invalid counts as missing (as in :meth:`.network.Model.predict`).
        """
        q = np.asarray(sensor_quats, dtype=float)
        vl = (np.isfinite(q).all(-1) if valid is None else np.asarray(valid, bool)).tolist()
        ok = all(vl[c] for c in self._limbs) and bool(vl[0] or self.pelvis_relative)
        if ok:
            self._last = q.copy()
        elif self._last is None:
            return rot.identity((body.N_SEGMENTS,)), None, False
        q = self._last
        if self._fast:  # the same numbers as features.relative_limbs / frame_vectors / gravity_in_pelvis, in fewer calls
            limbs = q.take(features.LIMB_COLUMNS, 0)
            rel = limbs if self.pelvis_relative else limbs @ rf.left_matrix(q, conj=True).T
            both = np.concatenate((rel, q[:1]))                      # the pelvis last, for gravity
            mats = np.add(np.multiply(both.take(_OUTER_I), both.take(_OUTER_J)) @ rf.MATRIX_FROM_OUTER, _MAT_ONE5)
            vec = mats[:4].reshape(-1)
            rel = rel[None]
        else:
            rel = features.relative_limbs(q[None], self.pelvis_relative)
            vec = features.frame_vectors(rel, self.session.config)[0]
        n = vec.shape[0]
        if self._bound is None:
            self._bound = _BoundRun(self.session, n * len(self._lags) + (3 if self._gravity else 0) + self._n_acc)
        x = self._bound.x[0]
        if self._size == 1:  # window [0]: no history to keep
            x[:n] = vec
        else:
            if self._history is None:
                self._history = np.tile(vec, (self._size, 1))
                self._pos = 0
            else:
                self._pos = (self._pos + 1) % self._size
                self._history[self._pos] = vec
            for j, lag in enumerate(self._lags):
                x[j * n:(j + 1) * n] = self._history[(self._pos - lag) % self._size]
        if self._gravity:
            g = n * len(self._lags)
            if self.pelvis_relative:
                x[g:g + 3] = (0.0, 0.0, 1.0)
            else:  # R(p)ᵀ·z, the third row of R(p)
                x[g:g + 3] = mats[4, 6:] if self._fast else features.gravity_in_pelvis(q[0])
        if self._acc:  # the offline function itself (one frame: its few-call form)
            features.acceleration_features(q[None], None if acc is None else np.asarray(acc, dtype=float)[None],
                                           (vl,), self.pelvis_relative, out=self._bound.x[:, x.shape[0] - self._n_acc:])
        y, lv, qs = self._bound.run()
        out = self._decode(y, qs, rel)
        var = self.session.variance(lv, 1) if self.variance else None
        return out, (None if var is None else var[0]), ok

    def _decode(self, y: np.ndarray, qs: np.ndarray | None, rel: np.ndarray) -> np.ndarray:
        """:meth:`.NetworkSession.decode` of one frame → ``[23, 4]``, the same numbers in fewer numpy calls.

        :func:`features.decode_output`'s few-frames branch (one gather from ``[identity |
        predicted | limbs | hinges]``) with the sources written into a preallocated buffer; the
        cases it treats specially (a predicted row to redo from the 6D values, other outputs)
        go through :meth:`.NetworkSession.decode`.
        """
        if self._plan is None or any(w < features.HALF_TURN_W for w in qs[0, :, 0].tolist()):
            return self.session.decode(y, qs, rel)[0]
        src, (p, l, h) = self._sources, self._rows
        src[p:l] = qs[0]
        src[l:h] = rel[0]
        if self._hinges:  # q_lower ⊗ Rx(−θ), as in decode_output
            half = y.take(self._angle_idx + (y.shape[1] - self._hinges)).astype(float)
            np.multiply(half, -0.5, half)
            lower, perm = rel.take(self._hinge_idx)
            c, sn = np.cos(half), np.sin(half)
            np.multiply(np.multiply(sn, self._hinge_sign, sn), perm, sn)
            np.add(np.multiply(c, lower, c), sn, src[h:])
        return src.take(self._plan, 0)
