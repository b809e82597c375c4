"""Shared fixtures: where the real data is, and a clean exit under the bpy module."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def data_dir() -> Path | None:
    """``$SPARSEPOSE_DATA`` or ``../shared/data`` beside the repository, if it exists."""
    env = os.environ.get("SPARSEPOSE_DATA")
    cand = Path(env) if env else ROOT.parent / "shared" / "data"
    return cand if cand.is_dir() else None


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real mocap folder; tests that need it skip with the reason when it is absent."""
    d = data_dir()
    if d is None:
        pytest.skip("real data not found: set SPARSEPOSE_DATA or place the shared data at ../shared/data")
    return d


# bpy 4.2 segfaults and 4.5 hangs at interpreter exit when classes stay registered
# (docs: blender-facts §1). Leave with pytest's own exit status once the summary is printed.
_rc = {"code": 0}


def pytest_sessionfinish(session, exitstatus):
    _rc["code"] = int(exitstatus)


def pytest_unconfigure(config):
    if "bpy" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_rc["code"])
