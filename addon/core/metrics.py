"""Evaluation metrics, exactly as method.md §5 defines them (implemented once, here).

Positions come from :func:`body.forward_kinematics` with the reference take's own offsets and
the reference pelvis position as root; the estimate's pelvis orientation is the pelvis
sensor's (the caller passes global estimated orientations whose pelvis row is the sensor's),
so the metrics measure the body pose, not the root. Orientations are global ``[F, 23, 4]``.
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from . import body
from . import rotations as rot

#: Segment origins that count as joints for MPJPE: every segment but the root (pelvis).
MPJPE_SEGMENTS = np.arange(1, body.N_SEGMENTS)
LAG_SEARCH_FRAMES = 30
_HIPS = np.array([body.INDEX["LeftUpperLeg"], body.INDEX["RightUpperLeg"]])
_ANKLES = np.array([body.INDEX["LeftFoot"], body.INDEX["RightFoot"]])
SCORE_KEYS = ("knee_error_m", "mpjpe_m", "sip_deg", "angle_deg", "jitter_knee_world", "jitter_knee_pelvis", "lag_frames")


def positions(quats: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    """Segment origins ``[F, 23, 3]`` (m) from global orientations ``[F, 23, 4]``, offsets ``[23, 3]``, root ``[F, 3]``."""
    return body.forward_kinematics(quats, offsets, root_pos)


def knee_error_per_frame(est: np.ndarray, ref: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    """``[F, 2]`` distance (m) of the estimated to the reference knee (lower-leg origin), left then right."""
    pe = positions(est, offsets, root_pos)[:, body.KNEES]
    pr = positions(ref, offsets, root_pos)[:, body.KNEES]
    return np.linalg.norm(pe - pr, axis=-1)


def _mpjpe_pos(pe: np.ndarray, pr: np.ndarray) -> float:
    d = pe[:, 1:] - pr[:, 1:]  # MPJPE_SEGMENTS: a view, and one einsum for the squared lengths (10× linalg.norm)
    return float(np.sqrt(np.einsum("fsi,fsi->fs", d, d)).mean())


def mpjpe(est: np.ndarray, ref: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray) -> float:
    """Mean over frames and the 22 non-root segment origins of the position error, m."""
    return _mpjpe_pos(positions(est, offsets, root_pos), positions(ref, offsets, root_pos))


def sip_deg(est: np.ndarray, ref: np.ndarray) -> float:
    """SIP angle error, deg: mean global rotation angle ``2·acos(min(1, |⟨a, b⟩|))`` over frames and
    LeftUpperArm, RightUpperArm, LeftUpperLeg, RightUpperLeg."""
    i = body.SIP_SEGMENTS
    return float(np.degrees(rot.angle_between(np.asarray(est)[:, i], np.asarray(ref)[:, i])).mean())


def angle_deg(est: np.ndarray, ref: np.ndarray) -> float:
    """Mean global rotation angle error over frames and all 23 segments, deg."""
    return float(np.degrees(rot.angle_between(est, ref)).mean())


def jitter(pos: np.ndarray, fps: float) -> float:
    """Mean over frames and points of ``‖p[t+1] − 3p[t] + 3p[t−1] − p[t−2]‖ · fps³`` (m/s³).

    ``pos`` is ``[F, K, 3]`` (or ``[F, 3]``); NaN for fewer than 4 frames.
    """
    p = np.asarray(pos, dtype=float)
    if p.ndim == 2:
        p = p[:, None]
    if p.shape[0] < 4:
        return float("nan")
    d3 = p[3:] - 3.0 * p[2:-1] + 3.0 * p[1:-2] - p[:-3]
    return float(np.linalg.norm(d3, axis=-1).mean() * fps**3)


def knees_in_pelvis_frame(pos: np.ndarray, pelvis_quats: np.ndarray) -> np.ndarray:
    """Knee positions ``[F, 2, 3]`` in the pelvis frame: ``R_pelvisᵀ (p_knee − p_pelvis)``."""
    rel = pos[:, body.KNEES] - pos[:, :1]
    return rot.rotate(rot.conjugate(np.asarray(pelvis_quats))[:, None], rel)


def _jitters(quats: np.ndarray, pos: np.ndarray, fps: float) -> dict:
    return {
        "jitter_knee_world": jitter(pos[:, body.KNEES], fps),
        "jitter_knee_pelvis": jitter(knees_in_pelvis_frame(pos, np.asarray(quats)[:, 0]), fps),
    }


def jitter_knee_world(quats: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, fps: float) -> float:
    """Jitter of both knees in the world frame (root-aligned), m/s³."""
    return jitter(positions(quats, offsets, root_pos)[:, body.KNEES], fps)


def jitter_knee_pelvis(quats: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, fps: float) -> float:
    """Jitter of both knees in the pelvis frame (the pelvis motion removed), m/s³."""
    return jitter(knees_in_pelvis_frame(positions(quats, offsets, root_pos), np.asarray(quats)[:, 0]), fps)


def knee_angles_from_positions(pos: np.ndarray) -> np.ndarray:
    """``[F, 2]`` knee angle (rad), left then right, from joint positions ``[F, J, 3]``: the angle between
    upper leg (hip→knee) and lower leg (knee→ankle). (From orientations: :func:`.features.knee_angles_from_quats`.)"""
    thigh = pos[:, body.KNEES] - pos[:, _HIPS]
    shank = pos[:, _ANKLES] - pos[:, body.KNEES]
    c = np.sum(thigh * shank, axis=-1)
    s = np.linalg.norm(np.cross(thigh, shank), axis=-1)
    return np.arctan2(s, c)


def signal_lag(est: np.ndarray, ref: np.ndarray, max_lag: int = LAG_SEARCH_FRAMES) -> np.ndarray:
    """Per column of ``[F]`` or ``[F, n]`` signals, the shift ``s ∈ [−max_lag, max_lag]`` (frames)
    maximising the correlation of ``est[t]`` with ``ref[t − s]`` (positive = the estimate lags).

    Pearson correlation over the overlapping frames of each shift; columns without variation
    give 0. The search shrinks for short takes so that every overlap keeps ≥ half the frames.
    The overlap sums come from cumulative sums and one FFT cross-correlation per column, so a
    one-hour take costs about as much as a few passes over it.
    """
    e = np.asarray(est, dtype=float)
    r = np.asarray(ref, dtype=float)
    one = e.ndim == 1
    if one:
        e, r = e[:, None], r[:, None]
    F = e.shape[0]
    m = int(min(max_lag, max(0, F // 2)))
    shifts = np.array(sorted(range(-m, m + 1), key=abs))  # ties go to the smallest |shift|
    lag = np.zeros(e.shape[1])
    if F < 2:
        return lag[0] if one else lag
    e = e - e.mean(axis=0)  # Pearson is shift-invariant per overlap; centring keeps the sums well conditioned
    r = r - r.mean(axis=0)
    ce = np.vstack((np.zeros((1, e.shape[1])), np.cumsum(e, 0)))
    ce2 = np.vstack((np.zeros((1, e.shape[1])), np.cumsum(e * e, 0)))
    cr = np.vstack((np.zeros((1, r.shape[1])), np.cumsum(r, 0)))
    cr2 = np.vstack((np.zeros((1, r.shape[1])), np.cumsum(r * r, 0)))
    size = 1 << int(np.ceil(np.log2(2 * F)))
    xc = np.fft.irfft(np.fft.rfft(e, size, axis=0) * np.conj(np.fft.rfft(r, size, axis=0)), size, axis=0)
    best = np.full(e.shape[1], -np.inf)
    for s in shifts:  # at most 61 shifts; each is O(columns) now
        # overlap: e[s:] with r[:F-s] (s ≥ 0), or e[:F+s] with r[-s:] (s < 0)
        e0, e1, r0, r1 = (s, F, 0, F - s) if s >= 0 else (0, F + s, -s, F)
        n = e1 - e0
        if n < 2:
            continue
        sa, saa = ce[e1] - ce[e0], ce2[e1] - ce2[e0]
        sb, sbb = cr[r1] - cr[r0], cr2[r1] - cr2[r0]
        sab = xc[s % size]
        num = sab - sa * sb / n
        den = np.sqrt(np.maximum(saa - sa * sa / n, 0.0) * np.maximum(sbb - sb * sb / n, 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.where(den > 1e-12 * max(1.0, float(np.max(saa)) if np.size(saa) else 1.0), num / den, -np.inf)
        better = c > best + 1e-9
        best = np.where(better, c, best)
        lag = np.where(better, float(s), lag)
    return lag[0] if one else lag


def lag_frames(est: np.ndarray, ref: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, max_lag: int = LAG_SEARCH_FRAMES) -> float:
    """Lag (frames) of the estimated knee angle behind the reference, mean of both knees."""
    ke = knee_angles_from_positions(positions(est, offsets, root_pos))
    kr = knee_angles_from_positions(positions(ref, offsets, root_pos))
    return float(np.mean(signal_lag(ke, kr, max_lag)))


def score(est: np.ndarray, ref: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, fps: float) -> dict:
    """All metrics of one take: ``knee_error_m, mpjpe_m, sip_deg, angle_deg, jitter_knee_world,
    jitter_knee_pelvis, lag_frames`` (see the module docstring for the frame conventions)."""
    return score_with_knee_error(est, ref, offsets, root_pos, fps)[0]


def score_with_knee_error(est: np.ndarray, ref: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, fps: float,
                          ref_pos: np.ndarray | None = None, est_pos: np.ndarray | None = None
                          ) -> tuple[dict, np.ndarray]:
    """:func:`score` and the per-frame knee error ``[F, 2]`` from one forward-kinematics pass of the
    estimate; ``ref_pos`` (``positions(ref, offsets, root_pos)``) may be passed in when the same
    reference is scored many times (the cleanup loop, strength tuning), ``est_pos`` (``positions(est,
    offsets, root_pos)``) when the caller needs it too (:func:`ground_scores`)."""
    est = np.asarray(est, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if est.shape != ref.shape or est.ndim != 3 or est.shape[1:] != (body.N_SEGMENTS, 4):
        raise ValueError(f"est and ref must both be [frames, 23, 4], got {est.shape} and {ref.shape}")
    pe = positions(est, offsets, root_pos) if est_pos is None else est_pos
    pr = positions(ref, offsets, root_pos) if ref_pos is None else ref_pos
    knee = np.linalg.norm(pe[:, body.KNEES] - pr[:, body.KNEES], axis=-1)
    out = {
        "knee_error_m": float(knee.mean()),
        "mpjpe_m": _mpjpe_pos(pe, pr),
        "sip_deg": sip_deg(est, ref),
        "angle_deg": angle_deg(est, ref),
    }
    out.update(_jitters(est, pe, fps))
    out["lag_frames"] = float(np.mean(signal_lag(knee_angles_from_positions(pe), knee_angles_from_positions(pr))))
    return out, knee


def reference_jitter(ref: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, fps: float) -> dict:
    """``{jitter_knee_world, jitter_knee_pelvis}`` of the reference itself (how smooth real motion is)."""
    return _jitters(ref, positions(ref, offsets, root_pos), fps)


def aggregate(items: Iterable[tuple[int, dict]]) -> dict:
    """Frame-weighted mean of per-take metric dicts ``[(frames, dict), ...]``; NaN values are skipped."""
    items = list(items)
    keys: list[str] = []
    for _, d in items:
        keys += [k for k in d if k not in keys]
    out = {}
    for k in keys:
        num = den = 0.0
        for n, d in items:
            v = d.get(k)
            if v is None or not np.isfinite(v) or n <= 0:
                continue
            num += float(n) * float(v)
            den += float(n)
        out[k] = num / den if den > 0 else float("nan")
    return out


def frames_weighted(values: Sequence[float], frames: Sequence[int]) -> float:
    """Frame-weighted mean of one metric over takes (NaN skipped)."""
    v = np.asarray(values, float)
    w = np.asarray(frames, float)
    ok = np.isfinite(v) & (w > 0)
    return float(np.sum(v[ok] * w[ok]) / np.sum(w[ok])) if ok.any() else float("nan")


# --------------------------------------------------------------------------- grounded motion
#: The reference has a foot planted while its lower sole point is within this of the reference's
#: floor and its ankle moves slower than this horizontally (docs/method.md, "Ground metrics").
PLANTED_HEIGHT_M = 0.05
PLANTED_SPEED_M_S = 0.3
#: Below this path length (m) a take does not walk anywhere, and its drift per metre is not scored.
MIN_PATH_M = 1.0
GROUND_KEYS = ("foot_skate_m_s", "root_drift_m_per_m", "root_drift_mean_m_per_m", "floor_penetration_m")


def _ankles_and_soles(quats: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, pos: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """World ankle positions ``[F, 2, 3]`` and each foot's lowest sole-point height ``[F, 2]``
    (``pos``: the body's :func:`positions` when already computed)."""
    from .grounding import sole_points

    pos = positions(quats, offsets, root_pos) if pos is None else pos
    soles = sole_points(quats, offsets)[..., 2].min(axis=-1) + np.asarray(root_pos, float)[:, None, 2]
    return pos[:, _ANKLES], soles


def planted_frames(ref: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, fps: float,
                   ref_pos: np.ndarray | None = None) -> np.ndarray:
    """``[F, 2]`` True where the reference has that foot planted (height and speed thresholds above).

    The floor is the 5th percentile of the reference's lowest sole point over the take; frame 0
    never counts (no speed).
    """
    ankles, soles = _ankles_and_soles(ref, offsets, root_pos, ref_pos)
    floor = np.percentile(soles.min(axis=1), 5) if len(soles) else 0.0
    speed = np.zeros(soles.shape)
    speed[1:] = np.linalg.norm(np.diff(ankles[..., :2], axis=0), axis=-1) * fps
    out = (soles - floor <= PLANTED_HEIGHT_M) & (speed <= PLANTED_SPEED_M_S)
    out[:1] = False
    return out


def foot_skate(quats: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray, planted: np.ndarray, fps: float) -> float:
    """Mean horizontal ankle speed (m/s) of a body over the frames where ``planted [F, 2]`` is True."""
    return _skate(_ankles_and_soles(quats, offsets, root_pos)[0], planted, fps)


def _skate(ankles: np.ndarray, planted: np.ndarray, fps: float) -> float:
    speed = np.zeros(planted.shape)
    speed[1:] = np.linalg.norm(np.diff(ankles[..., :2], axis=0), axis=-1) * fps
    return float(speed[planted].mean()) if planted.any() else float("nan")


def floor_penetration(quats: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray) -> float:
    """Mean over frames of the depth (m) of the lowest sole point below the floor z = 0 (0 when above it)."""
    return _penetration(_ankles_and_soles(quats, offsets, root_pos)[1])


def _penetration(soles: np.ndarray) -> float:
    return float(np.maximum(0.0, -soles.min(axis=1)).mean()) if len(soles) else float("nan")


def _heading(q: np.ndarray) -> float:
    f = rot.rotate(q, body.FORWARD)
    return float(np.arctan2(f[1], f[0]))


def root_drift(est_root: np.ndarray, ref_root: np.ndarray, est_pelvis: np.ndarray, ref_pelvis: np.ndarray
               ) -> tuple[float, float]:
    """``(end, mean)`` horizontal pelvis distance to the reference per metre of the reference's path.

    The estimated path is first aligned to the reference's first frame (position and heading,
    from the pelvis orientations ``[F, 4]``). NaN for a path shorter than :data:`MIN_PATH_M`.
    """
    pe = np.asarray(est_root, float)[:, :2]
    pr = np.asarray(ref_root, float)[:, :2]
    length = float(np.linalg.norm(np.diff(pr, axis=0), axis=1).sum()) if len(pr) > 1 else 0.0
    if length < MIN_PATH_M:
        return float("nan"), float("nan")
    yaw = _heading(ref_pelvis[0]) - _heading(est_pelvis[0])
    c, s = np.cos(yaw), np.sin(yaw)
    d = pe - pe[0]
    aligned = np.stack((c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]), axis=1) + pr[0]
    dist = np.linalg.norm(aligned - pr, axis=1)
    return float(dist[-1] / length), float(dist.mean() / length)


def ground_scores(quats: np.ndarray, root_pos: np.ndarray, ref: np.ndarray, ref_root: np.ndarray,
                  offsets: np.ndarray, fps: float, ref_pos: np.ndarray | None = None,
                  pos: np.ndarray | None = None) -> dict:
    """The ground metrics (:data:`GROUND_KEYS`) of a body ``quats`` moved by ``root_pos`` against the reference
    (``ref_pos``: the reference's :func:`positions`, ``pos``: the body's at ``root_pos``, when already
    computed; one forward-kinematics pass and one of the sole points for the body)."""
    planted = planted_frames(ref, offsets, ref_root, fps, ref_pos)
    end, mean = root_drift(root_pos, ref_root, quats[:, 0], ref[:, 0])
    ankles, soles = _ankles_and_soles(quats, offsets, root_pos, pos)
    return {"foot_skate_m_s": _skate(ankles, planted, fps), "root_drift_m_per_m": end,
            "root_drift_mean_m_per_m": mean, "floor_penetration_m": _penetration(soles)}


# --- where the error is: per segment, the torso's lean, still vs moving frames -----------------------

#: A frame is "still" when the reference pelvis moves slower than this (m/s): standing, weight shifts.
STILL_M_S = 0.2


def still_frames(root_pos: np.ndarray, fps: float) -> np.ndarray:
    """``[F]`` True where the pelvis ``root_pos [F, 3]`` moves slower than :data:`STILL_M_S` (speed from
    the forward difference; the last frame takes its predecessor's)."""
    p = np.asarray(root_pos, float)
    if len(p) < 2:
        return np.ones(len(p), bool)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) * fps
    return np.r_[speed, speed[-1]] < STILL_M_S


def angle_deg_per_segment(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``[23]`` mean global rotation angle error per segment over frames, deg (the mean is :func:`angle_deg`)."""
    return np.degrees(rot.angle_between(est, ref)).mean(axis=0)


def torso_lean_deg(quats: np.ndarray) -> np.ndarray:
    """``[F]`` forward pitch of T8 relative to the pelvis, deg: the angle of T8's up axis (Z) towards the
    pelvis's front (−Y) in the pelvis's sagittal plane (positive: leaning forward)."""
    q = np.asarray(quats, float)
    rel = rot.multiply(rot.conjugate(q[:, 0]), q[:, body.INDEX["T8"]])
    up = rot.rotate(rel, np.array([0.0, 0.0, 1.0]))
    return np.degrees(np.arctan2(-up[:, 1], up[:, 2]))


def torso_lean_bias_deg(est: np.ndarray, ref: np.ndarray) -> float:
    """Mean signed difference of :func:`torso_lean_deg`, estimate minus reference (deg; positive: the
    estimate leans further forward)."""
    return float(np.mean(torso_lean_deg(est) - torso_lean_deg(ref)))
