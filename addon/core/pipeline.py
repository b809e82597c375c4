"""Take → Estimate: sensors → network → smoothing → global pose (+ knee error when there is a reference).

Every surface (panel, live Stop, batch conversion, evaluation) calls these two
functions; none has a private copy of a step.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import body, grounding, knee_confidence, metrics, modes, parallel, smoothing
from . import rotations as rot
from .filter import FilterParams
from .network import Model, NetworkOutput, choose_model
from .take import Take, TakeError, notes, resample


@dataclass
class Estimate:
    """The estimated body for a take.

    take: the input take at the model's frame rate.
    network: the raw network output (kept so re-smoothing never re-reads or re-infers).
    pelvis_quats: ``[F, 4]`` global pelvis orientation as measured (the pelvis sensor; identity without one).
    quats: ``[F, 23, 4]`` global segment orientations after smoothing (the pelvis row is the smoothed sensor).
    root_pos_m: ``[F, 3]`` pelvis position shown, by ``root_mode`` (:data:`.grounding.ROOT_MODES`).
    offsets_m: ``[23, 3]`` the body the pose is shown on.
    contacts: ``[F, 2]`` foot contact probabilities (left, right) from :func:`.grounding.solve`.
    source_root_m: ``[F, 3]`` the reference's (or the take's own) pelvis path, or None: the
        ``reference`` root mode, and the root the metrics place both bodies at (they score the pose).
    reference_quats: ``[F, 23, 4]`` the full-body reference, or None.
    knee_error: ``[F, 2]`` per-frame knee error (left, right) in metres, or None without a reference.
    metrics: the method's metrics for this mode, or None without a reference.
    knee_error_predicted: ``[F, 2]`` the predicted knee error (m) for this mode, with or without a
        reference, or None when the model cannot predict it (``knee_confidence.note`` says why).
    """

    take: Take
    network: NetworkOutput
    pelvis_quats: np.ndarray
    quats: np.ndarray
    root_pos_m: np.ndarray
    offsets_m: np.ndarray
    mode: str
    strength: float
    reference_quats: np.ndarray | None = None
    knee_error: np.ndarray | None = None
    metrics: dict | None = None
    reference_offsets_m: np.ndarray | None = None
    reference_positions_m: np.ndarray | None = None
    filter_params: FilterParams | None = None
    model_name: str = ""
    strength_defaults: dict | None = None
    #: what the reader says about the reference's quality (e.g. an MVN set-up without leg sensors), or None
    reference_note: str | None = None
    root_mode: str = "contacts"
    contacts: np.ndarray | None = None
    source_root_m: np.ndarray | None = None
    knee_confidence: knee_confidence.KneeConfidence | None = None
    knee_error_predicted: np.ndarray | None = None
    #: which model ran and why (:func:`.network.choose_model`: acceleration on every sensor or not)
    model_note: str = ""

    @property
    def n_frames(self) -> int:
        return int(self.quats.shape[0])

    @property
    def fps(self) -> float:
        return float(self.take.fps)


def default_strength(model: Model, mode: str) -> float:
    """The model's tuned strength for ``mode`` (from its metadata), else the smoothing module's default."""
    return modes.default_strength(mode, model.meta.get("smoothing_defaults"))


def estimate(take: Take, model: Model, mode: str = "rts", strength: float | None = None,
             height_m: float | None = None, reference: Take | None = None, root: str = "contacts",
             accel_model: Model | str | None = "auto") -> Estimate:
    """Run the whole pipeline on ``take`` (resampled to the model's rate first).

    ``reference``: a full-body take to score against (for a sensor-only recording);
    by default the take's own full-body data is the reference when it has any.
    ``height_m``: show the pose on a default body of this height instead of the take's own offsets.
    ``root``: where the root travel comes from (:data:`.grounding.ROOT_MODES`); ``reference`` needs
    a take or reference with a root path.
    ``accel_model``: the orientation + acceleration model to run when every sensor has acceleration
    ("auto": the installed one, beside the shipped default; None: never); an acceleration ``model``
    on a take without acceleration gives way to the shipped default. ``Estimate.model_note`` says which ran.
    """
    grounding.check_root_mode(root)
    with_acc = take.sensor_acc is not None or model.takes_acceleration
    model, model_note = choose_model(model, take.sensor_acc, accel_model)
    if with_acc:  # the import and batch reports show the take's notes (a take without acceleration reads as before)
        take = replace(take, meta=dict(take.meta, notes=notes(take.meta) + [model_note]))
    take = take if abs(take.fps - model.fps) < 1e-6 and take.time_s is None else resample(take, model.fps)
    sensors, valid = take.sensors()  # the network reads every frame; the take shown is cut to its reference
    ref = take if reference is None else resample(reference, model.fps)
    if ref is not None and ref.segment_quats is None:
        ref = None
    full = take
    if ref is not None:
        n = min(ref.n_frames, take.n_frames)
        if n < take.n_frames:
            take = take.slice(0, n)
        ref = ref.slice(0, n)
    if height_m or ref is None:
        offsets = take.offsets(height_m)
    else:
        offsets = ref.offsets()
    source_root = ref.root_pos_m if ref is not None and ref.root_pos_m is not None else take.root_pos_m
    if source_root is None and (ref is not None or root == "reference"):
        if root == "reference":
            raise TakeError("root 'reference' needs a root path, and neither the take nor its reference has one "
                            "(use 'contacts' or 'in_place')", take.source)
        source_root = np.tile(body.standing_root(offsets), (take.n_frames, 1))  # a reference without root motion
    # computed once per take and reused by every re-smoothing; on a thread while onnxruntime runs the network
    ref_pos = None if ref is None else parallel.background(metrics.positions, ref.segment_quats, ref.offsets(),
                                                           source_root, frames=take.n_frames)
    net = model.predict(sensors, valid, pelvis_relative=full.sensors_pelvis_relative,
                        acc=full.sensor_acc if model.takes_acceleration else None)
    pelvis = features_pelvis(sensors, valid, full.sensors_pelvis_relative)
    if take.n_frames < full.n_frames:
        net = net.head(take.n_frames)
        pelvis = pelvis[:take.n_frames]
    est = Estimate(
        take=take, network=net, pelvis_quats=pelvis, quats=net.rel_quats, root_pos_m=source_root, offsets_m=offsets,
        mode=mode, strength=0.0, reference_quats=None if ref is None else ref.segment_quats,
        reference_offsets_m=None if ref is None else ref.offsets(),
        filter_params=model.filter_params, model_name=model.path.stem,
        strength_defaults={m: default_strength(model, m) for m in modes.NAMES},
        reference_note=None if ref is None else ref.meta.get("reference_note"),
        root_mode=root, source_root_m=source_root, model_note=model_note,
        knee_confidence=knee_confidence.for_network(net, offsets, model.fps, model.path, model.has_variance),
    )
    if ref_pos is not None:
        est.reference_positions_m = ref_pos.result()
    return resmooth(est, mode, strength)


def smoothed_outputs(est: Estimate, mode: str, strengths: list[float]) -> list[np.ndarray]:
    """The smoothed network output ``[F, 23, 4]`` of ``est`` for each strength (one filter pass for a
    Kalman mode's whole list: :func:`smoothing.smooth_strengths`), as :func:`resmooth` filters it."""
    # The pelvis row of the network output is the identity (it is the frame of the others); the global
    # pelvis sensor rides in that row through the same filter, so its noise is smoothed too.
    variance = est.network.variance if modes.get(mode).uses_variance else None  # expanded only when used
    return smoothing.smooth_strengths(est.network.rel_quats, mode, strengths, est.fps, est.filter_params,
                                      variance=variance, valid=est.network.valid, pelvis_row=est.pelvis_quats)


def global_quats(out_z: np.ndarray) -> np.ndarray:
    """Global segment orientations ``[F, 23, 4]`` from a smoothed network output whose row 0 carries the
    global pelvis (:func:`smoothed_outputs`); written into ``out_z`` itself (no full-size temporary)."""
    pelvis = out_z[:, 0].copy()
    out_z[:, 0] = rot.identity()
    return rot.multiply_into(pelvis[:, None, :], out_z, out_z)  # body.global_from_pelvis, in place


def resmooth(est: Estimate, mode: str, strength: float | None = None, root: str | None = None,
             smoothed: np.ndarray | None = None) -> Estimate:
    """Re-run only the smoothing, the root solve and the scoring on the stored network output: the
    cleanup loop. Returns a new Estimate; ``est`` is not changed. ``root``: None keeps ``est.root_mode``.
    ``smoothed``: this mode and strength's :func:`smoothed_outputs` when already computed (strength grids)."""
    root = grounding.check_root_mode(est.root_mode if root is None else root)
    if root == "reference" and est.source_root_m is None:
        raise TakeError("root 'reference' needs a reference with a root path (use 'contacts' or 'in_place')",
                        est.take.source)
    if strength is None:
        strength = modes.default_strength(mode, est.strength_defaults)
    quats = global_quats(smoothed_outputs(est, mode, [float(strength)])[0] if smoothed is None else np.array(smoothed))
    start = None if est.source_root_m is None else est.source_root_m[0]
    pts = grounding.sole_points(quats, est.offsets_m, joints=True) if root == "contacts" else None
    ground = grounding.solve(quats, est.offsets_m, est.fps, valid=est.network.valid, start_xy=start, points=pts)
    if root == "contacts":  # the legs hold the planted feet (a borrowed or held root would pull them apart)
        quats, pinned_root = grounding.pin_legs(quats, est.offsets_m, ground.root_m, ground.contacts, est.fps,
                                                copy=False, points=pts)
        ground = grounding.Grounding(pinned_root, ground.contacts)
    if root == "reference":
        shown = est.source_root_m
    elif root == "in_place":
        shown = ground.root_m
        shown[:, :2] = shown[:1, :2]
    else:
        shown = ground.root_m
    out = replace(est, quats=quats, mode=mode, strength=float(strength), root_mode=root, root_pos_m=shown,
                  contacts=ground.contacts,
                  knee_error_predicted=None if est.knee_confidence is None else est.knee_confidence.predict(mode))
    if est.reference_quats is not None:
        ref, ref_off, ref_root = est.reference_quats, est.reference_offsets_m, est.source_root_m
        pe = metrics.positions(quats, ref_off, ref_root)  # one forward-kinematics pass for both scores
        moved = pe + (np.asarray(shown, float) - ref_root)[:, None, :]  # the same body moved to the root shown
        pose, ground = parallel.thread_map(lambda score: score(), [  # independent: side by side on a long take
            lambda: metrics.score_with_knee_error(quats, ref, ref_off, ref_root, est.fps,
                                                  ref_pos=est.reference_positions_m, est_pos=pe),
            lambda: metrics.ground_scores(quats, shown, ref, ref_root, ref_off, est.fps,
                                          ref_pos=est.reference_positions_m, pos=moved)], frames=len(quats))
        out.metrics, out.knee_error = pose
        out.metrics.update(ground)
    return out


def features_pelvis(sensors: np.ndarray, valid: np.ndarray, pelvis_relative: bool) -> np.ndarray:
    """Global pelvis orientation ``[F, 4]``: the pelvis sensor, gaps bridged by slerp; identity without one."""
    f = sensors.shape[0]
    if pelvis_relative:
        return rot.identity((f,))
    ok = valid[:, 0]
    q = rot.make_continuous(sensors[:, 0])
    if ok.all() or not ok.any():
        return q
    t = np.arange(f)
    good = np.flatnonzero(ok)
    i1 = np.clip(np.searchsorted(good, t), 1, len(good) - 1) if len(good) > 1 else np.zeros(f, int)
    i0 = np.maximum(i1 - 1, 0)
    a, b = good[i0], good[np.minimum(i1, len(good) - 1)]
    w = np.clip((t - a) / np.maximum(b - a, 1), 0.0, 1.0)
    out = rot.slerp(q[a], q[b], w)
    return np.where(ok[:, None], q, out)
