"""EMA formats, the ``Recording`` model and BVH/EST writers (no Blender needed).

This package never imports ``bpy``: it runs and is tested in any Python.
"""

from .errors import EmaFormatError
from .recording import Recording

__all__ = ["EmaFormatError", "Recording"]
