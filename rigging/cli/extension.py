"""Build the Blender extension zips, one per platform, from the installed (or checked-out) ``ema_rig`` package.

The package directory is the extension root (``__init__.py`` with
``register``/``unregister`` and ``blender_manifest.toml`` beside ``ema_bvh/``,
``rigging/``, ``addon/``).  A stock Blender's Python has numpy and nothing
else the add-on needs, so the build bundles, as Blender extensions do, the
wheels of :data:`BUNDLED_WHEELS` (scipy for filtering, gap filling,
resampling and registration; matplotlib and its dependencies for the
evaluation plot; trimesh for mesh files; tqdm for batch progress; pylsl, with
its liblsl, for live mode), pinned to
exact versions so that a build is reproducible.  Wheels are fetched once per
platform with ``pip download --only-binary=:all: --platform … --python-version
3.11`` into a wheel cache and taken from there afterwards, so a second build
runs offline.  The staged manifest lists every wheel and the platforms, and
Blender's own ``blender_ext.py build --split-platforms`` writes one zip per
platform holding only that platform's wheels; each zip is then checked with
``blender_ext.py validate``.  No Blender binary is needed, only the ``bpy``
module's files.
"""

from __future__ import annotations

import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path

from ...ema_bvh.errors import EmaError

__all__ = ["BUNDLED_WHEELS", "PLATFORMS", "ExtensionBuildError", "blender_ext_script", "build_extension",
           "default_wheel_dir", "fetch_wheels", "host_platform"]

#: (distribution, version) shipped as wheels inside the extension: what the add-on imports at run time
#: and Blender does not ship (numpy it does: 1.26 in 4.2–5.0; these versions work with it).
BUNDLED_WHEELS: tuple[tuple[str, str], ...] = (
    ("scipy", "1.17.1"),
    ("matplotlib", "3.11.2"),
    ("contourpy", "1.3.3"),
    ("cycler", "0.12.1"),
    ("fonttools", "4.69.1"),
    ("kiwisolver", "1.5.1"),
    ("packaging", "26.4"),
    ("pillow", "13.0.0"),
    ("pyparsing", "3.3.4"),
    ("python-dateutil", "4.0.0"),
    ("tzdata", "2026.6"),
    ("trimesh", "5.2.5"),
    ("tqdm", "4.70.2"),
    ("pylsl", "1.18.6"),
)

#: Distributions whose ``py3-none-any`` wheel lacks the native library (pylsl's liblsl): only a
#: platform wheel will do.
NEEDS_PLATFORM_WHEEL = frozenset({"pylsl"})

#: Blender platform -> the wheel platform tags pip may choose for it (Blender 4.2+: Python 3.11).
PLATFORMS: dict[str, tuple[str, ...]] = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
                  "manylinux2014_x86_64", "manylinux_2_35_x86_64"),  # 2_35: pylsl's only Linux wheel
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_11_0_arm64", "macosx_12_0_arm64", "macosx_10_9_universal2"),
    "macos-x64": ("macosx_10_9_x86_64", "macosx_10_13_x86_64", "macosx_10_14_x86_64", "macosx_10_9_universal2",
                  "macosx_11_0_universal2"),
}

#: Never copied into the staging directory (version control, environments, caches, build output).
_SKIP_ANYWHERE = ("__pycache__", "*.pyc", ".git", ".pytest_cache", ".ruff_cache", ".hypothesis", "*.egg-info")
_SKIP_TOP = (".venv", "venv", "dist", "build", "out", "demo", "wheels", "*.zip")

_BLENDER_EXT = Path("scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
_PYTHON_TAGS = ("cp311", "py3", "py311", "py2.py3")


class ExtensionBuildError(EmaError, RuntimeError):
    """The extension could not be built or did not validate; the message says why."""


def package_dir() -> Path:
    """The ``ema_rig`` package directory (repository root when installed editable)."""
    return Path(__file__).resolve().parents[2]


def host_platform() -> str:
    """This machine's Blender platform name (``linux-x64``, ``macos-arm64``, ``windows-x64`` …)."""
    system = {"darwin": "macos"}.get(platform.system().lower(), platform.system().lower())
    machine = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(platform.machine().lower(),
                                                                          platform.machine().lower())
    return f"{system}-{machine}"


def default_wheel_dir() -> Path:
    """Where fetched wheels are kept between builds: ``$EMA_RIG_WHEEL_DIR``, else the user cache."""
    if os.environ.get("EMA_RIG_WHEEL_DIR"):
        return Path(os.environ["EMA_RIG_WHEEL_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "ema-rig" / "wheels"


def blender_ext_script() -> Path:
    """Path of ``blender_ext.py`` shipped with the ``bpy`` module (or the running Blender)."""
    roots: list[Path] = []
    bpy_mod = sys.modules.get("bpy")
    if bpy_mod is not None and hasattr(bpy_mod, "utils"):
        roots.append(Path(bpy_mod.utils.system_resource("SCRIPTS")).parent)
    import importlib.util

    spec = importlib.util.find_spec("bpy") if bpy_mod is None else None
    if spec is not None:
        for loc in [spec.origin, *(spec.submodule_search_locations or [])]:
            if loc:
                roots.extend(Path(loc).resolve().parents[:4])
    for root in roots:
        for version_dir in [root, *sorted(root.glob("[0-9]*.[0-9]*"), reverse=True)]:
            candidate = version_dir / _BLENDER_EXT
            if candidate.is_file():
                return candidate
    raise ExtensionBuildError(
        "cannot find Blender's blender_ext.py: install the bpy module (pip install bpy==5.0.1) "
        "or pass blender_ext=<path to scripts/addons_core/bl_pkg/cli/blender_ext.py>"
    )


# --------------------------------------------------------------------- wheels
def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def wheel_platforms(tag: str) -> set[str]:
    """The Blender platforms a wheel platform tag serves (``manylinux_2_28_x86_64`` -> {"linux-x64"})."""
    if tag == "any":
        return set(PLATFORMS)
    m = re.fullmatch(r"(manylinux\w*?|macosx_\d+_\d+|win)_(x86_64|amd64|arm64|aarch64|universal2)", tag)
    if m is None:
        return set()
    system = {"win": "windows"}.get(m[1], "macos" if m[1].startswith("macosx") else "linux")
    machines = ["x64", "arm64"] if m[2] == "universal2" else [{"x86_64": "x64", "amd64": "x64"}.get(m[2], "arm64")]
    return {f"{system}-{machine}" for machine in machines} & set(PLATFORMS)


def _wheel_fits(filename: str, name: str, version: str, platform_name: str) -> bool:
    """Whether a wheel file is ``name==version`` for CPython 3.11 on the Blender platform ``platform_name``."""
    parts = filename[:-4].split("-") if filename.endswith(".whl") else []
    if len(parts) < 5 or _norm(parts[0]) != _norm(name) or parts[1] != version:
        return False
    pythons, abis, plats = (set(t.split(".")) for t in parts[-3:])
    if _norm(name) in NEEDS_PLATFORM_WHEEL and plats == {"any"}:
        return False
    py_ok = bool(pythons & set(_PYTHON_TAGS)) or (
        "abi3" in abis and any(re.fullmatch(r"cp3(\d+)", p) and int(p[3:]) <= 11 for p in pythons))
    return py_ok and any(platform_name in wheel_platforms(t) for t in plats)


def _cached(wheel_dir: Path, name: str, version: str, platform_name: str) -> Path | None:
    hits = sorted(p for p in wheel_dir.glob("*.whl") if _wheel_fits(p.name, name, version, platform_name))
    return hits[-1] if hits else None


def fetch_wheels(platform_name: str, wheel_dir: str | os.PathLike | None = None,
                 wheels: Iterable[tuple[str, str]] = BUNDLED_WHEELS) -> list[Path]:
    """The wheel of every pinned distribution for ``platform_name``: from ``wheel_dir``, else pip download.

    ExtensionBuildError when pip cannot get one (offline with an empty cache,
    or no wheel of that version for the platform).
    """
    if platform_name not in PLATFORMS:
        raise ExtensionBuildError(f"unknown platform {platform_name!r}: choose from {', '.join(PLATFORMS)}")
    tags = PLATFORMS[platform_name]
    folder = Path(wheel_dir) if wheel_dir is not None else default_wheel_dir()
    folder.mkdir(parents=True, exist_ok=True)
    wheels = list(wheels)
    missing = [(n, v) for n, v in wheels if _cached(folder, n, v, platform_name) is None]
    if missing:
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:", "--quiet",
               "--python-version", "3.11", "--implementation", "cp", "--abi", "cp311", "--abi", "abi3",
               "--abi", "none", "-d", str(folder)]
        for tag in tags:
            cmd += ["--platform", tag]
        cmd += [f"{n}=={v}" for n, v in missing]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise ExtensionBuildError(f"pip download for {platform_name} failed: {result.stderr.strip()[-600:]}")
    found = []
    for n, v in wheels:
        hit = _cached(folder, n, v, platform_name)
        if hit is None:
            raise ExtensionBuildError(f"no {n}=={v} wheel for {platform_name} (CPython 3.11) in {folder}")
        found.append(hit)
    return found


# --------------------------------------------------------------------- staging
def _ignore(top: Path, extra: Iterable[Path]):
    import fnmatch

    extra = {p.resolve() for p in extra}

    def ignore(directory: str, names: list[str]) -> list[str]:
        d = Path(directory).resolve()
        patterns = _SKIP_ANYWHERE + (_SKIP_TOP if d == top else ())
        return [n for n in names if any(fnmatch.fnmatch(n, p) for p in patterns) or (d / n) in extra]

    return ignore


def _staged_manifest(text: str, wheels: Sequence[str], platforms: Sequence[str], path: Path) -> str:
    """The manifest text with top-level ``wheels = [...]`` and ``platforms = [...]`` lines (before the first table)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ExtensionBuildError(f"{path}: not valid TOML: {exc}") from None
    for key in ("wheels", "platforms"):
        if key in data:
            raise ExtensionBuildError(f"{path}: lists {key} itself; the build adds them")
    added = "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]\n"
    if wheels:
        added += "wheels = [\n" + "".join(f'    "./wheels/{w}",\n' for w in wheels) + "]\n"
    lines = text.splitlines(keepends=True)
    at = next((i for i, s in enumerate(lines) if s.lstrip().startswith("[")), len(lines))
    return "".join([*lines[:at], added, "\n", *lines[at:]])


def _run(cmd: list[str], what: str) -> str:
    result = subprocess.run(cmd, capture_output=True, text=True)
    output = (result.stdout + result.stderr).strip()
    if result.returncode != 0:
        raise ExtensionBuildError(f"{what} failed (exit {result.returncode}): {output}")
    return output


def zip_name(extension_id: str, version: str, platform_name: str) -> str:
    """The file name Blender's split build gives a platform's zip: ``ema_rig-0.1.0-linux_x64.zip``."""
    return f"{extension_id}-{version}-{platform_name.replace('-', '_')}.zip"


def build_extension(
    output_dir: str | os.PathLike,
    *,
    source_dir: str | os.PathLike | None = None,
    platforms: Sequence[str] | None = None,
    wheels: Iterable[tuple[str, str]] = BUNDLED_WHEELS,
    wheel_dir: str | os.PathLike | None = None,
    blender_ext: str | os.PathLike | None = None,
) -> list[Path]:
    """Build and validate one zip per platform in ``output_dir``; return their paths (in ``platforms`` order).

    ``platforms`` defaults to this machine's (:func:`host_platform`); ``list(PLATFORMS)``
    builds all four.  ``wheels``: the (name, version) pins to bundle (``()`` for
    none); ``wheel_dir``: the wheel cache (:func:`default_wheel_dir`).
    ``source_dir`` defaults to the installed ``ema_rig`` package, whose
    ``blender_manifest.toml`` is package data.  ExtensionBuildError on failure,
    and then no zip of this build is left behind.
    """
    source = Path(source_dir).resolve() if source_dir is not None else package_dir()
    manifest = source / "blender_manifest.toml"
    if not manifest.is_file():
        raise ExtensionBuildError(
            f"{manifest} not found: the manifest must be installed with the package "
            "(pyproject.toml [tool.setuptools.package-data] ema_rig = ['blender_manifest.toml'])"
        )
    platforms = list(platforms) if platforms is not None else [host_platform()]
    if not platforms:
        raise ExtensionBuildError("no platform to build for")
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown:
        raise ExtensionBuildError(f"unknown platform {unknown[0]!r}: choose from {', '.join(PLATFORMS)}")
    script = Path(blender_ext) if blender_ext is not None else blender_ext_script()
    out = Path(output_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    meta = tomllib.loads(manifest.read_text(encoding="utf-8"))
    targets = [out / zip_name(meta.get("id", "ema_rig"), meta.get("version", "0"), p) for p in platforms]
    wheels = list(wheels)
    wheel_files = sorted({w for p in platforms for w in fetch_wheels(p, wheel_dir, wheels)}) if wheels else []

    with tempfile.TemporaryDirectory(prefix="ema-rig-ext-") as tmp:
        stage = Path(tmp) / "ema_rig"
        shutil.copytree(source, stage, ignore=_ignore(source, [out]))
        (stage / "wheels").mkdir(exist_ok=True)
        for w in wheel_files:
            shutil.copy2(w, stage / "wheels" / w.name)
        text = _staged_manifest(manifest.read_text(encoding="utf-8"), [w.name for w in wheel_files],
                                platforms, manifest)
        (stage / "blender_manifest.toml").write_text(text, encoding="utf-8")
        for target in targets:
            target.unlink(missing_ok=True)
        try:
            _run([sys.executable, str(script), "build", "--source-dir", str(stage), "--output-dir", str(out),
                  "--split-platforms"], "blender_ext.py build")
            for target in targets:
                if not target.is_file():
                    raise ExtensionBuildError(f"blender_ext.py build reported success but wrote no {target}")
                _run([sys.executable, str(script), "validate", str(target)], "blender_ext.py validate")
        except ExtensionBuildError:
            for target in targets:
                target.unlink(missing_ok=True)
            raise
    return targets
