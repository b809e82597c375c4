"""Fixtures for the batch tests: a model, take files written by the tests, the CLI as a subprocess."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
CONVERT = ROOT / "scripts" / "convert.py"
REAL_TAKE = "cmu_iclone/002/002_02.bvh"  # 148 frames of walking on the CC_Base skeleton


def run_cli(*args, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python scripts/convert.py ARGS`` with this interpreter (the venv's, with the bpy module)."""
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, str(CONVERT), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=e, cwd=str(ROOT))


@pytest.fixture(scope="session")
def model_path(tmp_path_factory) -> Path:
    """A copy of the shipped model when there is one (a retrain mid-session must not change the numbers
    between the CLI runs and the in-process estimate), else a tiny random network of the default configuration."""
    import shutil

    from addon.core.network import DEFAULT_MODEL

    if DEFAULT_MODEL.is_file() and DEFAULT_MODEL.with_suffix(".json").is_file():
        d = tmp_path_factory.mktemp("model")
        shutil.copy(DEFAULT_MODEL.with_suffix(".json"), d / "default.json")
        shutil.copy(DEFAULT_MODEL, d / "default.onnx")
        return d / "default.onnx"
    pytest.importorskip("onnx")
    from addon.core import features
    from addon.core import rotations as rot
    from scripts.training.export_onnx import export
    from scripts.training.mlp import MLP
    from scripts.training.recipe import CONFIGS

    cfg = CONFIGS["default"]["config"]
    rng = np.random.default_rng(0)
    d_in = features.window_features(np.tile(rot.identity((1, 5)), (3, 1, 1)), np.ones((3, 5), bool), cfg)[0].shape[1]
    net = MLP.init([d_in, 16, features.output_size(cfg)], rng)
    n_var = 3 * len(cfg["predicted_segments"])
    head = (rng.standard_normal((16, n_var)).astype(np.float32) * 0.1, np.full(n_var, -4.0, np.float32))
    path = tmp_path_factory.mktemp("model") / "tiny.onnx"
    export(path, net, np.zeros(d_in, np.float32), np.ones(d_in, np.float32), head)
    meta = {"config": cfg, "fps": 60.0, "variance_scale": 1.0,
            "filter": {"r_var": np.full((23, 3), 1e-3).tolist(), "sigma_a2": np.full((23, 3), 50.0).tolist()}}
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


@pytest.fixture(scope="session")
def synthetic_walk():
    from addon.core import synthetic

    return synthetic.walking_take(1.5, name="walk")


@pytest.fixture(scope="session")
def takes_dir(tmp_path_factory, synthetic_walk, shared_data) -> Path:
    """A folder of takes: a four-sensor CSV with its BVH reference beside it (``walk_reference.bvh``),
    a synthetic full-body BVH in a subfolder, one real take, and one corrupted (truncated) BVH.
    The synthetic BVHs use the Xsens MVN BVH joint names, a convention the reader knows."""
    from addon.core.readers import write_sensor_csv
    from addon.core.writers import write_take_bvh
    from addon.core.writers.bvh import XSENS_BVH_NAMES

    d = tmp_path_factory.mktemp("takes")
    write_sensor_csv(d / "walk.csv", synthetic_walk, seed=1)
    write_take_bvh(d / "walk_reference.bvh", synthetic_walk, names=XSENS_BVH_NAMES)
    (d / "sub").mkdir()
    write_take_bvh(d / "sub" / "stroll.bvh", synthetic_walk.slice(0, 45), names=XSENS_BVH_NAMES)
    real = shared_data / REAL_TAKE
    (d / "real.bvh").write_bytes(real.read_bytes())
    lines = real.read_text().splitlines()
    (d / "broken.bvh").write_text("\n".join(lines[: len(lines) - 60]) + "\n")
    return d
