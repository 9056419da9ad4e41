"""MVIEW / MAVIS .mat input: the committed fixture, the layouts MVIEW accepts, v7.3, errors, conversion."""

from __future__ import annotations

import io
import sys

import numpy as np
import pytest
from scipy.io import savemat

from ema_rig.ema_bvh import EmaFormatError, read_recording, sniff_format
from ema_rig.ema_bvh.mview import read_mview


def _struct(elements):
    data = np.zeros((1, len(elements)), dtype=[("NAME", object), ("SRATE", object), ("SIGNAL", object)])
    for k, el in enumerate(elements):
        data[0, k] = el
    return data


def _save(path, **variables):
    savemat(str(path), variables, format="5", oned_as="column")
    return path


def test_fixture_holds_the_synthetic_speaker(fixtures_dir, maker):
    path = fixtures_dir / "synthetic_mview.mat"
    assert sniff_format(path) == "mview-mat"
    rec = read_recording(path)
    ref = maker.fixture_recording()
    assert rec.coils == tuple(maker.MVIEW_NAMES.values())
    assert rec.sample_rate == ref.sample_rate and rec.n_frames == ref.n_frames
    assert rec.source == "mview-mat" and rec.dimensions == 3
    for coil, name in maker.MVIEW_NAMES.items():
        got, want = rec.position(name), ref.position(coil)
        ok = rec.valid[:, rec.index(name)]
        np.testing.assert_allclose(got[ok], want[ok], atol=1e-12)
    td = rec.valid[:, rec.index("TD")]
    assert not td[maker.MVIEW_GAP].any() and td.sum() == rec.n_frames - 4
    audio = rec.meta["audio"]
    assert audio["name"] == "AUDIO" and audio["rate"] == maker.MVIEW_AUDIO_RATE
    assert len(audio["samples"]) == round(rec.duration_s * maker.MVIEW_AUDIO_RATE)


def test_any_variable_name_wildcards_and_other_fields(tmp_path):
    sig = np.column_stack([np.linspace(10, 12, 20), np.zeros(20), np.linspace(-5, -4, 20)])
    data = np.zeros((1, 2), dtype=[("srate", object), ("name", object), ("signal", object), ("NOTE", object)])
    data[0, 0] = (100.0, "TT", sig, "tip")
    data[0, 1] = (100.0, "LA", np.ones((20, 1)), "derived")  # one column: a derived signal, skipped
    path = _save(tmp_path / "x.mat", other=np.arange(3.0), F_devg_01=data, F_devg_02=data)
    rec = read_recording(path)
    assert rec.coils == ("TT",) and rec.meta["mview_variable"] == "F_devg_01"
    assert rec.meta["skipped_signals"] == ["LA"]
    np.testing.assert_allclose(rec.position("TT")[:, 1], -sig[:, 0])  # X front -> canonical y back
    np.testing.assert_allclose(rec.position("TT")[:, 2], sig[:, 2])
    assert read_mview(path, variable="F_devg_0[2]").meta["mview_variable"] == "F_devg_02"
    with pytest.raises(EmaFormatError, match="no variable matching 'G\\*'"):
        read_mview(path, variable="G*")


def test_midsagittal_signals_and_extra_columns(tmp_path):
    two = np.column_stack([np.arange(10.0), np.arange(10.0) + 5])
    path = _save(tmp_path / "m.mat", d=_struct([("TT", 200.0, two), ("TB", 200.0, two + 1)]))
    rec = read_recording(path)
    assert rec.dimensions == 2
    np.testing.assert_allclose(rec.position("TB"), np.column_stack([np.zeros(10), -(two[:, 0] + 1), two[:, 1] + 1]))
    seven = np.ones((10, 7))
    rec = read_recording(_save(tmp_path / "q.mat", d=_struct([("S1", 100.0, seven)])))
    assert rec.meta["mview_extra_columns"] == {"S1": 4}


def test_nsamps_ndims_nchan_array_is_read_at_250_hz(tmp_path):
    q = np.random.default_rng(0).normal(size=(30, 3, 4))
    path = _save(tmp_path / "arr.mat", sweep=q)
    with pytest.warns(UserWarning, match="250 Hz"):
        rec = read_recording(path)
    assert rec.coils == ("sweep1", "sweep2", "sweep3", "sweep4") and rec.sample_rate == 250.0
    np.testing.assert_allclose(rec.position("sweep3")[:, 0], q[:, 1, 2])
    assert read_mview(path, sample_rate=100.0).sample_rate == 100.0


def test_signals_of_different_length_are_padded_invalid(tmp_path):
    path = _save(tmp_path / "l.mat", d=_struct([("A", 100.0, np.ones((12, 3))), ("B", 100.0, np.ones((10, 3)))]))
    rec = read_recording(path)
    assert rec.n_frames == 12 and not rec.valid[10:, 1].any() and rec.valid[:, 0].all()


@pytest.mark.parametrize("variables, message", [
    ({"x": np.ones((4, 3))}, "MAT-file in no MVIEW layout: expected a struct array with fields NAME, SRATE and SIGNAL"),
    ({"d": _struct([("A", 100.0, np.ones((5, 3))), ("B", 200.0, np.ones((5, 3)))])}, "share one rate"),
    ({"d": _struct([("AUDIO", 16000.0, np.ones((50, 1)))])}, "holds no movement signal"),
    ({"d": _struct([("A", -1.0, np.ones((5, 3)))])}, "SRATE must be a positive"),
    ({"d": _struct([("A", 100.0, np.ones((5, 2))), ("B", 100.0, np.ones((5, 3)))])}, "mix 2 and 3 columns"),
])
def test_files_not_in_mview_layout_name_the_file_and_the_expectation(tmp_path, variables, message):
    path = _save(tmp_path / "bad.mat", **variables)
    with pytest.raises(EmaFormatError, match=message) as err:
        read_recording(path)
    assert str(path) in str(err.value)


def test_truncated_mat_file(tmp_path, fixtures_dir):
    raw = (fixtures_dir / "synthetic_mview.mat").read_bytes()
    path = tmp_path / "cut.mat"
    path.write_bytes(raw[:3000])
    assert sniff_format(path) == "mview-mat"
    with pytest.raises(EmaFormatError, match=r"cut\.mat"):
        read_recording(path)


def _write_v73(path, elements):
    """A MATLAB v7.3 file as MATLAB writes it: 512-byte header block, then HDF5 with a struct of references."""
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        g = f.create_group("data")
        g.attrs["MATLAB_class"] = np.bytes_("struct")
        columns = {"NAME": [], "SRATE": [], "SIGNAL": []}
        for k, (name, rate, signal) in enumerate(elements):
            for field, value in (("NAME", np.array([[ord(c)] for c in name], dtype=np.uint16)),
                                 ("SRATE", np.array([[rate]])), ("SIGNAL", np.asarray(signal, float).T)):
                ds = refs.create_dataset(f"{field}{k}", data=value)
                ds.attrs["MATLAB_class"] = np.bytes_("char" if field == "NAME" else "double")
                columns[field].append(ds.ref)
        for field, r in columns.items():
            g.create_dataset(field, data=np.array(r, dtype=h5py.ref_dtype).reshape(-1, 1))
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, HDF5 schema 1.00 .".ljust(116))


def test_v73_hdf5_with_h5py(tmp_path):
    sig = np.column_stack([np.linspace(1, 2, 15), np.linspace(3, 4, 15), np.linspace(5, 6, 15)])
    path = tmp_path / "v73.mat"
    _write_v73(path, [("AUDIO", 22050.0, np.zeros((100, 1))), ("TT", 250.0, sig), ("UL", 250.0, sig + 1)])
    assert sniff_format(path) == "mview-mat"
    rec = read_recording(path)
    assert rec.coils == ("TT", "UL") and rec.sample_rate == 250.0 and rec.meta["audio"]["rate"] == 22050.0
    np.testing.assert_allclose(rec.position("UL"), np.column_stack([sig[:, 1] + 1, -(sig[:, 0] + 1), sig[:, 2] + 1]))


def test_v73_without_h5py_is_a_clear_error(tmp_path, monkeypatch):
    path = tmp_path / "v73.mat"
    head = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, HDF5 schema 1.00 .".ljust(512)
    path.write_bytes(head + b"\x89HDF\r\n\x1a\n" + bytes(200))
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(EmaFormatError, match="needs the optional package h5py"):
        read_recording(path)


def test_ema2bvh_converts_the_fixture(tmp_path, fixtures_dir):
    from ema_rig.ema_bvh.bvh import read_bvh
    from ema_rig.ema_bvh.cli import main

    out = tmp_path / "x.bvh"
    assert main([str(fixtures_dir / "synthetic_mview.mat"), "-o", str(out)]) == 0
    back = read_bvh(out)
    assert back.coils[0] == "TT" and back.n_frames == 50


def test_savemat_fixture_header_is_fixed(fixtures_dir):
    assert (fixtures_dir / "synthetic_mview.mat").read_bytes().startswith(b"MATLAB 5.0 MAT-file, Platform: ema-rig")
    buf = io.BytesIO()
    savemat(buf, {"a": np.ones(2)})
    assert buf.getvalue()[:19] == b"MATLAB 5.0 MAT-file"


@pytest.mark.blender
def test_ema_rig_builds_a_rig_from_the_fixture(bpy, tmp_path, fixtures_dir):
    from ema_rig.rigging.cli import main

    out = tmp_path / "x.blend"
    assert main(["build", str(fixtures_dir / "synthetic_mview.mat"), "-o", str(out)]) == 0
    assert out.is_file()


@pytest.mark.blender
def test_blender_import_operator_reads_the_fixture(bpy, installed_extension, fixtures_dir):
    assert bpy.ops.ema.import_recording(filepath=str(fixtures_dir / "synthetic_mview.mat")) == {"FINISHED"}
    coll = bpy.context.scene.ema_rig.recording
    assert coll["ema_recording"]["source"] == "mview-mat" and len(coll["ema_recording"]["coils"]) == 7


def test_without_scipy_a_mat_file_says_so(fixtures_dir, monkeypatch):
    monkeypatch.setitem(sys.modules, "scipy.io", None)
    with pytest.raises(EmaFormatError, match="needs scipy"):
        read_recording(fixtures_dir / "synthetic_mview.mat")
