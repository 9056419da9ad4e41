"""Rig geometry (pure numpy/trimesh) and the builders that create Blender data."""
