"""Smoothing any rig's animation curves with the SO(3) filter and smoother: numpy only, no ``bpy``.

What the Blender tool (:mod:`addon.blender.action_cleanup`) and ``scripts/clean_action.py`` run:

* :func:`evaluate_curve`   an F-curve's value on a frame grid from its keys (constant, linear and
                           Bézier segments, constant/linear extrapolation), as Blender evaluates it.
* :func:`smooth_rotations` ``[F, B, 4]`` bone rotations sampled on the frame grid → smoothed, unit,
                           sign-continuous quaternions (one-frame spikes taken out first, optional).
* :func:`smooth_linear`    ``[F, C]`` values (the root location) through the same filter and slider.
* :func:`euler_to_quat` / :func:`quat_to_euler`  Blender's Euler convention for any of the six
                           orders; back to Euler on the branch and turn nearest the original curves,
                           so that smoothing never introduces a flip or a wrap.
* :func:`at_frames`        the smoothed grid sampled at (sub)frames: the user's own key frames.

Filter parameters for an arbitrary bone (:func:`generic_params`): the network's
``model.meta['filter']`` describes the *network's* errors on its 23 body segments, which say nothing
about a finger of a Mixamo rig or a hand-keyed prop, and a bone does not map to a segment. The
filter's response depends on ``R`` and ``Q`` only through their ratio (``λ = sqrt(σa² q_scale Δt⁴ / R)``,
see :func:`.filter.steady_state_gains`), so one generic pair fixes the scale and the one slider
(:func:`.smoothing.strength_to_q_scale`, 0 … 1) moves the ratio: ``R = (1°)²`` per axis and
``σa = GENERIC_SIGMA_A`` rad/s². The steady-state filter's −3 dB point, passed forward and back as
the smoother does, is then about 18 Hz at strength 0, 9.5 Hz at 0.25, 4.9 Hz at 0.5, 2.5 Hz at 0.75
and 1.2 Hz at 1 (at 60 fps; within 10 % at 30 and 120 fps: Δt enters in seconds). A mocap take with
a couple of degrees of noise wants a few Hz, the middle of the slider.

Location (:func:`smooth_linear`): each channel is filtered as the angle of a rotation about one fixed
axis, scaled into ±1 rad. Rotations about one axis commute, and the error-state filter's state is
per axis, so on them it *is* the linear constant-velocity Kalman filter (and RTS smoother) of that
angle, exactly: the same code, modes and slider as the rotations, with the same cutoff.
"""
from __future__ import annotations

import math

import numpy as np

from . import filter as kf
from . import modes, smoothing
from . import rotations as rot

#: Blender's Euler orders (``PoseBone.rotation_mode``); a bone's angles are always ``(x, y, z)``.
EULER_ORDERS: tuple[str, ...] = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
#: Modes that run without the network's variance (the table's names).
MODES: tuple[str, ...] = tuple(m.name for m in modes.available(has_variance=False))
DEFAULT_MODE = "rts"
DEFAULT_STRENGTH = 0.5
GENERIC_R_SD_DEG = 1.0
GENERIC_SIGMA_A = 2.5  # rad/s²: only R / σa² matters (module docstring)
#: A frame is a spike when it is this many times the bone's median distance (and SPIKE_MIN_DEG) away
#: from the midpoint of its two neighbours and farther than either neighbour is. For white noise the
#: distance is a χ₃ variable, whose median is 1.54 σ: 3 medians are 4.6 σ, one false frame in ~10⁴.
SPIKE_MEDIANS = 3.0
SPIKE_MIN_DEG = 4.0
#: :func:`bone_strengths`: the strengths tried, and the frames (in windows) the cross-validation reads.
#: (Six strengths in three windows: on the cleanup bench's four takes 1-2 % more angle error than eleven
#: in eight, at about a quarter of the cost; 0.24 s on 10 minutes x 60 bones.)
CV_GRID: tuple[float, ...] = tuple(round(0.2 * i, 1) for i in range(6))
CV_WINDOW_FRAMES = 256
CV_WINDOWS = 3
_AXIS = {"X": 0, "Y": 1, "Z": 2}


class Unsupported(ValueError):
    """A curve this module cannot evaluate (an interpolation other than constant, linear, Bézier)."""


def generic_params(n: int) -> kf.FilterParams:
    """Filter parameters for ``n`` arbitrary bones (module docstring)."""
    return kf.FilterParams.default(int(n), GENERIC_R_SD_DEG, GENERIC_SIGMA_A)


def check_mode(mode: str) -> str:
    """``mode`` if it runs without the network's variance; a ValueError naming the choices otherwise."""
    m = modes.get(mode)
    if m.name not in MODES:
        raise ValueError(f"smoothing mode {mode!r} needs the network's confidence; for curves use one of {', '.join(MODES)}")
    return m.name


# --------------------------------------------------------------------------- Euler angles


def _check_order(order: str) -> str:
    order = str(order).upper()
    if order not in EULER_ORDERS:
        raise ValueError(f"Euler order must be one of {', '.join(EULER_ORDERS)}, got {order!r}")
    return order


def euler_to_quat(euler: np.ndarray, order: str) -> np.ndarray:
    """Blender Euler angles ``[..., 3]`` (``x, y, z`` radians; ``order`` applied first to last,
    i.e. ``R = R_order[2] · R_order[1] · R_order[0]``) → quaternions ``[..., 4]`` (w, x, y, z)."""
    order = _check_order(order)
    e = np.asarray(euler, dtype=float)
    rev = order[::-1]
    return rot.from_euler(np.stack([e[..., _AXIS[a]] for a in rev], axis=-1), rev)


def quat_to_euler(q: np.ndarray, order: str, near: np.ndarray | None = None) -> np.ndarray:
    """Quaternions ``[..., 4]`` → Blender Euler angles ``[..., 3]`` (x, y, z) in ``order``.

    Of the two angle sets of each rotation and their 2π turns, the one nearest ``near`` (same shape
    as the result; e.g. the curves' own values at that frame) is returned; without ``near`` the
    principal one (middle angle within ±90°).
    """
    order = _check_order(order)
    rev = order[::-1]
    a = rot.to_euler(np.asarray(q, dtype=float), rev)  # angles in rev's positions
    if near is not None:
        n = np.asarray(near, dtype=float)
        n_rev = np.stack([n[..., _AXIS[c]] for c in rev], axis=-1)
        alt = a + np.array([math.pi, 0.0, math.pi])
        alt[..., 1] = math.pi - a[..., 1]  # (a, b, c) ≡ (a + π, π − b, c + π) for Tait–Bryan angles
        cands = []
        for c in (a, alt):
            c = c + 2.0 * math.pi * np.round((n_rev - c) / (2.0 * math.pi))
            cands.append(c)
        d0 = np.sum((cands[0] - n_rev) ** 2, axis=-1)
        d1 = np.sum((cands[1] - n_rev) ** 2, axis=-1)
        a = np.where((d1 < d0)[..., None], cands[1], cands[0])
    out = np.empty_like(a)
    for pos, c in enumerate(rev):
        out[..., _AXIS[c]] = a[..., pos]
    return out


def _wrapped_sq(d: np.ndarray) -> np.ndarray:
    """Squared distance of angle differences ``[..., 3]`` taken modulo 2π."""
    w = (d + math.pi) % (2.0 * math.pi) - math.pi
    return np.sum(w * w, axis=-1)


def euler_sequence(q: np.ndarray, order: str, start: np.ndarray | None = None) -> np.ndarray:
    """Blender Euler angles ``[F, ..., 3]`` for a sequence of rotations ``q [F, ..., 4]``, continuous in time.

    Frame by frame the angle set (of the two each rotation has) nearest the previous frame's is
    kept, as a parity like the quaternion sign in :func:`.rotations.make_continuous`, and the 2π
    turns are unwrapped: through a gimbal lock too, no channel jumps. The first frame takes the
    set and turns nearest ``start`` (``[..., 3]``, e.g. the curves' own first frame).
    """
    order = _check_order(order)
    q = np.asarray(q, dtype=float)
    c0 = quat_to_euler(q, order)
    rev = order[::-1]
    first, mid, last = (_AXIS[c] for c in rev)
    c1 = c0.copy()
    c1[..., first] += math.pi
    c1[..., last] += math.pi
    c1[..., mid] = math.pi - c0[..., mid]
    if q.shape[0] > 1:
        toggle = _wrapped_sq(c1[1:] - c0[:-1]) < _wrapped_sq(c0[1:] - c0[:-1])
        parity = np.concatenate((np.zeros((1,) + toggle.shape[1:], bool), np.cumsum(toggle, axis=0) % 2 == 1), axis=0)
    else:
        parity = np.zeros(q.shape[:-1], bool)
    if start is not None:  # the branch of frame 0 nearest the curves' own
        s = np.asarray(start, dtype=float)
        flip0 = _wrapped_sq(c1[0] - s) < _wrapped_sq(c0[0] - s)
        parity = parity ^ flip0
    e = np.where(parity[..., None], c1, c0)
    e = np.unwrap(e, axis=0)
    if start is not None:
        e = e + 2.0 * math.pi * np.round((np.asarray(start, dtype=float) - e[0]) / (2.0 * math.pi))
    return e


def euler_flips(euler: np.ndarray, threshold_deg: float = 90.0) -> int:
    """Frames at which any Euler channel of ``[F, ..., 3]`` jumps by more than ``threshold_deg``."""
    e = np.asarray(euler, dtype=float)
    if e.shape[0] < 2:
        return 0
    jump = np.abs(np.diff(e, axis=0)) > math.radians(threshold_deg)
    return int(np.count_nonzero(jump.reshape(jump.shape[0], -1).any(axis=1)))


# --------------------------------------------------------------------------- curve evaluation

#: ``Keyframe.interpolation`` values this module evaluates (Blender's enum numbers).
INTERP_CONSTANT, INTERP_LINEAR, INTERP_BEZIER = 0, 1, 2


def _bezier_segment(x0, y0, x1, y1, x2, y2, x3, y3, f, iterations: int = 40) -> np.ndarray:
    """``y`` of the cubic Bézier ``(x0,y0) … (x3,y3)`` where its ``x`` equals ``f`` (all arrays).

    The handles are first shortened as Blender does (``BKE_fcurve_correct_bezpart``) so that x is
    monotonic; ``x(t) = f`` is then solved by bisection.
    """
    length = x3 - x0
    h1x, h1y = x0 - x1, y0 - y1
    h2x, h2y = x3 - x2, y3 - y2
    len1, len2 = np.abs(h1x), np.abs(h2x)
    tot = len1 + len2
    fac = np.where(tot > length, length / np.where(tot > 0, tot, 1.0), 1.0)
    x1, y1 = x0 - fac * h1x, y0 - fac * h1y
    x2, y2 = x3 - fac * h2x, y3 - fac * h2y
    lo, hi = np.zeros_like(f), np.ones_like(f)

    def cubic(p0, p1, p2, p3, t):
        s = 1.0 - t
        return s * s * s * p0 + 3.0 * s * s * t * p1 + 3.0 * s * t * t * p2 + t * t * t * p3

    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        below = cubic(x0, x1, x2, x3, mid) < f
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return cubic(y0, y1, y2, y3, 0.5 * (lo + hi))


def evaluate_curve(co: np.ndarray, frames: np.ndarray, interpolation: np.ndarray | None = None,
                   handle_left: np.ndarray | None = None, handle_right: np.ndarray | None = None,
                   extrapolation: str = "CONSTANT") -> np.ndarray:
    """An F-curve's values at ``frames`` from its keys, as Blender evaluates it (no modifiers).

    ``co``, ``handle_left``, ``handle_right``: ``[N, 2]`` (frame, value) sorted by frame;
    ``interpolation``: ``[N]`` enum numbers (the key's own, for the segment to its right; default
    linear). Raises :class:`Unsupported` for interpolations other than constant, linear, Bézier.
    """
    co = np.asarray(co, dtype=float).reshape(-1, 2)
    f = np.asarray(frames, dtype=float)
    n = co.shape[0]
    if n == 0:
        raise ValueError("a curve without keys has no value")
    x, y = co[:, 0], co[:, 1]
    interp = np.full(n, INTERP_LINEAR) if interpolation is None else np.asarray(interpolation).reshape(-1)
    used = interp[:-1] if n > 1 else interp[:0]
    bad = ~np.isin(used, (INTERP_CONSTANT, INTERP_LINEAR, INTERP_BEZIER))
    if np.any(bad):
        raise Unsupported(f"interpolation {int(used[bad][0])} (easing) is not evaluated here")
    if np.any(used == INTERP_BEZIER) and (handle_left is None or handle_right is None):
        raise ValueError("Bézier keys need their handles")
    out = np.empty(f.shape)
    i = np.clip(np.searchsorted(x, f, side="right") - 1, 0, max(n - 2, 0))
    before, after = f <= x[0], f >= x[-1]
    inside = ~(before | after)
    out[before] = y[0]
    out[after] = y[-1]
    if extrapolation == "LINEAR" and n > 1:
        def slope(k, k2, handle, sign):
            if interp[min(k, k2)] == INTERP_BEZIER and handle is not None:
                h = np.asarray(handle, dtype=float).reshape(-1, 2)[k]
                dx = (x[k] - h[0]) * sign
                return (y[k] - h[1]) / dx * sign if dx != 0 else 0.0
            if interp[min(k, k2)] == INTERP_CONSTANT:
                return 0.0
            return (y[k2] - y[k]) / (x[k2] - x[k]) if x[k2] != x[k] else 0.0

        out[before] = y[0] + (f[before] - x[0]) * slope(0, 1, handle_left, 1.0)
        out[after] = y[-1] + (f[after] - x[-1]) * slope(n - 1, n - 2, handle_right, -1.0)
    if n > 1 and np.any(inside):
        fi, ii = f[inside], i[inside]
        kind = interp[ii]
        x0, y0, x3, y3 = x[ii], y[ii], x[ii + 1], y[ii + 1]
        span = np.where(x3 > x0, x3 - x0, 1.0)
        val = np.where(kind == INTERP_CONSTANT, y0, y0 + (fi - x0) / span * (y3 - y0))
        bz = kind == INTERP_BEZIER
        if np.any(bz):
            hr = np.asarray(handle_right, dtype=float).reshape(-1, 2)[ii[bz]]
            hl = np.asarray(handle_left, dtype=float).reshape(-1, 2)[ii[bz] + 1]
            val[bz] = _bezier_segment(x0[bz], y0[bz], hr[:, 0], hr[:, 1], hl[:, 0], hl[:, 1], x3[bz], y3[bz], fi[bz])
        exact = fi == x0  # a key's own frame: its value (Blender's, to the bit)
        val[exact] = y0[exact]
        out[inside] = val
    return out


# --------------------------------------------------------------------------- smoothing


def find_spikes(q: np.ndarray, medians: float = SPIKE_MEDIANS, min_deg: float = SPIKE_MIN_DEG,
                midpoints: bool = False):
    """``[F, B]`` True on one-frame spikes of the rotations ``q [F, B, 4]`` (any signs and norms).

    A frame ``t`` is a spike when its rotation is farther from the midpoint of ``t−1`` and ``t+1``
    than ``max(medians × the bone's median of that distance, min_deg)`` and farther than either
    neighbour is from its own midpoint. The first and last
    frames are never spikes. A one-frame reversal of a hand-keyed snap looks the same: turn this off there.
    ``midpoints``: also return the midpoints ``[F, B, 4]`` (unit; the frame itself at both ends).

    Computed from three dot products of frame pairs (``m = a ± c``: ``|m|² = |a|² + |c|² + 2|a·c|``,
    ``b·m = b·a ± b·c``) and compared as cosines (the angle is monotone in them), so no frame-sized
    quaternion temporary is made.
    """
    q = np.asarray(q, dtype=float)
    out = np.zeros(q.shape[:2], bool)
    if q.shape[0] < 5:
        return (out, rot.normalize(q)) if midpoints else out
    sq = np.einsum("fbi,fbi->fb", q, q)                      # |q_t|²
    d1 = np.einsum("fbi,fbi->fb", q[1:], q[:-1])            # q_t · q_{t−1}
    d2 = np.einsum("fbi,fbi->fb", q[2:], q[:-2])            # q_{t+1} · q_{t−1}: a · c
    sign = np.where(d2 < 0.0, -1.0, 1.0)                     # the midpoint takes c on a's side
    mm2 = sq[:-2] + sq[2:] + 2.0 * np.abs(d2)
    bm = np.abs(d1[:-1] + sign * d1[1:])                     # b·a + s b·c
    cos_half = np.clip(bm / np.maximum(np.sqrt(mm2 * sq[1:-1]), 1e-300), 0.0, 1.0)  # cos(d / 2), [F-2, B]
    step = max(1, cos_half.shape[0] // 4096)  # the median of ≥ 4096 frames is plenty
    thr = np.maximum(medians * np.median(2.0 * np.arccos(cos_half[::step]), axis=0), math.radians(min_deg))
    far = cos_half < np.cos(np.minimum(thr, 2.0 * math.pi) / 2.0)
    peak = np.zeros_like(far)
    peak[1:-1] = (cos_half[1:-1] < cos_half[:-2]) & (cos_half[1:-1] < cos_half[2:])
    out[1:-1] = far & peak
    if not midpoints:
        return out
    mid = rot.normalize(q.copy())
    f, b, m = _spike_midpoints(q, out)
    mid[f, b] = m
    return out, mid


def _spike_midpoints(q: np.ndarray, spikes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(frames, bones, midpoints [n, 4])`` of the spikes (:func:`find_spikes`' unless given): the unit
    midpoint of each spike's two neighbours, the second on the first's side."""
    f, b = np.nonzero(find_spikes(q) if spikes is None else spikes)
    a, c = q[f - 1, b], q[f + 1, b]
    m = a + np.where(np.sum(a * c, axis=-1) < 0.0, -1.0, 1.0)[:, None] * c
    return f, b, m / np.linalg.norm(m, axis=-1, keepdims=True)


def _same_sign_as(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` with each bone's sign flipped where its first frame points away from ``ref``'s (in place)."""
    flip = np.sum(q[0] * ref[0], axis=-1) < 0.0  # [B]
    if np.any(flip):
        q[:, flip] *= -1.0
    return q


def _despiked(q: np.ndarray) -> np.ndarray:
    """``q`` with :func:`find_spikes`' frames replaced by their neighbours' midpoint (a copy only if any)."""
    f, b, mid = _spike_midpoints(q)
    if len(f) == 0:
        return q
    out = q.copy()
    out[f, b] = mid
    return out


def _windows(q: np.ndarray, length: int, count: int) -> np.ndarray:
    """Up to ``count`` windows of ``length`` frames spread over ``q [F, B, 4]`` (enough to cover a short take),
    side by side as columns ``[length, n · B, 4]`` (window-major): the filter's cost is per frame of
    recursion, so side by side they cost one window. The whole take when it is no longer than a window."""
    F = q.shape[0]
    if F <= length:
        return q
    n = min(count, -(-F // length))
    starts = np.linspace(0, F - length, n).round().astype(int)
    return np.concatenate([q[a:a + length] for a in starts], axis=1)


def bone_strengths(q: np.ndarray, mode: str = DEFAULT_MODE, strength: float = DEFAULT_STRENGTH, fps: float = 60.0,
                   despike: bool = True) -> np.ndarray:
    """Each bone's own strength ``[B]`` (0…1), chosen from its curves by cross-validation.

    Bones differ: a spine turns slowly, a thumb spins, a hand-keyed prop holds still, so one strength
    over-smooths some and under-smooths others. For every strength of :data:`CV_GRID` the filter runs
    on the even frames only (the odd ones bridged by its prediction) and is scored on how well it
    predicts the odd frames it did not see (mean squared angle): noise cannot be predicted, motion can,
    so the minimum is the strength that keeps motion and drops noise (the classic hold-out choice of a
    smoothing bandwidth). The minimum is refined by a parabola through its neighbours. Measured on up
    to :data:`CV_WINDOWS` windows of :data:`CV_WINDOW_FRAMES` frames spread over the take (the cost does not
    grow with its length). ``strength`` then shifts every bone's choice: ``DEFAULT_STRENGTH`` keeps it, 0 / 1 are
    the lightest / heaviest smoothing. The smoother modes only: a causal filter's lag grows with its
    strength, which this choice does not weigh (on the cleanup bench's takes its per-bone choice lagged
    1.2-1.8 frames against the causal target of 1), so causal modes get ``strength`` for every bone.
    """
    mode = check_mode(mode)
    q = np.asarray(q, dtype=float)
    F, B = q.shape[:2]
    offset = float(strength) - DEFAULT_STRENGTH
    m = modes.get(mode)
    if F < 8 or B == 0 or m.family != "kalman" or not m.smoother:
        return np.full(B, float(np.clip(DEFAULT_STRENGTH + offset, 0.0, 1.0)))
    z = _windows(q, CV_WINDOW_FRAMES, CV_WINDOWS)
    z = _despiked(z) if despike else z
    W, C = z.shape[:2]
    even = np.zeros((W, C), bool)
    even[::2] = True
    zo = rot.normalize(z[1::2])
    grid = np.asarray(CV_GRID, dtype=float)
    err = np.empty((len(grid), B))
    for i, out in enumerate(smoothing.smooth_strengths(z, mode, list(grid), fps, generic_params(C), valid=even)):
        c = np.abs(np.einsum("fbi,fbi->fb", out[1::2], zo))
        err[i] = (np.arccos(np.clip(c, 0.0, 1.0)) ** 2).mean(axis=0).reshape(-1, B).mean(axis=0)
    k = err.argmin(axis=0)
    best = grid[k]
    inner = (k > 0) & (k < len(grid) - 1)
    if np.any(inner):
        b = np.flatnonzero(inner)
        e0, e1, e2 = err[k[b] - 1, b], err[k[b], b], err[k[b] + 1, b]
        curv = e0 - 2.0 * e1 + e2
        step = np.where(curv > 0, 0.5 * (e0 - e2) / np.where(curv > 0, curv, 1.0), 0.0)
        best[b] += np.clip(step, -0.5, 0.5) * (grid[1] - grid[0])
    return np.clip(best + offset, 0.0, 1.0)


def smooth_rotations(q: np.ndarray, mode: str = DEFAULT_MODE, strength: float | np.ndarray = DEFAULT_STRENGTH,
                     fps: float = 60.0, despike: bool = True, valid: np.ndarray | None = None) -> np.ndarray:
    """Smoothed bone rotations ``[F, B, 4]``: unit, sign-continuous, the first frame on the input's side.

    ``q``: ``[F, B, 4]`` on a uniform frame grid at ``fps`` (any signs and norms: the filter
    reads a measurement only through ``Log(q̂⁻¹ z)``; its output is unit and sign-continuous).
    ``strength``: one for every bone, or ``[B]`` one per bone (e.g. :func:`bone_strengths`; the
    Kalman modes only). ``despike``: frames :func:`find_spikes` marks are replaced by the midpoint of
    their neighbours before filtering (every frame stays measured, so the filter keeps its
    steady-state gains and its speed). ``valid``: ``[F, B]`` frames to use (others are bridged by the prediction).
    """
    mode = check_mode(mode)
    q = np.asarray(q, dtype=float)
    if q.ndim != 3 or q.shape[-1] != 4:
        raise ValueError(f"rotations must be [frames, bones, 4], got {q.shape}")
    if q.shape[0] == 0 or q.shape[1] == 0:
        return q.copy()
    z = _despiked(q) if despike else q
    ok = None if valid is None else np.array(np.broadcast_to(valid, q.shape[:2]), bool)
    params = generic_params(q.shape[1])
    per_bone = np.ndim(strength) > 0
    if per_bone and modes.get(mode).family == "kalman":
        ratio = np.array([smoothing.strength_to_q_scale(float(x)) for x in np.asarray(strength).ravel()])
        if ratio.shape != (q.shape[1],):
            raise ValueError(f"per-bone strengths must be [{q.shape[1]}], got {np.shape(strength)}")
        params.sigma_a2 = params.sigma_a2 * (ratio / smoothing.strength_to_q_scale(DEFAULT_STRENGTH))[:, None]
        strength = DEFAULT_STRENGTH
    elif per_bone:
        strength = float(np.median(strength))
    out = smoothing.smooth(z, mode, strength, fps, params, valid=ok)
    return _same_sign_as(out, q)


def smooth_linear(x: np.ndarray, mode: str = DEFAULT_MODE, strength: float = DEFAULT_STRENGTH,
                  fps: float = 60.0, per_channel: bool = False) -> np.ndarray:
    """``[F, C]`` values (e.g. the root location) through the linear constant-velocity filter (module docstring).

    ``per_channel``: each channel's strength chosen as :func:`bone_strengths` chooses a bone's (on the same
    angle representation), ``strength`` shifting them; otherwise ``strength`` for every channel.
    """
    mode = check_mode(mode)
    x = np.asarray(x, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"values must be [frames, channels], got {x.shape}")
    if x.shape[0] == 0 or x.shape[1] == 0:
        return x.copy()
    x0 = x[:1]
    span = np.max(np.abs(x - x0), axis=0)
    scale = np.where(span > 0, 1.0 / np.where(span > 0, span, 1.0), 0.0)  # into ±1 rad
    half = 0.5 * (x - x0) * scale
    q = np.zeros(x.shape + (4,))
    q[..., 0], q[..., 1] = np.cos(half), np.sin(half)
    if per_channel:
        out = smooth_rotations(q, mode, bone_strengths(q, mode, strength, fps, despike=False), fps, despike=False)
    else:
        out = smoothing.smooth(q, mode, strength, fps, generic_params(x.shape[1]))
    angle = 2.0 * np.arctan2(out[..., 1], out[..., 0])
    res = x0 + angle / np.where(scale > 0, scale, 1.0)
    return np.where(span > 0, res, x)


def at_frames(q_grid: np.ndarray, first_frame: float, frames: np.ndarray) -> np.ndarray:
    """Rotations ``[N, 4]`` at (sub)frames from one bone's grid ``q_grid [F, 4]`` starting at ``first_frame``
    (slerp between grid frames, held beyond its ends)."""
    q = np.asarray(q_grid, dtype=float)
    u = np.clip(np.asarray(frames, dtype=float) - float(first_frame), 0.0, q.shape[0] - 1.0)
    i0 = np.floor(u).astype(int)
    i1 = np.minimum(i0 + 1, q.shape[0] - 1)
    t = u - i0
    out = q[i0].copy()
    frac = t > 0
    if np.any(frac):
        out[frac] = rot.slerp(q[i0[frac]], q[i1[frac]], t[frac])
    return out


def values_at(v_grid: np.ndarray, first_frame: float, frames: np.ndarray) -> np.ndarray:
    """Linear values ``[N, ...]`` at (sub)frames from a grid ``[F, ...]`` starting at ``first_frame``."""
    v = np.asarray(v_grid, dtype=float)
    u = np.clip(np.asarray(frames, dtype=float) - float(first_frame), 0.0, v.shape[0] - 1.0)
    i0 = np.floor(u).astype(int)
    i1 = np.minimum(i0 + 1, v.shape[0] - 1)
    t = (u - i0).reshape((-1,) + (1,) * (v.ndim - 1))
    return v[i0] * (1.0 - t) + v[i1] * t


# --------------------------------------------------------------------------- quality measures (tests, benchmark)


def rotation_jitter(q: np.ndarray, fps: float) -> np.ndarray:
    """Per bone, the mean angular jerk ``‖ω_{t+2} − 2ω_{t+1} + ω_t‖ · fps³`` (rad/s³) of ``q [F, B, 4]``,
    ``ω_t = Log(q_t⁻¹ q_{t+1})`` (normalised first; NaN for fewer than 4 frames)."""
    q = rot.normalize(np.asarray(q, dtype=float))
    if q.shape[0] < 4:
        return np.full(q.shape[1], np.nan)
    w = rot.log(rot.multiply(rot.conjugate(q[:-1]), q[1:]))
    jerk = w[2:] - 2.0 * w[1:-1] + w[:-2]
    return np.linalg.norm(jerk, axis=-1).mean(axis=0) * fps**3


def angle_error_deg(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per bone, the mean angle (deg) between the normalised ``q`` and ``ref`` ``[F, B, 4]``."""
    return np.degrees(rot.angle_between(rot.normalize(np.asarray(q, float)), rot.normalize(np.asarray(ref, float)))).mean(axis=0)


def rotation_lag(q: np.ndarray, ref: np.ndarray, min_range_deg: float = 5.0) -> float:
    """Mean lag (frames; positive = ``q`` behind ``ref``) of the bones' rotation vectors relative to
    the reference's first frame, over the axes that move by at least ``min_range_deg``."""
    from .metrics import signal_lag

    ref = rot.make_continuous(rot.normalize(np.asarray(ref, float)))
    q = rot.normalize(np.asarray(q, float))
    r0 = rot.conjugate(ref[:1])
    a = rot.log(rot.multiply(r0, ref)).reshape(ref.shape[0], -1)
    b = rot.log(rot.multiply(r0, q)).reshape(q.shape[0], -1)
    moving = np.ptp(a, axis=0) >= math.radians(min_range_deg)
    if not np.any(moving):
        return 0.0
    return float(np.mean(signal_lag(b[:, moving], a[:, moving])))
