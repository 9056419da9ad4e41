"""Channel layouts: presets, auto-detection, units, TOML mapping files and Recording round trips."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ema_rig.ema_bvh.axes import CARSTENS_TO_CANONICAL, MOCHA_TO_CANONICAL, phi_theta_to_axis
from ema_rig.ema_bvh.errors import EmaFormatError
from ema_rig.ema_bvh.est import EstTrack, read_est, read_est_track
from ema_rig.ema_bvh.est_write import write_est
from ema_rig.ema_bvh.layout_spec import Layout, unit_scale
from ema_rig.ema_bvh.layouts import detect_layout, est_to_recording, recording_to_columns
from ema_rig.ema_bvh.recording import Recording


def track(channels, values, rate=200.0, breaks=None, header=None) -> EstTrack:
    values = np.atleast_2d(np.asarray(values, dtype=np.float64))
    return EstTrack(times=np.arange(values.shape[0]) / rate, values=values, channels=tuple(channels),
                    breaks=breaks, header=header or {})


def recording(n_frames=6, n_coils=3, orient=True, seed=0) -> Recording:
    rng = np.random.default_rng(seed)
    pos = rng.normal(0, 30, (n_frames, n_coils, 3))
    ori = rng.normal(size=(n_frames, n_coils, 3))
    ori /= np.linalg.norm(ori, axis=-1, keepdims=True)
    valid = rng.random((n_frames, n_coils)) > 0.2
    valid[min(2, n_frames - 1)] = False  # one frame without any valid coil → a break
    return Recording(coils=tuple(f"coil_{i}" for i in range(n_coils)), times=np.arange(n_frames) / 250.0,
                     positions=pos, orientations=ori if orient else None, valid=valid, sample_rate=250.0,
                     meta={"extra": {"rms": rng.random((n_frames, n_coils))}})


# ------------------------------------------------------------- presets
def test_generic_components_extras_and_validity():
    chans = ["T1_x", "T1_y", "T1_z", "T1_rms", "jaw_px", "jaw_py", "jaw_pz", "jaw_rms", "frame"]
    vals = [[1, 2, 3, 0.5, 4, 5, 6, 0.7], [np.nan, 2, 3, 0.5, 4, 5, 6, 0.7], [1, 2, 3, 0.5, 4, 5, 6, 0.7]]
    vals = np.hstack([np.array(vals, float), np.zeros((3, 1))])
    rec = est_to_recording(track(chans, vals, breaks=[False, False, True]), layout="generic")
    assert rec.coils == ("T1", "jaw") and rec.source == "est" and rec.orientations is None
    np.testing.assert_array_equal(rec.position("jaw")[0], [4, 5, 6])
    np.testing.assert_array_equal(rec.extra["rms"][0], [0.5, 0.7])
    assert rec.valid.tolist() == [[True, True], [False, True], [False, False]]
    assert rec.meta["units"] == "mm" and rec.meta["ignored_channels"] == ["frame"] and rec.dimensions == 3


def test_mngu0_detected_cm_by_default_and_units_precedence():
    chans = ["T1_px", "T1_py", "T1_pz", "T1_ox", "T1_oy", "T1_oz"]
    t = track(chans, [[0.1, 1.5, -1.0, 0, 0, 2.0], [0.2, 1.6, -0.9, 0, 3.0, 0]])
    rec = est_to_recording(t)
    assert rec.meta["layout"] == "mngu0" and rec.meta["units"] == "cm" and rec.sample_rate == 200
    np.testing.assert_allclose(rec.position("T1")[0], [1.0, 15.0, -10.0])
    np.testing.assert_allclose(rec.orientations[:, 0], [[0, 0, 1], [0, 1, 0]])  # normalised axes
    t.header["Units"] = "mm"
    np.testing.assert_allclose(est_to_recording(t).position("T1")[0], [0.1, 1.5, -1.0])
    np.testing.assert_allclose(est_to_recording(t, units="m").position("T1")[0], [100, 1500, -1000])
    t.header["Units"] = "furlong"
    with pytest.raises(EmaFormatError, match="furlong"):
        est_to_recording(t, path="x.ema")


def test_mocha_axes_units_and_stars():
    chans = ["tt_x", "tt_y ", "****", "ui_x", "ui_y", "****"]
    rec = est_to_recording(track(chans, [[1000, 200, 5, 10, -20, 7]], rate=500), path="m.ema")
    assert rec.meta["layout"] == "mocha" and rec.dimensions == 2 and rec.orientations is None
    assert rec.coils == ("tt", "ui") and rec.meta["ignored_channels"] == ["****", "****"]
    np.testing.assert_allclose(rec.position("tt")[0], [0, 10.0, 2.0])  # back → +y, up → +z, 1/100 mm
    np.testing.assert_allclose(rec.position("tt")[0], MOCHA_TO_CANONICAL @ [10.0, 2.0, 0.0])
    assert rec.sample_rate == 500  # nominal rate for a single frame


def test_artk_carstens_axes_angles_and_rms():
    chans = [f"Ch1_{k}" for k in ("X", "Y", "Z", "phi", "theta", "RMS", "Extra")]
    rec = est_to_recording(track(chans, [[10, 20, 30, 30, 45, 1.5, 0]]), path="a.ema")
    assert rec.meta["layout"] == "artk"
    np.testing.assert_allclose(rec.positions[0, 0], CARSTENS_TO_CANONICAL @ [10, 20, 30])
    np.testing.assert_allclose(rec.positions[0, 0], [20, -10, 30])
    np.testing.assert_allclose(rec.orientations[0, 0], CARSTENS_TO_CANONICAL @ phi_theta_to_axis(30, 45))
    assert rec.extra["rms"][0, 0] == 1.5 and rec.extra["extra"][0, 0] == 0


@pytest.mark.parametrize("names,expected", [
    (["ui_x", "ui_y", "****"], "mocha"),
    (["tt_x", "tt_y", "td_x", "td_y"], "mocha"),
    (["Ch1_X", "Ch1_Y", "Ch1_Z"], "artk"),
    (["T1_px", "T1_py", "T1_pz"], "mngu0"),
    (["a_x", "a_y", "a_z"], "generic"),
    (["tt_x", "tt_y", "td_x"], "generic"),
])
def test_detect_layout(names, expected):
    assert detect_layout(names) == expected


def test_errors_unknown_layout_incomplete_coil_bad_times_and_rate():
    t = track(["a_x", "a_y"], [[1, 2], [3, 4]])
    with pytest.raises(EmaFormatError, match="unknown layout 'nope'") as exc:
        est_to_recording(t, layout="nope", path="f.ema")
    assert "f.ema" in str(exc.value)
    with pytest.raises(EmaFormatError, match="a_z"):
        est_to_recording(t, layout="generic", path="f.ema")
    t3 = track(["a_x", "a_y", "a_z"], [[1, 2, 3], [3, 4, 5]])
    t3.times = np.array([0.1, 0.1])
    with pytest.raises(EmaFormatError, match="times must increase"):
        est_to_recording(t3, path="f.ema")
    one = track(["a_x", "a_y", "a_z"], [[1, 2, 3]])
    with pytest.raises(EmaFormatError, match="sample rate"):
        est_to_recording(one)
    assert est_to_recording(one, sample_rate=100).sample_rate == 100
    with pytest.raises(ValueError, match="unit"):
        unit_scale("inch")


def test_sample_rate_from_float32_times():
    t = track(["a_x", "a_y", "a_z"], np.zeros((2000, 3)), rate=250)
    t.times = t.times.astype(np.float32).astype(np.float64) + 100.0
    assert est_to_recording(t).sample_rate == 250.0


# ------------------------------------------------------------- TOML mapping files
MAP = """
units = "cm"
axes = ["x", "-y", "z"]
[coils.tip]
position = ["TT_x", "TT_y", "TT_z"]
orientation = ["TT_a", "TT_b", "TT_c"]
extra = { rms = "TT_r" }
[coils.lip]
position = ["UL_x", "UL_y", "UL_z"]
angles = ["UL_phi", "UL_theta"]
"""


def test_toml_mapping(tmp_path):
    m = tmp_path / "map.toml"
    m.write_text(MAP)
    chans = ["TT_x", "TT_y", "TT_z", "TT_a", "TT_b", "TT_c", "TT_r", "UL_x", "UL_y", "UL_z", "UL_phi", "UL_theta"]
    t = track(chans, [[1, 2, 3, 0, 2, 0, 9, 4, 5, 6, 90, 0], [1, 2, 3, 1, 0, 0, 9, 4, 5, 6, 0, 90]],
              header={"units": "mm"})
    for lay in (str(m), m, Layout.from_toml(m)):
        rec = est_to_recording(t, layout=lay)
        assert rec.coils == ("tip", "lip") and rec.meta["units"] == "cm"  # the mapping file beats the header
        np.testing.assert_allclose(rec.position("tip")[0], [10, -20, 30])
        np.testing.assert_allclose(rec.orientation("tip"), [[0, -1, 0], [1, 0, 0]])
        np.testing.assert_allclose(rec.orientation("lip"), [[0, -1, 0], [0, 0, 1]], atol=1e-12)
        assert rec.extra["rms"][0].tolist()[0] == 9 and np.isnan(rec.extra["rms"][0, 1])


@pytest.mark.parametrize("text,match", [
    (MAP.replace('"TT_z"', '"TT_q"'), "TT_q"),
    (MAP.replace('"cm"', '"inch"'), "inch"),
    (MAP.replace('"-y"', '"-x"'), "once"),
    (MAP + "colour = 1\n", "colour"),
    ("units = \n", "line 1"),
])
def test_toml_errors_name_the_file(tmp_path, text, match):
    m = tmp_path / "bad.toml"
    m.write_text(text)
    chans = ["TT_x", "TT_y", "TT_z", "TT_a", "TT_b", "TT_c", "TT_r", "UL_x", "UL_y", "UL_z", "UL_phi", "UL_theta"]
    with pytest.raises(EmaFormatError, match=match) as exc:
        est_to_recording(track(chans, np.ones((2, 12))), layout=m, path="data.ema")
    assert str(m) in str(exc.value)


# ------------------------------------------------------------- Recording round trips
def test_recording_columns_and_binary_round_trip(tmp_path):
    rec = recording()
    names, values = recording_to_columns(rec)
    assert names[:7] == ("coil_0_px", "coil_0_py", "coil_0_pz", "coil_0_ox", "coil_0_oy", "coil_0_oz", "coil_0_rms")
    assert np.isnan(values[~rec.valid[:, 0], 0]).all()
    out = tmp_path / "rec.ema"
    write_est(rec, out)
    t = read_est_track(out)
    np.testing.assert_array_equal(t.breaks, ~rec.valid.any(axis=1))
    back = est_to_recording(t, layout="generic")
    assert back.meta["units"] == "mm" and back.coils == rec.coils and back.sample_rate == 250
    np.testing.assert_array_equal(back.valid, rec.valid)
    v = rec.valid
    np.testing.assert_allclose(back.positions[v], rec.positions[v], rtol=1e-6)
    np.testing.assert_allclose(back.orientations[v], rec.orientations[v], atol=1e-6)
    np.testing.assert_allclose(back.extra["rms"], rec.extra["rms"], rtol=1e-6)
    # the binary header says its unit, so reading needs no options and no guess
    auto = read_est(out)
    assert auto.meta["units"] == "mm" and auto.meta["units_from"] == "header"
    np.testing.assert_allclose(auto.positions[v], rec.positions[v], rtol=1e-6)
    # a file that says nothing gets the unit its data range implies: mm here, cm for the same values / 10
    del t.header["units"]
    assert est_to_recording(t).meta["units_from"] == "data range"
    assert est_to_recording(t).meta["units"] == "mm"
    t.values[:] = t.values / 10.0
    assert est_to_recording(t).meta["units"] == "cm"


def test_single_coil_binary_reads_back_in_mm(tmp_path):
    """A one-coil file (a palate trace) has no coil distances: a coil that gets 20 units from the origin is in mm."""
    rec = recording(orient=False).select(["coil_0"])
    write_est(rec, tmp_path / "trace.ema")
    assert read_est(tmp_path / "trace.ema").meta["units_from"] == "header"
    track = read_est_track(tmp_path / "trace.ema")
    del track.header["units"]  # as speech_tools writes it: no unit in a binary header
    back = est_to_recording(track)
    assert back.meta["units"] == "mm" and back.meta["units_from"] == "data range"
    np.testing.assert_allclose(back.positions[rec.valid], rec.positions[rec.valid], rtol=1e-6)


def test_ascii_from_recording_carries_units(tmp_path):
    rec = recording(orient=False)
    out = tmp_path / "rec.txt"
    write_est(rec, out, binary=False)
    back = read_est(out)
    assert back.meta["layout"] == "mngu0" and back.meta["units_from"] == "header" and back.orientations is None
    np.testing.assert_allclose(back.positions[rec.valid], rec.positions[rec.valid], rtol=1e-7)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n_frames=st.integers(2, 15), n_coils=st.integers(1, 4), orient=st.booleans(), seed=st.integers(0, 99))
def test_recording_round_trip_property(tmp_path, n_frames, n_coils, orient, seed):
    rec = recording(n_frames, n_coils, orient, seed)
    write_est(rec, tmp_path / "p.ema")
    back = read_est(tmp_path / "p.ema", layout="generic")
    np.testing.assert_array_equal(back.valid, rec.valid)
    np.testing.assert_allclose(back.positions[rec.valid], rec.positions[rec.valid], rtol=1e-6, atol=1e-5)


# ------------------------------------------------------------- real data
def test_mocha_real_recording(shared_data):
    rec = read_est(shared_data / "mocha" / "fsew0_001_mochalayout_LE.ema")
    assert rec.meta["layout"] == "mocha" and rec.meta["units"] == "0.01mm" and rec.dimensions == 2
    assert rec.coils == ("ui", "li", "ul", "ll", "tt", "tb", "td", "v", "bn") and rec.n_frames == 966
    assert rec.sample_rate == 500 and rec.valid.all() and rec.orientations is None
    mean = {c: rec.position(c).mean(axis=0) for c in rec.coils}
    assert np.all(np.abs(rec.position("ui")) < 0.6)  # upper incisor = origin
    assert mean["tt"][1] < mean["tb"][1] < mean["td"][1]  # tongue tip in front of dorsum
    assert mean["bn"][2] > 50 and mean["li"][2] < -15 and mean["ul"][1] < 0
    assert np.all(rec.positions[..., 0] == 0)
    twin = read_est(shared_data / "mocha" / "fsew0_001_reconstructed_ascii.ema")
    np.testing.assert_allclose(twin.positions, rec.positions, rtol=1e-6, atol=1e-6)


def test_artk_real_recording(shared_data):
    rec = read_est(shared_data / "artk" / "esttrack.bin")
    assert rec.meta["layout"] == "artk" and rec.coils == tuple(f"Ch{i}" for i in range(1, 13))
    assert rec.sample_rate == 200 and rec.valid.all()
    np.testing.assert_allclose(np.linalg.norm(rec.orientations, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rec.position("Ch2")[0], [9, -8, 10])  # Carstens (8, 9, 10) → canonical
    np.testing.assert_array_equal(rec.extra["rms"][:, 0], 6 + 84 * np.arange(10))


# ------------------------------------------------- block-wise mapping (issue 16)
def _same(a, b):
    assert (a is None) == (b is None)
    if a is not None:
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)


def _assert_same_recording(a: Recording, b: Recording):
    assert a.coils == b.coils and a.sample_rate == b.sample_rate and a.meta.keys() - {"name"} == b.meta.keys() - {"name"}
    for name in ("times", "positions", "orientations", "valid"):
        _same(getattr(a, name), getattr(b, name))
    assert a.extra.keys() == b.extra.keys()
    for key in a.extra:
        _same(a.extra[key], b.extra[key])


def _awkward_track(n_frames=50, seed=3):
    """Coils with NaN, zero and huge axes, breaks, extras, and one coil whose channels are out of order."""
    rng = np.random.default_rng(seed)
    chans = [f"c{c}_{k}" for c in range(3) for k in ("px", "py", "pz", "ox", "oy", "oz", "rms")]
    chans += ["d_oz", "d_px", "d_oy", "d_pz", "d_ox", "d_py"]
    vals = rng.normal(0, 30, (n_frames, len(chans)))
    vals[5, 0] = np.nan
    vals[7, 3:6] = 0.0  # zero-length axis
    vals[9, 10] = np.inf
    vals[11, 17:20] = 1e200  # the norm overflows
    breaks = np.zeros(n_frames, bool)
    breaks[13] = True
    return track(chans, vals, breaks=breaks, header={"units": "cm"})


@pytest.mark.parametrize("layout", [None, Layout(name="flip", coils={"a": Layout.from_dict(
    {"coils": {"a": {"position": ["c0_px", "c0_py", "c0_pz"], "orientation": ["d_ox", "d_oy", "d_oz"],
                     "extra": {"rms": "c2_rms"}}}}).coils["a"]}, axes=("y", "-x", "z"))])
@pytest.mark.filterwarnings("ignore:overflow")
def test_block_mapping_matches_one_block_and_the_constructor(monkeypatch, layout):
    import ema_rig.ema_bvh.layout_columns as layout_columns

    t = _awkward_track()
    whole = est_to_recording(t, layout=layout)
    monkeypatch.setattr(layout_columns, "BLOCK_VALUES", 7)  # blocks of 2 frames or fewer, a ragged last one
    blocks = est_to_recording(t, layout=layout)
    _assert_same_recording(whole, blocks)
    checked = Recording(coils=blocks.coils, times=blocks.times, positions=blocks.positions,
                        orientations=blocks.orientations, valid=~np.repeat(t.breaks[:, None], len(blocks.coils), 1),
                        sample_rate=blocks.sample_rate)
    _same(blocks.valid, checked.valid)  # the reader's validity is what the constructor finds
    assert not blocks.valid[13].any() and (layout is not None or not blocks.valid[7].all())

def _regular_track(n_frames=50, seed=4, dtype=np.float64):
    """Coils in ``x y z`` runs (the layout TripleBlocks serves) with NaN, zero, infinite and huge values."""
    rng = np.random.default_rng(seed)
    chans = [f"c{c}_{k}" for c in range(3) for k in ("px", "py", "pz", "ox", "oy", "oz", "rms")]
    vals = rng.normal(0, 30, (n_frames, len(chans)))
    vals[5, 0] = np.nan
    vals[6, 15] = -np.inf
    vals[7, 3:6] = 0.0  # zero-length axis
    vals[8, 4] = np.nan
    vals[9, 10] = np.inf
    vals[10, 7] = -0.0
    vals[11, 17:20] = 1e200 if dtype == np.float64 else 1e30  # the norm overflows (float64 only)
    breaks = np.zeros(n_frames, bool)
    breaks[13] = True
    t = track(chans, vals, breaks=breaks, header={"units": "cm"})
    t.values = t.values.astype(dtype)  # float32: like the records of a binary file
    return t


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("axes", [None, ("-x", "y", "-z")])
@pytest.mark.parametrize("block_values", [7, 1 << 16])
@pytest.mark.parametrize("axis_channels", [True, False])
@pytest.mark.filterwarnings("ignore:overflow")
def test_triple_blocks_match_columns(monkeypatch, dtype, axes, block_values, axis_channels):
    import ema_rig.ema_bvh.layout_columns as layout_columns

    t = _regular_track(dtype=dtype)
    coils = {f"c{c}": {"position": [f"c{c}_p{k}" for k in "xyz"], "extra": {"rms": f"c{c}_rms"}}
             for c in range(3)}
    for c in range(3) if axis_channels else ():
        coils[f"c{c}"]["orientation"] = [f"c{c}_o{k}" for k in "xyz"]
    if axes is None and not axis_channels:
        axes = ("x", "y", "z")  # a layout without axis channels is given, not detected
    layout = None if axes is None else Layout.from_dict({"axes": list(axes), "coils": coils})
    monkeypatch.setattr(layout_columns, "BLOCK_VALUES", block_values)
    made = []
    real = layout_columns.TripleBlocks
    monkeypatch.setattr(layout_columns, "TripleBlocks", lambda *a: made.append(real(*a)) or made[-1])
    fast = est_to_recording(t, layout=layout)
    assert made, "the x y z layout takes TripleBlocks"
    monkeypatch.setattr(layout_columns, "_triple_blocks", lambda *a: None)
    slow = est_to_recording(t, layout=layout)
    _assert_same_recording(fast, slow)
    assert (fast.orientations is None) == (not axis_channels)
    for name in ("positions", "orientations") if axis_channels else ("positions",):  # bit for bit, NaN, -0 too
        assert np.array_equal(getattr(fast, name).view(np.uint64), getattr(slow, name).view(np.uint64))
    bad = [5, 6, 7, 8, 9, 13] if axis_channels else [5, 6, 13]  # rows 7-9: axis values only
    assert not fast.valid[bad].all(axis=1).any()



@pytest.mark.filterwarnings("ignore:overflow")
def test_reference_mapping_by_hand():
    t = _awkward_track()
    rec = est_to_recording(t)
    c = list(t.channels)
    d = rec.index("d")
    np.testing.assert_array_equal(rec.positions[:, d], 10.0 * t.values[:, [c.index(f"d_p{k}") for k in "xyz"]])
    axis = t.values[:, [c.index(f"d_o{k}") for k in "xyz"]]
    np.testing.assert_allclose(rec.orientations[:, d], axis / np.linalg.norm(axis, axis=1, keepdims=True))
    np.testing.assert_array_equal(rec.extra["rms"][:, 1], t.values[:, c.index("c1_rms")])
    assert np.isnan(rec.orientations[7, 0]).all() and np.isnan(rec.orientations[11, 2]).all()


@pytest.mark.parametrize("order", ["<", ">"])
def test_float32_records_read_like_the_float64_track(tmp_path, order):
    from ema_rig.ema_bvh import read_recording

    rec = recording(n_frames=40, n_coils=3)
    path = tmp_path / "r.ema"
    write_est(rec, path, byte_order=order)
    direct = read_recording(path)
    _assert_same_recording(est_to_recording(read_est_track(path), path=path), direct)
    assert read_est(path).positions.flags.c_contiguous and direct.positions.flags.owndata


def test_float32_records_of_real_files(shared_data):
    from ema_rig.ema_bvh import read_recording

    for path in (shared_data / "mocha").glob("*.ema"):
        _assert_same_recording(est_to_recording(read_est_track(path), path=path), read_recording(path))
