"""BVH export and import for EMA recordings (public names; implementation in bvh_write/bvh_read).

Files are Y-up, mm × scale: canonical (x left, y back, z up) → BVH (x, z, −y).
Import into Blender with ``bpy.ops.import_anim.bvh(..., global_scale=0.001)``
and the default axes (forward −Z, up Y) to get canonical coordinates in metres.
"""

from __future__ import annotations

from .bvh_read import read_bvh
from .bvh_write import BvhWriteReport, write_bvh
from .orientation import BVH_TO_CANONICAL, CANONICAL_TO_BVH

__all__ = ["BVH_TO_CANONICAL", "CANONICAL_TO_BVH", "BvhWriteReport", "read_bvh", "write_bvh"]
