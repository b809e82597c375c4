"""BVH reader: any hierarchy, per-joint CHANNELS (3 or 6, position channels on any joint), End Sites.

The skeleton convention is detected from the whole joint set (:mod:`.skeleton_maps`), or a
user mapping is given. Frame 0 is **dropped** for the conventions that put a synthetic pose
there: cgspeed MotionBuilder- and Daz-friendly conversions (a synthetic T-pose) and every
CC_Base take (a prepended T-pose, not even consistent between takes). For cgspeed
3dsMax-friendly files and Xsens MVN BVH exports (which write the T-pose over frame 0: the
sample's frames 1… equal the MVNX's frames 1…) frame 0 is dropped only when it is a jump away
from frame 1 (``meta["dropped_first_frame"]`` says what happened).

Root (and any joint) translation: position channels give the joint's translation from its
parent *in place of* its OFFSET, except when the OFFSET is non-zero and the channels stay
near zero over the take on that axis (CC_Base exports: OFFSET 105 cm up, channel ≈ 0;
ReActIdle's root: OFFSET 0.72 m up, channel −0.01 m): then the channel is added to the OFFSET
on that axis. An axis without a position channel keeps its OFFSET. Blender's importer always
replaces (and sets a missing axis to 0): the same on every joint of the files in
``../shared/data`` except those two roots, where it puts the pelvis at the floor (ReActIdle)
or 105 cm too low (CC_Base). Non-root position channels (ReActIdle: 6 channels on most joints,
equal to the OFFSET) replace it, so a joint that does translate (a stretch) is followed.

The take's rate is ``1 / Frame Time``, or the whole rate a rounded one stands for (``0.016667`` → 60 Hz,
``.0083333`` → 120 Hz: :func:`..take.nominal_fps`), so such a take is not resampled by a few ppm.

The rest (what "as in the T-pose" means) comes from the zero pose when it gives a body frame,
else from the standing frames of the motion (:mod:`.rest`; ``rest=`` forces either).
``meta["rest_rule"]`` says which ("zero pose" / "from motion", with ``meta["rest_note"]``);
the arms' roll comes from the elbow hinges (and the legs' from the knees for a rest from the
motion; ``meta["limb_twist_deg"]``: the turn per limb), except on conventions whose zero pose is
the MVN T-pose and for user mappings unless they ask (:mod:`.skeleton_maps`).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import rotations as rot
from ..parallel import thread_map
from ..retarget import SourceMotion, retarget
from ..take import Take, TakeError, check_frame_time, nominal_fps
from . import auto_map
from . import rest as rest_rules
from . import skeleton_maps as maps
from .text import bad_token, describe, implausible, parse_row_bytes, parse_rows
from .units import resolve_units


#: How a guessed mapping is read: units from the leg length; frame 0 dropped only when it is a jump
#: (a T-pose written over the first frame, as several exporters do).
AUTO_CONVENTION = {"label": "guessed from the joint names and hierarchy", "units_m": None, "drop_first_frame": "auto"}


@dataclass
class BvhJoint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str] = field(default_factory=list)
    end_site: np.ndarray | None = None
    line: int = 0


@dataclass
class BvhFile:
    """The parsed file: joints in file (topological) order, frame time and the raw channel matrix ``[F, C]``."""

    joints: list[BvhJoint]
    frame_time: float
    data: np.ndarray
    path: str


_VALID_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}


def parse_bvh(path: str | Path) -> BvhFile:
    """Parse a BVH file (hierarchy + motion) into a :class:`BvhFile`; bad input → :class:`TakeError`."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise TakeError(f"cannot read the file ({exc})", path) from None
    body = _motion_body(blob)  # the hierarchy is decoded and split into lines, the motion only when it must be
    lines = (blob[:body] if body else blob).decode("utf-8", errors="replace").splitlines()
    joints: list[BvhJoint] = []
    stack: list[int] = []  # open joints (−1 marks an End Site block)
    pending: tuple[str, int] | None = None  # (kind, line) of a ROOT/JOINT/End Site awaiting '{'
    motion_line = None
    i = 0
    if not lines or lines[0].strip().upper() != "HIERARCHY":
        raise TakeError("not a BVH file (expected 'HIERARCHY' on the first line)", path, line=1)
    i = 1
    while i < len(lines):
        raw = lines[i].strip()
        ln = i + 1
        i += 1
        if not raw:
            continue
        tok = raw.split()
        key = tok[0]
        if key in ("ROOT", "JOINT"):
            if len(tok) < 2:
                raise TakeError(f"{key} without a name", path, line=ln)
            if key == "JOINT" and not stack:
                raise TakeError("JOINT outside of any ROOT block", path, line=ln)
            parent = stack[-1] if stack else -1
            if parent == -1 and stack:
                raise TakeError("JOINT inside an End Site block", path, line=ln)
            joints.append(BvhJoint(" ".join(tok[1:]), parent, np.zeros(3), line=ln))
            pending = ("joint", len(joints) - 1)
        elif key == "End":
            if not stack or stack[-1] < 0:
                raise TakeError("End Site outside of a joint", path, line=ln)
            pending = ("end", stack[-1])
        elif key == "{":
            if pending is None:
                raise TakeError("unexpected '{'", path, line=ln)
            stack.append(pending[1] if pending[0] == "joint" else -1 - pending[1])
            pending = None
        elif key == "}":
            if not stack:
                raise TakeError("unbalanced '}'", path, line=ln)
            stack.pop()
        elif key == "OFFSET":
            try:
                off = np.array([float(t) for t in tok[1:4]])
            except ValueError:
                off = np.zeros(0)
            if off.shape != (3,) or not np.isfinite(off).all():
                raise TakeError(f"OFFSET needs three numbers, got {' '.join(tok[1:])!r}", path, line=ln)
            if not stack:
                raise TakeError("OFFSET outside of a joint", path, line=ln)
            if stack[-1] >= 0:
                joints[stack[-1]].offset = off
            else:
                j = -1 - stack[-1]
                if joints[j].end_site is None:
                    joints[j].end_site = off
        elif key == "CHANNELS":
            if not stack or stack[-1] < 0:
                raise TakeError("CHANNELS outside of a joint", path, line=ln)
            try:
                n = int(tok[1])
            except (IndexError, ValueError):
                raise TakeError("CHANNELS needs a count", path, line=ln) from None
            ch = tok[2:]
            if len(ch) != n or not set(ch) <= _VALID_CHANNELS:
                raise TakeError(
                    f"CHANNELS {n} expects {n} names among X/Y/Z position/rotation, got {' '.join(ch)!r}", path, line=ln
                )
            joints[stack[-1]].channels = ch
        elif key == "MOTION":
            if stack:
                raise TakeError("MOTION before the hierarchy was closed (missing '}')", path, line=ln)
            motion_line = ln
            break
        else:
            raise TakeError(f"unexpected {key!r} in the hierarchy", path, line=ln)
    if motion_line is None:
        raise TakeError("no MOTION section (the file is truncated or not a BVH file)", path, line=len(lines))
    if not joints:
        raise TakeError("the hierarchy has no joints", path)

    def header(idx: int, label: str) -> str:
        if idx >= len(lines) or not lines[idx].strip().lower().startswith(label.lower()):
            raise TakeError(f"expected '{label}' after MOTION", path, line=idx + 1)
        return lines[idx].split(":", 1)[1].strip()

    try:
        n_frames = int(header(i, "Frames:"))
    except ValueError:
        raise TakeError("'Frames:' needs an integer", path, line=i + 1) from None
    try:
        frame_time = float(header(i + 1, "Frame Time:"))
    except ValueError:
        raise TakeError("'Frame Time:' needs a number of seconds", path, line=i + 2) from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise TakeError(f"'Frame Time:' must be positive, got {frame_time}", path, line=i + 2)
    check_frame_time(frame_time, path, line=i + 2, what="'Frame Time:'")
    if n_frames <= 0:
        raise TakeError(f"the take has no frames ('Frames: {n_frames}', expected at least one)", path, line=i + 1)
    first = i + 2
    n_ch = sum(len(j.channels) for j in joints)
    data = None
    if body and first == len(lines):  # the header ended where _motion_body found it
        data = parse_row_bytes(blob, n_frames, n_ch, start=body, stop=_rows_end(blob, body))
        if data is None:
            lines += blob[body:].decode("utf-8", errors="replace").splitlines()
    elif body:
        lines = blob.decode("utf-8", errors="replace").splitlines()
    if data is None:
        body_lines = [ln for ln in lines[first:] if ln.strip()]
        data = parse_rows(body_lines, n_ch) if len(body_lines) == n_frames else None
    if data is None:
        _locate_bad_row(lines, first, n_frames, joints, path)
    return BvhFile(joints, frame_time, data, str(path))


_MOTION = re.compile(rb"^[ \t]*MOTION[ \t]*\r?\n[^\n]*\n[^\n]*\n", re.MULTILINE)


def _motion_body(raw: bytes) -> int | None:
    """Byte offset of the first motion row (after ``MOTION``, ``Frames:`` and ``Frame Time:``), or None."""
    m = _MOTION.search(raw)
    return m.end() if m else None


def _rows_end(raw: bytes, start: int) -> int:
    """Where the motion rows from ``start`` end: blank space after the last row is not a row."""
    end = len(raw)
    while end > start and raw[end - 1] in b" \t\r\n":
        end -= 1
    return end


def _locate_bad_row(lines: list[str], first: int, n_frames: int, joints: list[BvhJoint], path) -> None:
    """Find and report the first bad motion line (error path only: a loop over lines is fine here)."""
    labels = [f"{j.name} {c}" for j in joints for c in j.channels]
    n_ch = len(labels)
    row = 0
    for k in range(first, len(lines)):
        s = lines[k].strip()
        if not s:
            continue
        tok = s.split()
        if len(tok) != n_ch:
            raise TakeError(f"frame {row} has {len(tok)} values (expected {n_ch}, one per channel)", path, line=k + 1)
        bad = bad_token(tok)
        if bad is not None:
            raise TakeError(f"frame {row}: {bad!r} is not a number", path, line=k + 1)
        vals = np.array(tok, dtype=float)
        c = implausible(vals)
        if c is not None:
            raise TakeError(f"frame {row}, channel '{labels[c]}': {describe(vals[c])}", path, line=k + 1)
        row += 1
    if row < n_frames:
        raise TakeError(f"the file is truncated: {row} frames of motion, the header says {n_frames}", path,
                        line=len(lines))
    raise TakeError(f"{row} frames of motion, the header says {n_frames}", path, line=len(lines))


def bvh_motion(bvh: BvhFile, needed: set[str] | None = None) -> SourceMotion:
    """Global joint rotations and positions of every frame (vectorised over frames, a loop over joints).

    ``needed``: joint names whose motion is wanted (their ancestors are added); the others' rows are
    zeros, never computed nor touched (no memory is faulted in for them: on a one-hour CC_Base take,
    99 joints of which ~24 are mapped, that is ~0.9 GB and ~1.2 s), so only the needed joints may be read.
    """
    joints = bvh.joints
    n_frames = bvh.data.shape[0]
    n = len(joints)
    # [F, J, ·] views of joint-major memory: each joint's frames are contiguous, so the per-joint writes
    # below stream instead of striding across every joint of the rig (CC_Base: 99)
    g_rot = np.zeros((n, n_frames, 4)).transpose(1, 0, 2)
    g_pos = np.zeros((n, n_frames, 3)).transpose(1, 0, 2)
    rest = np.zeros((n, 3))
    active = np.ones(n, bool)
    if needed is not None:
        active[:] = False
        for j, jt in enumerate(joints):
            if jt.name in needed:
                k = j
                while k >= 0 and not active[k]:
                    active[k] = True
                    k = joints[k].parent
    cols = np.cumsum([0] + [len(jt.channels) for jt in joints])
    for j, jt in enumerate(joints):
        rest[j] = (rest[jt.parent] if jt.parent >= 0 else 0.0) + jt.offset

    def local(j: int) -> None:  # the joint's own rotation and translation, into its rows (threads: one joint each)
        jt = joints[j]
        block = bvh.data[:, cols[j]:cols[j + 1]]
        rot_idx = [k for k, c in enumerate(jt.channels) if c.endswith("rotation")]
        pos_idx = {c[0]: k for k, c in enumerate(jt.channels) if c.endswith("position")}
        if rot_idx:
            order = "".join(jt.channels[k][0] for k in rot_idx)
            g_rot[:, j] = rot.from_euler(np.radians(block[:, rot_idx]), order)
        else:
            g_rot[:, j, 0] = 1.0
        trans = g_pos[:, j]
        trans[:] = jt.offset
        for a, k in pos_idx.items():
            ax = "XYZ".index(a)
            off = jt.offset[ax]
            add = abs(off) > 1e-6 and abs(np.median(block[:, k])) < 0.25 * abs(off)
            trans[:, ax] = block[:, k] + (off if add else 0.0)

    moving = np.flatnonzero(active)
    thread_map(local, moving, frames=n_frames)
    for j in moving:  # parents first (file order): local → global in place
        parent = joints[j].parent
        if parent >= 0:
            g_pos[:, j] = g_pos[:, parent] + rot.rotate(g_rot[:, parent], g_pos[:, j])
            rot.multiply_into(g_rot[:, parent], g_rot[:, j], g_rot[:, j])
    end_sites = {j: rest[j] + jt.end_site for j, jt in enumerate(joints) if jt.end_site is not None}
    return SourceMotion(
        names=[jt.name for jt in joints], parents=[jt.parent for jt in joints], rest_pos=rest,
        rest_rot=rot.identity((n,)), rot=g_rot, pos=g_pos, end_sites=end_sites,
    )


def _first_frame_is_jump(motion: SourceMotion, rot_joints: list[int]) -> bool:
    """True when frame 0 is far from frame 1 compared with the usual frame-to-frame change."""
    if motion.rot.shape[0] < 4:
        return False
    q = motion.rot[:, rot_joints]
    step = rot.angle_between(q[1:], q[:-1]).max(axis=1)
    return bool(step[0] > np.radians(10.0) and step[0] > 5.0 * np.median(step[1:]))


#: ``rest=`` values of :func:`read_bvh` → the ``meta["rest_rule"]`` they force (``"auto"`` decides per file).
REST_RULES = {"auto": None, "zero": "zero pose", "zero pose": "zero pose", "motion": "from motion",
              "from motion": "from motion"}


def read_bvh(path: str | Path, *, mapping=None, units=None, rest: str = "auto") -> Take:
    """Read a BVH file → :class:`Take` (``segment_quats [F, 23, 4]``, ``root_pos_m [F, 3]``, ``offsets_m [23, 3]``).

    ``mapping``: a dict or a mapping file (JSON/TOML) for skeletons not in :mod:`.skeleton_maps`;
    ``units``: metres per unit or "m"/"cm"/"mm"/"in"/"cmu" (default: from the convention, else guessed);
    ``rest``: "auto" (the zero pose when it gives a body frame, else the motion), "zero" or "motion".
    """
    path = Path(path)
    if rest not in REST_RULES:
        raise TakeError(f"rest={rest!r} is not a rest rule (expected one of {', '.join(REST_RULES)})", path)
    bvh = parse_bvh(path)
    conv_key, table = resolve_mapping([j.name for j in bvh.joints], mapping, path, [j.parent for j in bvh.joints])
    segments = {k: v for k, v in table.items() if not k.startswith("__")}
    motion = bvh_motion(bvh, maps.joints_of(segments))
    rule, note = _rest_rule(motion, segments, REST_RULES[rest])
    if rule == "from motion":
        motion = bvh_motion(bvh)  # every joint moves: leaf tips (End Sites, fingers) come from the motion too
    conv = maps.CONVENTIONS.get(conv_key, AUTO_CONVENTION if conv_key == "auto" else {})
    drop = conv.get("drop_first_frame", False)
    rj = [motion.index(r if isinstance(r, str) else r[0]) for r in segments.values()]
    if drop == "auto":
        drop = _first_frame_is_jump(motion, rj)
    if drop and motion.rot.shape[0] > 1:
        motion.rot, motion.pos = motion.rot[1:], motion.pos[1:]
    elif drop:
        raise TakeError("the take has only its synthetic frame 0 (expected motion frames after it)", path)
    n_standing = None
    if rule == "from motion":
        up = rest_rules.world_up(motion, segments)
        n_standing = len(rest_rules.standing_frames(motion, segments, up))
        motion = rest_rules.motion_rest(motion, segments, up)
    mirrored = conv_key == "auto" and auto_map.sides_mirrored(table, motion.names, motion.rest_pos, motion.end_sites)
    if mirrored:
        table = auto_map.swap_sides(table)
    units_m, units_src = resolve_units(units, table.get("__units__"), conv.get("units_m"), motion, table)
    meta = {
        "format": "bvh", "convention": conv_key, "convention_label": conv.get("label", "user mapping"),
        "units": units_src, "dropped_first_frame": bool(drop), "frame_time_s": bvh.frame_time,
        "joints": len(motion.names), "root_joint": motion.names[0], "rest_rule": rule,
    }
    if note:
        meta["rest_note"] = note
    if n_standing is not None:
        meta["rest_standing_frames"] = n_standing
    if conv_key == "auto":
        meta["auto_mapping"] = auto_map.describe(table)
        if mirrored:
            meta["auto_mapping_note"] = ("left/right swapped: the joint names' sides put the feet pointing "
                                         "backwards (named from the viewer's side, or a mirrored recording)")
    take = retarget(motion, table, units_m=units_m, fps=nominal_fps(bvh.frame_time), name=path.stem, source=str(path),
                    meta=meta)
    roll = table.get("__limb_roll__", "zero pose" if conv_key == "user" else conv.get("limb_roll", "hinges"))
    if roll != "zero pose" or rule == "from motion":
        # a rig's zero pose gives the limbs' roll only by its own convention; the hinges give it anatomically
        take.meta["limb_twist_deg"] = {k: round(v, 2) for k, v in rest_rules.align_limb_twist(
            take, conv.get("limb_roll_deg"), legs=rule == "from motion").items()}
    pelvis = table["Pelvis"]
    if not _pelvis_translates(bvh, pelvis if isinstance(pelvis, str) else pelvis[1]):
        # no position channel from the root to the pelvis: the file has no root motion, so the body
        # stands on the floor (the pipeline's standing height) instead of hanging at the rest offset
        take.root_pos_m = None
        take.meta["root_motion"] = "none in the file (no position channels): shown standing on the floor"
    return take.validate()


def _rest_rule(motion: SourceMotion, mapping: dict, forced: str | None) -> tuple[str, str | None]:
    """("zero pose" | "from motion", why) for a file: ``forced``, else the zero pose when it gives a body frame."""
    if forced is not None:
        return forced, "asked for (rest=)"
    why = rest_rules.zero_pose_usable(motion, mapping)
    return ("zero pose", None) if why is None else ("from motion", why + ": the rest comes from the standing frames")


def _pelvis_translates(bvh: BvhFile, pelvis: str) -> bool:
    """True when a joint from the root down to ``pelvis`` has position channels."""
    j = next(i for i, jt in enumerate(bvh.joints) if jt.name == pelvis)
    while j >= 0:
        if any(c.endswith("position") for c in bvh.joints[j].channels):
            return True
        j = bvh.joints[j].parent
    return False


def resolve_mapping(names: list[str], mapping, path, parents: list[int] | None = None) -> tuple[str, dict]:
    """(convention key, "user" or "auto"; mapping table) for a joint set; unknown skeletons → :class:`TakeError`.

    A known convention wins; else, with ``parents``, a mapping guessed from the joint names and the
    hierarchy (:mod:`.auto_map`); else the error lists the segments that could not be mapped.
    """
    if mapping is not None:
        table = maps.load_mapping_file(mapping) if isinstance(mapping, (str, Path)) else maps.parse_mapping(mapping)
        missing = maps.missing_required(table, names)
        if missing:
            raise TakeError(f"the mapping cannot provide these MVN segments: {', '.join(missing)} "
                            "(expected each to name a joint of this file)", path)
        return "user", table
    key = maps.detect_convention(names)
    if key is None and parents is not None:
        guess = auto_map.guess_mapping(names, parents)
        if guess is not None:
            return "auto", guess
    if key is None:
        best = min(maps.CONVENTIONS, key=lambda k: len(maps.missing_required(maps.CONVENTIONS[k]["map"], names)))
        missing = maps.missing_required(maps.CONVENTIONS[best]["map"], names)
        if not missing:
            missing = [s for s, r in maps.CONVENTIONS[best]["map"].items()
                       if not set((r,) if isinstance(r, str) else r) <= set(names)]
        raise TakeError(
            "unknown skeleton: could not map the MVN segments " + ", ".join(missing or ["(signature joints absent)"])
            + f" (closest known convention: {maps.CONVENTIONS[best]['label']}; no left/right leg and arm chains"
            " could be recognised from the joint names either); give a mapping file"
            " (JSON or TOML: MVN segment = source joint name)", path)
    return key, dict(maps.CONVENTIONS[key]["map"])
