"""Grounded motion: foot contacts and root travel from the estimated pose alone (no reference needed).

Definitions (docs/method.md, "Grounded motion"):

* **Sole points.** Per foot a *heel* (the ankle, lowered by the heel height ``HEEL_FRACTION`` of
  body height in the foot's own frame) and a *ball* (the toe segment's origin), both relative to
  the pelvis in world axes: the same two points :func:`.body.standing_root` stands on.
* **Floor and foot height.** The floor under the body is its lowest sole point; a foot's height
  is its lower sole point above that floor.
* **Foot weights** ``w_f ∝ σ((CONTACT_HEIGHT_M − height_f) / CONTACT_WIDTH_M) · σ((PLANTED_SPEED_M_S
  − u_f) / PLANTED_SPEED_WIDTH_M_S)`` (σ the logistic). The height term: a foot on the floor
  scores ≈ 0.95, one 3 cm up 0.5, one 6 cm up 0.05. The speed term: ``u_f`` is the foot's world
  speed predicted from its pelvis-frame displacement and the root's recent displacement (the
  mean over ``RECENT_S`` of a first pass weighted by heights alone), averaged over
  ``SPEED_SMOOTHING_S``: a planted foot is still, a swinging one moving (the pelvis-frame speed
  alone cannot tell them apart: the planted foot moves backwards in it about as fast as the
  swing foot forwards).
* **Contact probability** (what is shown and keyed) ``p_f = support · σ(height term) · σ(speed
  term)`` with ``u_f`` the foot's world speed in the solved motion.
  ``support`` goes 1 → 0 as the pelvis comes down towards the feet (the lowest sole point less
  than ``SUPPORT_RATIO`` × leg length below the pelvis): sitting, kneeling and lying have no
  supporting foot.
* **Root travel.** Each frame the pelvis moves horizontally by minus the contact-weighted
  displacement of the sole points, ``Δr = −Σ_f w_f Σ_i a_fi ΔP_fi`` with ``w_f = p_f / Σ p`` (the
  height terms alone when neither foot is still) and
  ``a_fi`` a soft minimum over the foot's two points (heel-to-ball roll), all weights of the
  current frame: a foot that stays planted does not move, and the hand-over between feet is a
  blend of velocities, so it has no pop. Without support (sitting, lying) the root holds still.
  The pelvis height puts the lowest sole point on the floor (z = 0), so no foot goes below it.
* **Flight** (running, hopping) cannot be seen in orientations: the lower foot is taken as
  planted throughout, so a hop is shown as a crouch on the floor and a run's flight is carried
  by the lower foot's motion, not ballistically.
* **Gaps** (a dropped sensor, ``valid`` False): the contacts hold their last valid state.
* **Leg pin** (:func:`pin_legs`, the ``contacts`` root mode offline): the root keeps one planted foot still;
  when both are down each would slide by part of the legs' disagreement, so each foot is also held against
  its own slide of the last :data:`PIN_LEAK_S` by re-aiming its thigh and shin (two-bone IK), and let go
  after it lifts. The live step shows the root solve without it (its cost would not fit the live budget);
  the take baked at Stop has it.

One definition, two forms with the same numbers (to rounding, tested): :func:`solve` over a whole take
(vectorised, zero lag: each frame needs only itself and the one before) and :class:`RootStep`
one frame at a time (live).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import body
from .features import forward_fill
from .parallel import thread_map
from . import rotations as rot

#: Heel height below the ankle, as a fraction of body height (also :func:`body.standing_root`'s rule).
HEEL_FRACTION = body.HEEL_FRACTION
CONTACT_HEIGHT_M = 0.03
CONTACT_WIDTH_M = 0.01
#: Soft minimum between a foot's heel and ball (m): which of the two carries the foot's weight.
ROLL_WIDTH_M = 0.01
#: A foot counts as planted while its world speed, from the root's recent speed, is below this (m/s).
PLANTED_SPEED_M_S = 0.5
PLANTED_SPEED_WIDTH_M_S = 0.15
#: The root's recent speed: a causal mean over this long (s) of a first pass weighted by heights alone.
RECENT_S = 0.5
#: The predicted world speed is a causal mean over this long (s): it is made of frame-to-frame
#: displacements, and unsmoothed their noise picks the foot that moved least and the root drifts.
SPEED_SMOOTHING_S = 0.1
#: Support fades from 1 to 0 as the lowest sole point rises from this far (× leg length) below the
#: pelvis (standing ≈ 1.05, a crouched walk ≈ 0.8, sitting on a chair ≈ 0.55).
SUPPORT_RATIO = (0.75, 0.6)
#: Leg pinning (:func:`pin_legs`): a foot's hold grows from its contact ``PIN_FROM`` to full at ``PIN_FULL``, is
#: let go with this time constant (s) once the foot lifts, and moves the ankle at most ``PIN_MAX_M``. Chosen on
#: the cross-validation folds' held-out subjects (``python -m scripts.devkit.contact_tuning --folds D --pin``).
PIN_FROM, PIN_FULL = 0.05, 0.35
PIN_RELEASE_S = 0.3
#: ... and while the foot stays down the hold leaks with this time constant (s): a foot is held against its
#: slide of about the last two seconds, so a long stand's slow slides do not add up into bent legs.
PIN_LEAK_S = 2.0
PIN_MAX_M = 0.15

#: The root modes (one table for every surface): name → (label, description).
ROOT_MODES: dict[str, tuple[str, str]] = {
    "contacts": ("Foot Contacts", "Root travel and height from the feet planted on the floor (works without a reference)"),
    "reference": ("Reference Root", "The full-body reference's own root path (needs a reference take)"),
    "in_place": ("In Place", "The feet on the floor, no horizontal travel"),
}


def check_root_mode(name: str) -> str:
    if name not in ROOT_MODES:
        raise ValueError(f"unknown root mode {name!r}; expected one of {', '.join(ROOT_MODES)}")
    return name


_LEGS = tuple(tuple(body.INDEX[f"{side}{s}"] for s in ("UpperLeg", "LowerLeg", "Foot", "Toe")) for side in ("Left", "Right"))


@dataclass
class Grounding:
    """A solved take: ``root_m [F, 3]`` pelvis position (floor at z = 0) and ``contacts [F, 2]`` (left, right, 0…1)."""

    root_m: np.ndarray
    contacts: np.ndarray


def leg_length(offsets_m: np.ndarray) -> float:
    """Hip to ankle along the T-pose leg (m), the mean of both legs."""
    o = np.asarray(offsets_m, dtype=float)
    return float(np.mean([np.linalg.norm(o[lo]) + np.linalg.norm(o[ft]) for _, lo, ft, _ in _LEGS]))


def _rotate_fixed(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``rotate(q, v)`` for quaternions ``q`` (indexable by component first: ``q[0]`` is w) and one fixed vector, as components.

    The same formula as :func:`.rotations.rotate` (``v + w·t + u × t``, ``t = 2 u × v``) written
    out per component: for a take this is ~30 operations on contiguous [F] arrays instead of
    temporaries of the whole [F, 4] quaternion array.
    """
    w, x, y, z = q[0], q[1], q[2], q[3]
    vx, vy, vz = (float(c) for c in v)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx)


_CHUNK = 8192
_LEG_SEGMENTS = [s for up, lo, ft, _ in _LEGS for s in (0, up, lo, ft, ft)]


def _leg_vectors(offsets_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ten (segment, vector) pairs of both legs: pelvis → hip, thigh → knee, shank → ankle, foot → heel, foot → ball."""
    o = np.asarray(offsets_m, dtype=float)
    heel_drop = np.array([0.0, 0.0, -HEEL_FRACTION * body.body_height(o)])
    return np.array(_LEG_SEGMENTS), np.array([v for up, lo, ft, toe in _LEGS for v in (o[up], o[lo], o[ft], heel_drop, o[toe])])


def _frame_sole_points(q: np.ndarray, segs: np.ndarray, vecs: np.ndarray) -> np.ndarray:
    """:func:`sole_points` of one frame ``q [23, 4]``: one small rotation call, the same arithmetic as the take's."""
    r = rot.rotate(q[segs], vecs).reshape(2, 5, 3)
    ankle = r[:, 0] + r[:, 1] + r[:, 2]
    return np.stack((ankle + r[:, 3], ankle + r[:, 4]), axis=1)


def sole_points(quats: np.ndarray, offsets_m: np.ndarray, joints: bool = False) -> np.ndarray:
    """``[..., 2, 2, 3]``: (left, right) × (heel, ball) relative to the pelvis origin, world axes (m).
    ``joints``: ``[..., 2, 5, 3]``, the hip, knee and ankle ahead of them (what :func:`pin_legs` aims)."""
    q = np.asarray(quats, dtype=float)
    o = np.asarray(offsets_m, dtype=float)
    heel_drop = np.array([0.0, 0.0, -HEEL_FRACTION * body.body_height(o)])
    if q.ndim == 2:
        return sole_points(q[None], o, joints)[0] if joints else _frame_sole_points(q, *_leg_vectors(o))
    # the seven segments the legs need, component-major: each component one contiguous [F] array
    used = sorted({s for leg in _LEGS for s in (0,) + leg[:3]})
    flat = np.take(q, used, axis=-2).reshape(-1, 4 * len(used))
    g = np.empty((flat.shape[1], flat.shape[0]))
    for s in range(0, flat.shape[0], _CHUNK):  # a transpose in cache-sized blocks (numpy's own is 4× slower here)
        g[:, s:s + _CHUNK] = flat[s:s + _CHUNK].T
    g = g.reshape((len(used), 4) + q.shape[:-2])
    seg = {s: g[i] for i, s in enumerate(used)}
    first = 3 if joints else 0
    out = np.empty(q.shape[:-2] + (2, first + 2, 3))
    for f, (up, lo, ft, toe) in enumerate(_LEGS):
        # pelvis → hip, thigh → knee, shank → ankle, then foot → heel and foot → ball
        hip = _rotate_fixed(seg[0], o[up])
        knee = [a + b for a, b in zip(hip, _rotate_fixed(seg[up], o[lo]))]
        ankle = [a + b for a, b in zip(knee, _rotate_fixed(seg[lo], o[ft]))]
        if joints:
            for i, point in enumerate((hip, knee, ankle)):
                for c in range(3):
                    out[..., f, i, c] = point[c]
        for i, v in enumerate((heel_drop, o[toe])):
            for c, (base, r) in enumerate(zip(ankle, _rotate_fixed(seg[ft], v))):
                out[..., f, first + i, c] = base + r
    return out


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def _height_terms(points: np.ndarray, leg_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Near-floor probability ``p_h [..., 2]``, support ``[..., 1]`` and point weights ``a [..., 2, 2]``."""
    z = points[..., 2]                                   # [..., foot, point]
    foot_z = z.min(axis=-1)                              # [..., 2]
    floor = foot_z.min(axis=-1, keepdims=True)           # [..., 1]
    lo, hi = SUPPORT_RATIO
    support = np.clip((-floor / leg_m - hi) / (lo - hi), 0.0, 1.0)
    p_h = _sigmoid((CONTACT_HEIGHT_M - (foot_z - floor)) / CONTACT_WIDTH_M)
    e = np.exp(-(z - foot_z[..., None]) / ROLL_WIDTH_M)  # soft minimum over heel and ball
    return p_h, support, (e / (e[..., :1] + e[..., 1:])) * support[..., None]


def _world_speed(foot_step: np.ndarray, root_step_before: np.ndarray, fps: float) -> np.ndarray:
    """Each foot's predicted world speed ``[..., 2]`` (m/s): its pelvis-frame displacement ``foot_step
    [..., 2, 2]`` plus the root's recent displacement per frame ``root_step_before [..., 2]``."""
    return np.sqrt(np.sum((foot_step + root_step_before[..., None, :]) ** 2, axis=-1)) * fps


def _planted(p_h: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planted probability ``[..., 2]`` and foot weights ``w [..., 2]`` (sum 1) from the near-floor
    term and the (smoothed) predicted world speed: a planted foot is still, a swinging one is not."""
    p = p_h * _sigmoid((PLANTED_SPEED_M_S - speed) / PLANTED_SPEED_WIDTH_M_S)
    total = p[..., :1] + p[..., 1:]
    fallback = p_h / (p_h[..., :1] + p_h[..., 1:])
    return p, np.where(total > 1e-3, p / np.maximum(total, 1e-12), fallback)


def _step_displacement(foot_step: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Horizontal root displacement ``[..., 2]``: minus the foot-weighted foot displacement ``foot_step [..., 2, 2]``."""
    return -(w[..., 0, None] * foot_step[..., 0, :] + w[..., 1, None] * foot_step[..., 1, :])


def recent_frames(fps: float) -> int:
    return max(1, int(round(RECENT_S * fps)))


def speed_frames(fps: float) -> int:
    return max(1, int(round(SPEED_SMOOTHING_S * fps)))


def _recent_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Causal mean of the last ``n`` rows of ``x [F, 2]`` (fewer at the start), via running sums."""
    c = np.zeros((len(x) + 1,) + x.shape[1:])
    np.cumsum(x, axis=0, out=c[1:])
    t = np.arange(1, len(x) + 1)
    lo = np.maximum(t - n, 0)
    return (c[t] - c[lo]) / (t - lo)[:, None]


def _contact_steps(pts: np.ndarray, leg_m: float, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The contact definition on sole points ``pts [F, 2, 2, 3]`` (relative to the pelvis): the root's
    horizontal step ``[F, 2]`` that keeps the planted foot still, the contacts ``[F, 2]`` and the first
    pass's recent step ``[F, 2]`` (what a gap carries on)."""
    p_h, support, a = _height_terms(pts, leg_m)
    d = np.zeros_like(pts)
    d[1:] = pts[1:] - pts[:-1]
    foot_step = a[..., 0, None] * d[..., 0, :2] + a[..., 1, None] * d[..., 1, :2]    # [F, 2, 2]
    # pass 1: weights from heights alone; its recent root speed tells the planted foot from the
    # swinging one in pass 2
    first = _step_displacement(foot_step, p_h / (p_h[..., :1] + p_h[..., 1:]))
    recent = np.zeros_like(first)
    recent[1:] = _recent_mean(first, recent_frames(fps))[:-1]
    speed = _recent_mean(_world_speed(foot_step, recent, fps), speed_frames(fps))
    _, w = _planted(p_h, speed)
    step = _step_displacement(foot_step, w)
    contacts = _planted(p_h, _world_speed(foot_step, step, fps))[0] * support
    return step, contacts, recent


def solve(quats: np.ndarray, offsets_m: np.ndarray, fps: float, valid: np.ndarray | None = None,
          start_xy: np.ndarray | None = None, points: np.ndarray | None = None) -> Grounding:
    """Root path and contacts of a whole take (``quats [F, 23, 4]`` global, smoothed) on the body ``offsets_m``.

    ``valid [F]``: False where the pose is bridged over a sensor gap (the contacts hold, the root
    keeps its recent velocity). ``start_xy``: the pelvis's horizontal position at frame 0 (default 0).
    ``points``: the take's :func:`sole_points` (``joints`` or not) when already computed.
    """
    q = np.asarray(quats, dtype=float)
    n = q.shape[0]
    if n == 0:
        return Grounding(np.zeros((0, 3)), np.zeros((0, 2)))
    pts = sole_points(q, offsets_m) if points is None else points[..., -2:, :]
    step, contacts, recent = _contact_steps(pts, leg_length(offsets_m), fps)
    if valid is not None and not np.all(valid):
        v = np.asarray(valid, bool)
        contacts = forward_fill(contacts, v, causal=True)
        step = np.where(v[:, None], step, forward_fill(recent, v, causal=True))
    root = np.empty((n, 3))
    root[0, :2] = 0.0 if start_xy is None else np.asarray(start_xy, float)[:2]
    root[1:, :2] = step[1:]
    np.cumsum(root[:, :2], axis=0, out=root[:, :2])  # a running sum in the step form's order (the same bits)
    root[:, 2] = -pts[..., 2].min(axis=(-1, -2))
    return Grounding(root, contacts)


def pin_legs(quats: np.ndarray, offsets_m: np.ndarray, root_m: np.ndarray, contacts: np.ndarray, fps: float,
             copy: bool = True, points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(quats [F, 23, 4], root [F, 3])``: the take with each planted foot held where it stands (the ``contacts``
    root mode, offline: the live step shows the root solve alone), the root's height again putting the lowest
    sole point on the floor.

    The root keeps one planted foot still; when both feet are down (double support) the two legs of the
    estimate rarely agree, and each foot would slide by part of the difference. Each foot's hold
    (:data:`PIN_FROM` … :data:`PIN_FULL` of its contact) is the world displacement of its contact point
    (heel-to-ball roll weighted as in the root solve) it should not have made, summed while it is down and let
    go over :data:`PIN_RELEASE_S` after it lifts; the thigh and shin are re-aimed (two-bone IK in the plane of
    the knee) so the ankle moves by it, at most :data:`PIN_MAX_M`. Feet, toes and everything else keep their
    orientations; a foot that does not slide is not changed (to rounding). Causal: each frame needs only the
    frames before it. ``copy=False``: the legs are re-aimed in ``quats`` itself (a float64 array the caller owns);
    ``points``: ``sole_points(quats, offsets_m, joints=True)`` when already computed (the root solve's).
    """
    q = np.array(quats, dtype=float) if copy else np.asarray(quats, dtype=float)
    root = np.array(root_m, dtype=float)
    n = q.shape[0]
    if n < 2:
        return q, root
    o = np.asarray(offsets_m, dtype=float)
    pts = sole_points(q, o, joints=True) if points is None else points  # [F, 2, 5, 3]: hip, knee, ankle, heel, ball
    _, _, a = _height_terms(pts[:, :, 3:], leg_length(offsets_m))
    a = a / np.maximum(a.sum(axis=-1, keepdims=True), 1e-12)  # the roll weights (0 without support)
    world = pts[:, :, 3:, :2] + np.asarray(root_m, float)[:, None, None, :2]
    slide = np.zeros((n, 2, 2))
    slide[1:] = (a[1:, ..., None] * (world[1:] - world[:-1])).sum(axis=-2)
    g = np.clip((np.asarray(contacts, float) - PIN_FROM) / (PIN_FULL - PIN_FROM), 0.0, 1.0)
    hold = hold_offsets(g[..., None] * slide, g > 0.0, math.exp(-1.0 / (fps * PIN_RELEASE_S)),
                        math.exp(-1.0 / (fps * PIN_LEAK_S)))
    size = np.linalg.norm(hold, axis=-1, keepdims=True)
    hold *= np.minimum(1.0, PIN_MAX_M / np.maximum(size, 1e-12))
    lowest = np.empty((n, 2))

    def leg(f: int) -> None:  # one leg's segments and column of ``lowest`` (threads: a leg each)
        up, lo, ft, _ = _LEGS[f]
        hip, knee, ankle = pts[:, f, 0], pts[:, f, 1], pts[:, f, 2]
        target = ankle.copy()
        target[:, :2] += hold[:, f]
        q[:, up], q[:, lo] = two_bone(q[:, up], q[:, lo], hip, knee, ankle, target)
        # the foot keeps its orientation, so its soles move with the ankle (a target out of reach lifts it)
        lift = hip[:, 2] + _rotate_fixed(q[:, up].T, o[lo])[2] + _rotate_fixed(q[:, lo].T, o[ft])[2] - ankle[:, 2]
        lowest[:, f] = pts[:, f, 3:, 2].min(axis=-1) + lift

    thread_map(leg, range(len(_LEGS)), frames=n)
    root[:, 2] = -lowest.min(axis=-1)
    return q, root


def hold_offsets(push: np.ndarray, held: np.ndarray, decay: float, leak: float = 1.0) -> np.ndarray:
    """``o_t = leak · o_{t-1} − push_t`` on frames ``held [F, K]``, ``o_t = decay · o_{t-1}`` on the others (``o``
    starts at 0; ``push [F, K, D]``, 0 < ``decay``, ``leak`` ≤ 1): a linear recurrence, scanned in blocks short
    enough that the running products stay above e⁻⁸ (so the division by them loses no precision)."""
    n = held.shape[0]
    a = np.where(held, leak, decay)
    b = np.where(held[..., None], -push, 0.0)
    block = max(1, int(8.0 / -math.log(min(decay, leak))) if min(decay, leak) < 1.0 else n)
    out = np.empty(push.shape)
    carry = np.zeros(push.shape[1:])
    for s in range(0, n, block):
        p = np.cumprod(a[s:s + block], axis=0)[..., None]
        out[s:s + block] = p * (carry + np.cumsum(b[s:s + block] / p, axis=0))
        carry = out[min(s + block, n) - 1]
    return out


def two_bone(q_upper: np.ndarray, q_lower: np.ndarray, hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray,
             target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global thigh and shin orientations ``[F, 4]`` that put the ankle on ``target`` (``[F, 3]``, clipped to the
    leg's reach): the knee bends in its own plane by the change the law of cosines asks for, then the leg swings
    about the hip by the shortest arc. Where ``target`` is the ankle the orientations come back unchanged."""
    thigh, shin = knee - hip, ankle - knee
    l1, l2 = _norm(thigh), _norm(shin)

    def flexion(d: np.ndarray) -> np.ndarray:
        return np.pi - np.arccos(np.clip((l1 * l1 + l2 * l2 - d * d) / (2.0 * l1 * l2), -1.0, 1.0))

    axis = np.cross(thigh, shin)
    norm = _norm(axis)
    straight = norm <= 1e-9
    axis /= np.maximum(norm, 1e-12)[:, None]
    if straight.any():  # a straight leg bends about the thigh's own left axis
        axis[straight] = rot.rotate(q_upper[straight], np.array([1.0, 0.0, 0.0]))
    bend = rot.from_unit_axis_angle(axis, flexion(_norm(target - hip)) - flexion(_norm(ankle - hip)))
    reached = knee + rot.rotate(bend, shin) - hip
    want = target - hip
    cross = np.cross(reached, want)
    sin = _norm(cross)
    cross /= np.maximum(sin, 1e-12)[:, None]  # no turn where the two agree (the axis is then unused)
    swing = rot.from_unit_axis_angle(cross, np.arctan2(sin, np.einsum("fi,fi->f", reached, want)))
    return rot.multiply(swing, q_upper), rot.multiply(swing, rot.multiply(bend, q_lower))


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("fi,fi->f", v, v))


def lock_steps(points: np.ndarray, root_step: np.ndarray, fps: float, leg_m: float) -> Grounding:
    """Foot lock of an animation that already travels: its root's horizontal steps with planted feet pinned.

    ``points [F, 2, 2, 3]``: the sole points (as :func:`sole_points`: left/right × heel/ball) relative to the
    pelvis, world axes, metres; ``root_step [F, 2]``: the pelvis's own horizontal displacement from the frame
    before (row 0 ignored). The contacts are :func:`solve`'s, from the pose alone: the animation's own root is
    what may slide, so it cannot tell a planted foot (on three real walks with a ~0.5 m/s slide added, contacts
    from the own root's speed left 0.21-0.27 m/s of foot skate, these 0.07-0.08: tests). Each frame
    the root moves by ``c · Δr_contacts + (1 − c) · Δr_own`` with ``c = min(1, p_left + p_right)``: while a
    foot is planted it stays where it is (as :func:`solve`), in flight or without support (sitting, lying) the
    animation's own travel is kept. Returns the new path as ``root_m [F, 3]`` (x, y from the first frame's
    origin, z = 0: the height is not changed) and the contacts.
    """
    pts = np.asarray(points, dtype=float)
    own = np.asarray(root_step, dtype=float)[..., :2].copy()
    n = pts.shape[0]
    if n == 0:
        return Grounding(np.zeros((0, 3)), np.zeros((0, 2)))
    own[0] = 0.0
    # the planted foot as :func:`solve` finds it (from the pose alone: the animation's own root may slide)
    planted, contacts, _ = _contact_steps(pts, leg_m, fps)
    c = np.minimum(1.0, contacts.sum(axis=-1, keepdims=True))
    step = c * planted + (1.0 - c) * own
    step[0] = 0.0
    root = np.zeros((n, 3))
    np.cumsum(step, axis=0, out=root[:, :2])
    return Grounding(root, contacts)


def _logistic(x: float) -> float:
    return 0.5 * (1.0 + math.tanh(0.5 * x))


class RootStep:
    """:func:`solve` one frame at a time (live): ``step(quats [23, 4], valid) -> (root [3], contacts [2])``.

    The same definition in plain floats (a live frame is ~200 operations: numpy's per-call cost would
    be most of the live budget); it gives :func:`solve`'s numbers to rounding (tested to 1e-9).
    """

    def __init__(self, offsets_m: np.ndarray, fps: float, start_xy: np.ndarray | None = None):
        self.offsets_m = np.asarray(offsets_m, dtype=float)
        self.fps = float(fps)
        self.leg_m = leg_length(self.offsets_m)
        segs, vecs = _leg_vectors(self.offsets_m)
        self._pairs = list(zip(segs.tolist(), vecs.tolist()))
        xy = (0.0, 0.0) if start_xy is None else tuple(float(c) for c in np.asarray(start_xy)[:2])
        self.x, self.y = xy
        self._pts: list | None = None
        self._speeds = _FloatMean(speed_frames(self.fps))
        self._first = _FloatMean(recent_frames(self.fps))
        self._recent = (0.0, 0.0)  # the first pass's recent mean up to the previous frame
        self._held: tuple | None = None  # (contacts, recent) at the last valid frame

    def _sole_points(self, q: list) -> list:
        r = []
        for s, (vx, vy, vz) in self._pairs:  # rotations.rotate written out: v + w·t + u × t, t = 2 u × v
            w, x, y, z = q[s]
            tx = 2.0 * (y * vz - z * vy)
            ty = 2.0 * (z * vx - x * vz)
            tz = 2.0 * (x * vy - y * vx)
            r.append((vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx)))
        feet = []
        for f in (0, 5):
            ankle = [r[f][c] + r[f + 1][c] + r[f + 2][c] for c in range(3)]
            feet.append(([ankle[c] + r[f + 3][c] for c in range(3)], [ankle[c] + r[f + 4][c] for c in range(3)]))
        return feet

    def step(self, quats: np.ndarray, valid: bool = True) -> tuple[np.ndarray, np.ndarray]:
        pts = self._sole_points(np.asarray(quats, dtype=float).tolist())
        foot_z = [min(h[2], b[2]) for h, b in pts]
        floor = min(foot_z)
        lo, hi = SUPPORT_RATIO
        support = min(1.0, max(0.0, (-floor / self.leg_m - hi) / (lo - hi)))
        p_h = [_logistic((CONTACT_HEIGHT_M - (fz - floor)) / CONTACT_WIDTH_M) for fz in foot_z]
        prev = self._pts or pts
        foot_step = []
        for (heel, ball), (ph, pb), fz in zip(pts, prev, foot_z):
            e0, e1 = math.exp(-(heel[2] - fz) / ROLL_WIDTH_M), math.exp(-(ball[2] - fz) / ROLL_WIDTH_M)
            a0, a1 = e0 / (e0 + e1) * support, e1 / (e0 + e1) * support
            foot_step.append([a0 * (heel[c] - ph[c]) + a1 * (ball[c] - pb[c]) for c in range(2)])
        h0, h1 = p_h[0] / (p_h[0] + p_h[1]), p_h[1] / (p_h[0] + p_h[1])
        first = [-(h0 * foot_step[0][c] + h1 * foot_step[1][c]) for c in range(2)]
        recent = self._recent
        speed = self._speeds.push([math.sqrt((fs[0] + recent[0]) ** 2 + (fs[1] + recent[1]) ** 2) * self.fps
                                   for fs in foot_step])
        p = [ph * _logistic((PLANTED_SPEED_M_S - u) / PLANTED_SPEED_WIDTH_M_S) for ph, u in zip(p_h, speed)]
        total = p[0] + p[1]
        w = [c / max(total, 1e-12) for c in p] if total > 1e-3 else [h0, h1]
        step = [-(w[0] * foot_step[0][c] + w[1] * foot_step[1][c]) for c in range(2)]
        contacts = [ph * _logistic((PLANTED_SPEED_M_S - math.sqrt((fs[0] + step[0]) ** 2 + (fs[1] + step[1]) ** 2)
                                    * self.fps) / PLANTED_SPEED_WIDTH_M_S) * support for ph, fs in zip(p_h, foot_step)]
        self._recent = tuple(self._first.push(first))
        if valid:
            self._held = (contacts, recent)
        elif self._held is not None:  # a gap: the contacts hold, the root keeps its recent velocity
            contacts, step = self._held
        else:                         # a take that starts in a gap: nothing to hold yet
            step = recent
        if self._pts is not None:
            self.x, self.y = self.x + step[0], self.y + step[1]
        self._pts = pts
        return np.array([self.x, self.y, -floor]), np.array(contacts)


class _FloatMean:
    """:func:`_recent_mean` one row at a time, in floats (the same running sums)."""

    def __init__(self, n: int):
        self.n = n
        self.sums = [(0.0, 0.0)]

    def push(self, x) -> list:
        last = self.sums[-1]
        self.sums.append((last[0] + x[0], last[1] + x[1]))
        if len(self.sums) > self.n + 1:
            del self.sums[0]
        a, b, k = self.sums[0], self.sums[-1], len(self.sums) - 1
        return [(b[0] - a[0]) / k, (b[1] - a[1]) / k]
