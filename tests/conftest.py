"""Shared fixtures.

* ``shared_data``: the real files in ``../shared/data`` beside the project; tests
  that use it skip cleanly when it is absent (a user's clone does not have it).
* ``synthetic``: the built-in synthetic speaker (small, deterministic).
* ``maker``: ``fixtures/make_fixtures.py`` loaded as a module.
* ``bpy``: the Blender module with a fresh empty scene; skips where bpy is missing.
  Blender's user resources are redirected to a temporary directory *before*
  bpy is first imported, so tests never touch the developer's configuration.
* ``extension_zip`` / ``installed_extension`` (session): the extension zip built
  once, installed and enabled in that temporary user directory (module
  :data:`EXTENSION_MODULE`); shared by every test that runs the add-on as users get it.
* ``draw_panel``: ``draw_panel(panel_class) -> [(method, args, kwargs), …]``, what a
  panel's ``draw`` asks of its layout (panels cannot draw headless).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (PROJECT_ROOT / ".." / "shared" / "data").resolve()
FIXTURES = PROJECT_ROOT / "fixtures"
EXTENSION_MODULE = "bl_ext.user_default.ema_rig"

#: tests/stock runs only in the stock-Blender job (a venv with nothing but bpy; see .ci/run).
collect_ignore = [] if os.environ.get("EMA_STOCK_ZIP") else ["stock"]

_USER_RESOURCES = tempfile.mkdtemp(prefix="ema-rig-blender-user-")
os.environ.setdefault("BLENDER_USER_RESOURCES", _USER_RESOURCES)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        if os.environ.get("CI"):  # CI runs with ../shared beside the clone: a missing folder is a failure
            pytest.fail(f"CI: {SHARED_DATA} is missing, so the real-data tests cannot run")
        pytest.skip("../shared/data not available")
    return SHARED_DATA


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    return FIXTURES


@pytest.fixture(scope="session")
def maker(fixtures_dir):
    """``fixtures/make_fixtures.py`` as a module: the fixture recordings and the script that writes them."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_fixtures", fixtures_dir / "make_fixtures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory) -> Path:
    pytest.importorskip("bpy")  # blender_ext.py ships with the bpy module
    from ema_rig.rigging.cli.extension import build_extension

    return build_extension(tmp_path_factory.mktemp("ext"))[0]  # this machine's platform


@pytest.fixture(scope="session")
def installed_extension(extension_zip):
    """The extension installed from the zip and enabled; disabled again at the end of the session."""
    bpy = pytest.importorskip("bpy")
    import addon_utils

    result = bpy.ops.extensions.package_install_files(
        filepath=str(extension_zip), repo="user_default", enable_on_install=True
    )
    assert result == {"FINISHED"}
    yield sys.modules[EXTENSION_MODULE]
    addon_utils.disable(EXTENSION_MODULE, default_set=True)


class _RecordingLayout:
    """Stand-in for UILayout: every call is logged and returns the layout (rows, columns, boxes …)."""

    def __init__(self, log: list):
        object.__setattr__(self, "log", log)

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self.log.append((name, args, kwargs))
            return self

        return call

    def __setattr__(self, name, value):  # scale_y, use_property_split …: ignored
        pass


@pytest.fixture
def draw_panel(bpy):
    """``draw_panel(panel_class)``: the ``(method, args, kwargs)`` calls its ``draw`` makes on the layout."""
    from types import SimpleNamespace

    def draw(panel) -> list:
        log: list = []
        panel.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
        return log

    return draw


@pytest.fixture(scope="session")
def lsl_loopback(tmp_path_factory):
    """LSL resolving on this machine only, set before liblsl first reads its configuration; skips without pylsl."""
    cfg = tmp_path_factory.mktemp("lsl") / "lsl_api.cfg"
    cfg.write_text("[multicast]\nResolveScope = machine\n[lab]\nKnownPeers = {127.0.0.1}\n[ports]\nIPv6 = disable\n")
    os.environ.setdefault("LSLAPICFG", str(cfg))
    pytest.importorskip("pylsl")
    return Path(os.environ["LSLAPICFG"])
