"""The error-state Kalman filter of :mod:`kalman`, one sample at a time (live mode).

Fed the frames of a take it gives the numbers :func:`kalman.kalman_filter` gives (to ~1e-12).
"""
from __future__ import annotations

import math

import numpy as np

from .kalman import _TINY, FilterParams, _prepare_r, initial_covariance, process_noise


def _exp_s(x: float, y: float, z: float) -> tuple:
    a = math.sqrt(x * x + y * y + z * z)
    k = math.sin(0.5 * a) / a if a > 0.0 else 0.5
    return math.cos(0.5 * a), x * k, y * k, z * k


class KalmanStep:
    """The same filter one sample at a time (live mode); state kept inside.

    ``step(z [K, 4], r_var [K, 3] | None, ok)`` returns the filtered ``[K, 4]``; fed the frames of
    a take it gives the numbers :func:`kalman_filter` gives (to ~1e-12). For one frame of 23
    segments plain Python floats are faster than numpy calls on tiny arrays, so the step is a
    scalar loop over segments and axes with the batch form's exact operation order.
    """

    def __init__(self, params: FilterParams, dt: float, q_scale: float = 1.0):
        self.params = params
        self.dt = float(dt)
        self.q_scale = float(q_scale)
        self.K = int(np.asarray(params.r_var).shape[0])
        q00, q01, q11 = (np.broadcast_to(a, (self.K, 3)) for a in process_noise(params, dt, q_scale))
        self._qn = [[(float(q00[k, i]), float(q01[k, i]), float(q11[k, i])) for i in range(3)] for k in range(self.K)]
        self._r = _prepare_r(params, self.K, 1, None).tolist()
        self.reset()

    def reset(self) -> None:
        """Back to the prior (identity, zero velocity, uninformative covariance)."""
        p = initial_covariance((1,), self.dt)
        self._q = [[1.0, 0.0, 0.0, 0.0] for _ in range(self.K)]
        self._v = [[0.0, 0.0, 0.0] for _ in range(self.K)]
        self._P = [[[float(p[0][0]), float(p[1][0]), float(p[2][0])] for _ in range(3)] for _ in range(self.K)]
        self.n = 0

    @property
    def quats(self) -> np.ndarray:
        """Current filtered orientation ``[K, 4]``."""
        return np.array(self._q)

    @property
    def omega(self) -> np.ndarray:
        """Current angular velocity ``[K, 3]``, rad/s."""
        return np.array(self._v) / self.dt

    def step(self, z: np.ndarray, r_var: np.ndarray | None = None, ok: bool | np.ndarray = True) -> np.ndarray:
        """Filter one sample ``z [K, 4]``; ``ok`` False (or False per segment, ``[K]``) = predict only."""
        zz = np.asarray(z, dtype=float)
        n2 = np.einsum("ki,ki->k", zz, zz)
        good = np.isfinite(n2) & (n2 > 1e-12)
        if ok is not True:
            good &= np.broadcast_to(np.asarray(ok, bool), (self.K,))
        zl = zz.tolist()
        gl = good.tolist()
        rl = self._r if r_var is None else np.broadcast_to(np.asarray(r_var, dtype=float), (self.K, 3)).tolist()
        for k in range(self.K):
            g = 1.0 if gl[k] else 0.0
            yw, yx, yy, yz = zl[k] if gl[k] else (1.0, 0.0, 0.0, 0.0)
            v = self._v[k]
            aw, ax, ay, az = self._q[k]
            bw, bx, by, bz = _exp_s(v[0], v[1], v[2])
            # predict: q⁻ = q ⊗ Exp(v)
            pw = aw * bw - ax * bx - ay * by - az * bz
            px = aw * bx + ax * bw + ay * bz - az * by
            py = aw * by - ax * bz + ay * bw + az * bx
            pz = aw * bz + ax * by - ay * bx + az * bw
            # innovation z = Log(q⁻⁻¹ ⊗ y)
            dw = pw * yw + px * yx + py * yy + pz * yz
            dx = pw * yx - px * yw - py * yz + pz * yy
            dy = pw * yy + px * yz - py * yw - pz * yx
            dz = pw * yz - px * yy + py * yx - pz * yw
            sn = math.sqrt(dx * dx + dy * dy + dz * dz)
            kk = math.atan2(sn, abs(dw)) * math.copysign(2.0, dw) / max(sn, _TINY)
            zv = (dx * kk, dy * kk, dz * kk)
            th = [0.0, 0.0, 0.0]
            Pk, qk, rk = self._P[k], self._qn[k], rl[k]
            for i in range(3):
                p00, p01, p11 = Pk[i]
                q00, q01, q11 = qk[i]
                r = rk[i]
                pp11 = p11 + q11
                pp01 = p01 + p11 + q01
                pp00 = p00 + 2.0 * p01 + p11 + q00
                inv = 1.0 / (pp00 + r)
                k0 = pp00 * inv * g
                k1 = pp01 * inv * g
                a = (r * inv) * g + (1.0 - g)
                Pk[i] = [a * pp00, a * pp01, pp11 - k1 * pp01]
                th[i] = k0 * zv[i]
                v[i] = v[i] + k1 * zv[i]
            bw, bx, by, bz = _exp_s(th[0], th[1], th[2])
            self._q[k] = [pw * bw - px * bx - py * by - pz * bz, pw * bx + px * bw + py * bz - pz * by,
                          pw * by - px * bz + py * bw + pz * bx, pw * bz + px * by - py * bx + pz * bw]
        self.n += 1
        return np.array(self._q)
