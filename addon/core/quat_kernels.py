"""Quaternion kernels on components: a quaternion is a tuple ``(w, x, y, z)`` of same-shaped arrays.

Every operation is a few contiguous numpy calls over all lanes at once (blocks × segments), which is
what the blocked recursions of :mod:`.kalman` run at every step. ``Exp`` uses Taylor polynomials in
θ² chosen so the result is exact to rounding in the array's own precision (float64 or float32).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

#: A positive floor for float64 divisors.
_TINY = 1e-300

# Cos(θ/2) and sin(θ/2)/θ as polynomials in θ² (Taylor): with m terms the first omitted cos
# term (θ²/4)^m/(2m)! stays below 2⁻⁵⁴ for θ² ≤ _POLY_MAX[m], so the result is exact to rounding.
_COS_C = tuple((-1) ** n / (4.0**n * math.factorial(2 * n)) for n in range(8))
_SINC_C = tuple((-1) ** n * 0.5 / (4.0**n * math.factorial(2 * n + 1)) for n in range(8))
_POLY_MAX = tuple((m, 4.0 * (2.0**-54 * math.factorial(2 * m)) ** (1.0 / m)) for m in range(4, 9))
#: The same for float32 arrays (omitted term below 2⁻²⁵): fewer terms.
_POLY_MAX32 = tuple((m, 4.0 * (2.0**-25 * math.factorial(2 * m)) ** (1.0 / m)) for m in range(2, 9))
#: A positive floor for divisors that stays positive in the array's own precision.
_TINY32 = 1e-37


def _tiny(a: np.ndarray) -> float:
    return _TINY32 if a.dtype == np.float32 else _TINY


def _horner(c: tuple, x: np.ndarray) -> np.ndarray:
    r = c[-1] * x
    for a in c[-2:0:-1]:
        r += a
        r *= x
    r += c[0]
    return r


def qexp_c(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple:
    """Exp of a rotation vector given as components → ``(w, x, y, z)``.

    Angles up to ~1.3 rad (every per-frame increment in practice) use Taylor polynomials of
    the lowest degree that is exact to rounding for the largest angle present (numpy's
    ``sin``/``cos`` are slow); larger ones the trig form.
    """
    a2 = x * x
    a2 += y * y
    a2 += z * z
    top = float(a2.max(initial=0.0))
    for m, lim in (_POLY_MAX32 if a2.dtype == np.float32 else _POLY_MAX):
        if top <= lim:
            c, k = _horner(_COS_C[:m], a2), _horner(_SINC_C[:m], a2)
            break
    else:
        ang = np.sqrt(a2)
        h = 0.5 * ang
        k = np.sin(h)
        k /= np.maximum(ang, _tiny(ang))  # sin(h)/angle; 0/tiny = 0 keeps the zero rotation exact
        c = np.cos(h)
    return c, x * k, y * k, z * k


def qmul_c(a: tuple, b: tuple) -> tuple:
    """Hamilton product ``a ⊗ b`` of component tuples."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    w = aw * bw
    w -= ax * bx
    w -= ay * by
    w -= az * bz
    x = aw * bx
    x += ax * bw
    x += ay * bz
    x -= az * by
    y = aw * by
    y -= ax * bz
    y += ay * bw
    y += az * bx
    z = aw * bz
    z += ax * by
    z -= ay * bx
    z += az * bw
    return w, x, y, z


def qconjmul_c(a: tuple, b: tuple) -> tuple:
    """``a⁻¹ ⊗ b`` for unit component tuples."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    w = aw * bw
    w += ax * bx
    w += ay * by
    w += az * bz
    x = aw * bx
    x -= ax * bw
    x -= ay * bz
    x += az * by
    y = aw * by
    y += ax * bz
    y -= ay * bw
    y -= az * bx
    z = aw * bz
    z -= ax * by
    z += ay * bx
    z -= az * bw
    return w, x, y, z


def qlog_c(w: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple:
    """Log on the short path (angle ≤ π) → rotation-vector components.

    Invariant to the sign and to the norm of ``q``: ``Log(c·q) = Log(q)`` for any ``c ≠ 0``.
    """
    s = x * x
    s += y * y
    s += z * z
    np.sqrt(s, out=s)
    k = np.arctan2(s, np.abs(w))
    k *= np.copysign(2.0, w)
    k /= np.maximum(s, _tiny(s))
    return x * k, y * k, z * k


def qnormalize_c(q: tuple) -> tuple:
    """Unit-norm copy of a component tuple: float32 recursions drift off the unit sphere (~1e-8 a step)."""
    n = q[0] * q[0]
    for c in q[1:]:
        n += c * c
    np.sqrt(n, out=n)
    return tuple(c / n for c in q)


def qdist_c(a: tuple, b: tuple) -> np.ndarray:
    """Largest component difference of ``a`` and ``±b`` (sign-aligned per element), reduced to the first axis."""
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    s = np.where(d < 0.0, -1.0, 1.0)
    m = np.abs(a[0] - s * b[0])
    for i in (1, 2, 3):
        m = np.maximum(m, np.abs(a[i] - s * b[i]))
    return m.reshape(m.shape[0], -1).max(axis=1)


def vdist(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> np.ndarray:
    """Largest absolute difference of paired arrays, reduced to the first axis."""
    m = None
    for x, y in zip(a, b):
        d = np.abs(x - y).reshape(x.shape[0], -1).max(axis=1)
        m = d if m is None else np.maximum(m, d)
    return m


def padded_components(a: np.ndarray, n_pad: int, fill: Sequence[float], dtype=np.float64) -> np.ndarray:
    """``[F, K, C]`` → contiguous components ``[C, n_pad, K]``, rows past F set to ``fill [C]``."""
    F = a.shape[0]
    out = np.empty((a.shape[-1], n_pad) + a.shape[1:-1], dtype=dtype)
    out[:, :F] = np.moveaxis(a, -1, 0)
    if n_pad > F:
        out[:, F:] = np.asarray(fill, float).reshape((-1, 1) + (1,) * (a.ndim - 2))
    return out


