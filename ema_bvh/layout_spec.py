"""What a channel layout says: which EST channels hold each coil's position, axis and extras, in which unit and axes."""

from __future__ import annotations

import dataclasses
import os
import re
import tomllib
from collections.abc import Mapping
from typing import Any

import numpy as np

from .errors import EmaFormatError, SettingsError

__all__ = ["AXIS_SPEC", "CoilSpec", "Layout", "UNITS_MM", "matrix_to_axes", "unit_scale"]


UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "0.01mm": 0.01, "10um": 0.01, "10µm": 0.01}
AXIS_SPEC = re.compile(r"([+-]?)([xyz])")


def unit_scale(units: str) -> float:
    """Millimetres per unit for ``mm``, ``cm``, ``m``, ``0.01mm`` (= ``10um``)."""
    key = str(units).strip().lower().replace(" ", "")
    if key not in UNITS_MM:
        raise SettingsError(f"unknown unit {units!r}; expected one of {sorted(UNITS_MM)}")
    return UNITS_MM[key]


def matrix_to_axes(m: np.ndarray) -> tuple[str, str, str]:
    """Signed-permutation matrix (canonical = M @ file) → axes spec such as ('y', '-x', 'z')."""
    out = []
    for row in np.asarray(m):
        j = int(np.argmax(np.abs(row)))
        out.append(("-" if row[j] < 0 else "") + "xyz"[j])
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class CoilSpec:
    """Channel names of one coil: position in file axes (2 or 3), axis vector or phi/theta, extras."""

    position: tuple[str, ...]
    orientation: tuple[str, str, str] | None = None
    angles: tuple[str, str] | None = None  # Carstens phi, theta in degrees
    extra: tuple[tuple[str, str], ...] = ()  # (meta["extra"] name, channel)


@dataclasses.dataclass
class Layout:
    """How a track's channels become coils.

    ``axes[i]`` names the (signed) file axis that gives canonical axis i, e.g.
    ``("x", "-y", "z")``.  ``units`` (if set) wins over the file header;
    ``default_units`` applies when neither the caller nor the header says.
    """

    name: str
    coils: dict[str, CoilSpec]
    units: str | None = None
    default_units: str = "mm"
    axes: tuple[str, str, str] = ("x", "y", "z")
    dimensions: int = 3
    sample_rate: float | None = None  # nominal rate, used when the times cannot tell
    source: str | None = None  # the mapping file, for error messages

    def permutation(self) -> tuple[np.ndarray, np.ndarray]:
        """(file axis index, sign) for each canonical axis."""
        idx, sign = [], []
        for a in self.axes:
            m = AXIS_SPEC.fullmatch(str(a).strip().lower())
            if m is None:
                raise EmaFormatError(self.source, f"axes entry {a!r} is not one of x, y, z, -x, -y, -z")
            idx.append("xyz".index(m.group(2)))
            sign.append(-1.0 if m.group(1) == "-" else 1.0)
        if sorted(idx) != [0, 1, 2]:
            raise EmaFormatError(self.source, f"axes {list(self.axes)} must use each of x, y, z once")
        return np.array(idx), np.array(sign)

    @classmethod
    def from_toml(cls, path: str | os.PathLike) -> Layout:
        """Read a mapping file::

            units = "mm"              # mm, cm, m, 0.01mm (optional; default: header, else mm)
            axes = ["x", "-y", "z"]   # file axis giving canonical x, y, z (optional)
            sample_rate = 250         # Hz, only used for files of fewer than 2 frames (optional)
            [coils.T1]
            position = ["TT_x", "TT_y", "TT_z"]       # 2 names = midsagittal (file z = 0)
            orientation = ["TT_ox", "TT_oy", "TT_oz"] # or: angles = ["TT_phi", "TT_theta"]
            extra = { rms = "TT_rms" }
        """
        spath = os.fspath(path)
        try:
            with open(spath, "rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise EmaFormatError(spath, "layout mapping file not found") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            m = re.search(r"line (\d+)", str(exc))
            raise EmaFormatError(spath, f"not valid TOML: {exc}", line=int(m.group(1)) if m else None) from None
        return cls.from_dict(data, source=spath)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str | None = None) -> Layout:
        """Build a Layout from the parsed TOML schema of :meth:`from_toml`; errors name ``source``."""
        def fail(msg: str) -> EmaFormatError:
            return EmaFormatError(source, msg)

        unknown = set(data) - {"name", "units", "axes", "sample_rate", "coils"}
        if unknown:
            raise fail(f"unknown top-level keys {sorted(unknown)}")
        units = data.get("units")
        if units is not None:
            try:
                unit_scale(units)
            except ValueError as exc:
                raise fail(str(exc)) from None
        axes = data.get("axes", ["x", "y", "z"])
        if not (isinstance(axes, list) and len(axes) == 3 and all(isinstance(a, str) for a in axes)):
            raise fail("axes must be a list of three strings such as [\"x\", \"-y\", \"z\"]")
        rate = data.get("sample_rate")
        if rate is not None and not (isinstance(rate, int | float) and rate > 0):
            raise fail(f"sample_rate must be a positive number, got {rate!r}")
        coils_in = data.get("coils")
        if not isinstance(coils_in, dict) or not coils_in:
            raise fail("no [coils.<name>] tables")

        def names(value: Any, n: tuple[int, ...], what: str) -> tuple[str, ...]:
            if not (isinstance(value, list) and len(value) in n and all(isinstance(v, str) for v in value)):
                raise fail(f"{what} must be a list of {' or '.join(map(str, n))} channel names")
            return tuple(v.strip() for v in value)

        coils: dict[str, CoilSpec] = {}
        for coil, spec in coils_in.items():
            bad = set(spec) - {"position", "orientation", "angles", "extra"} if isinstance(spec, dict) else None
            if bad or bad is None or "position" not in spec or {"orientation", "angles"} <= set(spec):
                raise fail(f"coils.{coil} must be a table with position and at most one of orientation or "
                           f"angles (plus extra); unknown keys: {sorted(bad or [])}")
            extra = spec.get("extra", {})
            if not (isinstance(extra, dict) and all(isinstance(v, str) for v in extra.values())):
                raise fail(f"coils.{coil}.extra must map names to channel names")
            opt = {k: names(spec[k], (n,), f"coils.{coil}.{k}") for k, n in (("orientation", 3), ("angles", 2))
                   if k in spec}
            coils[str(coil)] = CoilSpec(position=names(spec["position"], (2, 3), f"coils.{coil}.position"),
                                        extra=tuple((str(k), v.strip()) for k, v in extra.items()), **opt)
        dims = 2 if all(len(c.position) == 2 for c in coils.values()) else 3
        layout = cls(name=str(data.get("name", source or "mapping")), coils=coils, units=units,
                     axes=tuple(axes), dimensions=dims, sample_rate=rate, source=source)
        layout.permutation()  # validate now
        return layout
