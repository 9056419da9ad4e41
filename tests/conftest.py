"""Shared fixtures.

* ``shared_data``: the real files in ``../shared/data`` beside the project; tests
  that use it skip cleanly when it is absent (a user's clone does not have it).
* ``synthetic``: the built-in synthetic speaker (small, deterministic).
* ``bpy``: the Blender module with a fresh empty scene; skips where bpy is missing.
  Blender's user resources are redirected to a temporary directory *before*
  bpy is first imported, so tests never touch the developer's configuration.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (PROJECT_ROOT / ".." / "shared" / "data").resolve()
FIXTURES = PROJECT_ROOT / "fixtures"

_USER_RESOURCES = tempfile.mkdtemp(prefix="ema-rig-blender-user-")
os.environ.setdefault("BLENDER_USER_RESOURCES", _USER_RESOURCES)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data not available")
    return SHARED_DATA


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    return FIXTURES


@pytest.fixture(scope="session")
def synthetic():
    """(Recording, GroundTruth) of the built-in speaker: 3 s, 200 Hz, seed 0. Read-only."""
    from ema_rig.ema_bvh.synth import synthetic_speaker

    return synthetic_speaker()


@pytest.fixture
def bpy():
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy
