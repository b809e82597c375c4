"""Source skeleton → the 23 MVN segments (method.md §3).

A reader gives :func:`retarget` a :class:`SourceMotion`: the source's joint tree, its
zero pose (all channels zero) and the per-frame global joint rotations and positions,
in the source's own axes and units. :func:`retarget` returns segment orientations in
the core frame (Z up, facing −Y, left = +X; identity = MVN T-pose), the root path and
the take's own T-pose offsets.

Method, per mapped segment ``j`` (``G`` = global rotation of its rotation joint):

* ``W`` turns the source world into the core world: the source up axis (from the motion:
  head above feet, snapped to an axis) → +Z, and the zero-pose body's left (left hip −
  right hip, made horizontal) → +X, so the forward ``left × up`` → −Y.
* ``M0`` is the zero-pose body frame (its own up = pelvis → neck, its left = hips), so
  a zero pose need not stand upright in the world (CC_Base's ``RL_BoneRoot`` files lie
  on their back in the zero pose). In the two usual cases ``W·M0 = I``.
* Torso segments (Pelvis, L5, L3, T12, T8, Neck, Head) take ``T_j = I``: their T-pose frame is
  the zero pose's upright body frame ``M0``, not the direction of their bone. Rigs differ in
  where they put the waist and spine joints (CC_Base's waist bone leans ~40° forward), so
  aiming the pelvis at its L5 joint tilted the pelvis frame by ~10° between two rigs of the
  same CMU take (cmu_iclone 002_01 vs the ASF/AMC 02_01), which every pelvis-relative limb
  orientation inherited; with ``T = I`` the two agree within ~1° (pelvis) and ~2° (limbs).
* Limb segments: ``T_j = from_two_frames(frame_T, frame_zero)``: frames from (bone direction, twist
  reference) in the MVN T-pose (:data:`body.TPOSE_DIRECTIONS`, twist reference
  :data:`body.FORWARD`, or :data:`body.LEFT` for feet and toes) and in the zero pose
  expressed in ``M0`` (bone direction = direction to the mapped child's origin).
* ``q_j(t) = W · G_j(t) · G0_j⁻¹ · M0 · T_j``; T-pose offsets
  ``offset_child = T_parent⁻¹ · (p0_child − p0_parent)`` with ``p0`` the zero-pose origins
  in ``M0``. FK with these reproduces the source's joint positions wherever the joints
  between two mapped ones do not move relative to the parent.
* Two refinements keep FK on the source where intermediate joints do move: a segment
  whose child origin is reached through moving joints (two neck joints) is turned by the
  shortest arc so its bone points at the child's real origin, and offsets between two
  real joints are the take's mean local offset (``mean_t q_parent⁻¹ (p_child − p_parent)``),
  equal to the zero-pose value on rigid chains and exact for constant intermediate
  rotations (CC_Base_Pelvis holds 11.8° in every take).

Missing segments follow the rules in :mod:`.readers.skeleton_maps` (spine slerp share).
Leaf segments (Head, hands, toes) point at their source joint's End Site (or its most
central child, e.g. the middle finger) in the zero pose; without one they take their
parent segment's correction ``T`` (they point like their parent in the T-pose).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from . import body
from . import rotations as rot
from .parallel import thread_map
from .take import Take, TakeError

#: Where the foot points in the T-pose: ankle → ball of the foot of the default body (≈20° below forward).
FOOT_DIRECTION = body.default_offsets()[body.INDEX["LeftToe"]] / np.linalg.norm(body.default_offsets()[body.INDEX["LeftToe"]])

_CHILD = {p: c for c, p in reversed(list(enumerate(body.PARENTS))) if p >= 0}  # first (lowest-index) child
_FEET = {body.INDEX[s] for s in ("LeftFoot", "RightFoot", "LeftToe", "RightToe")}
_SPINE = [body.INDEX[s] for s in ("Pelvis", "L5", "L3", "T12", "T8")]
_AXES = np.eye(3)
#: Torso segments keep the zero pose's upright body frame as their T-pose frame (no bone aim).
_TORSO = {body.INDEX[s] for s in ("Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head")}


@dataclass
class SourceMotion:
    """A source skeleton and its motion, in source axes and units (``J`` joints, ``F`` frames).

    names: joint names ``[J]``; parents: parent index per joint (−1 for roots), topological order.
    rest_pos: ``[J, 3]`` zero-pose joint positions (world). rest_rot: ``[J, 4]`` zero-pose global
    rotations (identity for BVH). rot: ``[F, J, 4]`` global rotations. pos: ``[F, J, 3]`` global positions.
    end_sites: joint index → zero-pose world position of its (first) End Site.
    """

    names: list[str]
    parents: list[int]
    rest_pos: np.ndarray
    rest_rot: np.ndarray
    rot: np.ndarray
    pos: np.ndarray
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)

    def index(self, name: str) -> int:
        return self.names.index(name)


def _snap(v: np.ndarray, max_deg: float = 20.0) -> np.ndarray:
    """Unit vector ``v`` snapped onto the nearest ±axis when within ``max_deg``."""
    v = v / max(np.linalg.norm(v), 1e-12)
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) >= np.cos(np.radians(max_deg)):
        out = np.zeros(3)
        out[k] = np.sign(v[k])
        return out
    return v


def _frame_map(up_src: np.ndarray, left_src: np.ndarray) -> np.ndarray:
    """Quaternion taking the core (Z up, X left) onto (``up_src``, ``left_src``)."""
    return rot.from_two_frames(rot.frame_from_vectors(body.UP, body.LEFT), rot.frame_from_vectors(up_src, left_src))


def _twist_refs(seg: int, d_t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Twist references for a segment, preferred first: forward (left for feet and toes), then the others."""
    prefs = (body.LEFT, body.UP, body.FORWARD) if seg in _FEET else (body.FORWARD, body.UP, body.LEFT)
    return tuple(r for r in prefs if abs(np.dot(r, d_t)) < 0.9)


def _leaf_tip(motion: SourceMotion, j: int) -> np.ndarray | None:
    """Zero-pose point a leaf joint points at: its End Site, else its most central child; None if degenerate."""
    base = motion.rest_pos[j]
    if j in motion.end_sites and np.linalg.norm(motion.end_sites[j] - base) > 1e-6:
        return motion.end_sites[j]
    kids = [k for k, p in enumerate(motion.parents) if p == j]
    offs = np.array([motion.rest_pos[k] - base for k in kids]).reshape(-1, 3)
    lengths = np.linalg.norm(offs, axis=1)
    if not kids or lengths.max() < 1e-6:
        return None
    mean = offs.mean(axis=0)
    if np.linalg.norm(mean) < 1e-6:
        return None
    best = int(np.argmax(offs @ mean / np.maximum(lengths, 1e-12)))
    return motion.rest_pos[kids[best]]


def _shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternions ``[..., 4]`` of the smallest rotation taking directions ``a`` onto ``b`` (``[..., 3]``)."""
    dot = lambda u, v: np.einsum("...i,...i->...", u, v)  # noqa: E731
    out = np.empty(np.broadcast_shapes(a.shape, b.shape)[:-1] + (4,))
    out[..., 0] = np.sqrt(dot(a, a) * dot(b, b)) + dot(a, b)  # (|a||b| + a·b, a × b): unnormalised, same arc
    out[..., 1:] = rot.cross(a, b)
    return rot.normalize(out)


def resolve(mapping: Mapping, motion: SourceMotion) -> tuple[dict[int, int], dict[int, int]]:
    """Segment index → (rotation joint index, origin joint index) for every mapped segment."""
    rj, oj = {}, {}
    for seg, ref in mapping.items():
        if seg.startswith("__"):
            continue
        r, o = (ref, ref) if isinstance(ref, str) else ref
        rj[body.INDEX[seg]] = motion.index(r)
        oj[body.INDEX[seg]] = motion.index(o)
    return rj, oj


def _world_up(motion: SourceMotion, oj: dict[int, int]) -> np.ndarray:
    """Source world up axis from the motion: the head (or highest spine joint) above the feet."""
    top = next(oj[s] for s in (body.INDEX["Head"], body.INDEX["Neck"], body.INDEX["T8"], body.INDEX["T12"],
                               body.INDEX["L5"], 0) if s in oj)
    low = [oj[s] for s in (body.INDEX["LeftFoot"], body.INDEX["RightFoot"]) if s in oj] or \
          [oj[body.INDEX["LeftLowerLeg"]], oj[body.INDEX["RightLowerLeg"]]]
    v = motion.pos[:, top] - motion.pos[:, low].mean(axis=1)
    return _snap(np.median(v, axis=0), 45.0)


def _rest_frame(motion: SourceMotion, oj: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Zero-pose body up (pelvis → highest spine/neck joint) and left (left hip − right hip), source axes."""
    p0 = motion.rest_pos
    top = next(oj[s] for s in (body.INDEX["Neck"], body.INDEX["Head"], body.INDEX["T8"], body.INDEX["T12"],
                               body.INDEX["L5"]) if s in oj)
    up = _snap(p0[top] - p0[oj[0]])
    left = p0[oj[body.INDEX["LeftUpperLeg"]]] - p0[oj[body.INDEX["RightUpperLeg"]]]
    left = left - np.dot(left, up) * up
    return up, _snap(left)


def _segment_origins(
    motion: SourceMotion, rj: dict[int, int], oj: dict[int, int], p0: np.ndarray, m0_inv: np.ndarray
) -> np.ndarray:
    """Zero-pose origin of every segment ``[23, 3]`` (``p0`` = source joint positions in the M0 frame).

    Missing leaves without an End Site are NaN here (filled from the default body by the caller).
    """
    org = np.full((body.N_SEGMENTS, 3), np.nan)
    for s, j in oj.items():
        org[s] = p0[j]
    known = [i for i in _SPINE if i in oj]
    for a, b in zip(known[:-1], known[1:]):
        ia, ib = _SPINE.index(a), _SPINE.index(b)
        for k in range(ia + 1, ib):
            org[_SPINE[k]] = org[a] + (k - ia) / (ib - ia) * (org[b] - org[a])
    for s in _SPINE[_SPINE.index(known[-1]) + 1:]:  # missing top of the spine: halfway to the neck
        up_to = org[body.INDEX["Neck"]] if body.INDEX["Neck"] in oj else org[known[-1]]
        org[s] = org[known[-1]] + 0.5 * (up_to - org[known[-1]])
    for s in range(1, body.N_SEGMENTS):
        if not np.isnan(org[s, 0]):
            continue
        parent = body.PARENTS[s]
        child = _CHILD.get(s)
        pj = rj.get(parent)
        if child is not None and child in oj:
            org[s] = org[parent] + 0.5 * (p0[oj[child]] - org[parent])
        elif pj is not None and (tip := _leaf_tip(motion, pj)) is not None:
            org[s] = rot.rotate(m0_inv, tip)  # the parent joint's End Site or most central child
    return org


def retarget(
    motion: SourceMotion,
    mapping: Mapping,
    *,
    units_m: float,
    fps: float,
    name: str,
    source: str = "",
    meta: dict | None = None,
    up_axis: np.ndarray | None = None,
) -> Take:
    """Map a :class:`SourceMotion` onto the 23 MVN segments → :class:`Take` (core frame, metres).

    ``mapping``: MVN segment → joint name or (rotation joint, origin joint); ``units_m``: metres
    per source unit; ``up_axis``: the source world's up (3-vector) to skip detection.
    Output: ``segment_quats [F, 23, 4]``, ``root_pos_m [F, 3]``, ``offsets_m [23, 3]``.
    """
    rj, oj = resolve(mapping, motion)
    n_frames = motion.rot.shape[0]
    if n_frames == 0:
        raise TakeError("the take has no frames (expected at least one)", source)

    up_w = _world_up(motion, oj) if up_axis is None else np.asarray(up_axis, float)
    up0, left0 = _rest_frame(motion, oj)
    left_w = left0 - np.dot(left0, up_w) * up_w
    if np.linalg.norm(left_w) < 0.3:
        raise TakeError("cannot tell the body's left from the zero pose (hips are vertical in the world)", source)
    w = rot.conjugate(_frame_map(up_w, _snap(left_w)))  # source world → core
    m0 = _frame_map(up0, left0)  # core → zero-pose body (source axes)
    m0_inv = rot.conjugate(m0)
    p0 = rot.rotate(m0_inv, motion.rest_pos)  # zero pose in the upright core-like frame

    org = _segment_origins(motion, rj, oj, p0, m0_inv)
    # Missing leaves without an End Site: the default body's offset, scaled to this body's legs.
    if np.isnan(org).any():
        default = body.default_offsets()
        leg = np.linalg.norm(org[body.INDEX["LeftLowerLeg"]] - org[body.INDEX["LeftUpperLeg"]])
        k = leg / np.linalg.norm(default[body.INDEX["LeftLowerLeg"]])
        for s in np.argwhere(np.isnan(org[:, 0]))[:, 0]:
            org[s] = org[body.PARENTS[s]] + k * default[s]  # parent's T assumed aligned; refined below

    # T-pose corrections (in the M0 frame).
    tcor = rot.identity((body.N_SEGMENTS,))
    have_t = np.zeros(body.N_SEGMENTS, bool)
    for s in range(body.N_SEGMENTS):
        child = _CHILD.get(s)
        if s in _TORSO:
            have_t[s] = True  # upright in the zero pose's body frame: identity (see the module docstring)
            continue
        if s not in rj and s not in _SPINE:
            continue  # a missing segment moves with its parent: it takes the parent's correction
        if child is not None:
            d0 = org[child] - org[s]
        elif s in rj and (tip := _leaf_tip(motion, rj[s])) is not None:
            d0 = rot.rotate(m0_inv, tip - motion.rest_pos[rj[s]])
        else:
            continue
        if np.linalg.norm(d0) < 1e-6 * max(1.0, np.abs(org).max()):
            continue
        d0 = d0 / np.linalg.norm(d0)
        dt = FOOT_DIRECTION if s in (body.INDEX["LeftFoot"], body.INDEX["RightFoot"]) else body.TPOSE_DIRECTIONS[s]
        # The zero-pose twist reference is the T-pose one carried through the parent's correction,
        # so a rig whose legs are flipped about the bone (CC_Base) keeps that flip down the chain.
        carry = tcor[body.PARENTS[s]] if s > 0 else rot.identity()
        for ref in _twist_refs(s, dt):
            ref0 = rot.rotate(carry, ref)
            if abs(np.dot(ref0, d0)) < 0.9:
                break
        tcor[s] = rot.from_two_frames(rot.frame_from_vectors(dt, ref), rot.frame_from_vectors(d0, ref0))
        have_t[s] = True
    for s in range(body.N_SEGMENTS):  # leaves and degenerate bones: the parent's correction
        if not have_t[s]:
            tcor[s] = tcor[body.PARENTS[s]] if s > 0 else rot.identity()
    # Interpolated spine segments: their correction is the slerp share too.
    known = [i for i in _SPINE if i in rj]
    for a, b in zip(known[:-1], known[1:]):
        ia, ib = _SPINE.index(a), _SPINE.index(b)
        for k in range(ia + 1, ib):
            tcor[_SPINE[k]] = rot.slerp(tcor[a], tcor[b], (k - ia) / (ib - ia))

    # T-pose offsets from the zero pose, metres (refined from the motion below where both ends are joints).
    offsets = np.zeros((body.N_SEGMENTS, 3))
    for s in range(1, body.N_SEGMENTS):
        p = body.PARENTS[s]
        offsets[s] = rot.rotate(rot.conjugate(tcor[p]), org[s] - org[p]) * units_m

    # Orientations.
    # Each loop below writes one segment per item (threads on a long take: parallel.thread_map).
    q = np.empty((n_frames, body.N_SEGMENTS, 4))

    def orient(s: int) -> None:
        post = rot.multiply(rot.conjugate(motion.rest_rot[rj[s]]), rot.multiply(m0, tcor[s]))
        q[:, s] = rot.multiply(rot.multiply(w, motion.rot[:, rj[s]]), post)

    thread_map(orient, rj, frames=n_frames)
    src = dict(zip(oj, thread_map(lambda j: rot.rotate(w, motion.pos[:, j]) * units_m, oj.values(), frames=n_frames)))

    def aim(s: int) -> None:
        # Where joints between the rotation joint and the child move (two neck joints), turn the segment
        # (shortest arc) so its bone still points at the child's real origin. A no-op on rigid chains.
        c = _CHILD.get(s)
        if c is not None and c in oj and np.linalg.norm(offsets[c]) >= 1e-6:
            q[:, s] = rot.multiply(_shortest_arc(rot.rotate(q[:, s], offsets[c]), src[c] - src[s]), q[:, s])

    thread_map(aim, sorted(rj), frames=n_frames)
    # Both ends are source joints: the mean local offset over the take (equal to the zero-pose value on
    # rigid chains; exact when an intermediate joint holds a constant rotation).
    both = [s for s in range(1, body.N_SEGMENTS) if s in oj and body.PARENTS[s] in rj and body.PARENTS[s] in oj]
    means = thread_map(lambda s: rot.rotate(rot.conjugate(q[:, body.PARENTS[s]]), src[s] - src[body.PARENTS[s]])
                       .mean(axis=0), both, frames=n_frames)
    for s, m in zip(both, means):
        offsets[s] = m
    for a, b in zip(known[:-1], known[1:]):
        ia, ib = _SPINE.index(a), _SPINE.index(b)
        for k in range(ia + 1, ib):
            q[:, _SPINE[k]] = rot.slerp(q[:, a], q[:, b], (k - ia) / (ib - ia))
    for s in _SPINE[_SPINE.index(known[-1]) + 1:]:
        q[:, s] = q[:, known[-1]]
    for s in range(1, body.N_SEGMENTS):
        if s not in rj and s not in _SPINE:
            q[:, s] = q[:, body.PARENTS[s]]
    q[:1] = rot.canonical(q[:1])
    q = rot.make_continuous(q, axis=0)

    root = rot.rotate(w, motion.pos[:, oj[0]]) * units_m

    meta = dict(meta or {})
    meta.setdefault("units_m_per_unit", float(units_m))
    meta["source_up_axis"] = [float(x) for x in up_w]
    meta["source_to_core"] = [float(x) for x in w]  # quaternion: source world axes → core axes
    return Take(
        name=name, fps=float(fps), segment_quats=q, root_pos_m=root, offsets_m=offsets,
        source=str(source), meta=meta,
    )
