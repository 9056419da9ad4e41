"""BVH writer and reader: round trips, orientation encoding, robustness, real files (no bpy)."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ema_rig.ema_bvh import EmaFormatError, Recording, bvh_write
from ema_rig.ema_bvh.bvh import BVH_TO_CANONICAL, CANONICAL_TO_BVH, read_bvh, write_bvh


# ------------------------------------------------------------------ helpers
def make_recording(n_frames=40, n_coils=3, seed=0, orientations=True, rate=200.0, names=None):
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / rate
    pos = rng.uniform(-80, 80, (1, n_coils, 3)) + 10 * np.sin(t[:, None, None] * (3 + rng.uniform(0, 5, (1, n_coils, 3))))
    ori = None
    if orientations:
        # smooth, varied axes: a slowly moving direction per coil
        base = rng.normal(size=(n_coils, 3))
        drift = 0.4 * np.sin(t[:, None, None] * rng.uniform(1, 4, (1, n_coils, 3)))
        ori = base[None] + drift
        ori /= np.linalg.norm(ori, axis=-1, keepdims=True)
    return Recording(
        coils=tuple(names or (f"c{i}" for i in range(n_coils))),
        times=t,
        positions=pos,
        orientations=ori,
        valid=np.ones((n_frames, n_coils), bool),
        sample_rate=rate,
    )


def motion_values(path) -> np.ndarray:
    """The raw motion rows of a BVH file, parsed independently of read_bvh."""
    text = path.read_text()
    body = text.split("Frame Time:", 1)[1].split("\n", 1)[1]
    return np.array([[float(v) for v in line.split()] for line in body.splitlines() if line.strip()])


def angle_deg(a, b):
    cos = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def line_angle_deg(a, b):
    cos = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    return np.degrees(np.arccos(cos))


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("single_root", [False, True])
def test_round_trip_euler(tmp_path, single_root):
    rec = make_recording(n_frames=60, n_coils=4, names=("T1", "T 2", "jaw", "upper lip"))
    path = tmp_path / "a.bvh"
    report = write_bvh(rec, path, single_root=single_root)
    assert report.frames == 60 and report.names["T 2"] == "T_2" and report.names["upper lip"] == "upper_lip"
    assert report.sign_flips == {c: 0 for c in rec.coils}
    back = read_bvh(path)
    assert back.coils == ("T1", "T_2", "jaw", "upper_lip")
    assert back.meta["layout"] == ("single_root" if single_root else "multi_root")
    assert np.abs(back.positions - rec.positions).max() < 1e-3
    assert angle_deg(back.orientations, rec.orientations).max() < 0.01
    assert back.sample_rate == pytest.approx(200.0)
    assert np.allclose(back.times, rec.times)
    assert back.valid.all() and back.source == "bvh"
    assert "Frame Time: 0.00500000" in path.read_text()


@pytest.mark.parametrize("scale", [0.001, 0.1, 10.0])
def test_round_trip_scaled_units(tmp_path, scale):
    rec = make_recording(n_frames=20, n_coils=2, seed=3)
    path = tmp_path / "m.bvh"
    write_bvh(rec, path, scale=scale, end_site_mm=4.0)
    back = read_bvh(path, scale=1.0 / scale)
    assert np.abs(back.positions - rec.positions).max() < 1e-3
    assert angle_deg(back.orientations, rec.orientations).max() < 0.01
    # End Site = 4 mm along the rest axis, in file units
    ends = [np.linalg.norm([float(v) for v in m.split()]) for m in
            re.findall(r"End Site\s*\{\s*OFFSET([^\n]*)", path.read_text())]
    assert ends == pytest.approx([4.0 * scale] * 2)


def test_axes_are_y_up(tmp_path):
    """Canonical (x, y, z) appears in the file as (x, z, −y); the axis maps are inverse rotations."""
    rec = make_recording(n_frames=3, n_coils=1, orientations=False)
    path = tmp_path / "y.bvh"
    write_bvh(rec, path, rotation="none")
    rows = motion_values(path)
    p = rec.positions[:, 0]
    assert np.allclose(rows, np.stack([p[:, 0], p[:, 2], -p[:, 1]], -1), atol=1e-4)
    assert np.allclose(CANONICAL_TO_BVH @ BVH_TO_CANONICAL, np.eye(3))
    assert np.linalg.det(CANONICAL_TO_BVH) == pytest.approx(1.0)
    z_read = read_bvh(path, up="z")  # file axes taken as canonical
    assert np.allclose(z_read.positions[:, 0], rows, atol=1e-9)


unit = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: 0.1 < np.linalg.norm(v))
special = st.sampled_from([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1),
                           (1e-9, 0, 1), (0, -1, 1e-7), (0.7071, 0.7071, 0), (-1, 1e-6, -1e-6)])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    n_frames=st.integers(1, 50),
    n_coils=st.integers(1, 5),
    data=st.data(),
    single_root=st.booleans(),
    pole=st.sampled_from(["auto", "x", "y", "z"]),
)
def test_round_trip_property(tmp_path, n_frames, n_coils, data, single_root, pole):
    shape = (n_frames, n_coils)
    pos = np.array(data.draw(st.lists(st.floats(-200, 200), min_size=3 * n_frames * n_coils,
                                      max_size=3 * n_frames * n_coils))).reshape(*shape, 3)
    axes = np.array(data.draw(st.lists(st.one_of(unit, special), min_size=n_frames * n_coils,
                                       max_size=n_frames * n_coils)), float).reshape(*shape, 3)
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    rec = Recording(coils=tuple(f"k{i}" for i in range(n_coils)), times=np.arange(n_frames) / 250.0,
                    positions=pos, orientations=axes, valid=np.ones(shape, bool), sample_rate=250.0)
    path = tmp_path / "p.bvh"
    report = write_bvh(rec, path, single_root=single_root, pole=pole, sign_continuity=False)
    back = read_bvh(path)
    assert np.abs(back.positions - pos).max() < 1e-3
    assert angle_deg(back.orientations, axes).max() < 0.01
    assert sum(report.sign_flips.values()) == 0
    # with continuity on, the axis is kept as a line (sign may flip), never more
    write_bvh(rec, path, single_root=single_root, pole=pole)
    assert line_angle_deg(read_bvh(path).orientations, axes).max() < 0.01


# ------------------------------------------------------------------ held samples
def test_invalid_samples_are_held_and_counted(tmp_path):
    rec = make_recording(n_frames=30, n_coils=3, seed=5)
    valid = rec.valid.copy()
    valid[:4, 0] = False  # leading gap → first valid value
    valid[10:15, 0] = False  # inner gap → last valid value
    valid[20:, 1] = False  # trailing gap
    valid[:, 2] = False  # never valid → zeros
    pos = rec.positions.copy()
    pos[~valid] = np.nan
    ori = rec.orientations.copy()
    ori[7, 1] = np.nan  # NaN orientation alone also makes the sample invalid
    rec = rec.replace(positions=pos, orientations=ori, valid=valid)
    path = tmp_path / "h.bvh"
    with pytest.warns(UserWarning, match=r"held 50 invalid samples.*c0: 9, c1: 11, c2: 30.*never valid.*c2"):
        report = write_bvh(rec, path)
    assert report.held_samples == {"c0": 9, "c1": 11, "c2": 30}
    assert "nan" not in path.read_text().lower()
    back = read_bvh(path)
    assert np.isfinite(back.positions).all() and back.valid.all()
    p = back.positions
    assert np.allclose(p[:4, 0], pos[4, 0], atol=1e-3)
    assert np.allclose(p[10:15, 0], pos[9, 0], atol=1e-3)
    assert np.allclose(p[20:, 1], pos[19, 1], atol=1e-3)
    assert np.allclose(p[7, 1], pos[6, 1], atol=1e-3)
    assert np.allclose(p[:, 2], 0.0)
    assert angle_deg(back.orientations[7, 1], rec.orientations[6, 1]) < 0.01


def test_no_warning_when_everything_is_valid(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report = write_bvh(make_recording(), tmp_path / "ok.bvh")
    assert set(report.held_samples.values()) == {0}


# ------------------------------------------------------------------ continuity
def test_sign_flips_give_continuous_angles(tmp_path):
    n = 200
    t = np.linspace(0, 2, n)
    smooth = np.stack([np.cos(t), np.sin(t) * 0.5, 0.3 + 0 * t], -1)
    smooth /= np.linalg.norm(smooth, axis=-1, keepdims=True)
    rng = np.random.default_rng(2)
    signs = np.where(rng.random(n) < 0.3, -1.0, 1.0)
    signs[0] = 1.0
    flipped = smooth * signs[:, None]
    expected_flips = int((signs[1:] != signs[:-1]).sum())
    rec = Recording(("a",), np.arange(n) / 200, np.zeros((n, 1, 3)), flipped[:, None], np.ones((n, 1), bool), 200)
    path = tmp_path / "s.bvh"
    report = write_bvh(rec, path)
    assert report.sign_flips["a"] == expected_flips > 10
    angles = motion_values(path)[:, 3:6]
    assert np.abs(np.diff(angles, axis=0)).max() < 90
    back = read_bvh(path).orientations[:, 0]
    assert angle_deg(back, smooth).max() < 0.01  # the first sample's sign is kept
    # without continuity the same data jumps
    write_bvh(rec, path, sign_continuity=False)
    assert np.abs(np.diff(motion_values(path)[:, 3:6], axis=0)).max() > 90


@pytest.mark.parametrize(("plane_normal", "order"), [((0, 0, 1), "YXZ"), ((1, 0, 0), "XZY"), ((0, 1, 0), "ZYX")])
def test_many_turns_are_unwrapped_and_pole_avoids_the_path(tmp_path, plane_normal, order):
    """An axis turning 6 times in a plane: the pole is the plane normal, no jump > 10°."""
    n = 3000
    phase = np.linspace(0, 6 * 2 * np.pi, n)
    k = np.array(plane_normal, float)
    u = np.cross(k, [0.3, 0.5, 0.7])
    u /= np.linalg.norm(u)
    w = np.cross(k, u)
    axes = np.cos(phase)[:, None] * u + np.sin(phase)[:, None] * w
    axes = 0.97 * axes + 0.243 * k  # slightly off the plane
    rec = Recording(("r",), np.arange(n) / 200, np.zeros((n, 1, 3)), axes[:, None], np.ones((n, 1), bool), 200)
    path = tmp_path / "u.bvh"
    report = write_bvh(rec, path)
    assert report.rotation_orders["r"] == order
    angles = motion_values(path)[:, 3:6]
    assert np.abs(np.diff(angles, axis=0)).max() < 10
    assert np.ptp(angles[:, 0]) > 5 * 360  # unwrapped, not folded into ±180
    assert np.all(angles[:, 2] == 0)
    assert angle_deg(read_bvh(path).orientations[:, 0], axes / np.linalg.norm(axes, axis=-1, keepdims=True)).max() < 0.01


def test_fixed_pole_and_rest_axis(tmp_path):
    rec = make_recording(n_frames=10, n_coils=2)
    path = tmp_path / "f.bvh"
    report = write_bvh(rec, path, pole="y")  # canonical y = BVH Z → closed form of formats.md 9.3.1
    assert set(report.rotation_orders.values()) == {"ZYX"}
    text = path.read_text()
    assert text.count("CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation") == 2
    assert text.count("OFFSET 5 0 0") == 2
    with pytest.raises(ValueError, match="pole"):
        write_bvh(rec, path, pole="w")


# ------------------------------------------------------------------ other rotation modes
def test_rotation_normal_mode(tmp_path):
    rec = make_recording(n_frames=25, n_coils=3, seed=8)
    path = tmp_path / "n.bvh"
    write_bvh(rec, path, rotation="normal")
    rows = motion_values(path).reshape(25, 3, 6)
    assert np.allclose(rows[..., 3:], rec.orientations @ CANONICAL_TO_BVH.T, atol=1e-6)
    assert path.read_text().count("Xrotation Yrotation Zrotation") == 3
    back = read_bvh(path, rotation="normal")
    assert np.abs(back.positions - rec.positions).max() < 1e-3
    assert angle_deg(back.orientations, rec.orientations).max() < 0.01
    assert back.meta["normal_scale"] == 1.0
    with pytest.raises(ValueError, match="orientations"):
        write_bvh(make_recording(orientations=False), path, rotation="normal")


def test_rotation_none_mode(tmp_path):
    rec = make_recording(n_frames=12, n_coils=2)
    path = tmp_path / "p.bvh"
    report = write_bvh(rec, path, rotation="none", single_root=True)
    assert report.rotation_orders == {"c0": "", "c1": ""}
    assert path.read_text().count("CHANNELS 3 Xposition Yposition Zposition") == 2
    assert motion_values(path).shape == (12, 6)
    back = read_bvh(path)
    assert back.orientations is None
    assert np.abs(back.positions - rec.positions).max() < 1e-3


def test_euler_without_orientations_writes_zero_rotations(tmp_path):
    rec = make_recording(n_frames=8, n_coils=2, orientations=False)
    path = tmp_path / "z.bvh"
    write_bvh(rec, path)
    rows = motion_values(path).reshape(8, 2, 6)
    assert np.all(rows[..., 3:] == 0)
    back = read_bvh(path)
    assert np.allclose(back.orientations, [1.0, 0.0, 0.0])  # the rest axis: BVH +X = canonical +x


def test_empty_and_single_frame(tmp_path):
    rec = make_recording(n_frames=1, n_coils=2)
    write_bvh(rec, tmp_path / "one.bvh")
    back = read_bvh(tmp_path / "one.bvh")
    assert back.n_frames == 1 and np.abs(back.positions - rec.positions).max() < 1e-3
    empty = rec.frames(slice(0, 0))
    write_bvh(empty, tmp_path / "zero.bvh")
    assert read_bvh(tmp_path / "zero.bvh").n_frames == 0


# ------------------------------------------------------------------ atomic write
def test_failure_mid_write_leaves_no_file(tmp_path, monkeypatch):
    rec = make_recording(n_frames=50)
    path = tmp_path / "x.bvh"
    calls = []
    real = bvh_write._format_block

    def failing(values, decimals):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk on fire")
        return real(values, decimals)

    monkeypatch.setattr(bvh_write, "_CHUNK_ROWS", 10)
    monkeypatch.setattr(bvh_write, "_format_block", failing)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_bvh(rec, path)
    assert list(tmp_path.iterdir()) == []
    path.write_text("previous")
    calls.clear()
    with pytest.raises(RuntimeError):
        write_bvh(rec, path)
    assert path.read_text() == "previous" and list(tmp_path.iterdir()) == [path]


# ------------------------------------------------------------------ reader: syntax
HAND_WRITTEN = """HIERARCHY\r
ROOT  my coil\t{\r
  offset 1 2 3\r
  channels 6 YROTATION xPosition ZRotation zposition xrotation Yposition\r
  End   Site { OFFSET 0 0 2 }\r
}\r
MOTION\r
Frames:\t2\r
Frame   Time:\t0.01\r
10 1 20 3 30 2\r
\r
-5\t4 0   6 15 5\r
"""


def test_any_channel_order_case_and_whitespace(tmp_path):
    path = tmp_path / "hand.bvh"
    path.write_bytes(HAND_WRITTEN.encode())
    rec = read_bvh(path, up="z")
    assert rec.coils == ("my_coil",)
    assert np.allclose(rec.positions[:, 0], [[1, 2, 3], [4, 5, 6]])
    assert rec.sample_rate == pytest.approx(100.0)
    for f, (ry, rz, rx) in enumerate([(10, 20, 30), (-5, 0, 15)]):
        expected = Rotation.from_euler("YZX", [ry, rz, rx], degrees=True).apply([0, 0, 1])
        assert np.allclose(rec.orientations[f, 0], expected, atol=1e-12)
    assert rec.meta["channels"]["my_coil"][0] == "YROTATION"


def test_nested_skeleton_forward_kinematics(tmp_path):
    text = """HIERARCHY
ROOT hips
{
 OFFSET 0 0 0
 CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
 JOINT knee
 {
  OFFSET 0 -10 0
  CHANNELS 3 Zrotation Xrotation Yrotation
  End Site { OFFSET 0 -8 0 }
 }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 0 0 0
1 2 3 90 0 0 0 45 0
"""
    path = tmp_path / "n.bvh"
    path.write_text(text)
    rec = read_bvh(path, up="z")
    assert rec.coils == ("hips", "knee") and rec.meta["layout"] == "nested"
    assert np.allclose(rec.positions[:, 0], [1, 2, 3])
    r_hips = Rotation.from_euler("ZXY", [90, 0, 0], degrees=True)
    assert np.allclose(rec.positions[0, 1], [1, -8, 3])
    assert np.allclose(rec.positions[1, 1], np.array([1, 2, 3]) + r_hips.apply([0, -10, 0]))
    r_knee = r_hips * Rotation.from_euler("ZXY", [0, 45, 0], degrees=True)
    assert np.allclose(rec.orientations[1, 1], r_knee.apply([0, -1, 0]))
    assert np.allclose(rec.orientations[1, 0], r_hips.apply([0, -1, 0]))  # hips: towards its child


def _good_file(tmp_path):
    path = tmp_path / "good.bvh"
    write_bvh(make_recording(n_frames=6, n_coils=2), path)
    return path.read_text()


@pytest.mark.parametrize(
    ("edit", "message", "line"),
    [
        (lambda t: t.replace("HIERARCHY", "HIERARCH"), "expected HIERARCHY", 1),
        (lambda t: t.split("MOTION")[0], "unexpected end of file", None),
        (lambda t: t.replace("Frames: 6", "Frames: 7"), "declares 7 frames but only 6 rows", None),
        (lambda t: t.replace("Frames: 6", "Frames: 1000000000000"), "declares 1000000000000 frames", None),
        (lambda t: t.replace("Frames: 6", "Frames: 5"), "more motion rows than 'Frames: 5'", 28),
        (lambda t: t.replace("Frames: 6", "Frames: -6"), "frame count", 21),
        (lambda t: t.replace("Frames: 6", "Frames: " + "9" * 5000), "frame count", 21),
        (lambda t: t.replace("Frames: 6", "Frames: ²"), "frame count", 21),
        (lambda t: t.replace("Frame Time: 0.00500000", "Frame Time: 0"), "must be positive", 22),
        (lambda t: t.replace("Frame Time:", "FrameTime:"), "'Frame Time:'", 22),
        (lambda t: t.replace("CHANNELS 6", "CHANNELS 7", 1), "at most 6", 5),
        (lambda t: re.sub(r"Zrotation Yrotation Xrotation|Xrotation Zrotation Yrotation|"
                          r"Yrotation Xrotation Zrotation", "Zrotation Yrotation Xposition", t, count=1),
         "repeated channel", 5),
        (lambda t: re.sub(r"CHANNELS 6 (\S+ \S+ \S+ \S+ \S+) \S+", r"CHANNELS 5 \1", t, count=1),
         "2 rotation channels", 5),
        (lambda t: t.replace("Xposition", "Wposition", 1), "unknown channel", 5),
        (lambda t: t.replace("OFFSET", "OFFSET 1 x", 1), "OFFSET", 4),
        (lambda t: t.replace("MOTION", "MOTION\n}"), "'Frames:'", 21),
        (lambda t: re.sub(r"(Frame Time: \S+\n(?:.*\n){2})\S+", r"\g<1>1.2.3", t), "not a number: '1.2.3'", 25),
        (lambda t: re.sub(r"(Frame Time: \S+\n(?:.*\n){3})\S+ ", r"\g<1>", t), "has 11 values", 26),
        (lambda t: t.replace("End Site", "End Sight", 1), "expected 'End Site'", 6),
    ],
)
def test_bad_files_raise_clear_errors(tmp_path, edit, message, line):
    path = tmp_path / "bad.bvh"
    path.write_text(edit(_good_file(tmp_path)))
    with pytest.raises(EmaFormatError, match=re.escape(message)) as info:
        read_bvh(path)
    assert str(path) in str(info.value)
    if line is not None:
        assert info.value.line == line


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_garbage_truncation_and_bit_flips_raise_only_format_errors(tmp_path, data):
    base = bytearray(_good_file(tmp_path).encode())
    kind = data.draw(st.sampled_from(["cut", "flip", "bytes", "splice"]))
    if kind == "cut":
        blob = bytes(base[: data.draw(st.integers(0, len(base) - 1))])
    elif kind == "flip":
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(base) - 1))
            base[i] ^= 1 << data.draw(st.integers(0, 7))
        blob = bytes(base)
    elif kind == "bytes":
        blob = data.draw(st.binary(max_size=300))
    else:
        i = data.draw(st.integers(0, len(base)))
        blob = bytes(base[:i]) + data.draw(st.binary(max_size=20)) + bytes(base[i:])
    path = tmp_path / "fuzz.bvh"
    path.write_bytes(blob)
    try:
        rec = read_bvh(path)
    except EmaFormatError:
        return
    assert isinstance(rec, Recording)


# ------------------------------------------------------------------ real files
def test_example2_truncated_file_gives_clear_error(shared_data):
    path = shared_data / "ematoblender" / "Example2.bvh"
    with pytest.raises(EmaFormatError, match=r"declares 724 frames but only 2 rows follow") as info:
        read_bvh(path, up="z", scale=10, rotation="normal")
    assert info.value.line is not None and str(path) in str(info.value)


def test_example2_repaired_reads_normals(shared_data, tmp_path):
    """With Frames: fixed to 2 the ema-paper style file reads as normals × 180/π (formats.md 2.2)."""
    text = (shared_data / "ematoblender" / "Example2.bvh").read_text()
    path = tmp_path / "ex2.bvh"
    path.write_text(re.sub(r"Frames:\s*724", "Frames: 2", text))
    rec = read_bvh(path, up="z", scale=10, rotation="normal")
    assert rec.coils == ("head_left", "head_right", "jaw", "lowerlip", "nose", "ref", "T1", "T2", "T3", "upperlip")
    assert rec.meta["normal_scale"] == pytest.approx(180 / np.pi)
    assert np.allclose(rec.position("nose")[0], [0.05, -0.06, 57.17], atol=0.01)
    offsets = np.array([[float(v) for v in m.split()] for m in re.findall(r"ROOT \S+\s*\{\s*OFFSET([^\n]*)", text)])
    assert angle_deg(rec.orientations[0], offsets / np.linalg.norm(offsets, axis=1, keepdims=True)).max() < 0.2


@pytest.mark.parametrize(("name", "n_coils", "frame_time"), [("ag500.bvh", 12, 0.005), ("ag501.bvh", 16, 0.004)])
def test_artk_files(shared_data, name, n_coils, frame_time):
    path = shared_data / "artk" / name
    rec = read_bvh(path, up="z")
    assert rec.coils == tuple(f"Ch{i}" for i in range(1, n_coils + 1))
    assert rec.n_frames == 10 and rec.meta["frame_time"] == pytest.approx(frame_time)
    rows = motion_values(path).reshape(10, n_coils, 6)
    assert np.array_equal(rec.positions, rows[..., :3])
    assert rec.positions[0, 0].tolist() == [1.0, 2.0, 3.0]
    # ARTK's (phi, theta, 0) read as X Y Z Euler degrees applied to its End Site (0 0 -1)
    expected = Rotation.from_euler("XYZ", rows[:, 1, 3:], degrees=True).apply([0, 0, -1])
    assert np.allclose(rec.orientations[:, 1], expected)


def test_example1_human_skeleton(shared_data):
    rec = read_bvh(shared_data / "ematoblender" / "Example1.bvh", up="z")
    assert rec.n_coils == 18 and rec.meta["layout"] == "nested" and rec.n_frames == 6
    assert rec.coils[:4] == ("Hips", "Chest", "Neck", "Head")
    assert np.allclose(rec.positions[0, 0], [8.03, 35.01, 88.36])
    assert np.isfinite(rec.positions).all() and np.isfinite(rec.orientations).all()


# ------------------------------------------------------------------ other libraries
def test_bvhio_reads_single_root_layout(tmp_path):
    bvhio = pytest.importorskip("bvhio")
    rec = make_recording(n_frames=30, n_coils=4)
    single, multi = tmp_path / "single.bvh", tmp_path / "multi.bvh"
    write_bvh(rec, single, single_root=True)
    container = bvhio.readAsBvh(str(single))
    assert container.FrameCount == 30
    assert len(container.Root.layout()) == 5  # __0 + 4 coils
    assert [j.Name for j, _, _ in container.Root.layout()][1:] == list(rec.coils)
    write_bvh(rec, multi)
    try:  # bvhio rejects several ROOTs (formats.md 8); not asserted
        bvhio.readAsBvh(str(multi))
    except Exception:
        pass


# ------------------------------------------- malformed MOTION rows (issue 16)
def _motion_file(tmp_path, rows: bytes, frames: int = 2):
    text = (b"HIERARCHY\nROOT a\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n"
            b"  End Site\n  {\n    OFFSET 0 1 0\n  }\n}\nMOTION\nFrames: %d\nFrame Time: 0.005\n" % frames)
    path = tmp_path / "m.bvh"
    path.write_bytes(text + rows)
    return path


@pytest.mark.parametrize(("rows", "match", "line"), [
    (b"1 2 3\n4 5\n", r"motion row 2 has 2 values", 15),
    (b"1 2 3 4\n5 6\n", r"motion row 1 has 4 values", 14),
    (b"1 2 3\n4 5 6 7\n", r"motion row 2 has 4 values", 15),
    (b"1 2 3\r\n4 5", r"motion row 2 has 2 values", 15),
    (b"1 2 3\n", r"truncated motion data", None),
    (b"1 2 3\n4 5 6\n7 8 9\n", r"more motion rows", 16),
    (b"1 2 3\n4 x 6\n", r"not a number", 15),
    (b"1 2 3\n4 1-2 6\n", r"not a number", 15),
    (b"1 2 3\r4 5 6\r", r"motion row 1 has 6 values", 14),
])
def test_bad_motion_rows_are_one_line_errors(tmp_path, rows, match, line):
    path = _motion_file(tmp_path, rows)
    with pytest.raises(EmaFormatError, match=match) as info:
        read_bvh(path, up="z")
    assert "\n" not in str(info.value) and str(path) in str(info.value)
    if line is not None:
        assert info.value.line == line
