"""DeepMimic / AMP humanoid3d motion reader (JSON ``{"Loop", "Frames"}``, 44 numbers a frame).

Frame layout: duration (s), root position (3, m, world Y up, facing +X), root rotation
(w, x, y, z, world), then local rotations: chest (4), neck (4), right hip (4), right knee
(1), right ankle (4), right shoulder (4), right elbow (1), left hip (4), left knee (1),
left ankle (4), left shoulder (4), left elbow (1). Knees and elbows are revolute joints
about their local **z** axis (DeepMimic's revolute joints turn about z; humanoid3d's knee
limits are [−π, 0], so flexion is negative about z, the body's right side being +z).

Skeleton offsets are DeepMimic's ``humanoid3d.txt`` (metres). Two virtual end points are
added for the MVN leaves: a head point 0.10 m above the neck joint and a toe (ball of the
foot) 0.13 m forward and 0.048 m below the ankle (the humanoid's foot box, at the default body's 20° foot pitch). The rig has
no clavicles (the MVN shoulders move with T8) and one spine joint (see the spine share in
:mod:`.skeleton_maps`). The zero pose stands with the arms hanging down.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import rotations as rot
from ..retarget import SourceMotion, retarget
from ..take import Take, TakeError, check_frame_time, nominal_fps
from . import skeleton_maps as maps
from .text import MAX_ABS, describe, implausible, read_utf8

_TOE = (0.13, -0.13 * 0.039 / 0.106, 0.0)  # the default body's foot pitch (ankle → ball ≈ 20° down)
#: (name, parent, offset m, kind) in humanoid3d.txt order plus the virtual end points.
SKELETON: tuple[tuple[str, int, tuple[float, float, float], str], ...] = (
    ("root", -1, (0.0, 0.0, 0.0), "root"),
    ("chest", 0, (0.0, 0.236151, 0.0), "spherical"),
    ("neck", 1, (0.0, 0.223894, 0.0), "spherical"),
    ("right_hip", 0, (0.0, 0.0, 0.084887), "spherical"),
    ("right_knee", 3, (0.0, -0.421546, 0.0), "revolute"),
    ("right_ankle", 4, (0.0, -0.40987, 0.0), "spherical"),
    ("right_shoulder", 1, (-0.02405, 0.2435, 0.18311), "spherical"),
    ("right_elbow", 6, (0.0, -0.274788, 0.0), "revolute"),
    ("right_wrist", 7, (0.0, -0.258947, 0.0), "fixed"),
    ("left_hip", 0, (0.0, 0.0, -0.084887), "spherical"),
    ("left_knee", 9, (0.0, -0.421546, 0.0), "revolute"),
    ("left_ankle", 10, (0.0, -0.40987, 0.0), "spherical"),
    ("left_shoulder", 1, (-0.02405, 0.2435, -0.18311), "spherical"),
    ("left_elbow", 12, (0.0, -0.274788, 0.0), "revolute"),
    ("left_wrist", 13, (0.0, -0.258947, 0.0), "fixed"),
    ("head_end", 2, (0.0, 0.10, 0.0), "fixed"),
    ("right_toe_end", 5, _TOE, "fixed"),
    ("left_toe_end", 11, _TOE, "fixed"),
)
#: Frame columns of each animated joint, after duration (1) + root position (3).
_ORDER = ("root", "chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
          "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow")
FRAME_WIDTH = 44


def _load_frames(path: Path) -> np.ndarray:
    text = read_utf8(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TakeError(f"not valid JSON ({exc.msg}; the file may be truncated)", path, line=exc.lineno) from None
    except RecursionError:
        raise TakeError("JSON nested too deeply (expected {\"Frames\": [[44 numbers], ...]})", path) from None
    if not isinstance(data, dict) or "Frames" not in data:
        if isinstance(data, dict) and "Skeleton" in data:
            raise TakeError("this is a DeepMimic character (skeleton) file, not a motion (expected 'Frames')", path)
        raise TakeError("not a DeepMimic motion (expected a JSON object with 'Frames')", path)
    frames = data["Frames"]
    if not isinstance(frames, list) or not frames:
        raise TakeError("the take has no frames ('Frames' is empty, expected at least one)", path)
    for k, fr in enumerate(frames):
        if not isinstance(fr, list) or len(fr) != FRAME_WIDTH:
            n = len(fr) if isinstance(fr, list) else type(fr).__name__
            raise TakeError(f"frame has {n} values (expected {FRAME_WIDTH}: duration, root position and "
                            "rotation, 11 joint rotations)", path, frame=k)
    try:
        arr = np.array(frames, dtype=float)
    except (TypeError, ValueError):
        raise TakeError("a frame holds something that is not a number", path) from None
    bad = ~(np.abs(arr) <= MAX_ABS).all(axis=1)  # NaN fails too
    if bad.any():
        f = int(np.argmax(bad))
        c = implausible(arr[f])
        raise TakeError(f"value {c} of the frame (0-based, of {FRAME_WIDTH}): {describe(arr[f, c])}", path, frame=f)
    return arr


def read_deepmimic(path: str | Path) -> Take:
    """Read a DeepMimic humanoid3d motion → :class:`Take` (``segment_quats [F, 23, 4]``, metres).

    fps = 1 / the first frame's duration (the whole rate it rounds: :func:`..take.nominal_fps`).
    Quaternions are normalised (within 5 %; else an error).
    """
    path = Path(path)
    arr = _load_frames(path)
    dt = float(arr[0, 0])
    if not dt > 0:
        raise TakeError(f"frame duration must be positive, got {dt}", path, frame=0)
    check_frame_time(dt, path, frame=0, what="frame duration")
    n_f = arr.shape[0]
    col = 4
    local: dict[str, np.ndarray] = {}
    for name in _ORDER:
        kind = next(k for n, _, _, k in SKELETON if n == name)
        if kind == "revolute":
            local[name] = rot.from_axis_angle(np.array([0.0, 0.0, 1.0]), arr[:, col])
            col += 1
        else:
            q = arr[:, col:col + 4]
            norm = np.linalg.norm(q, axis=1)
            off = np.abs(norm - 1.0) > 0.05
            if off.any():
                f = int(np.argmax(off))
                raise TakeError(f"{name} rotation has norm {norm[f]:.3f} (expected a unit quaternion w, x, y, z)",
                                path, frame=f)
            local[name] = q / norm[:, None]
            col += 4
    n_j = len(SKELETON)
    g_rot = np.empty((n_f, n_j, 4))
    g_pos = np.empty((n_f, n_j, 3))
    rest = np.zeros((n_j, 3))
    for j, (name, parent, off, _kind) in enumerate(SKELETON):
        lq = local.get(name, rot.identity((n_f,)))
        if parent < 0:
            g_rot[:, j] = lq
            g_pos[:, j] = arr[:, 1:4]
        else:
            g_rot[:, j] = rot.multiply(g_rot[:, parent], lq)
            g_pos[:, j] = g_pos[:, parent] + rot.rotate(g_rot[:, parent], np.asarray(off))
            rest[j] = rest[parent] + np.asarray(off)
    motion = SourceMotion(
        names=[s[0] for s in SKELETON], parents=[s[1] for s in SKELETON], rest_pos=rest,
        rest_rot=rot.identity((n_j,)), rot=g_rot, pos=g_pos,
    )
    meta = {"format": "deepmimic", "convention": "deepmimic", "convention_label": "DeepMimic humanoid3d",
            "units": "m", "frame_duration_s": dt}
    take = retarget(motion, maps.CONVENTIONS["deepmimic"]["map"], units_m=1.0, fps=nominal_fps(dt), name=path.stem,
                    source=str(path), meta=meta, up_axis=np.array([0.0, 1.0, 0.0]))
    from .rest import align_limb_twist  # the limbs' roll from the hinges, as the other skeleton readers

    take.meta["limb_twist_deg"] = align_limb_twist(take, maps.CONVENTIONS["deepmimic"]["limb_roll_deg"])
    return take.validate()
