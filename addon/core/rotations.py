"""Quaternion maths, batched over any leading dimensions.

Quaternions are ``(w, x, y, z)`` -- w first -- everywhere in SparsePose.
Every function accepts arrays of shape ``[..., 4]`` (quaternions), ``[..., 3]``
(rotation vectors) or ``[..., 3, 3]`` (matrices) and broadcasts over the
leading dimensions, so a whole take ``[frames, 23, 4]`` is one call.
"""
from __future__ import annotations

import numpy as np

_EPS = 1e-12


def identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity quaternions of shape ``[*shape, 4]``."""
    q = np.zeros(tuple(shape) + (4,))
    q[..., 0] = 1.0
    return q


def normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[..., 4]`` (zero-norm rows become identity)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    out = np.where(n > _EPS, q / np.maximum(n, _EPS), 0.0)
    out[..., 0] = np.where(n[..., 0] > _EPS, out[..., 0], 1.0)
    return out


#: Rows per chunk of the large elementwise products: keeps every temporary small and reused
#: (fresh pages of full-take temporaries cost more than the arithmetic on a one-hour take).
_CHUNK_ELEMS = 1 << 15


def multiply_c(a: tuple, b: tuple) -> tuple:
    """The Hamilton product ``a ⊗ b`` on components: ``a = (aw, ax, ay, az)`` of same-shaped (or
    broadcasting) arrays, or of floats. Every other form of the product in SparsePose is this one::

        w = aw bw − ax bx − ay by − az bz        x = aw bx + ax bw + ay bz − az by
        y = aw by − ax bz + ay bw + az bx        z = aw bz + ax by − ay bx + az bw

    each sum taken left to right (written in place: no temporary per term).
    """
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


def conjugate_c(q: tuple) -> tuple:
    """Conjugate of a component tuple ``(w, x, y, z)``."""
    return q[0], -q[1], -q[2], -q[3]


def conj_multiply_c(a: tuple, b: tuple) -> tuple:
    """``a⁻¹ ⊗ b`` for unit component tuples: :func:`multiply_c` of the conjugate (negation is exact)."""
    return multiply_c(conjugate_c(a), b)


def _multiply_block(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    w, x, y, z = multiply_c((a[..., 0], a[..., 1], a[..., 2], a[..., 3]), (b[..., 0], b[..., 1], b[..., 2], b[..., 3]))
    out[..., 0] = w
    out[..., 1] = x
    out[..., 2] = y
    out[..., 3] = z


def multiply_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``a ⊗ b`` written to ``out`` (shape of the broadcast); ``out`` may be ``a`` or ``b`` itself.

    Large inputs are done in chunks of leading rows (same numbers as :func:`multiply`).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    shape = out.shape
    if out.ndim < 2 or out.size <= 2 * _CHUNK_ELEMS:
        if np.shares_memory(out, a) or np.shares_memory(out, b):
            tmp = np.empty(shape)
            _multiply_block(a, b, tmp)
            out[...] = tmp
        else:
            _multiply_block(a, b, out)
        return out
    a = np.broadcast_to(a, shape)
    b = np.broadcast_to(b, shape)
    rows = max(1, _CHUNK_ELEMS // max(1, out[0].size // 4))
    tmp = np.empty((rows,) + shape[1:])
    for s in range(0, shape[0], rows):
        e = min(shape[0], s + rows)
        t = tmp[:e - s]
        _multiply_block(a[s:e], b[s:e], t)
        out[s:e] = t
    return out


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``[..., 4]`` arrays (broadcasting)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    if out.ndim < 2 or out.size <= 2 * _CHUNK_ELEMS:
        _multiply_block(a, b, out)
        return out
    return multiply_into(a, b, out)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of ``[..., 3]`` arrays (broadcasting); cheaper than ``np.cross`` on small arrays."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate ``[..., 4]``; the inverse of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


inverse = conjugate


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v [..., 3]`` by unit quaternions ``q [..., 4]``."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    u = q[..., 1:]
    w = q[..., :1]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def exp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (axis × angle, rad) ``[..., 3]`` → unit quaternion ``[..., 4]``."""
    r = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x with its Taylor series near 0
    small = angle < 1e-6
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate((np.cos(half), r * k), axis=-1)


def log(q: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[..., 4]`` → rotation vector ``[..., 3]`` on the short path (angle ≤ π)."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0.0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    small = s < 1e-9
    k = np.where(small, 2.0 / np.maximum(q[..., :1], _EPS), angle / np.where(small, 1.0, s))
    return v * k


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions: ``2·acos(min(1, |⟨a, b⟩|))``."""
    d = np.abs(np.einsum("...i,...i->...", np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    return 2.0 * np.arccos(np.minimum(1.0, d))


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation from ``a`` to ``b`` (short path) at ``t`` (broadcast ``[...]``)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    t = np.asarray(t, dtype=float)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-6
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(near, 1.0, s))
    wb = np.where(near, t, np.sin(t * theta) / np.where(near, 1.0, s))
    return normalize(wa * a + wb * b)


def make_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions have ``⟨q_t, q_t-1⟩ ≥ 0``.

    Needed before baking F-curves: ``q`` and ``-q`` are the same rotation but
    interpolate through very different paths. Returns a new array (negated in place where the
    parity of the sign changes so far is odd).
    """
    q = np.moveaxis(np.array(q, dtype=float), axis, 0)
    if q.shape[0] < 2:
        return np.moveaxis(q, 0, axis)
    neg = np.einsum("...i,...i->...", q[1:], q[:-1]) < 0.0
    if neg.any():
        odd = np.logical_xor.accumulate(neg, axis=0)
        np.negative(q[1:], out=q[1:], where=odd[..., None])
    return np.moveaxis(q, 0, axis)


def canonical(q: np.ndarray) -> np.ndarray:
    """Quaternions with ``w ≥ 0`` (one representative of ``±q``)."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0.0, -q, q)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[..., 4]`` → rotation matrices ``[..., 3, 3]``."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (yy + zz)
    m[..., 0, 1] = 2 * (xy - wz)
    m[..., 0, 2] = 2 * (xz + wy)
    m[..., 1, 0] = 2 * (xy + wz)
    m[..., 1, 1] = 1 - 2 * (xx + zz)
    m[..., 1, 2] = 2 * (yz - wx)
    m[..., 2, 0] = 2 * (xz - wy)
    m[..., 2, 1] = 2 * (yz + wx)
    m[..., 2, 2] = 1 - 2 * (xx + yy)
    return m


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` → unit quaternions ``[..., 4]`` with ``w ≥ 0``.

    Branch-free: each component's magnitude from the diagonal, its sign from the
    antisymmetric part (relative to w). Components near zero are accurate to about
    the square root of the matrix's rounding error (~1e-8 for float64).
    """
    m = np.asarray(m, dtype=float)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    q = np.empty(m.shape[:-2] + (4,))
    q[..., 0] = 0.5 * np.sqrt(np.maximum(0.0, 1.0 + m00 + m11 + m22))
    q[..., 1] = np.copysign(0.5 * np.sqrt(np.maximum(0.0, 1.0 + m00 - m11 - m22)), m[..., 2, 1] - m[..., 1, 2])
    q[..., 2] = np.copysign(0.5 * np.sqrt(np.maximum(0.0, 1.0 - m00 + m11 - m22)), m[..., 0, 2] - m[..., 2, 0])
    q[..., 3] = np.copysign(0.5 * np.sqrt(np.maximum(0.0, 1.0 - m00 - m11 + m22)), m[..., 1, 0] - m[..., 0, 1])
    # Near a half turn (w ≈ 0) the antisymmetric part vanishes: Shepperd's method for those.
    half_turn = q[..., 0] < 1e-3
    if np.any(half_turn):
        q[half_turn] = _shepperd(m[half_turn])
    return canonical(normalize(q))


def _shepperd(m: np.ndarray) -> np.ndarray:
    """Shepperd's method for ``[N, 3, 3]``: the largest of (trace, m00, m11, m22) picks the stable formula."""
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    cands = np.stack(
        (
            np.stack((1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01), -1),
            np.stack((m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20), -1),
            np.stack((m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21), -1),
            np.stack((m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22), -1),
        ),
        axis=1,
    )
    best = np.argmax(np.stack((m00 + m11 + m22, m00, m11, m22), -1), axis=-1)
    return cands[np.arange(m.shape[0]), best]


def to_6d(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[..., 4]`` → 6D representation ``[..., 6]`` (first two matrix columns, Zhou et al. 2019)."""
    m = to_matrix(q)
    return np.concatenate((m[..., :, 0], m[..., :, 1]), axis=-1)


def matrix_from_6d(d6: np.ndarray) -> np.ndarray:
    """6D ``[..., 6]`` → rotation matrices ``[..., 3, 3]`` by Gram-Schmidt."""
    d6 = np.asarray(d6, dtype=float)
    a, b = d6[..., :3], d6[..., 3:]
    x = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), _EPS)
    b = b - np.sum(x * b, axis=-1, keepdims=True) * x
    y = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), _EPS)
    z = cross(x, y)
    return np.stack((x, y, z), axis=-1)


def from_6d(d6: np.ndarray) -> np.ndarray:
    """6D ``[..., 6]`` → unit quaternions ``[..., 4]`` (Gram-Schmidt, then the branch-free matrix → quaternion).

    Written on component arrays: the hot path of decoding a whole take's network output.
    """
    d6 = np.asarray(d6, dtype=float)
    ax, ay, az, bx, by, bz = (np.ascontiguousarray(d6[..., i]) for i in range(6))
    n = np.maximum(np.sqrt(ax * ax + ay * ay + az * az), _EPS)
    ax, ay, az = ax / n, ay / n, az / n
    d = ax * bx + ay * by + az * bz
    bx, by, bz = bx - d * ax, by - d * ay, bz - d * az
    n = np.maximum(np.sqrt(bx * bx + by * by + bz * bz), _EPS)
    bx, by, bz = bx / n, by / n, bz / n
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    # columns a, b, c: m00=ax m10=ay m20=az, m01=bx m11=by m21=bz, m02=cx m12=cy m22=cz
    q = np.empty(d6.shape[:-1] + (4,))
    q[..., 0] = 0.5 * np.sqrt(np.maximum(0.0, 1.0 + ax + by + cz))
    q[..., 1] = np.copysign(0.5 * np.sqrt(np.maximum(0.0, 1.0 + ax - by - cz)), bz - cy)
    q[..., 2] = np.copysign(0.5 * np.sqrt(np.maximum(0.0, 1.0 - ax + by - cz)), cx - az)
    q[..., 3] = np.copysign(0.5 * np.sqrt(np.maximum(0.0, 1.0 - ax - by + cz)), ay - bx)
    half_turn = q[..., 0] < 1e-3
    if np.any(half_turn):
        h = [c[half_turn] for c in (ax, bx, cx, ay, by, cy, az, bz, cz)]
        q[half_turn] = _shepperd(np.stack(h, -1).reshape(-1, 3, 3))
    return canonical(normalize(q))


def from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray | float) -> np.ndarray:
    """Quaternion ``[..., 4]`` for a rotation of ``angle_rad`` about ``axis [..., 3]``."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), _EPS)
    return exp(axis * np.asarray(angle_rad, dtype=float)[..., None])


def from_unit_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """:func:`from_axis_angle` for axes ``[F, 3]`` already of unit length (or zero, with a zero angle: the
    identity), without its normalisation and exponential map: cos and sin of the half angles only."""
    half = 0.5 * np.asarray(angle_rad, dtype=float)
    out = np.empty(half.shape + (4,))
    out[..., 0] = np.cos(half)
    out[..., 1:] = axis * np.sin(half)[..., None]
    return out


_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def from_euler(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles ``[..., len(order)]`` applied left to right, e.g. ``order='ZYX'``.

    This is the BVH/ASF convention: ``R = R_order[0] · R_order[1] · R_order[2]``. Each elementary
    rotation ``(cos h, sin h · e_axis)`` is multiplied in by its two-term product (a reader's whole take
    of a joint in a few array operations).
    """
    a = np.asarray(angles_rad, dtype=float)
    order = order.upper()
    q = identity(a.shape[:-1])
    if not order:
        return q
    half = 0.5 * a
    c, s = np.cos(half), np.sin(half)
    q[..., 0] = c[..., 0]
    q[..., _AXIS_INDEX[order[0]] + 1] = s[..., 0]
    for k in range(1, len(order)):
        ax = _AXIS_INDEX[order[k]]
        i, j, m = ax + 1, (ax + 1) % 3 + 1, (ax + 2) % 3 + 1  # the axis and the two after it, cyclically
        ck, sk = c[..., k], s[..., k]
        w, qi, qj, qm = q[..., 0].copy(), q[..., i].copy(), q[..., j].copy(), q[..., m].copy()
        q[..., 0] = w * ck - qi * sk
        q[..., i] = qi * ck + w * sk
        q[..., j] = qj * ck + qm * sk
        q[..., m] = qm * ck - qj * sk
    return q


def to_euler(q: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (radians) ``[..., 3]`` with ``R = R_order[0] · R_order[1] · R_order[2]``.

    The inverse of :func:`from_euler` for Tait–Bryan orders (all three axes differ);
    at gimbal lock (middle angle ±90°) the last angle is set to 0.
    """
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"rotation order must be a permutation of XYZ, got {order!r}")
    i, j, k = (_AXIS_INDEX[a] for a in order)
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    m = to_matrix(q)
    sb = np.clip(s * m[..., i, k], -1.0, 1.0)
    b = np.arcsin(sb)
    a = np.arctan2(-s * m[..., j, k], m[..., k, k])
    c = np.arctan2(-s * m[..., i, j], m[..., i, i])
    lock = np.sqrt(np.maximum(0.0, 1.0 - sb * sb)) < 1e-7
    if np.any(lock):  # R = R_i(a) · R_j(±90°): read a from R · R_j(b)ᵀ
        axis_j = np.zeros(3)
        axis_j[j] = 1.0
        rj = to_matrix(from_axis_angle(axis_j, b))
        mm = m @ np.swapaxes(rj, -1, -2)
        p, r = (i + 2) % 3, (i + 1) % 3
        a = np.where(lock, np.arctan2(mm[..., p, r], mm[..., r, r]), a)
        c = np.where(lock, 0.0, c)
    return np.stack((a, b, c), axis=-1)


def from_two_frames(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rotation taking orthonormal frame ``src [..., 3, 3]`` (columns) onto ``dst``: ``dst · srcᵀ``."""
    return from_matrix(np.asarray(dst) @ np.swapaxes(np.asarray(src), -1, -2))


def frame_from_vectors(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Orthonormal frame ``[..., 3, 3]`` (columns): ``primary``, then ``secondary`` made orthogonal, then their cross."""
    a = np.asarray(primary, dtype=float)
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), _EPS)
    b = np.asarray(secondary, dtype=float)
    b = b - np.sum(a * b, axis=-1, keepdims=True) * a
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), _EPS)
    return np.stack((a, b, cross(a, b)), axis=-1)
