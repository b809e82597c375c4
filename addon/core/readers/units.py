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


def guess_units(leg_length: float) -> tuple[float, str]:
    """Metres per unit from the hip-to-ankle length of a human leg (≈ 0.8 m)."""
    for name, k in (("m", 1.0), ("dm", 0.1), ("cmu", CMU_UNIT_M), ("in", 0.0254), ("cm", 0.01), ("mm", 0.001)):
        if 0.55 <= leg_length * k <= 1.2:
            return k, f"{name} (guessed from the leg length)"
    raise TakeError(f"cannot guess the length units from a leg length of {leg_length:g} units; pass units=")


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
