"""Coil roles (presets, detection from names, parsing, TOML) and the RigSpec description."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.ema_bvh.recording import Recording
from ema_rig.ema_bvh.synth import COILS, synthetic_recording
from ema_rig.rigging.geometry.roles import (
    REFERENCE_PRESETS,
    ROLE_PRESETS,
    ROLES,
    check_roles,
    default_references,
    default_roles,
    load_references_toml,
    load_roles_toml,
    parse_roles,
)
from ema_rig.rigging.plan.spec import RigSpec

MNGU0 = ("head_left", "head_right", "jaw", "lowerlip", "nose", "ref", "T1", "T2", "T3", "upperlip")
MOCHA = ("ui", "li", "ul", "ll", "tt", "tb", "td", "v", "bn")


def test_presets_use_known_roles_and_tongue_complete():
    for name, roles in ROLE_PRESETS.items():
        assert set(roles) <= set(ROLES), name
        assert {"tongue_tip", "tongue_blade", "tongue_dorsum"} <= set(roles), name
        assert name in REFERENCE_PRESETS
    assert ROLE_PRESETS["ag501-reidy"]["tongue_tip"] == "Ch5"
    assert ROLE_PRESETS["ag501-reidy"]["tongue_dorsum"] == "Ch3"


@pytest.mark.parametrize(("coils", "preset"), [(MNGU0, "mngu0"), (MOCHA, "mocha"), (COILS, "synthetic")])
def test_default_roles_match_presets(coils, preset):
    assert default_roles(coils) == ROLE_PRESETS[preset]
    assert set(default_references(coils)) == set(REFERENCE_PRESETS[preset])


def test_default_roles_case_and_variants():
    roles = default_roles(["TT", "Tongue-Blade", "tongue_dorsum", "LI", "U.L.", "lower lip", "Nose"])
    assert roles == {"tongue_tip": "TT", "tongue_blade": "Tongue-Blade", "tongue_dorsum": "tongue_dorsum",
                     "jaw": "LI", "upper_lip": "U.L.", "lower_lip": "lower lip"}
    assert default_references(["TT", "Nose", "HL", "x"]) == ("Nose", "HL")
    assert default_roles(["tip", "blade", "dorsum"]) == {"tongue_tip": "tip", "tongue_blade": "blade",
                                                        "tongue_dorsum": "dorsum"}


def test_positions_order_tongue_front_to_back():
    """Reidy's naming: TB is the tongue *back*; with positions, front-to-back order wins."""
    coils = ["HL", "HR", "TB", "TD", "TT"]
    by_name = default_roles(coils)
    assert by_name["tongue_blade"] == "TB"  # MOCHA meaning
    pos = np.array([[40, 0, 0], [-40, 0, 0], [0, 2.7, -56], [0, -4.6, -63], [0, -16.2, -72.0]])
    roles = default_roles(coils, pos)
    assert (roles["tongue_tip"], roles["tongue_blade"], roles["tongue_dorsum"]) == ("TT", "TD", "TB")


def test_real_ag501_positions_confirm_reidy_preset(shared_data):
    from ema_rig.ema_bvh.carstens import read_pos

    rec = read_pos(shared_data / "ag501" / "0021.pos")
    y = {c: float(np.median(rec.position(c)[:, 1])) for c in ("Ch3", "Ch4", "Ch5")}
    preset = ROLE_PRESETS["ag501-reidy"]
    assert y[preset["tongue_tip"]] < y[preset["tongue_blade"]] < y[preset["tongue_dorsum"]]
    with pytest.raises(ValueError, match="ag501-reidy"):  # channel names say nothing: ask for a map
        default_roles(rec.coils)


def test_missing_tongue_error_lists_roles_and_coils():
    # two tongue coils are enough for a rig (issue 11); one is not
    assert default_roles(["T1", "T3", "jaw", "Ch9"]) == {"tongue_tip": "T1", "tongue_dorsum": "T3", "jaw": "jaw"}
    with pytest.raises(ValueError) as err:
        default_roles(["T1", "jaw", "Ch9"])
    msg = str(err.value)
    assert "tongue_blade" in msg and "Ch9" in msg and "T1" in msg and "at least 2" in msg
    partial = default_roles(["T1", "jaw"], require_tongue=False)
    assert partial == {"tongue_tip": "T1", "jaw": "jaw"}


def test_parse_roles():
    assert parse_roles("tongue_tip=tt,jaw=li") == {"tongue_tip": "tt", "jaw": "li"}
    assert parse_roles("T1=Ch5; T2=Ch4 T3=Ch3, ul=Ch6") == {
        "tongue_tip": "Ch5", "tongue_blade": "Ch4", "tongue_dorsum": "Ch3", "upper_lip": "Ch6"}
    assert parse_roles("ag501-reidy") == ROLE_PRESETS["ag501-reidy"]
    for bad, match in [("tongue_tip", "role=coil"), ("nose=ref", "unknown role"), ("T1=", "no coil"),
                       ("", "empty")]:
        with pytest.raises(ValueError, match=match):
            parse_roles(bad)


def test_roles_toml(tmp_path):
    path = tmp_path / "roles.toml"
    path.write_text('references = ["HL", "HR"]\n[roles]\npreset = "ag501-reidy"\nT1 = "Ch6"\njaw = "Ch7"\n')
    roles = load_roles_toml(path)
    assert roles["tongue_tip"] == "Ch6" and roles["jaw"] == "Ch7" and roles["tongue_dorsum"] == "Ch3"
    assert load_references_toml(path) == ("HL", "HR")
    flat = tmp_path / "flat.toml"
    flat.write_text('tongue_tip = "tt"\ntongue_blade = "tb"\ntongue_dorsum = "td"\n')
    assert load_roles_toml(flat) == {"tongue_tip": "tt", "tongue_blade": "tb", "tongue_dorsum": "td"}
    assert load_references_toml(flat) is None


@pytest.mark.parametrize(("text", "match", "line"), [
    ('[roles]\nT1 = "a"\nT2 = \n', "not valid TOML", 3),
    ('[roles]\nfoo = "a"\n', "unknown role", None),
    ('[roles]\nT1 = 3\n', "must name a coil", None),
    ('[roles]\npreset = "nope"\n', "unknown preset", None),
    ("", "no roles", None),
])
def test_roles_toml_errors(tmp_path, text, match, line):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(EmaFormatError, match=match) as err:
        load_roles_toml(path)
    assert "bad.toml" in str(err.value)
    assert err.value.line == line


def test_roles_toml_unreadable(tmp_path):
    with pytest.raises(EmaFormatError, match="cannot read"):
        load_roles_toml(tmp_path / "none.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"T1 = \"\xff\xfe\"\n")
    with pytest.raises(EmaFormatError, match="UTF-8"):
        load_roles_toml(binary)


def test_check_roles():
    assert check_roles(ROLE_PRESETS["mocha"], MOCHA) == ROLE_PRESETS["mocha"]
    with pytest.raises(ValueError, match="not in the recording"):
        check_roles({**ROLE_PRESETS["mocha"], "jaw": "xx"}, MOCHA)
    with pytest.raises(ValueError, match="unknown role"):
        check_roles({"velum": "v"}, MOCHA)
    with pytest.raises(ValueError, match="different coils"):
        check_roles({"tongue_tip": "tt", "tongue_blade": "tt", "tongue_dorsum": "td"}, MOCHA)
    assert check_roles({"tongue_tip": "tt", "tongue_blade": "tb"}, MOCHA)  # two tongue coils suffice
    with pytest.raises(ValueError, match="tongue_dorsum"):
        check_roles({"tongue_tip": "tt", "jaw": "li"}, MOCHA)


# ----------------------------------------------------------------------------- RigSpec
def test_spec_from_synthetic_recording_round_trips_json():
    rec = synthetic_recording(duration_s=0.5)
    spec = RigSpec.from_recording(rec, chain_bones=12, tongue_axes="artisynth", hinge_mm=(0, 75, -10))
    assert spec.roles == ROLE_PRESETS["synthetic"]
    assert set(spec.references) == set(REFERENCE_PRESETS["synthetic"])
    assert spec.name == "EMA synthetic" and spec.chain_bones == 12 and spec.hinge_mm == (0.0, 75.0, -10.0)
    data = json.loads(json.dumps(spec.to_dict()))
    assert data["version"] == 1
    again = RigSpec.from_dict(data)
    assert again == spec
    matrix = RigSpec(roles=spec.roles, mandible_axes=np.eye(3)[[1, 0, 2]] * [[1], [-1], [1]])
    back = RigSpec.from_dict(json.loads(json.dumps(matrix.to_dict())))
    assert back.mandible_axes == matrix.mandible_axes and isinstance(back.mandible_axes, tuple)


def test_spec_defaults_and_forward_compatibility():
    spec = RigSpec(roles={"tongue_tip": "T1", "tongue_blade": "T2", "tongue_dorsum": "T3"})
    assert spec.tongue_mesh is None and spec.bind_frame is None and spec.chain_bones == 10
    assert spec.root_follows_jaw and not spec.volume_preserve and spec.markers
    assert spec.marker_radius_mm == 1.5 and spec.envelope_distance_mm > 0
    assert (spec.tongue_curve, spec.skin_weights, spec.root_dorsum_share) == ("segments", "arc", 0.5)
    data = spec.to_dict()
    data["added_in_a_later_version"] = 42
    assert RigSpec.from_dict(data) == spec
    data["version"] = 99
    with pytest.raises(ValueError, match="newer"):
        RigSpec.from_dict(data)
    with pytest.raises(ValueError, match="roles"):
        RigSpec.from_dict({"version": 1})


@pytest.mark.parametrize(("field", "value"), [
    ("chain_bones", 1), ("chain_bones", 2.5), ("bind_frame", -1), ("hinge_mm", (0, 1)),
    ("marker_radius_mm", 0), ("tongue_axes", "upside-down"), ("tongue_units", "inch"),
    ("roles", {"velum": "v"}), ("root_length_mm", -3.0), ("envelope_distance_mm", float("nan")),
    ("root_dorsum_share", 1.5), ("tongue_curve", "bezier"), ("skin_weights", "heat"),
])
def test_spec_validation(field, value):
    kwargs = {"roles": {"tongue_tip": "T1", "tongue_blade": "T2", "tongue_dorsum": "T3"}, field: value}
    with pytest.raises(ValueError):
        RigSpec(**kwargs)


def test_spec_from_recording_detects_by_position_and_rejects_unknown_fields():
    n = 5
    pos = np.tile(np.array([[0, 2.7, -56], [0, -4.6, -63], [0, -16.2, -72.0], [40, 0, 0.0]]), (n, 1, 1))
    rec = Recording(("TB", "TD", "TT", "HL"), np.arange(n) / 250, pos, None, np.ones((n, 4), bool), 250.0,
                    source="carstens-ag50x-pos", meta={"path": "/data/sweep_0021.pos"})
    spec = RigSpec.from_recording(rec)
    assert spec.roles == {"tongue_tip": "TT", "tongue_blade": "TD", "tongue_dorsum": "TB"}
    assert spec.references == ("HL",) and spec.name == "EMA sweep_0021"
    with pytest.raises(TypeError, match="unknown RigSpec fields"):
        RigSpec.from_recording(rec, bones=3)
    custom = RigSpec.from_recording(rec, roles=parse_roles("T1=TT,T2=TB,T3=TD"))
    assert custom.roles["tongue_blade"] == "TB"
