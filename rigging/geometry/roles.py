"""Which coil plays which articulatory role in the rig.

A role map is ``{role: coil name}`` over :data:`ROLES`; head reference coils
(fixed to the skull, used for head correction and kept as markers) are listed
separately.  Role maps come from a preset (:data:`ROLE_PRESETS`), from the coil
names (:func:`default_roles`), from a ``"role=coil,…"`` string
(:func:`parse_roles`) or from a TOML file (:func:`load_roles_toml`).
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ...ema_bvh.errors import EmaFormatError, SettingsError
from ...ema_bvh.recording import Recording

__all__ = [
    "coil_medians",
    "ALL_TONGUE_ROLES",
    "MIN_TONGUE_COILS",
    "REFERENCE_PRESETS",
    "ROLES",
    "ROLE_PRESETS",
    "TONGUE_ROLES",
    "check_roles",
    "coil_key",
    "coil_median",
    "default_references",
    "default_roles",
    "load_references_toml",
    "load_roles_toml",
    "parse_roles",
    "tongue_roles",
]

#: The three tongue roles most layouts have (tip, blade, dorsum).
TONGUE_ROLES = ("tongue_tip", "tongue_blade", "tongue_dorsum")
#: Every tongue coil role, tip → back.  A rig needs two or more of them; with more than three the
#: coils behind the dorsum are ``tongue_4`` … (``T4=…`` in a role map), e.g. X-ray microbeam pellets.
ALL_TONGUE_ROLES = (*TONGUE_ROLES, "tongue_4", "tongue_5", "tongue_6")
#: A rig needs at least this many tongue coils.
MIN_TONGUE_COILS = 2
ROLES = (*ALL_TONGUE_ROLES, "jaw", "upper_lip", "lower_lip", "upper_incisor")

_MNGU0 = {"tongue_tip": "T1", "tongue_blade": "T2", "tongue_dorsum": "T3", "jaw": "jaw",
          "upper_lip": "upperlip", "lower_lip": "lowerlip", "upper_incisor": "ref"}
ROLE_PRESETS: dict[str, dict[str, str]] = {
    # mngu0: T1 tip, T2 body, T3 back; jaw = lower incisor; ref = upper-incisor reference (origin)
    "mngu0": dict(_MNGU0),
    # MOCHA-TIMIT: tt/tb/td tongue tip/blade/dorsum, li/ui lower/upper incisor, ul/ll lips
    "mocha": {"tongue_tip": "tt", "tongue_blade": "tb", "tongue_dorsum": "td", "jaw": "li",
              "upper_lip": "ul", "lower_lip": "ll", "upper_incisor": "ui"},
    # Reidy's AG501 sweep (data/ag501): sockets 3 TB back, 4 TD dorsum, 5 TT tip; front to back by
    # position TT (Ch5), TD (Ch4), TB (Ch3).  Ch8 sits below the lower lip: probably the jaw (UNVERIFIED).
    "ag501-reidy": {"tongue_tip": "Ch5", "tongue_blade": "Ch4", "tongue_dorsum": "Ch3", "jaw": "Ch8",
                    "upper_lip": "Ch6", "lower_lip": "Ch7"},
    # the built-in synthetic speaker uses the mngu0 names
    "synthetic": dict(_MNGU0),
}
REFERENCE_PRESETS: dict[str, tuple[str, ...]] = {
    "mngu0": ("ref", "nose", "head_left", "head_right"),
    "mocha": ("ui", "bn"),
    "ag501-reidy": ("Ch1", "Ch2"),
    "synthetic": ("ref", "nose", "head_left", "head_right"),
}

# Normalised (lower case, alphanumerics only) name variants per role, most specific first.
_ALIASES: dict[str, tuple[str, ...]] = {
    "tongue_tip": ("tonguetip", "tt", "t1", "tip", "ttip", "tongue1", "tng1"),
    "tongue_blade": ("tongueblade", "tonguebody", "tonguemid", "tonguemiddle", "tb", "t2", "blade", "tbl",
                     "tm", "tongue2", "tng2"),
    "tongue_dorsum": ("tonguedorsum", "tongueback", "tonguerear", "td", "t3", "dorsum", "tback", "tr",
                      "tongue3", "tng3"),
    "tongue_4": ("t4", "tongue4", "tng4"),
    "tongue_5": ("t5", "tongue5", "tng5"),
    "tongue_6": ("t6", "tongue6", "tng6"),
    "jaw": ("jaw", "li", "lowerincisor", "lowerincisors", "lowerteeth", "lowerjaw", "mandible", "lj", "lowerjw"),
    "upper_lip": ("upperlip", "ul", "ulip", "lipupper", "uplip"),
    "lower_lip": ("lowerlip", "ll", "llip", "liplower", "lolip"),
    "upper_incisor": ("upperincisor", "upperincisors", "ui", "upperteeth", "maxilla", "ref"),
}
_REFERENCE_ALIASES = ("ref", "reference", "nose", "bn", "nasion", "nosebridge", "headleft", "headright",
                      "hl", "hr", "lm", "rm", "leftmastoid", "rightmastoid", "mastoidleft", "mastoidright",
                      "leftear", "rightear", "le", "re", "head", "ui", "upperincisor", "forehead")
# short keys accepted by parse_roles / TOML besides the role names
_KEY_ALIASES = {"t1": "tongue_tip", "t2": "tongue_blade", "t3": "tongue_dorsum", "tip": "tongue_tip",
                "blade": "tongue_blade", "dorsum": "tongue_dorsum", "tt": "tongue_tip", "tb": "tongue_blade",
                "td": "tongue_dorsum", "t4": "tongue_4", "t5": "tongue_5", "t6": "tongue_6", "li": "jaw", "lower_incisor": "jaw", "ul": "upper_lip", "ll": "lower_lip",
                "ui": "upper_incisor"}


def coil_key(name: str) -> str:
    """A coil name as the name tables match it: lower case, letters and digits only ("T_Tip" → "ttip")."""
    return re.sub(r"[^0-9a-z]", "", str(name).lower())


def tongue_roles(roles: Mapping[str, str] | Sequence[str]) -> list[str]:
    """The tongue roles present in ``roles`` (a role map or role names), tip → back."""
    return [r for r in ALL_TONGUE_ROLES if r in roles]


def _missing_tongue_error(found: Mapping[str, str], coils: Sequence[str]) -> ValueError:
    missing = [r for r in TONGUE_ROLES if r not in found]
    return ValueError(
        f"the rig needs at least {MIN_TONGUE_COILS} tongue coils (roles {', '.join(TONGUE_ROLES)}, "
        f"and tongue_4 … behind the dorsum); found {len(tongue_roles(found))}, "
        f"no coil for {', '.join(missing)}. "
        f"Coils in the recording: {', '.join(coils) or '(none)'}. Give a role map, e.g. "
        f"'tongue_tip=<coil>,tongue_blade=<coil>,tongue_dorsum=<coil>,jaw=<coil>', or a preset "
        f"({', '.join(ROLE_PRESETS)})")


def coil_medians(rec: Recording) -> np.ndarray:
    """Each coil's median position over its valid samples ``(C, 3)`` mm; NaN for a coil never valid."""
    return np.array([coil_median(rec, i) for i in range(rec.n_coils)]).reshape(rec.n_coils, 3)


def coil_median(rec: Recording, i: int) -> np.ndarray:
    """Coil ``i``'s median position over its valid samples ``(3,)`` mm; NaN when it is never valid."""
    ok = rec.valid[:, i]
    if ok.all():  # x, y, z as contiguous rows: no gather, and the partition runs along the rows
        return np.median(np.ascontiguousarray(rec.positions[:, i].T), axis=1)
    if ok.any():
        return np.median(rec.positions[ok, i], axis=0)
    return np.full(3, np.nan)


def default_roles(coils: Sequence[str], positions: np.ndarray | None = None, *,
                  require_tongue: bool = True) -> dict[str, str]:
    """Roles detected from coil names (case and punctuation ignored); only roles whose coil exists.

    With ``positions (C, 3)`` (e.g. each coil's median position, canonical mm)
    the tongue coils found are re-ordered front to back (smallest y = tip), which
    settles names that mean different things in different labs ("TB" is the blade
    in MOCHA but the tongue back in other sets).  Raises ValueError naming the
    missing roles and the available coils when a tongue role has no coil.
    """
    names = [str(c) for c in coils]
    normed = [coil_key(c) for c in names]
    found: dict[str, str] = {}
    used: set[int] = set()
    for role in ROLES:
        for alias in _ALIASES[role]:
            hits = [i for i, n in enumerate(normed) if n == alias and i not in used]
            if hits:
                found[role] = names[hits[0]]
                used.add(hits[0])
                break
    present = tongue_roles(found)
    if positions is not None and len(present) >= MIN_TONGUE_COILS:
        pos = np.asarray(positions, dtype=float)
        tongue = [names.index(found[r]) for r in present]
        y = pos[tongue, 1]
        if np.all(np.isfinite(y)):
            ordered = [names[tongue[i]] for i in np.argsort(y, kind="stable")]
            found.update(zip(present, ordered, strict=True))
    if require_tongue and len(present) < MIN_TONGUE_COILS:
        raise _missing_tongue_error(found, names)
    return found


def default_references(coils: Sequence[str]) -> tuple[str, ...]:
    """Head reference coils recognised by name (ref, nose, head_left/right, bn, ui, …), in recording order."""
    return tuple(c for c in coils if coil_key(c) in _REFERENCE_ALIASES)


def role_key(key: str, source: str) -> str:
    """The role a key names (``T1``, ``tip``, ``tt``, ``jaw`` …); ValueError naming ``source`` otherwise."""
    k = key.strip().lower().replace("-", "_").replace(" ", "_")
    if k in ROLES:
        return k
    if k in _KEY_ALIASES:
        return _KEY_ALIASES[k]
    raise SettingsError(f"{source}: unknown role {key.strip()!r}; roles are {', '.join(ROLES)} "
                     f"(or T1/T2/T3/T4…, tip/blade/dorsum, tt/tb/td, li, ul, ll, ui)")


def parse_roles(text: str) -> dict[str, str]:
    """``"tongue_tip=tt,jaw=li"`` (also ``T1=…``, ``tip=…``; ``;`` or whitespace also separate) or a preset name."""
    s = text.strip()
    if s.lower() in ROLE_PRESETS:
        return dict(ROLE_PRESETS[s.lower()])
    roles: dict[str, str] = {}
    for item in re.split(r"[,;\s]+", s):
        if not item:
            continue
        if "=" not in item:
            raise SettingsError(f"role map item {item!r} is not of the form role=coil "
                             f"(or use a preset: {', '.join(ROLE_PRESETS)})")
        key, coil = item.split("=", 1)
        role = role_key(key, "role map")
        if not coil.strip():
            raise SettingsError(f"role map: no coil given for {key.strip()!r}")
        roles[role] = coil.strip()
    if not roles:
        raise SettingsError("empty role map")
    return roles


def _read_toml(path: str | os.PathLike) -> dict:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise EmaFormatError(p, f"cannot read role file: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise EmaFormatError(p, "role file is not UTF-8 text", offset=exc.start) from None
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise EmaFormatError(p, f"not valid TOML: {exc}", line=int(m.group(1)) if m else None) from None


def load_roles_toml(path: str | os.PathLike) -> dict[str, str]:
    """Role map from a TOML file: a ``[roles]`` table (or top-level keys) of ``role = "coil"``.

    A ``preset = "mocha"`` key starts from that preset.  Keys as in :func:`parse_roles`.
    Raises EmaFormatError naming the file on unreadable or malformed input.
    """
    doc = _read_toml(path)
    table = doc.get("roles", doc)
    if not isinstance(table, dict):
        raise EmaFormatError(path, "'roles' must be a table of role = \"coil\"")
    roles: dict[str, str] = {}
    preset = table.get("preset", doc.get("preset"))
    if preset is not None:
        if not isinstance(preset, str) or preset.lower() not in ROLE_PRESETS:
            raise EmaFormatError(path, f"unknown preset {preset!r}; known: {', '.join(ROLE_PRESETS)}")
        roles.update(ROLE_PRESETS[preset.lower()])
    for key, coil in table.items():
        if key in ("preset", "references") or isinstance(coil, dict):
            continue
        if not isinstance(coil, str) or not coil.strip():
            raise EmaFormatError(path, f"role {key!r} must name a coil as a string, got {coil!r}")
        try:
            roles[role_key(key, str(path))] = coil.strip()
        except ValueError as exc:
            raise EmaFormatError(path, str(exc)) from None
    if not roles:
        raise EmaFormatError(path, "no roles defined")
    return roles


def load_references_toml(path: str | os.PathLike) -> tuple[str, ...] | None:
    """The ``references = ["…", …]`` list of a role file (top level or in ``[roles]``), or None."""
    doc = _read_toml(path)
    refs = doc.get("references", doc.get("roles", {}).get("references") if isinstance(doc.get("roles"), dict)
                   else None)
    if refs is None:
        return None
    if not isinstance(refs, list) or not all(isinstance(r, str) for r in refs):
        raise EmaFormatError(path, "references must be a list of coil names")
    return tuple(refs)


def check_roles(roles: Mapping[str, str], coils: Sequence[str]) -> dict[str, str]:
    """Validate a role map against the recording's coils; returns a clean copy.

    Raises ValueError for unknown roles, coils not in the recording, fewer than
    :data:`MIN_TONGUE_COILS` tongue roles or one coil given two tongue roles.
    """
    names = [str(c) for c in coils]
    out: dict[str, str] = {}
    for role, coil in roles.items():
        if role not in ROLES:
            raise SettingsError(f"unknown role {role!r}; roles are {', '.join(ROLES)}")
        if coil not in names:
            raise SettingsError(f"role {role} names coil {coil!r}, which is not in the recording; "
                             f"coils are {', '.join(names)}")
        out[role] = coil
    present = tongue_roles(out)
    if len(present) < MIN_TONGUE_COILS:
        raise _missing_tongue_error(out, names)
    tongue = [out[r] for r in present]
    if len(set(tongue)) != len(tongue):
        raise SettingsError(f"the tongue roles need different coils, got {tongue}")
    return out
