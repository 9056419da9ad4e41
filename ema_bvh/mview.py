"""MVIEW / MAVIS ``.mat`` files (Haskins; e.g. the IEEE rate-comparison corpus) → :class:`Recording`.

The layout MVIEW reads (``mview.m``): a variable holding a struct array with one
element per signal and the fields

* ``NAME``   — signal name, e.g. ``'AUDIO'``, ``'TT'``, ``'UL'``
* ``SRATE``  — sampling rate in Hz
* ``SIGNAL`` — ``nSamps × nDims`` samples (mm for movement signals)

(other fields are ignored), or a numeric ``nSamps × nDims × nChan`` array, whose
channels MVIEW names ``<variable>1 … <variable>N`` and takes to be sampled at 250 Hz.
Any variable name is accepted; ``variable=`` picks one by name or wildcard pattern
(``'F_devg*'``), otherwise the first variable in MVIEW layout is read.

* **Audio**: the element named ``AUDIO`` (or any single-column signal above 5 kHz,
  which MVIEW's labelling procedures treat as "not movement") is kept as
  ``meta["audio"] = {"name", "rate", "samples"}`` (float32, as stored); the first one
  wins, others are listed in ``meta["skipped_signals"]``.
* **Movement** signals with 2 or more columns become coils (named after NAME); their
  first three columns are positions, further columns (angles, quaternions) are left
  out and counted in ``meta["mview_extra_columns"]``.  One-column movement signals
  (derived signals such as a lip aperture) are skipped and listed.  All coils must
  share one rate; shorter signals are padded with invalid samples.  NaN = invalid.
* **Axes**: MVIEW assumes X posterior → anterior, Y lateral, Z inferior → superior
  (the comment in ``mdp_PalDist.m``), positions in mm, i.e. the Carstens convention:
  canonical (x left, y back, z up) = (Y, −X, Z).  Two-column signals are midsagittal
  (X front, Y up): canonical (0, −X, Y), ``meta["dimensions"] = 2``.  ``axes=`` (3×3,
  canonical = axes @ file) overrides for 3-D files.
* MATLAB v5/v7 files are read with ``scipy.io.loadmat``; v7.3 files (HDF5) with
  ``h5py`` when it is installed (it is optional).

Every problem raises :class:`EmaFormatError` naming the file and what was expected.
"""

from __future__ import annotations

import fnmatch
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .axes import CARSTENS_TO_CANONICAL, to_canonical
from .errors import EmaFormatError, SettingsError
from .recording import Recording

__all__ = ["AUDIO_MIN_RATE", "MVIEW_DEFAULT_RATE", "read_mview"]

#: A one-column signal sampled faster than this is audio (MVIEW's lp_findgest skips such signals).
AUDIO_MIN_RATE = 5000.0
#: The rate MVIEW assumes for an nSamps × nDims × nChan array.
MVIEW_DEFAULT_RATE = 250.0
_FIELDS = ("NAME", "SRATE", "SIGNAL")
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"

_Element = dict[str, Any]  # NAME (str), SRATE (float), SIGNAL (ndarray nSamps x nDims)


# ----------------------------------------------------------------------------- v5 / v7 (scipy)
def _text(value: Any) -> str:
    a = np.asarray(value)
    if a.dtype.kind in "US":
        return "".join(str(x) for x in a.ravel())
    if a.dtype == object and a.size == 1:
        return _text(a.ravel()[0])
    if a.size == 0:
        return ""
    raise SettingsError(f"expected text, got {a.dtype} {a.shape}")


def _number(value: Any) -> float:
    a = np.asarray(value)
    if a.dtype == object and a.size == 1:
        return _number(a.ravel()[0])
    if a.size != 1 or a.dtype.kind not in "iuf":
        raise SettingsError(f"expected one number, got {a.dtype} {a.shape}")
    return float(a.ravel()[0])


def _field_map(names: tuple[str, ...]) -> dict[str, str] | None:
    upper = {n.upper(): n for n in names}
    return {f: upper[f] for f in _FIELDS} if all(f in upper for f in _FIELDS) else None


def _describe(value: Any) -> str:
    a = np.asarray(value) if not isinstance(value, np.ndarray) else value
    kind = "struct" if a.dtype.names else ("cell" if a.dtype == object else str(a.dtype))
    return f"{kind} {'x'.join(str(d) for d in a.shape)}"


def _scipy_variables(p: Path) -> tuple[list[tuple[str, Any]], list[str]]:
    """``(name, elements | array)`` for every variable in MVIEW layout, and a description of all variables."""
    try:
        from scipy.io import loadmat
    except ImportError:
        raise EmaFormatError(p, "reading MATLAB files needs scipy, which Blender does not ship: install it "
                                "into Blender's Python (python -m pip install scipy) or convert with ema2bvh") from None
    try:
        data = loadmat(str(p), squeeze_me=False, struct_as_record=True, chars_as_strings=True)
    except NotImplementedError as exc:  # scipy's answer to v7.3
        raise EmaFormatError(p, f"cannot read this MAT-file with scipy: {exc}", offset=0) from None
    except Exception as exc:  # loadmat raises ValueError, TypeError, OSError … on broken files
        raise EmaFormatError(p, f"not a readable MATLAB 5 MAT-file: {exc}", offset=0) from None
    found, seen = [], []
    for name, value in data.items():
        if name.startswith("__"):
            continue
        seen.append(f"{name} ({_describe(value)})")
        if isinstance(value, np.ndarray) and value.dtype.names:
            fields = _field_map(value.dtype.names)
            if fields is None:
                continue
            elements = []
            for i, el in enumerate(value.ravel(order="F")):
                try:
                    elements.append({"NAME": _text(el[fields["NAME"]]), "SRATE": _number(el[fields["SRATE"]]),
                                     "SIGNAL": np.asarray(el[fields["SIGNAL"]])})
                except ValueError as exc:
                    raise EmaFormatError(p, f"variable {name!r}, element {i + 1}: {exc}") from None
            found.append((name, elements))
        elif isinstance(value, np.ndarray) and value.ndim >= 3 and value.dtype.kind in "iuf":
            found.append((name, value))
    return found, seen


# ----------------------------------------------------------------------------- v7.3 (h5py)
def _h5_text(ds: Any) -> str:
    a = np.asarray(ds[()])
    if a.dtype.kind in "US":
        return _text(a)
    return "".join(chr(int(c)) for c in a.ravel(order="F") if int(c))


def _h5_value(item: Any, field: str) -> Any:
    if field == "NAME":
        return _h5_text(item)
    if field == "SRATE":
        return _number(item[()])
    return np.asarray(item[()]).T  # MATLAB stores column-major: HDF5 holds the transpose


def _h5_variables(p: Path) -> tuple[list[tuple[str, Any]], list[str]]:
    try:
        import h5py
    except ImportError:
        raise EmaFormatError(p, "MATLAB v7.3 MAT-file (HDF5): reading it needs the optional package h5py "
                                "(pip install h5py), or save it in MATLAB with save(..., '-v7')", offset=512) from None
    found, seen = [], []
    try:
        with h5py.File(p, "r") as f:
            for name, obj in f.items():
                if name.startswith("#"):
                    continue
                cls = obj.attrs.get("MATLAB_class", b"")
                cls = cls.decode() if isinstance(cls, bytes) else str(cls)
                if isinstance(obj, h5py.Group):
                    seen.append(f"{name} ({cls or 'group'})")
                    fields = _field_map(tuple(obj.keys())) if cls == "struct" else None
                    if fields is None:
                        continue
                    columns = {}
                    for key, real in fields.items():
                        ds = obj[real]
                        if ds.dtype == h5py.ref_dtype:  # a struct array: each field holds references
                            refs = np.asarray(ds[()]).ravel(order="F")
                            columns[key] = [_h5_value(f[r], key) for r in refs]
                        else:  # a 1 x 1 struct stores its fields directly
                            columns[key] = [_h5_value(ds, key)]
                    n = len(columns["NAME"])
                    if any(len(v) != n for v in columns.values()):
                        raise EmaFormatError(p, f"variable {name!r}: its fields hold different numbers of elements")
                    found.append((name, [{k: columns[k][i] for k in _FIELDS} for i in range(n)]))
                else:
                    seen.append(f"{name} ({cls or obj.dtype} {'x'.join(str(d) for d in obj.shape[::-1])})")
                    if obj.ndim >= 3 and obj.dtype.kind in "iuf":
                        found.append((name, np.asarray(obj[()]).T))
    except EmaFormatError:
        raise
    except Exception as exc:  # h5py raises OSError, KeyError, TypeError … on broken files
        raise EmaFormatError(p, f"cannot read this MATLAB v7.3 (HDF5) file: {exc}", offset=512) from None
    return found, seen


# ----------------------------------------------------------------------------- to a Recording
def _is_v73(p: Path) -> bool:
    with open(p, "rb") as fh:
        fh.seek(512)
        return fh.read(8) == _HDF5_MAGIC


def _pick(p: Path, found: list[tuple[str, Any]], seen: list[str], variable: str | None) -> tuple[str, Any]:
    layout = ("a struct array with fields NAME, SRATE and SIGNAL (one element per signal) or an "
              "nSamps x nDims x nChan numeric array")
    if variable is not None:
        hits = [(n, v) for n, v in found if fnmatch.fnmatchcase(n, variable)]
        if not hits:
            raise EmaFormatError(p, f"no variable matching {variable!r} in MVIEW layout ({layout}); variables: "
                                    f"{', '.join(seen) or 'none'}")
        return hits[0]
    if not found:
        raise EmaFormatError(p, f"MAT-file in no MVIEW layout: expected {layout}; variables: "
                                f"{', '.join(seen) or 'none'}")
    structs = [(n, v) for n, v in found if isinstance(v, list)]
    return (structs or found)[0]


def _elements_from_array(name: str, q: np.ndarray, rate: float | None) -> list[_Element]:
    if q.ndim > 3:
        q = q.reshape(*q.shape[:2], -1, order="F")
    if rate is None:
        warnings.warn(f"{name}: an nSamps x nDims x nChan array carries no rate; MVIEW assumes "
                      f"{MVIEW_DEFAULT_RATE:g} Hz (sample_rate= to say otherwise)", stacklevel=4)
    srate = MVIEW_DEFAULT_RATE if rate is None else float(rate)
    return [{"NAME": f"{name}{k + 1}", "SRATE": srate, "SIGNAL": q[:, :, k]} for k in range(q.shape[2])]


def read_mview(path: str | os.PathLike, *, variable: str | None = None, axes: np.ndarray | None = None,
               sample_rate: float | None = None) -> Recording:
    """Read an MVIEW/MAVIS ``.mat`` file (see the module docstring); ``sample_rate`` only for bare arrays."""
    p = Path(path)
    found, seen = (_h5_variables(p) if _is_v73(p) else _scipy_variables(p))
    name, value = _pick(p, found, seen, variable)
    elements = value if isinstance(value, list) else _elements_from_array(name, value, sample_rate)

    audio: dict[str, Any] | None = None
    skipped: list[str] = []
    coils: list[tuple[str, np.ndarray, float]] = []
    extra_cols: dict[str, int] = {}
    for i, el in enumerate(elements):
        sig = np.asarray(el["SIGNAL"])
        label = el["NAME"] or f"signal{i + 1}"
        rate = float(el["SRATE"])
        if not (np.isfinite(rate) and rate > 0):
            raise EmaFormatError(p, f"variable {name!r}, element {i + 1} ({label}): SRATE must be a positive "
                                    f"number of Hz, got {el['SRATE']!r}")
        if sig.dtype.kind not in "iufb" or sig.ndim > 2:
            raise EmaFormatError(p, f"variable {name!r}, element {i + 1} ({label}): SIGNAL must be a numeric "
                                    f"nSamps x nDims matrix, got {_describe(sig)}")
        sig = sig.reshape(-1, 1) if sig.ndim < 2 else sig
        one_column = sig.shape[1] == 1 or sig.shape[0] == 1
        if label.upper() == "AUDIO" or (one_column and rate > AUDIO_MIN_RATE):
            if audio is None:
                audio = {"name": label, "rate": rate, "samples": sig.ravel().astype(np.float32)}
            else:
                skipped.append(label)
            continue
        if sig.shape[1] < 2:
            skipped.append(label)
            continue
        if sig.shape[1] > 3:
            extra_cols[label] = int(sig.shape[1] - 3)
        coils.append((label, sig[:, :3].astype(np.float64), rate))
    if not coils:
        raise EmaFormatError(p, f"variable {name!r} holds no movement signal (NAME/SRATE/SIGNAL elements with "
                                f"2 or 3 columns at a movement rate); found {[e['NAME'] for e in elements]}")
    rate = coils[0][2]
    dims = {c[1].shape[1] for c in coils}
    for label, _, r in coils:
        if abs(r - rate) > 1e-9 * rate:
            raise EmaFormatError(p, f"variable {name!r}: signal {label!r} is sampled at {r:g} Hz but "
                                    f"{coils[0][0]!r} at {rate:g} Hz; every movement signal must share one rate")
    if len(dims) > 1:
        raise EmaFormatError(p, f"variable {name!r}: movement signals mix 2 and 3 columns "
                                f"({', '.join(f'{c[0]} {c[1].shape[1]}' for c in coils)})")
    names = [c[0] for c in coils]
    if len(set(names)) != len(names):
        raise EmaFormatError(p, f"variable {name!r}: repeated signal names {sorted({n for n in names if names.count(n) > 1})}")
    n_frames = max(c[1].shape[0] for c in coils)
    raw = np.full((n_frames, len(coils), 3), np.nan)
    for k, (_, sig, _) in enumerate(coils):
        raw[: sig.shape[0], k, : sig.shape[1]] = sig
    two_d = dims == {2}
    if two_d:
        pos = np.stack([np.zeros(raw.shape[:2]), -raw[..., 0], raw[..., 1]], axis=-1)
        pos[~np.isfinite(raw[..., :2]).all(-1)] = np.nan
    else:
        matrix = CARSTENS_TO_CANONICAL if axes is None else np.asarray(axes, dtype=np.float64)
        if matrix.shape != (3, 3) or not np.isfinite(matrix).all():
            raise EmaFormatError(p, f"axes must be a finite 3x3 matrix, got shape {matrix.shape}")
        pos = to_canonical(raw, matrix)
    valid = np.isfinite(pos).all(-1)
    meta: dict[str, Any] = {"units": "mm", "dimensions": 2 if two_d else 3, "mview_variable": name,
                            "axes": "MVIEW (X front, Y left, Z up) -> canonical" if axes is None and not two_d
                            else ("MVIEW midsagittal (X front, Y up) -> canonical" if two_d else "custom matrix")}
    if audio is not None:
        meta["audio"] = audio
    if skipped:
        meta["skipped_signals"] = skipped
    if extra_cols:
        meta["mview_extra_columns"] = extra_cols
    return Recording(coils=tuple(names), times=np.arange(n_frames) / rate, positions=pos, orientations=None,
                     valid=valid, sample_rate=rate, source="mview-mat", meta=meta)
