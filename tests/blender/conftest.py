"""Fixtures for tests through the bpy module: the add-on registered once, an empty scene per test."""
from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

import addon  # noqa: E402


@pytest.fixture(scope="session")
def registered():
    """The add-on registered for the session (unregistered at the end: 4.2/4.5 exit pitfalls)."""
    addon.register()
    yield addon
    addon.unregister()


def clear_data() -> None:
    for coll in (bpy.data.objects, bpy.data.armatures, bpy.data.actions, bpy.data.meshes, bpy.data.materials,
                 bpy.data.cameras, bpy.data.lights):
        for item in list(coll):
            coll.remove(item)


@pytest.fixture
def scene(registered):
    """The scene, emptied, at 60 fps, frame 1."""
    if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    clear_data()
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = 60, 1.0
    sc.frame_start, sc.frame_end = 1, 250
    sc.frame_set(1)
    yield sc
    clear_data()


@pytest.fixture(scope="session")
def model_path(tmp_path_factory):
    """The shipped model, or (until one is committed) a tiny untrained one so the Blender side is testable."""
    from addon.core import network

    if network.DEFAULT_MODEL.is_file():
        yield network.DEFAULT_MODEL
        return
    import json

    import numpy as np

    from addon.core import features
    from addon.core import rotations as rot
    from scripts.training.export_onnx import export
    from scripts.training.mlp import MLP
    from scripts.training.recipe import CONFIGS

    cfg = CONFIGS["default"]["config"]
    rng = np.random.default_rng(0)
    d_in = features.window_features(np.tile(rot.identity((1, 5)), (3, 1, 1)), np.ones((3, 5), bool), cfg)[0].shape[1]
    net = MLP.init([d_in, 16, features.output_size(cfg)], rng)
    n_pred = 3 * len(cfg["predicted_segments"])
    head = (rng.standard_normal((16, n_pred)).astype(np.float32) * 0.1, np.full(n_pred, -4.0, np.float32))
    path = tmp_path_factory.mktemp("model") / "default.onnx"
    export(path, net, np.zeros(d_in, np.float32), np.ones(d_in, np.float32), head)
    meta = {"config": cfg, "fps": 60.0, "variance_scale": 1.0,
            "filter": {"r_var": np.full((23, 3), 1e-3).tolist(), "sigma_a2": np.full((23, 3), 50.0).tolist()}}
    path.with_suffix(".json").write_text(json.dumps(meta))
    saved = network.DEFAULT_MODEL
    network.DEFAULT_MODEL = path
    from addon.blender import importer

    importer._models.clear()
    yield path
    network.DEFAULT_MODEL = saved
    importer._models.clear()
