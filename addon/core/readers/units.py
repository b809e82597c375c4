"""Length units of source files → metres per unit."""
from __future__ import annotations

import numpy as np

from ..take import TakeError
from .skeleton_maps import CMU_UNIT_M

NAMED_UNITS: dict[str, float] = {
    "m": 1.0, "metre": 1.0, "meter": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "inch": 0.0254,
    "cmu": CMU_UNIT_M, "dm": 0.1, "ft": 0.3048,
}


def parse_units(units) -> float:
    """``units`` as metres per unit: a number or one of :data:`NAMED_UNITS`."""
    if isinstance(units, (int, float)) and np.isfinite(units) and units > 0:
        return float(units)
    key = str(units).strip().lower()
    if key in NAMED_UNITS:
        return NAMED_UNITS[key]
    try:
        v = float(key)
    except ValueError:
        v = -1.0
    if v > 0 and np.isfinite(v):
        return v
    raise TakeError(f"unknown units {units!r} (expected metres per unit or one of {', '.join(NAMED_UNITS)})")


#: Hip-to-ankle leg length of an adult (m), and a wider range for children and stylised characters.
LEG_ADULT_M = (0.55, 1.2)
LEG_WIDE_M = (0.3, 2.5)
_UNITS = (("m", 1.0), ("dm", 0.1), ("cmu", CMU_UNIT_M), ("in", 0.0254), ("cm", 0.01), ("mm", 0.001))
#: Outside the adult range, the common units are tried first.
_WIDE_ORDER = ("cm", "m", "mm", "cmu", "in", "dm")


def guess_units(leg_length: float) -> tuple[float, str]:
    """Metres per unit from the hip-to-ankle length of a leg.

    The unit that makes it an adult's leg (0.55–1.2 m: at most one unit does, they are ≥ 2.2× apart);
    else the first of cm, m, mm, cmu, in, dm that makes it 0.3–2.5 m (a child, a stylised character).
    """
    for name, k in _UNITS:
        if LEG_ADULT_M[0] <= leg_length * k <= LEG_ADULT_M[1]:
            return k, f"{name} (guessed from the leg length)"
    units = dict(_UNITS)
    for name in _WIDE_ORDER:
        if LEG_WIDE_M[0] <= leg_length * units[name] <= LEG_WIDE_M[1]:
            return units[name], f"{name} (guessed from an unusual leg length: check the size)"
    raise TakeError(f"cannot guess the length units from a leg length of {leg_length:g} units "
                    f"(no unit makes it {LEG_WIDE_M[0]}–{LEG_WIDE_M[1]} m); pass units=")


def resolve_units(explicit, from_mapping, from_convention, motion, table) -> tuple[float, str]:
    """(metres per unit, description): explicit ``units=`` > mapping file > convention > guessed from the legs."""
    if explicit is not None:
        return parse_units(explicit), f"{explicit} (given)"
    if from_mapping is not None:
        return parse_units(from_mapping), f"{from_mapping} (mapping file)"
    if from_convention is not None:
        name = next((k for k, v in NAMED_UNITS.items() if abs(v - from_convention) < 1e-12), str(from_convention))
        return float(from_convention), name
    p = motion.rest_pos
    pick = lambda seg: p[motion.index(table[seg] if isinstance(table[seg], str) else table[seg][1])]  # noqa: E731
    leg = np.linalg.norm(pick("LeftLowerLeg") - pick("LeftUpperLeg"))
    if "LeftFoot" in table:
        leg += np.linalg.norm(pick("LeftFoot") - pick("LeftLowerLeg"))
    else:
        leg *= 2.0
    return guess_units(float(leg))
