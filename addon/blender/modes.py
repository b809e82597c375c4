"""Smoothing modes as Blender enum items (the names live in ``core.smoothing.MODES``).

Items carry a fixed number (the mode's index in :data:`MODES`), so a stored value keeps its
meaning when the confidence-weighted modes are hidden for a model without a confidence output.
Item lists are module-level tuples: Blender keeps only pointers to dynamic item strings.
"""
from __future__ import annotations

try:
    from ..core.smoothing import MODES as _CORE_MODES
except ImportError:  # core not built yet: the documented contract
    _CORE_MODES = ("none", "kalman", "rts", "kalman_conf", "rts_conf", "ema", "one_euro")

MODES: tuple[str, ...] = tuple(_CORE_MODES)

_LABELS = {
    "none": ("None", "The network output as it is (jitters)"),
    "kalman": ("Kalman", "Causal error-state Kalman filter (what live mode can do)"),
    "rts": ("RTS smoother", "Kalman filter + Rauch–Tung–Striebel smoother: zero lag, uses the future"),
    "kalman_conf": ("Kalman (confidence)", "Kalman filter with R from the network's own confidence"),
    "rts_conf": ("RTS (confidence)", "RTS smoother with R from the network's own confidence"),
    "ema": ("EMA", "Slerp exponential moving average (baseline)"),
    "one_euro": ("One Euro", "One Euro filter (baseline)"),
}


def is_confidence_mode(mode: str) -> bool:
    return mode.endswith("_conf")


def _item(i: int, mode: str) -> tuple[str, str, str, int]:
    name, desc = _LABELS.get(mode, (mode.replace("_", " ").title(), mode))
    return (mode, name, desc, i)


ITEMS_ALL: tuple = tuple(_item(i, m) for i, m in enumerate(MODES))
ITEMS_NO_CONF: tuple = tuple(it for it in ITEMS_ALL if not is_confidence_mode(it[0]))


def enum_items_all(self, context):
    return ITEMS_ALL


def items(has_confidence: bool) -> tuple:
    return ITEMS_ALL if has_confidence else ITEMS_NO_CONF


def default_number(mode: str) -> int:
    return MODES.index(mode) if mode in MODES else 0


def usable(mode: str, has_confidence: bool) -> str:
    """``mode``, or its plain variant when the model has no confidence output."""
    if is_confidence_mode(mode) and not has_confidence:
        return mode[: -len("_conf")]
    return mode
