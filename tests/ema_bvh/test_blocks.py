"""Steps worked out a block of frames at a time give, bit for bit, what one block over the whole file gives."""

from __future__ import annotations

import numpy as np
import pytest

import ema_rig.ema_bvh.bvh_read as bvh_read
import ema_rig.ema_bvh.carstens_fields as carstens_fields
from ema_rig.ema_bvh.bvh import read_bvh
from ema_rig.ema_bvh.carstens import read_pos

_WHOLE = 1 << 40  # a block larger than any file

#: A nested skeleton: a rotating, moving root; a joint turned by its parent and itself; a leaf with one
#: position channel and three angles; a bare joint; a second root.  Some angle columns stay 0 or -0.
_NESTED = """HIERARCHY
ROOT Head
{
  OFFSET 1 2 3
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Jaw
  {
    OFFSET 0 -10 5
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Tip
    {
      OFFSET 0 0 20
      CHANNELS 4 Yposition Xrotation Yrotation Zrotation
      End Site
      {
        OFFSET 0 0 5
      }
    }
  }
  JOINT Bare
  {
    OFFSET 4 5 6
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
ROOT Coil
{
  OFFSET 0 0 0
  CHANNELS 5 Xposition Zposition Yrotation Xrotation Zrotation
  End Site
  {
    OFFSET 0 0 5
  }
}
MOTION
Frames: %d
Frame Time: 0.01
"""


def _bits(*arrays) -> list[bytes]:
    return [b"" if a is None else np.ascontiguousarray(a).tobytes() for a in arrays]


@pytest.fixture(scope="module")
def nested_bvh(tmp_path_factory):
    rng = np.random.default_rng(7)
    values = rng.normal(0, 30, (40, 18)).round(4)
    values[:, [5, 8, 14, 17]] = 0.0
    values[::3, [5, 17]] = -0.0
    path = tmp_path_factory.mktemp("blocks") / "nested.bvh"
    path.write_text(_NESTED % len(values) + "\n".join(" ".join(repr(float(x)) for x in row) for row in values) + "\n")
    return path


@pytest.mark.parametrize("name", ["synthetic.bvh", "synthetic_single_root.bvh", "nested"])
@pytest.mark.parametrize("options", [{}, {"rotation": "normal"}, {"up": "z", "scale": 10.0}])
def test_read_bvh_in_blocks_of_three_frames(monkeypatch, fixtures_dir, nested_bvh, name, options):
    path = nested_bvh if name == "nested" else fixtures_dir / name
    monkeypatch.setattr(bvh_read, "_BLOCK_FRAMES", _WHOLE)
    whole = read_bvh(path, **options)
    monkeypatch.setattr(bvh_read, "_BLOCK_FRAMES", 3)
    blocks = read_bvh(path, **options)
    assert whole.n_frames > 6  # a real test: several blocks, the last one short
    assert _bits(blocks.positions, blocks.orientations) == _bits(whole.positions, whole.orientations)
    assert blocks.meta == whole.meta


@pytest.mark.parametrize("name", ["synthetic_ag500.pos", "synthetic_ag501.pos"])
def test_read_pos_in_small_blocks(monkeypatch, fixtures_dir, name):
    monkeypatch.setattr(carstens_fields, "_BLOCK_VALUES", _WHOLE)
    whole = read_pos(fixtures_dir / name)
    monkeypatch.setattr(carstens_fields, "_BLOCK_VALUES", 100)  # a few frames a block
    blocks = read_pos(fixtures_dir / name)
    assert whole.n_frames > 10
    assert _bits(blocks.positions, blocks.orientations, blocks.valid) == _bits(whole.positions, whole.orientations,
                                                                               whole.valid)
    extra = whole.meta["extra"]  # rms, phi, theta and the other fields
    assert extra and sorted(blocks.meta["extra"]) == sorted(extra)
    assert _bits(*blocks.meta["extra"].values()) == _bits(*(extra[k] for k in blocks.meta["extra"]))
