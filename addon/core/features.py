"""Network input features and output decoding, shared by inference and the trainer.

A model's ``config`` (stored in its metadata) says how sensors become the
network's input vector and how its output becomes 23 pelvis-relative segment
orientations. Keeping both directions here means training and inference cannot
drift apart.

config keys:
    input: ``"quat"`` (4 numbers per limb sensor, w ≥ 0) or ``"rotmat"`` (9 numbers).
    window: frame offsets into the past at 60 Hz, e.g. ``[0]`` or ``[0, 2, 4, 6, 8]``; negative
        offsets look ahead and make the model offline-only (no streaming).
    gravity: also feed the gravity direction in the pelvis frame (3 numbers, current frame).
    output: ``"quat"`` (4 per segment) or ``"6d"`` (6 per segment).
    predicted_segments: indices of the segments the network outputs as rotations.
    override_sensor_segments: use the measured limb-sensor orientations for their own segments.
    hinge_knees: the network outputs each knee's flexion angle (rad) instead of the upper
        leg's rotation; the upper leg is the measured lower leg turned back about the knee's
        hinge axis (the lower leg's +X): ``q_upper = q_lower ⊗ Rx(−θ)``. On every rig in the
        data this hinge model puts the knee within 2.4 mm of the true one (residual < 1°),
        so the network has one number to get right per knee instead of a free rotation.
    acceleration: also feed the five sensors' accelerometers (current frame, after gravity):
        :func:`acceleration_features`, 5 × 3 specific forces in g in the pelvis-heading frame, then
        5 availability flags (1 measured, 0 missing or saturated: the value then reads as a sensor
        at rest). Absent or false: the input is exactly as without acceleration.
"""
from __future__ import annotations

import numpy as np

from . import body
from . import rotations as rot
from . import rotations_fast as rf
from .accelerometers import G_M_S2

LIMB_COLUMNS = np.array([body.SENSORS.index(s) for s in body.LIMB_SENSORS])  # columns 1..4 of [F, 5, 4]
#: (upper leg segment, its lower leg's column in the pelvis-relative limbs [F, 4, 4]) per knee.
KNEE_HINGES = ((body.INDEX["LeftUpperLeg"], body.LIMB_SENSORS.index("LeftLowerLeg")),
               (body.INDEX["RightUpperLeg"], body.LIMB_SENSORS.index("RightLowerLeg")))
_HINGE_AXIS = np.array([1.0, 0.0, 0.0])
#: Each knee's upper-leg segment (the segment the hinge decodes).
HINGE_UPPERS = np.array([u for u, _ in KNEE_HINGES])
#: Each knee's lower-leg column in the pelvis-relative limbs ``[F, 4, 4]``.
HINGE_COLS = np.array([c for _, c in KNEE_HINGES])


def relative_limbs(sensor_quats: np.ndarray, pelvis_relative: bool = False) -> np.ndarray:
    """Pelvis-relative limb-sensor orientations ``[F, 4, 4]`` from ``[F, 5, 4]`` (SENSORS order)."""
    limbs = sensor_quats[..., LIMB_COLUMNS, :]
    if pelvis_relative:
        return limbs
    return body.relative_to_pelvis(limbs, sensor_quats[..., 0, :])


def forward_fill(values: np.ndarray, valid: np.ndarray, causal: bool = False) -> np.ndarray:
    """Replace invalid rows of ``values [F, ...]`` by the last valid one; rows before the first valid
    one get that first valid row, or keep their own when ``causal`` (a live step cannot look ahead).

    ``valid [F]``. Vectorised with an index of the last valid frame.
    """
    n = values.shape[0]
    if valid.all() or n == 0:
        return values
    if not valid.any():
        return values
    idx = np.where(valid, np.arange(n), -1)
    idx = np.maximum.accumulate(idx)
    lead = idx < 0
    idx[lead] = np.flatnonzero(lead) if causal else int(np.argmax(valid))
    return values[idx]


def frame_vectors(rel_limbs: np.ndarray, config: dict) -> np.ndarray:
    """Per-frame vector ``[F, D1]`` (without window) from pelvis-relative limbs ``[F, 4, 4]``."""
    if config["input"] == "quat":
        v = rot.canonical(rel_limbs).reshape(rel_limbs.shape[0], -1)
    elif config["input"] == "rotmat":
        v = rot.to_matrix(rel_limbs).reshape(rel_limbs.shape[0], -1)
    else:
        raise ValueError(f"unknown model input representation {config['input']!r} (expected 'quat' or 'rotmat')")
    return v


def gravity_in_pelvis(pelvis_quats: np.ndarray) -> np.ndarray:
    """World up (+Z) expressed in the pelvis frame, ``[F, 3]``: the pelvis tilt the network may use."""
    return rot.rotate(rot.conjugate(pelvis_quats), np.array([0.0, 0.0, 1.0]))


#: Numbers the acceleration block adds to a frame: 3 per sensor (g) and one availability flag per sensor.
N_ACC_FEATURES = 4 * len(body.SENSORS)
#: What a missing acceleration sample reads as in the heading frame (g): a sensor at rest, 1 g up.
ACC_AT_REST = np.array([0.0, 0.0, 1.0])


def takes_acceleration(config: dict) -> bool:
    """Whether a model with this ``config`` reads the accelerometers."""
    return bool(config.get("acceleration"))


def acc_flag_columns(config: dict, n_features: int) -> slice:
    """The availability flags' columns in an ``[N, n_features]`` input (empty without acceleration):
    the trainer leaves them unnormalised (mean 0, std 1) so a flag never seen at 0 stays a small number."""
    n = len(body.SENSORS) if takes_acceleration(config) else 0
    return slice(n_features - n, n_features)


def heading_twist(q: np.ndarray) -> np.ndarray:
    """The twist of ``q [..., 4]`` about world Z (swing-twist decomposition), unit, w ≥ 0: the heading."""
    q = np.asarray(q, dtype=float)
    t = np.zeros(q.shape)
    t[..., 0] = q[..., 0]
    t[..., 3] = q[..., 3]
    return rot.canonical(rot.normalize(t))


def finite_samples(acc: np.ndarray) -> np.ndarray:
    """``[..., S]``: which accelerometer samples of ``acc [..., S, 3]`` are finite (NaN, ±inf: missing).

    The sum of the three axes is finite exactly when all three are (short of values near 1e308, far
    beyond any accelerometer): three strided adds instead of a reduction over a length-3 axis.
    """
    with np.errstate(invalid="ignore", over="ignore"):  # inf − inf is NaN: missing, as it should be
        return np.isfinite(acc[..., 0] + acc[..., 1] + acc[..., 2])


#: Frames per block of :func:`acceleration_features` (its temporaries stay in the cache).
ACC_CHUNK = 2048
#: ``e_z ⊗ q = q[..., EZ_PERM] · EZ_SIGN`` (the left product's table, :data:`.rotations_fast.LEFT_IDX`).
EZ_PERM = np.ascontiguousarray(rf.LEFT_IDX[:, 3])
EZ_SIGN = np.ascontiguousarray(rf.LEFT_SIGN[:, 3])


def acceleration_features(sensor_quats: np.ndarray, acc: np.ndarray | None, valid: np.ndarray | None = None,
                          pelvis_relative: bool = False, out: np.ndarray | None = None) -> np.ndarray:
    """The accelerometer block ``[F, 20]``: each sensor's specific force in the pelvis-heading frame in g
    (``rotate(h⁻¹ ⊗ q_sensor, f) / g``, ``h`` the pelvis sensor's heading twist), then one flag per sensor.

    ``sensor_quats [F, 5, 4]`` (unit, gaps already filled), ``acc [F, 5, 3]`` m/s² in the sensor frames
    (NaN or inf: missing or saturated; None: none at all), ``valid [F, 5]`` the orientations' validity (a
    sample whose orientation is missing counts as missing). Heading only, not the full pelvis rotation,
    so a yawed body gives the same numbers while gravity and the pelvis tilt stay visible. Missing
    samples read as :data:`ACC_AT_REST` with flag 0. ``pelvis_relative`` recordings have no world frame:
    the limb quaternions are used as they are. ``out``: an ``[F, 20]`` array (or view, any float type) to
    fill, e.g. the network input's columns.

    The one definition for the whole take (:func:`window_features`) and the live step
    (:class:`.network_stream.NetworkStream`): a single complete frame takes the few-call matrix form
    (:func:`_acc_one_frame`), everything else blocks of :data:`ACC_CHUNK` frames on component planes
    (:func:`_acc_planes`); the two agree to rounding (a test pins them).
    """
    q = np.asarray(sensor_quats, dtype=float)
    f, n = q.shape[:2]
    if out is None:
        out = np.empty((f, 4 * n))
    if acc is None:
        out[:, :3 * n] = np.tile(ACC_AT_REST, n)
        out[:, 3 * n:] = 0.0
        return out
    a = np.asarray(acc, dtype=float)
    if f == 1 and not pelvis_relative and _acc_one_frame(q[0], a[0], None if valid is None else valid[0], out[0]):
        return out
    for s in range(0, f, ACC_CHUNK):
        e = min(f, s + ACC_CHUNK)
        _acc_planes(q[s:e], a[s:e], None if valid is None else np.asarray(valid[s:e], bool), pelvis_relative, out[s:e])
    return out


def _heading_cos_sin(w: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(cos ψ, sin ψ) / g`` of the heading twist ``h = (w, 0, 0, z) / |·|`` (``Rz(−ψ)`` removes it):
    ``cos ψ = (w² − z²) / n``, ``sin ψ = 2wz / n``; identity where ``n`` vanishes (a half turn about a
    horizontal axis has no heading, as :func:`heading_twist`'s normalisation gives)."""
    nn = w * w + z * z
    flat = nn < 1e-12
    if flat.any():
        w, z, nn = np.where(flat, 1.0, w), np.where(flat, 0.0, z), np.where(flat, 1.0, nn)
    inv = (1.0 / G_M_S2) / nn
    return (w * w - z * z) * inv, 2.0 * w * z * inv


def _acc_planes(q: np.ndarray, a: np.ndarray, valid: np.ndarray | None, pelvis_relative: bool, out: np.ndarray) -> None:
    """One block of :func:`acceleration_features` into ``out [C, 20]``: the rotation ``v = a + w t + u × t``,
    ``t = 2 u × a``, on ``[C, 5]`` component planes, then ``Rz(−ψ) / g`` on the x, y planes."""
    n = q.shape[1]
    ok = finite_samples(a)
    if valid is not None:
        ok &= valid
    complete = bool(ok.all())
    if not complete:
        a = np.where(ok[..., None], a, 0.0)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    tx = y * az
    tx -= z * ay
    tx *= 2.0
    ty = z * ax
    ty -= x * az
    ty *= 2.0
    tz = x * ay
    tz -= y * ax
    tz *= 2.0
    vx = w * tx
    vx += ax
    vx += y * tz
    vx -= z * ty
    vy = w * ty
    vy += ay
    vy += z * tx
    vy -= x * tz
    vz = w * tz
    vz += az
    vz += x * ty
    vz -= y * tx
    if pelvis_relative:
        c, s = 1.0 / G_M_S2, 0.0
    else:
        c, s = _heading_cos_sin(q[:, :1, 0], q[:, :1, 3])
    out[:, 0:3 * n:3] = c * vx + s * vy
    out[:, 1:3 * n:3] = c * vy - s * vx
    vz *= 1.0 / G_M_S2
    out[:, 2:3 * n:3] = vz
    if not complete:
        for k in range(3):  # the three axes of the missing samples (a loop over axes, not frames)
            col = out[:, k:3 * n:3]
            col[~ok] = ACC_AT_REST[k]
    out[:, 3 * n:] = ok


# One frame's rotation matrices as a quadratic form of q (the tables of :mod:`.rotations_fast`), in few
# numpy calls (the live step's features): the flat (q qᵀ) of 5 quaternions [5, 4] as two [5, 16] gathers,
# ``to_matrix(q).reshape(5, 9) = q.take(OUTER_I) · q.take(OUTER_J) @ MATRIX_FROM_OUTER + MAT_ONE5``.
OUTER_I = np.arange(5)[:, None] * 4 + np.repeat(np.arange(4), 4)
OUTER_J = np.arange(5)[:, None] * 4 + np.tile(np.arange(4), 4)
MAT_ONE5 = np.tile(rf.MATRIX_CONST, (5, 1))


def _acc_one_frame(q: np.ndarray, a: np.ndarray, valid: np.ndarray | None, out: np.ndarray) -> bool:
    """:func:`acceleration_features` of one frame with every sample present into ``out [20]`` in a dozen
    numpy calls (a live step): the sensors' rotation matrices take the readings to the world, then
    ``Rz(−ψ) / g``. False (nothing written) when a sample is missing or the heading is undefined."""
    w, z = float(q[0, 0]), float(q[0, 3])
    nn = w * w + z * z
    if nn < 1e-12 or (valid is not None and not all(valid)) or not np.isfinite(a).all():
        return False
    c, s = (w * w - z * z) / nn, 2.0 * w * z / nn
    mats = np.add(np.multiply(q.take(OUTER_I), q.take(OUTER_J)) @ rf.MATRIX_FROM_OUTER, MAT_ONE5)
    world = np.matmul(mats.reshape(5, 3, 3), a[:, :, None])[..., 0]
    heading = np.array(((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))) * (1.0 / G_M_S2)  # (Rz(−ψ) f)ᵀ = fᵀ Rz(ψ)
    out[:15] = (world @ heading).reshape(15)
    out[15:] = 1.0
    return True


def window_features(sensor_quats: np.ndarray, valid: np.ndarray, config: dict, pelvis_relative: bool = False,
                    with_limbs: bool = False, acc: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Network inputs ``[F, D]`` (float32) and which frames may be estimated ``[F]``.

    ``sensor_quats [F, 5, 4]``, ``valid [F, 5]``. A frame may be estimated when all
    four limb sensors are valid in it; invalid samples are forward-filled so that
    no NaN ever reaches the network, and the caller bridges invalid frames by the
    filter's prediction. Window frames before the start repeat the first frame.
    ``with_limbs``: also return the forward-filled pelvis-relative limbs ``[F, 4, 4]``
    the features were made from (the decoder needs them: no second computation).
    ``acc [F, 5, 3]``: the accelerometers (m/s², sensor frames, NaN missing), read only by a config
    with ``acceleration`` (:func:`acceleration_features`; None there: every sample missing).
    """
    f = sensor_quats.shape[0]
    limb_ok = valid[:, LIMB_COLUMNS].all(axis=1)
    pelvis_ok = valid[:, 0] | pelvis_relative
    ok = limb_ok & pelvis_ok
    sq = forward_fill(sensor_quats, ok)
    rel = relative_limbs(sq, pelvis_relative)
    per_frame = frame_vectors(rel, config)
    d1 = per_frame.shape[1]
    lags = [int(lag) for lag in config["window"]]
    grav = bool(config.get("gravity"))
    n_acc = N_ACC_FEATURES if takes_acceleration(config) else 0
    # filled column block by column block (cast on assignment): no float64 copy of the whole input
    x = np.empty((f, d1 * len(lags) + (3 if grav else 0) + n_acc), dtype=np.float32)
    for j, lag in enumerate(lags):  # a negative lag looks ahead (offline-only models)
        if lag == 0:
            x[:, j * d1:(j + 1) * d1] = per_frame
        else:
            idx = np.clip(np.arange(f) - lag, 0, max(f - 1, 0))
            x[:, j * d1:(j + 1) * d1] = per_frame[idx]
    if grav:
        x[:, d1 * len(lags):d1 * len(lags) + 3] = [0.0, 0.0, 1.0] if pelvis_relative else gravity_in_pelvis(sq[:, 0])
    if n_acc:
        acceleration_features(sq, acc, valid, pelvis_relative, out=x[:, x.shape[1] - n_acc:])
    return (x, ok, rel) if with_limbs else (x, ok)


def n_hinges(config: dict) -> int:
    return len(KNEE_HINGES) if config.get("hinge_knees") else 0


def output_size(config: dict) -> int:
    per = 4 if config["output"] == "quat" else 6
    return per * len(config["predicted_segments"]) + n_hinges(config)


def knee_angles_from_quats(rel_segments: np.ndarray) -> np.ndarray:
    """Knee flexion ``[F, 2]`` (rad, left then right) of the hinge model from pelvis-relative segment
    orientations ``[F, 23, 4]``: the network's knee output. (From positions: :func:`.metrics.knee_angles_from_positions`.)"""
    out = []
    for upper, _ in KNEE_HINGES:
        lower = body.INDEX[body.SEGMENTS[upper].replace("Upper", "Lower")]
        r = rot.canonical(rot.multiply(rot.conjugate(rel_segments[:, lower]), rel_segments[:, upper]))
        out.append(-2.0 * np.arctan2(np.sum(r[:, 1:] * _HINGE_AXIS, axis=-1), r[:, 0]))
    return np.stack(out, axis=1)


def encode_targets(rel_segments: np.ndarray, config: dict) -> np.ndarray:
    """Training targets ``[F, D_out]`` from pelvis-relative segment orientations ``[F, 23, 4]``."""
    q = rel_segments[:, config["predicted_segments"]]
    if config["output"] == "quat":
        y = rot.canonical(q).reshape(q.shape[0], -1)
    else:
        y = rot.to_6d(q).reshape(q.shape[0], -1)
    if config.get("hinge_knees"):
        y = np.concatenate((y, knee_angles_from_quats(rel_segments)), axis=1)
    return y


#: Below this w the in-graph (branch-free) decode's signs are unreliable: such rows are redone from the 6D values.
HALF_TURN_W = 1e-3
#: The hinge's quaternion product ``q ⊗ (c, s, 0, 0) = q·c + q[HINGE_PERM]·HINGE_SIGN·s`` (``q ⊗ e_x``
#: is ``q[HINGE_PERM]·HINGE_SIGN``: the product's table, :func:`.rotations_fast.right_unit`).
HINGE_PERM, HINGE_SIGN = rf.right_unit(1)
_IDENTITY_ROW = np.array([[[1.0, 0.0, 0.0, 0.0]]])
_PLANS: dict = {}


def decode_plan(config: dict, k: int) -> np.ndarray:
    """For each of the 23 segments, its row in ``[identity | predicted | limbs | hinges]`` (the last writer wins).

    ``k``: the number of hinged knees (:func:`n_hinges`). The rows stacked in that order and gathered by
    this plan are :func:`decode_output` (cached per config; the live stream gathers one frame with it).
    """
    seg = config["predicted_segments"]
    key = (tuple(seg), bool(config.get("override_sensor_segments")), k)
    plan = _PLANS.get(key)
    if plan is None:
        plan = np.zeros(body.N_SEGMENTS, dtype=np.intp)
        plan[np.asarray(seg, dtype=np.intp)] = 1 + np.arange(len(seg))
        if key[1]:
            plan[body.SENSOR_SEGMENTS[1:]] = 1 + len(seg) + np.arange(len(body.LIMB_SENSORS))
        plan[HINGE_UPPERS[:k]] = 1 + len(seg) + len(body.LIMB_SENSORS) + np.arange(k)
        plan = _PLANS.setdefault(key, plan)
    return plan


def decode_output(y: np.ndarray, rel_limbs: np.ndarray, config: dict, quats: np.ndarray | None = None,
                  out: np.ndarray | None = None) -> np.ndarray:
    """Pelvis-relative orientations ``[F, 23, 4]`` from network output ``y [F, D_out]``.

    Segments the network does not predict stay identity (the pelvis itself);
    with ``override_sensor_segments`` the limb segments take the measured sensors.
    ``quats [F, S, 4]``: the predicted segments already decoded from the 6D values (the
    model graph's ``rel_quats`` output, float64, w ≥ 0); rows with ``w < HALF_TURN_W`` are
    redone here from ``y``. ``out``: an ``[F, 23, 4]`` array to fill.
    """
    f = y.shape[0]
    s = len(config["predicted_segments"])
    k = n_hinges(config)
    n_rot = y.shape[1] - k
    if config["output"] == "quat":
        pred = rot.normalize(y[:, :n_rot].reshape(f, s, 4).astype(float))
    elif quats is not None:
        pred = quats
        fix = quats[..., 0] < HALF_TURN_W
        if fix.any():
            pred = np.array(quats, dtype=float)
            pred[fix] = rot.from_6d(y[:, :n_rot].reshape(f, s, 6)[fix].astype(float))
    else:
        pred = rot.from_6d(y[:, :n_rot].reshape(f, s, 6).astype(float))
    hinge = None
    if k:
        half = -0.5 * y[:, n_rot:, None].astype(float)  # Rx(−θ) = (cos(−θ/2), sin(−θ/2), 0, 0)
        lower = rel_limbs[:, HINGE_COLS[:k]]
        hinge = lower * np.cos(half) + lower[..., HINGE_PERM] * (HINGE_SIGN * np.sin(half))
    if f <= 64:  # few frames (live): one gather from all the sources costs the fewest numpy calls
        parts = [np.broadcast_to(_IDENTITY_ROW, (f, 1, 4)), pred, rel_limbs] + ([hinge] if k else [])
        return np.take(np.concatenate(parts, axis=1), decode_plan(config, k), axis=1, out=out)
    if out is None:
        out = np.empty((f, body.N_SEGMENTS, 4))
    sources = [pred, rel_limbs] + ([hinge] if k else [])
    for dst, src, row, n in _copy_runs(config, k):  # each segment written once, as slices (fancy indexing is slow)
        out[:, dst:dst + n] = _IDENTITY_ROW if src < 0 else sources[src][:, row:row + n]
    return out


def _copy_runs(config: dict, k: int) -> list[tuple[int, int, int, int]]:
    """The decode plan as runs ``(first segment, source, first source row, length)``; source −1 = identity,
    0 = predicted, 1 = limbs, 2 = hinges (the order of :func:`decode_plan`'s stacked sources)."""
    key = ("runs",) + (tuple(config["predicted_segments"]), bool(config.get("override_sensor_segments")), k)
    runs = _PLANS.get(key)
    if runs is None:
        plan = decode_plan(config, k)
        bounds = np.cumsum([1, len(config["predicted_segments"]), len(body.LIMB_SENSORS)])
        src = np.searchsorted(bounds, plan, side="right") - 1          # −1 identity, 0 pred, 1 limbs, 2 hinges
        row = plan - np.concatenate(([1], bounds))[src + 1]
        runs = []
        for seg in range(body.N_SEGMENTS):
            s, r = int(src[seg]), int(row[seg])
            if runs and runs[-1][1] == s and (s < 0 or runs[-1][2] + runs[-1][3] == r) and runs[-1][0] + runs[-1][3] == seg:
                runs[-1] = (runs[-1][0], s, runs[-1][2], runs[-1][3] + 1)
            else:
                runs.append((seg, s, r, 1))
        runs = _PLANS.setdefault(key, runs)
    return runs
