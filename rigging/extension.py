"""Build the Blender extension zip from the installed (or checked-out) ``ema_rig`` package.

The package directory is the extension root (``__init__.py`` with
``register``/``unregister`` and ``blender_manifest.toml`` beside ``ema_bvh/``,
``rigging/``, ``addon/``).  The build stages a copy, bundles the pure-Python
wheels the add-on needs at run time (numpy ships with Blender; scipy is only
imported lazily), adds them to the staged manifest, and runs Blender's own
``blender_ext.py build`` and ``validate`` with the current Python: no Blender
binary is needed, only the ``bpy`` module's files.
"""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from collections.abc import Iterable
from pathlib import Path

__all__ = ["BUNDLED_WHEELS", "ExtensionBuildError", "blender_ext_script", "build_extension", "bundle_wheel"]

#: Distributions shipped as wheels inside the extension (needed at run time, not part of Blender).
BUNDLED_WHEELS: tuple[str, ...] = ("trimesh",)

#: Never copied into the staging directory (version control, environments, caches, build output).
_SKIP_ANYWHERE = ("__pycache__", "*.pyc", ".git", ".pytest_cache", ".ruff_cache", ".hypothesis", "*.egg-info")
_SKIP_TOP = (".venv", "venv", "dist", "build", "out", "demo", "wheels", "*.zip")

_BLENDER_EXT = Path("scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")


class ExtensionBuildError(RuntimeError):
    """The extension could not be built or did not validate; the message says why."""


def package_dir() -> Path:
    """The ``ema_rig`` package directory (repository root when installed editable)."""
    return Path(__file__).resolve().parents[1]


def blender_ext_script() -> Path:
    """Path of ``blender_ext.py`` shipped with the ``bpy`` module (or the running Blender)."""
    roots: list[Path] = []
    bpy_mod = sys.modules.get("bpy")
    if bpy_mod is not None and hasattr(bpy_mod, "utils"):
        roots.append(Path(bpy_mod.utils.system_resource("SCRIPTS")).parent)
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
def _record_hash(data: bytes) -> str:
    digest = hashlib.sha256(data).digest()
    return "sha256=" + base64.urlsafe_b64encode(digest).rstrip(b"=").decode("ascii")


def _pure_wheel_tag(dist: importlib.metadata.Distribution) -> str | None:
    """``py3-none-any`` style tag of an installed pure-Python distribution, else None."""
    text = dist.read_text("WHEEL") or ""
    fields = [line.split(":", 1) for line in text.splitlines() if ":" in line]
    pure = any(k.strip() == "Root-Is-Purelib" and v.strip().lower() == "true" for k, v in fields)
    tags = [v.strip() for k, v in fields if k.strip() == "Tag"]
    if not pure or not tags or not all(t.endswith("-none-any") for t in tags):
        return None
    pythons = sorted({t.split("-")[0] for t in tags})
    return ".".join(pythons) + "-none-any"


def _repack_installed(dist: importlib.metadata.Distribution, dest: Path) -> Path | None:
    """Rebuild the wheel of an installed pure-Python distribution from its RECORD (offline).

    Returns None when the installed files no longer match their RECORD hashes or
    the distribution is not pure, so the caller can download the wheel instead.
    """
    tag = _pure_wheel_tag(dist)
    files = list(dist.files or [])
    info_dirs = {f.parts[0] for f in files if f.parts and f.parts[0].endswith(".dist-info")}
    if tag is None or len(info_dirs) != 1:
        return None
    info = info_dirs.pop()
    skip = {f"{info}/{n}" for n in ("RECORD", "INSTALLER", "REQUESTED", "direct_url.json")}
    name = re.sub(r"[-_.]+", "_", dist.metadata["Name"]).lower()
    target = dest / f"{name}-{dist.version}-{tag}.whl"
    dest.mkdir(parents=True, exist_ok=True)
    records = []
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(files, key=lambda p: p.as_posix()):
            path = f.as_posix()
            if f.parts[0] == ".." or "__pycache__" in f.parts or f.suffix == ".pyc" or path in skip:
                continue
            data = Path(f.locate()).read_bytes()
            digest = _record_hash(data)
            if f.hash is not None and f.hash.mode == "sha256" and digest != f"sha256={f.hash.value}":
                zf.close()
                target.unlink()
                return None
            zf.writestr(path, data)
            records.append(f"{path},{digest},{len(data)}")
        records.append(f"{info}/RECORD,,")
        zf.writestr(f"{info}/RECORD", "\n".join(records) + "\n")
    return target


def _download(name: str, version: str, dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    before = set(dest.glob("*.whl"))
    cmd = [sys.executable, "-m", "pip", "download", f"{name}=={version}", "--no-deps",
           "--only-binary=:all:", "--quiet", "-d", str(dest)]
    result = subprocess.run(cmd, capture_output=True, text=True)
    new = sorted(set(dest.glob("*.whl")) - before)
    if result.returncode != 0 or len(new) != 1:
        raise ExtensionBuildError(f"pip download {name}=={version} failed: {result.stderr.strip()[-400:]}")
    return new[0]


def bundle_wheel(name: str, dest: str | os.PathLike) -> Path:
    """A wheel of the installed version of ``name`` in ``dest``: repacked offline, else downloaded."""
    try:
        dist = importlib.metadata.distribution(name)
    except importlib.metadata.PackageNotFoundError:
        raise ExtensionBuildError(f"{name} is not installed; it must be bundled with the extension") from None
    return _repack_installed(dist, Path(dest)) or _download(name, dist.version, Path(dest))


# --------------------------------------------------------------------- staging
def _ignore(top: Path, extra: Iterable[Path]):
    import fnmatch

    extra = {p.resolve() for p in extra}

    def ignore(directory: str, names: list[str]) -> list[str]:
        d = Path(directory).resolve()
        patterns = _SKIP_ANYWHERE + (_SKIP_TOP if d == top else ())
        return [n for n in names if any(fnmatch.fnmatch(n, p) for p in patterns) or (d / n) in extra]

    return ignore


def _staged_manifest(text: str, wheels: list[str], path: Path) -> str:
    """The manifest text with a top-level ``wheels = [...]`` line (before the first table)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ExtensionBuildError(f"{path}: not valid TOML: {exc}") from None
    if "wheels" in data:
        raise ExtensionBuildError(f"{path}: lists wheels itself; the build adds {BUNDLED_WHEELS}")
    if not wheels:
        return text
    line = "wheels = [" + ", ".join(f'"./wheels/{w}"' for w in wheels) + "]\n"
    lines = text.splitlines(keepends=True)
    at = next((i for i, s in enumerate(lines) if s.lstrip().startswith("[")), len(lines))
    return "".join([*lines[:at], line, "\n", *lines[at:]])


def _run(cmd: list[str], what: str) -> str:
    result = subprocess.run(cmd, capture_output=True, text=True)
    output = (result.stdout + result.stderr).strip()
    if result.returncode != 0:
        raise ExtensionBuildError(f"{what} failed (exit {result.returncode}): {output}")
    return output


def build_extension(
    output_dir: str | os.PathLike,
    *,
    source_dir: str | os.PathLike | None = None,
    wheels: Iterable[str] = BUNDLED_WHEELS,
    blender_ext: str | os.PathLike | None = None,
) -> Path:
    """Build and validate ``<output_dir>/ema_rig-<version>.zip``; return its path.

    ``source_dir`` defaults to the installed ``ema_rig`` package, whose
    ``blender_manifest.toml`` is package data.  ExtensionBuildError on failure.
    """
    source = Path(source_dir).resolve() if source_dir is not None else package_dir()
    manifest = source / "blender_manifest.toml"
    if not manifest.is_file():
        raise ExtensionBuildError(
            f"{manifest} not found: the manifest must be installed with the package "
            "(pyproject.toml [tool.setuptools.package-data] ema_rig = ['blender_manifest.toml'])"
        )
    script = Path(blender_ext) if blender_ext is not None else blender_ext_script()
    out = Path(output_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    meta = tomllib.loads(manifest.read_text(encoding="utf-8"))
    target = out / f"{meta.get('id', 'ema_rig')}-{meta.get('version', '0')}.zip"

    with tempfile.TemporaryDirectory(prefix="ema-rig-ext-") as tmp:
        stage = Path(tmp) / "ema_rig"
        shutil.copytree(source, stage, ignore=_ignore(source, [out]))
        wheel_files = [bundle_wheel(name, stage / "wheels").name for name in wheels]
        text = _staged_manifest(manifest.read_text(encoding="utf-8"), wheel_files, manifest)
        (stage / "blender_manifest.toml").write_text(text, encoding="utf-8")
        if target.exists():
            target.unlink()
        _run([sys.executable, str(script), "build", "--source-dir", str(stage),
              "--output-filepath", str(target)], "blender_ext.py build")
    if not target.is_file():
        raise ExtensionBuildError(f"blender_ext.py build reported success but wrote no {target}")
    try:
        _run([sys.executable, str(script), "validate", str(target)], "blender_ext.py validate")
    except ExtensionBuildError:
        target.unlink()
        raise
    return target
