"""SparsePose: four body-worn IMUs → full-body animation on a 23-bone armature.

Only ``register()``/``unregister()`` live here. Blender modules are imported
inside them, so ``addon.core`` stays importable without ``bpy``.
"""
from __future__ import annotations


def register() -> None:
    from .blender import registration

    registration.register()


def unregister() -> None:
    from .blender import registration

    registration.unregister()
