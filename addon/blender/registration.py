"""The class list and ``register()``/``unregister()`` for the whole add-on.

Safe to call repeatedly: ``register()`` on a registered add-on unregisters first, and
``unregister()`` removes every class, property, handler, menu entry and draw handler it added.
``live_ui`` (owned elsewhere) is registered when present; a missing module is skipped.
"""
from __future__ import annotations

import importlib
import sys
import traceback

import bpy

from . import file_handler, handlers, operators, overlay, panel, preferences, properties, state

CLASSES: tuple = (
    preferences.CLASSES + properties.CLASSES + operators.CLASSES + file_handler.CLASSES + panel.CLASSES
)
_state = {"registered": False, "live_ui": None}


def _live_ui():
    """The live-mode UI module, or None when it is not there (a missing module is not an error)."""
    name = __package__ + ".live_ui"
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name == name:
            return None
        raise


def register() -> None:
    if _state["registered"]:
        unregister()
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    properties.register_props()
    handlers.register()
    bpy.types.TOPBAR_MT_file_import.append(operators.menu_import)
    _state["registered"] = True
    try:
        live = _live_ui()
        if live is not None:
            live.register()
            _state["live_ui"] = live
    except Exception:  # live mode must not take the importer down with it
        print("SparsePose: live mode UI failed to register:", file=sys.stderr)
        traceback.print_exc()


def unregister() -> None:
    live = _state["live_ui"]
    if live is not None:
        try:
            live.unregister()
        except Exception:
            traceback.print_exc()
        _state["live_ui"] = None
    overlay.disable()
    try:
        bpy.types.TOPBAR_MT_file_import.remove(operators.menu_import)
    except ValueError:
        pass
    handlers.unregister()
    properties.unregister_props()
    for cls in reversed(CLASSES):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
    state.clear()
    _state["registered"] = False
