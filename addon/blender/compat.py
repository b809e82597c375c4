"""Blender-version differences in animation data, owned here and nowhere else.

* 4.2 (and older): legacy actions, ``action.fcurves.new(path, index=, action_group=)``.
* 4.4 / 4.5: slotted actions (``action.slots``, layers, strips, channelbags); the
  channelbag's ``fcurves.new`` has no ``group_name``; ``action.fcurves`` is a legacy proxy.
* 5.0+: slotted actions only (``action.fcurves`` is gone); ``fcurves.new(..., group_name=)``.

Everything here runs in any mode (background included) and touches only the
object's animation data and the action given to it.
"""
from __future__ import annotations

import bpy

#: Slotted actions (4.4+).
HAS_SLOTS: bool = "slots" in bpy.types.Action.bl_rna.properties
#: ``ActionChannelbagFCurves.new(..., group_name=)`` (5.0+).
HAS_GROUP_NAME: bool = bool(
    HAS_SLOTS
    and hasattr(bpy.types, "ActionChannelbagFCurves")
    and "group_name" in bpy.types.ActionChannelbagFCurves.bl_rna.functions["new"].parameters
)
#: Value of ``Keyframe.interpolation`` = 'LINEAR' for ``foreach_set``.
INTERPOLATION_LINEAR: int = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
INTERPOLATION_CONSTANT: int = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["CONSTANT"].value


class Channels:
    """The F-curves of one object's slot in one action, with one API on every version.

    ``fcurves`` is the collection to iterate; ``ensure(path, index, group)`` finds or creates.
    """

    def __init__(self, obj: bpy.types.Object, action: bpy.types.Action, bag) -> None:
        self.obj = obj
        self.action = action
        self._bag = bag  # channelbag (4.4+) or the action itself (legacy)

    @property
    def fcurves(self):
        return self._bag.fcurves

    def find(self, path: str, index: int = 0):
        return self._bag.fcurves.find(path, index=index)

    def new(self, path: str, index: int, group: str):
        if not HAS_SLOTS:
            return self._bag.fcurves.new(path, index=index, action_group=group)
        if HAS_GROUP_NAME:
            return self._bag.fcurves.new(path, index=index, group_name=group)
        grp = self._bag.groups.get(group) or self._bag.groups.new(group)
        fc = self._bag.fcurves.new(path, index=index)
        fc.group = grp
        return fc

    def ensure(self, path: str, index: int, group: str):
        return self.find(path, index) or self.new(path, index, group)

    def remove(self, fc) -> None:
        self._bag.fcurves.remove(fc)


def _slot_for(action: bpy.types.Action, obj: bpy.types.Object):
    """The action's slot for ``obj`` (by identifier ``OB<name>``), created when missing."""
    ident = "OB" + obj.name
    for slot in action.slots:
        if slot.identifier == ident:
            return slot
    for slot in action.slots:  # a slot this object used before a rename
        if getattr(slot, "target_id_type", "OBJECT") == "OBJECT" and obj.animation_data and \
                obj.animation_data.action_slot == slot:
            return slot
    try:
        return action.slots.new(id_type="OBJECT", name=obj.name)
    except TypeError:  # 4.4 spelling
        return action.slots.new(for_id=obj)


def _channelbag(action: bpy.types.Action, slot, create: bool):
    if not action.layers:
        if not create:
            return None
        action.layers.new("Layer")
    layer = action.layers[0]
    if not layer.strips:
        if not create:
            return None
        layer.strips.new(type="KEYFRAME")
    strip = layer.strips[0]
    bag = strip.channelbag(slot, ensure=create)
    return bag


def assign(obj: bpy.types.Object, action: bpy.types.Action) -> Channels:
    """Assign ``action`` to ``obj`` (slot set explicitly on 4.4+) and return its channels."""
    ad = obj.animation_data_create()
    if not HAS_SLOTS:
        ad.action = action
        return Channels(obj, action, action)
    slot = _slot_for(action, obj)
    bag = _channelbag(action, slot, create=True)
    if ad.action != action:
        ad.action = action
    if ad.action_slot != slot:
        ad.action_slot = slot
    return Channels(obj, action, bag)


def channels(obj: bpy.types.Object) -> Channels | None:
    """The channels of the object's assigned action and slot, or None (never creates anything)."""
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return None
    action = ad.action
    if not HAS_SLOTS:
        return Channels(obj, action, action)
    slot = ad.action_slot
    if slot is None:
        return None
    bag = _channelbag(action, slot, create=False)
    return None if bag is None else Channels(obj, action, bag)


def fcurve_count(obj: bpy.types.Object) -> int:
    """How many F-curves the object's assigned slot has (0 without animation)."""
    ch = channels(obj)
    return 0 if ch is None else len(ch.fcurves)
