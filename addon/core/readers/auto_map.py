"""A mapping to the 23 MVN segments for skeletons no known convention covers, from joint names and the hierarchy.

Mixamo, Unreal mannequins, Daz Genesis, Perception Neuron, LAFAN1/Ubisoft, Rokoko, OptiTrack Motive, 3ds Max
Biped, Rigify deform bones, Second Life and many more name their joints with the same few words in different spellings:
``mixamorig:LeftUpLeg``, ``thigh_l``, ``LThigh``, ``Bip01 L Thigh``, ``DEF-thigh.L``. A name is split into
words (namespace, camelCase, ``_ . - space``, digits), a side word (left/right, l/r) is taken out, and
the rest is looked up in :data:`ROLE_WORDS`. Names alone do not decide: the hierarchy does.

* Each leg is the chain upper leg → lower leg → foot (→ toe) of one side, every joint a descendant
  of the previous; each arm is forearm ← upper arm (← clavicle), hand below the forearm. "Shoulder"
  is the clavicle when an upper-arm joint hangs below it and the upper arm otherwise (MotionBuilder
  vs 3ds Max spelling).
* The pelvis is the lowest common ancestor of the two upper legs; the chest is where the arms and the
  head meet (moved below any neck joint); the spine joints are the path between them, spread over
  L5, L3, T12 and T8 as the known conventions do (three joints → L5, T12, T8; the chest is T8).
* The neck segment turns with the neck joint nearest the head and starts at the lowest one. A rig
  with no joint named head or neck (Rigify's ``spine.004`` … ``spine.006``) has its spine go on above
  the chest: the top of that chain is the head, the joints between are the neck.
* A limb split into a bend and a twist joint on the chain (Genesis' ``lThighBend`` → ``lThighTwist`` →
  ``lShin``) starts at the bend joint and turns with the twist joint, which carries both. Twist bones
  beside the chain (Unreal's ``upperarm_twist_01_l``) change nothing. When the spine and the legs hang
  off one joint above the pelvis (Genesis' ``hip``), the spine starts there.
* Sides come from the names, so a rig named from the viewer's side (or a mirrored recording) would
  read as a body facing backwards with its feet pointing back: :func:`sides_mirrored` checks the
  rest pose's toes against the front the names imply, and the reader then swaps the sides.

Joints the words do not cover (roll, fingers, props, end effectors, twist bones beside the chain) are ignored; they move with
their parent. A guess is returned only when every required segment is found on both sides and the
chains are consistent: anything else is left to the reader's "unknown skeleton" error, which names the
segments it could not map. The guess is reported in the take's metadata, never applied silently.
"""
from __future__ import annotations

import re
from typing import Sequence

import numpy as np

from . import skeleton_maps as maps

#: Words (lower case, joined, side and digits removed) → the role of the joint.
ROLE_WORDS: dict[str, str] = {
    **dict.fromkeys(("upleg", "upperleg", "uleg", "thigh", "femur", "legupper", "thighbone"), "UpperLeg"),
    **dict.fromkeys(("leg", "lowerleg", "loleg", "knee", "shin", "calf", "tibia", "crus", "leglower"),
                    "LowerLeg"),
    **dict.fromkeys(("foot", "ankle"), "Foot"),
    **dict.fromkeys(("toe", "toes", "toebase", "ball", "toesbase"), "Toe"),
    **dict.fromkeys(("clavicle", "collar", "collarbone", "clav"), "Shoulder"),
    "shoulder": "ShoulderOrUpperArm",
    **dict.fromkeys(("arm", "upperarm", "uparm", "uarm", "humerus", "shldr", "armupper"), "UpperArm"),
    **dict.fromkeys(("forearm", "lowerarm", "loarm", "farm", "elbow", "radius", "armlower"), "ForeArm"),
    **dict.fromkeys(("hand", "wrist"), "Hand"),
    **dict.fromkeys(("neck", "lowerneck", "upperneck", "necklower", "neckupper"), "Neck"),
    "head": "Head",
    **dict.fromkeys(("hips", "pelvis"), "Pelvis"),
    "spine": "Spine",
}
#: Sided words whose meaning depends on the side being present ("LeftHip" is a thigh; "Hip" the pelvis).
SIDED_ONLY: dict[str, str] = {"hip": "UpperLeg"}
UNSIDED_ONLY: dict[str, str] = {"hip": "Pelvis"}
#: Words that carry no meaning of their own (rig and exporter prefixes).
NOISE_WORDS = frozenset(("mixamorig", "bip", "biped", "def", "org", "mch", "cc", "base", "jnt", "bn", "b", "j", "sk",
                         "bone", "rig", "character", "ctrl", "m",  # "m": Second Life's mPelvis, mHipLeft, ...
                         "bend"))  # Daz Genesis: lThighBend (the bone), lThighTwist (its twist below it)
#: A limb word with this word too is a twist joint of that limb: role ``<role>Twist`` (Genesis' lThighTwist,
#: Unreal's upperarm_twist_01_l). One on the chain to the next segment turns the segment (see guess_mapping).
TWIST_WORD = "twist"
_UNSIDED_ROLES = ("Neck", "Head", "Pelvis", "Spine")
_LIMB_ROLES = ("UpperLeg", "LowerLeg", "UpperArm", "ForeArm")
_SIDES = {"left": "Left", "l": "Left", "right": "Right", "r": "Right"}


def words(name: str) -> list[str]:
    """Lower-case words of a joint name without namespace and digits: ``"mixamorig:LeftUpLeg"`` → left, up, leg."""
    base = re.split(r"[:|]", name)[-1]
    base = re.sub(r"([a-z])([A-Z])", r"\1 \2", base)
    base = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1 \2", base)
    return [w.lower() for w in re.split(r"[^A-Za-z]+", base) if w]


def classify(name: str) -> tuple[str | None, str | None]:
    """``(side "Left"/"Right"/None, role)`` of one joint name; role None when the words name nothing known."""
    ws = [w for w in words(name) if w not in NOISE_WORDS]
    twist = TWIST_WORD in ws
    ws = [w for w in ws if w != TWIST_WORD]
    side = None
    rest = []
    for w in ws:
        if w in _SIDES and side is None:
            side = _SIDES[w]
        else:
            rest.append(w)
    key = "".join(rest)
    if side is None:
        for prefix, s in (("left", "Left"), ("right", "Right"), ("l", "Left"), ("r", "Right")):
            tail = key[len(prefix):]
            if key.startswith(prefix) and key not in ROLE_WORDS and key not in UNSIDED_ONLY and (
                    tail in ROLE_WORDS or tail in SIDED_ONLY):
                side, key = s, tail
                break
    if side is not None and key in SIDED_ONLY:
        role = SIDED_ONLY[key]
    elif side is None and key in UNSIDED_ONLY:
        role = UNSIDED_ONLY[key]
    else:
        role = ROLE_WORDS.get(key)
    if twist:
        return side, (role + "Twist" if role in _LIMB_ROLES else None)
    return side, role


class _Tree:
    def __init__(self, parents: Sequence[int]) -> None:
        self.parents = list(parents)

    def ancestors(self, j: int) -> list[int]:
        """``j``'s ancestors, nearest first."""
        out = []
        p = self.parents[j]
        while p >= 0:
            out.append(p)
            p = self.parents[p]
        return out

    def is_below(self, j: int, a: int) -> bool:
        return a in self.ancestors(j)

    def depth(self, j: int) -> int:
        return len(self.ancestors(j))

    def lca(self, joints: Sequence[int]) -> int | None:
        common = None
        for j in joints:
            line = [j] + self.ancestors(j)
            common = line if common is None else [a for a in common if a in set(line)]
        return common[0] if common else None

    def path(self, top: int, bottom: int) -> list[int]:
        """Joints strictly between ``top`` and ``bottom`` (top first); ``bottom`` must be below ``top``."""
        line = self.ancestors(bottom)
        return list(reversed(line[:line.index(top)]))


def _first_below(tree: _Tree, top: int, cands: list[int]) -> int | None:
    below = [c for c in cands if tree.is_below(c, top)]
    return min(below, key=tree.depth) if below else None


def _nearest_above(tree: _Tree, j: int, cands: set[int]) -> int | None:
    return next((a for a in tree.ancestors(j) if a in cands), None)


def _limb(tree: _Tree, roles: dict, side: str, mid: str, upper: tuple[str, ...], below: tuple[str, ...],
          top: tuple[str, ...] = ()) -> dict[str, int] | None:
    """One side's limb chain, keyed by segment.

    The first ``mid`` joint (nearest the root) with a joint of one of the ``upper`` roles above it;
    that upper joint is the *nearest* such one, so a helper above it (CMU's ``LHipJoint`` above the
    thigh) is passed over, and of a bone split in two of the same role the top part is taken. Then the ``below`` segments, each the nearest below the previous one
    (foot, then toe), and the ``top`` segment (the clavicle: roles ``top``) nearest above the upper one.
    """
    def cands(*rs: str) -> list[int]:
        return [j for r in rs for j in roles.get((side, r), [])]

    for m in sorted(cands(mid), key=tree.depth):
        up = _nearest_above(tree, m, set(cands(*upper)))
        if up is None:
            continue
        same = set(roles.get((side, _role_of(roles, side, up)), []))
        while tree.parents[up] in same:  # a split bone (Rigify's upper_arm.L → upper_arm.L.001): its top part
            up = tree.parents[up]
        chain = {upper[0]: up, mid: m}
        anchor = m
        for seg in below:
            j = _first_below(tree, anchor, cands(seg))
            if j is None:
                break
            chain[seg] = anchor = j
        if top:
            j = _nearest_above(tree, up, set(cands(*top)))
            if j is not None:
                chain[top[0]] = j
        return chain
    return None


def _role_of(roles: dict, side: str, j: int) -> str | None:
    """The role joint ``j`` was classified with on ``side``."""
    return next((r for (sd, r), js in roles.items() if sd == side and j in js), None)


def _leg(tree: _Tree, roles: dict, side: str) -> dict[str, int] | None:
    return _limb(tree, roles, side, "LowerLeg", ("UpperLeg",), ("Foot", "Toe"))


def _arm(tree: _Tree, roles: dict, side: str) -> dict[str, int] | None:
    """"Shoulder" (ShoulderOrUpperArm) is the upper arm when nothing upper-arm-like hangs below it, else the clavicle."""
    return _limb(tree, roles, side, "ForeArm", ("UpperArm", "ShoulderOrUpperArm"), ("Hand",),
                 ("Shoulder", "ShoulderOrUpperArm"))


def _spread_spine(joints: list[int]) -> dict[str, int]:
    """Spine joints (pelvis side first, the chest last) → L5/L3/T12/T8, as the known conventions map them."""
    n = len(joints)
    if n == 0:
        return {}
    if n == 1:
        return {"T8": joints[0]}
    if n == 2:
        return {"L5": joints[0], "T8": joints[1]}
    if n == 3:
        return {"L5": joints[0], "T12": joints[1], "T8": joints[2]}
    picks = [joints[0], joints[round((n - 1) / 3)], joints[round(2 * (n - 1) / 3)], joints[-1]]
    return dict(zip(("L5", "L3", "T12", "T8"), picks))


def guess_mapping(names: Sequence[str], parents: Sequence[int]) -> dict[str, maps.JointRef] | None:
    """``{MVN segment: joint}`` for the skeleton ``names``/``parents`` (topological order), or None.

    None unless both legs (upper and lower leg), both arms (upper arm and forearm) and the pelvis are
    found with consistent chains; see the module docstring for the rules.
    """
    tree = _Tree(parents)
    roles: dict[tuple, list[int]] = {}
    for j, name in enumerate(names):
        side, role = classify(name)
        if role is not None:
            roles.setdefault((side if role not in _UNSIDED_ROLES else None, role), []).append(j)
    legs = {s: _leg(tree, roles, s) for s in ("Left", "Right")}
    arms = {s: _arm(tree, roles, s) for s in ("Left", "Right")}
    if not all(legs.values()) or not all(arms.values()):
        return None
    pelvis = tree.lca([legs["Left"]["UpperLeg"], legs["Right"]["UpperLeg"]])
    if pelvis is None or len({legs[s]["UpperLeg"] for s in legs} | {arms[s]["ForeArm"] for s in arms}) < 4:
        return None
    out: dict[str, int | tuple[int, int]] = {"Pelvis": pelvis}
    for s in ("Left", "Right"):
        out.update({s + k: v for k, v in legs[s].items()})
        out.update({s + k: v for k, v in arms[s].items()})
        for limb, seg, nxt in ((legs[s], "UpperLeg", "LowerLeg"), (legs[s], "LowerLeg", "Foot"),
                               (arms[s], "UpperArm", "ForeArm"), (arms[s], "ForeArm", "Hand")):
            if nxt in limb:
                tw = [j for j in tree.path(limb[seg], limb[nxt]) if j in roles.get((s, seg + "Twist"), [])]
                if tw:  # a twist joint on the way to the next segment turns this one (Genesis' lThighTwist)
                    out[s + seg] = (tw[-1], limb[seg])
    arm_tops = [arms[s].get("Shoulder", arms[s]["UpperArm"]) for s in ("Left", "Right")]
    root = tree.lca([pelvis] + arm_tops)
    head = _first_below(tree, root, roles.get((None, "Head"), [])) if root is not None else None
    necks = set(roles.get((None, "Neck"), []))
    chest = tree.lca(arm_tops + ([head] if head is not None else []))
    if chest is None:
        return None
    # the spine starts at the pelvis, or where it and the pelvis branch off one joint (Genesis: hip → pelvis
    # for the legs, hip → abdomenLower → … → chestUpper for the spine)
    base = pelvis if chest == pelvis or tree.is_below(chest, pelvis) else tree.lca([pelvis, chest])
    while chest in necks and chest != base:  # arms hanging off a neck joint: the chest is below it
        chest = tree.parents[chest]
    if head is None:  # Rigify: the spine goes on above the chest as neck and head
        above = sorted((j for j in roles.get((None, "Spine"), []) if tree.is_below(j, chest)), key=tree.depth)
        if above and all(tree.parents[b] == a for a, b in zip([chest] + above[:-1], above)):
            head, necks = above[-1], set(above[:-1])
    if head is not None:
        out["Head"] = head
        neck_line = [j for j in tree.path(chest, head) if j in necks]
        if neck_line:
            out["Neck"] = neck_line[0] if len(neck_line) == 1 else (neck_line[-1], neck_line[0])
    if chest != base:
        out.update(_spread_spine(tree.path(base, chest) + [chest]))
    used = [v for v in out.values() if isinstance(v, int)] + [j for v in out.values() if isinstance(v, tuple) for j in v]
    if len(used) != len(set(used)):
        return None
    return {seg: (names[v] if isinstance(v, int) else (names[v[0]], names[v[1]])) for seg, v in out.items()}


def sides_mirrored(mapping: dict[str, maps.JointRef], names: Sequence[str], rest_pos: np.ndarray,
                   end_sites: dict[int, np.ndarray] | None = None) -> bool:
    """True when the rest pose's feet point backwards for the front the left/right names imply.

    The front is ``left × up`` (left: named left hip − right hip; up: pelvis → head or chest). A foot's
    direction is foot → toe (or the foot's End Site), horizontal part only; feet pointing down or
    sideways decide nothing. Both feet must point clearly (> 60°) backwards.
    """
    def pos(seg: str) -> np.ndarray | None:
        ref = mapping.get(seg)
        if ref is None:
            return None
        return rest_pos[list(names).index(ref if isinstance(ref, str) else ref[1])]

    top = next((p for p in (pos(s) for s in ("Head", "Neck", "T8", "T12", "L5")) if p is not None), None)
    if top is None:
        return False
    up = top - pos("Pelvis")
    up /= max(np.linalg.norm(up), 1e-12)
    left = pos("LeftUpperLeg") - pos("RightUpperLeg")
    front = np.cross(left - np.dot(left, up) * up, up)
    if np.linalg.norm(front) < 1e-9:
        return False
    front /= np.linalg.norm(front)
    votes = []
    for side in ("Left", "Right"):
        foot = pos(side + "Foot")
        if foot is None:
            continue
        tip = pos(side + "Toe")
        if tip is None and end_sites is not None:
            tip = end_sites.get(list(names).index(mapping[side + "Foot"]))
        if tip is None:
            continue
        d = tip - foot
        d = d - np.dot(d, up) * up
        if np.linalg.norm(d) < 0.3 * np.linalg.norm(tip - foot) or np.linalg.norm(d) < 1e-9:
            continue
        votes.append(float(np.dot(d, front) / np.linalg.norm(d)))
    return len(votes) == 2 and max(votes) < -0.5


def swap_sides(mapping: dict[str, maps.JointRef]) -> dict[str, maps.JointRef]:
    """The mapping with every Left and Right segment exchanged."""
    def other(seg: str) -> str:
        if seg.startswith("Left"):
            return "Right" + seg[4:]
        if seg.startswith("Right"):
            return "Left" + seg[5:]
        return seg
    return {other(seg): ref for seg, ref in mapping.items()}


def describe(mapping: dict[str, maps.JointRef]) -> str:
    """One line: which joint drives each segment (for the take's metadata and reports)."""
    return ", ".join(f"{seg}={ref if isinstance(ref, str) else ref[0]}" for seg, ref in mapping.items())
