"""Rig geometry in numpy alone: the tongue midline and bone chain, skinning weights, the jaw hinge,
the built-in anatomy, coil roles, head correction for the rig and the key arrays Blender receives.

Nothing here imports bpy, scipy, trimesh or matplotlib (``tests/test_layers.py``), so every
function runs and is tested in any Python with numpy.  Units: mm, canonical head axes.
"""
